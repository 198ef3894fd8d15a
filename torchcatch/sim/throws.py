"""Throw simulator: one object in raw MuJoCo (no robot, no floor), in air, from a sampled initial state.

The object flies under gravity and MuJoCo's ellipsoid fluid model (drag, Kutta lift, Magnus, added
mass), with the water of ``water_bottle`` moving inside. The simulator returns the true state of the
measurement frame at every physics step: position, quaternion, linear and angular velocity and
acceleration, and from them the paper's xi = [p; q], xi_dot and xi_ddot (eq. 1).

A :class:`ThrowInit` holds the initial state of the measurement frame, as a motion-capture system
would measure it: ``v0`` is the velocity of the measurement-frame origin and ``w0`` the angular
velocity, both in the world frame. The velocity *range* a throw is drawn from is that of the centre
of mass by default (``ThrowConfig.velocity_of = "com"``): a thrower aims the centre of mass, and with
the measurement frame 15-34 cm from it and spins up to 19 rad/s, ranges read as the measurement
frame's velocity would send the centre of mass up to ~3 m/s sideways. ``sample_throw`` converts the
drawn centre-of-mass velocity to the origin's, ``v0 = v_com + w0 x (x0 - com)``.

Speed: about 10 us per step; 20 throws of one object take well under a second (``eval.flight``
measures ``throws_per_s``).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

import mujoco
import numpy as np
import torch

from torchcatch.exceptions import ConfigError, ShapeError
from torchcatch.geometry import (
    angular_velocity_to_quat_rate,
    axis_angle_to_quat,
    quat_mul,
    quat_normalize,
    quat_to_matrix,
)
from torchcatch.sim.objects import ObjectSpec, get_object

__all__ = [
    "Range3",
    "ThrowRanges",
    "ThrowConfig",
    "ThrowInit",
    "Flight",
    "PAPER_SIM",
    "TABLE1",
    "resolve_ranges",
    "sample_throw",
    "ThrowAim",
    "aim_throw",
    "centre_of_mass",
    "simulate_throw",
    "ballistic_deviation",
]

GRAVITY = np.array([0.0, 0.0, -9.81])


@dataclasses.dataclass
class Range3:
    """An axis-aligned box [low, high] in R^3 from which a vector is drawn uniformly."""

    low: tuple[float, float, float]
    high: tuple[float, float, float]

    def __post_init__(self) -> None:
        if len(self.low) != 3 or len(self.high) != 3:
            raise ConfigError(f"a range needs 3 low and 3 high values, got low={self.low}, high={self.high}")
        if any(lo > hi for lo, hi in zip(self.low, self.high, strict=True)):
            raise ConfigError(f"range low {self.low} exceeds high {self.high}")

    @classmethod
    def centred(cls, centre: tuple[float, float, float], half: tuple[float, float, float]) -> Range3:
        """The range ``centre +- half``."""
        return cls(
            tuple(c - h for c, h in zip(centre, half, strict=True)),  # type: ignore[arg-type]
            tuple(c + h for c, h in zip(centre, half, strict=True)),  # type: ignore[arg-type]
        )

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(self.low, self.high)


@dataclasses.dataclass
class ThrowRanges:
    """Ranges of the initial measurement-frame state (world frame): m, m/s, rad/s."""

    position: Range3
    velocity: Range3
    angular_velocity: Range3


# Paper, section III-A (iCub simulator): [-2.5+-0.5, 0.15+-0.3, 0.8+-0.3] m, [5+-2, 0+-0.3, 3+-0.5] m/s,
# +-10 rad/s per axis.
PAPER_SIM = ThrowRanges(
    position=Range3.centred((-2.5, 0.15, 0.8), (0.5, 0.3, 0.3)),
    velocity=Range3.centred((5.0, 0.0, 3.0), (2.0, 0.3, 0.5)),
    angular_velocity=Range3.centred((0.0, 0.0, 0.0), (10.0, 10.0, 10.0)),
)

# Paper, Table I (Appendix): min and max of the initial values of the 20 real throws per object.
# The paper prints identical rows for the partially filled bottle and the racket; kept as printed.
# The hammer was only thrown in the iCub simulator and has no row.
_T1_WATER_RACKET = ThrowRanges(
    position=Range3((-2.9734, -1.1056, 0.7031), (-2.3109, -0.7124, 1.2226)),
    velocity=Range3((1.1331, -0.1415, 0.8850), (6.0400, 0.6460, 3.5065)),
    angular_velocity=Range3((-12.8093, -17.3103, -14.8356), (7.2593, 5.1542, 14.5934)),
)
TABLE1: dict[str, ThrowRanges] = {
    "bottle": ThrowRanges(
        position=Range3((-2.8828, -0.9013, 0.6292), (-2.1524, -0.6697, 1.1035)),
        velocity=Range3((3.8670, -0.2154, 0.8254), (6.9250, 0.7001, 4.8138)),
        angular_velocity=Range3((-19.3861, -17.1851, -6.7913), (4.9576, -2.7576, 12.3344)),
    ),
    "water_bottle": _T1_WATER_RACKET,
    "racket": _T1_WATER_RACKET,
    "box": ThrowRanges(
        position=Range3((-3.2684, -0.9021, 0.4052), (-2.5338, -0.6474, 1.2288)),
        velocity=Range3((3.4549, -0.1237, 1.4273), (4.9252, 0.6938, 4.1132)),
        angular_velocity=Range3((-7.7279, -10.3088, -9.9664), (3.8933, -0.9388, 0.7261)),
    ),
}


@dataclasses.dataclass
class ThrowConfig:
    """How throws are drawn and simulated.

    Attributes:
        preset: where unset ranges come from: ``"paper_sim"`` (section III-A, any object) or
            ``"table1"`` (Table I, the four real objects).
        position: initial measurement-frame position range (m); None takes the preset's.
        velocity: initial velocity range (m/s) of the centre of mass or of the measurement-frame
            origin (``velocity_of``); None takes the preset's.
        angular_velocity: initial angular velocity range, world frame (rad/s); None takes the preset's.
        orientation_spread_deg: the initial orientation is the object's modelled pose (bottle
            upright, racket face towards +x, ...) turned about a uniformly random axis by an angle
            drawn uniformly in [0, spread].
        timestep: MuJoCo timestep (s).
        max_time: the flight ends here if it has not reached z < 0 (s).
        density: air density (kg/m^3); 0 turns the fluid model off.
        viscosity: air dynamic viscosity (Pa s).
        velocity_of: ``"com"``: the velocity range is the centre of mass's (the default);
            ``"measurement"``: the measurement-frame origin's.
    """

    preset: Literal["paper_sim", "table1"] = "paper_sim"
    position: Range3 | None = None
    velocity: Range3 | None = None
    angular_velocity: Range3 | None = None
    orientation_spread_deg: float = 30.0
    timestep: float = 0.002
    max_time: float = 1.5
    density: float = 1.2
    viscosity: float = 1.8e-5
    velocity_of: Literal["com", "measurement"] = "com"

    def __post_init__(self) -> None:
        if self.velocity_of not in ("com", "measurement"):
            raise ConfigError(f"velocity_of must be 'com' or 'measurement', got {self.velocity_of!r}")
        if not 0.0 <= self.orientation_spread_deg <= 180.0:
            raise ConfigError(
                f"orientation_spread_deg must be in [0, 180], got {self.orientation_spread_deg}"
            )
        if not 0.0 < self.timestep <= 0.01:
            raise ConfigError(f"timestep must be in (0, 0.01] s, got {self.timestep}")
        if self.max_time <= 0.0:
            raise ConfigError(f"max_time must be positive, got {self.max_time}")
        if self.density < 0.0 or self.viscosity < 0.0:
            raise ConfigError(f"density and viscosity must be >= 0, got {self.density}, {self.viscosity}")


def resolve_ranges(cfg: ThrowConfig, obj: str) -> ThrowRanges:
    """The ranges for ``obj``: the preset's, overridden by the ranges set in ``cfg``.

    Raises:
        ConfigError: preset ``"table1"`` for an object Table I does not list.
    """
    if cfg.preset == "table1":
        if obj not in TABLE1:
            raise ConfigError(
                f"preset 'table1' has no ranges for object {obj!r} (Table I lists: {', '.join(sorted(TABLE1))});"
                " use preset 'paper_sim'"
            )
        base = TABLE1[obj]
    else:
        base = PAPER_SIM
    return ThrowRanges(
        position=cfg.position or base.position,
        velocity=cfg.velocity or base.velocity,
        angular_velocity=cfg.angular_velocity or base.angular_velocity,
    )


@dataclasses.dataclass
class ThrowInit:
    """Initial state of a throw: measurement frame in the world frame.

    Attributes:
        x0: (3,) position (m).
        q0: (4,) orientation (w, x, y, z).
        v0: (3,) velocity of the measurement-frame origin (m/s).
        w0: (3,) angular velocity, world frame (rad/s).
        internal_qpos: (k,) positions of the object's internal joints (water), k may be 0.
    """

    x0: np.ndarray
    q0: np.ndarray
    v0: np.ndarray
    w0: np.ndarray
    internal_qpos: np.ndarray

    def to_dict(self) -> dict[str, list[float]]:
        return {f.name: np.asarray(getattr(self, f.name)).tolist() for f in dataclasses.fields(self)}


def _as_spec(obj: ObjectSpec | str) -> ObjectSpec:
    return get_object(obj) if isinstance(obj, str) else obj


def _internal_ranges(spec: ObjectSpec, model: mujoco.MjModel) -> np.ndarray:
    return np.array([model.joint(spec.prefix + j).range for j in spec.internal_joints]).reshape(-1, 2)


def sample_throw(obj: ObjectSpec | str, cfg: ThrowConfig, rng: np.random.Generator) -> ThrowInit:
    """Draw one initial state for ``obj`` from ``cfg``'s ranges.

    The water of ``water_bottle`` starts at rest relative to the bottle at a uniformly random point
    of its joint ranges: how a thrower's swing left it is unknown, and this spreads it. With
    ``cfg.velocity_of == "com"`` the drawn velocity is the centre of mass's (the water's included) and
    the returned ``v0`` is the measurement-frame origin's that gives it.
    """
    spec = _as_spec(obj)
    ranges = resolve_ranges(cfg, spec.name)
    x0 = ranges.position.sample(rng)
    v0 = ranges.velocity.sample(rng)
    w0 = ranges.angular_velocity.sample(rng)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = math.radians(cfg.orientation_spread_deg) * rng.uniform()
    q0 = axis_angle_to_quat(torch.as_tensor(axis * angle)).numpy()
    internal = np.zeros(0)
    model = _model(spec, cfg.timestep, 0.0, 0.0)
    if spec.internal_joints:
        lim = _internal_ranges(spec, model)
        internal = rng.uniform(lim[:, 0], lim[:, 1])
    if cfg.velocity_of == "com":
        v0 = v0 + np.cross(w0, x0 - centre_of_mass(spec, x0, q0, internal))
    return ThrowInit(x0=x0, q0=q0, v0=v0, w0=w0, internal_qpos=internal)


@dataclasses.dataclass
class ThrowAim:
    """Where a thrower aims: a window in the plane ``x = plane_x`` (world frame, m).

    Table I gives the release positions in the paper's motion-capture frame, whose placement relative
    to the robot the paper does not state; its thrower threw at the robot. :func:`aim_throw` keeps a
    drawn throw's velocity, spin, orientation and release distance ``x0`` and moves the release point
    sideways and up or down so that the centre of mass, flown ballistically, crosses the plane at a
    point drawn uniformly from the window.

    Attributes:
        plane_x: x of the aim plane (m).
        y: (low, high) of the window's y (m).
        z: (low, high) of the window's z (m).
        release_z: (low, high) heights a release point may be moved to (m): a hand throws from about
            hip to above head height; a throw that would need a release outside is released at the
            nearest bound and misses the window.
    """

    plane_x: float = -0.5
    y: tuple[float, float] = (-0.2, 0.2)
    z: tuple[float, float] = (0.6, 1.0)
    release_z: tuple[float, float] = (0.5, 2.0)

    def __post_init__(self) -> None:
        for name in ("y", "z", "release_z"):
            lo_hi = tuple(getattr(self, name))
            if len(lo_hi) != 2 or not all(math.isfinite(float(v)) for v in lo_hi) or lo_hi[0] > lo_hi[1]:
                raise ConfigError(f"aim '{name}' must be (low, high) with low <= high (m), got {lo_hi!r}")
            setattr(self, name, (float(lo_hi[0]), float(lo_hi[1])))
        if not math.isfinite(self.plane_x):
            raise ConfigError(f"aim 'plane_x' must be a finite x (m), got {self.plane_x!r}")


def aim_throw(
    obj: ObjectSpec | str,
    init: ThrowInit,
    aim: ThrowAim,
    rng: np.random.Generator,
    cfg: ThrowConfig | None = None,
) -> ThrowInit:
    """``init`` with its release point moved in y and z so that it crosses the aim window.

    The throw is simulated once (air included: a light box loses a third of its speed); the flight
    simulator has no floor and the air model does not depend on position, so moving the release point
    moves the whole flight by the same amount. The centre of mass's crossing of ``aim.plane_x`` is moved
    to a point drawn uniformly from the window. A throw whose centre of mass never crosses the plane
    within ``cfg.max_time`` is returned unchanged; the window point is drawn either way, so later draws
    do not depend on it.

    Args:
        obj: object name or spec.
        init: the drawn throw.
        aim: the aim window.
        rng: draws the window point.
        cfg: the simulator options of the throw (time step, air, ``max_time``); default ``ThrowConfig()``.
    """
    cfg = cfg if cfg is not None else ThrowConfig()
    y_aim = rng.uniform(*aim.y)
    z_aim = rng.uniform(*aim.z)
    flight = simulate_throw(
        obj, init.x0, init.v0, init.w0, init.q0, init.internal_qpos, timestep=cfg.timestep,
        max_time=cfg.max_time, density=cfg.density, viscosity=cfg.viscosity, stop_below_z=None,
    )  # fmt: skip
    x = flight.com[:, 0]
    past = np.nonzero((x[:-1] < aim.plane_x) & (x[1:] >= aim.plane_x))[0]
    if past.size == 0:
        return init
    k = int(past[0])
    w = (aim.plane_x - x[k]) / (x[k + 1] - x[k])
    at = (1.0 - w) * flight.com[k] + w * flight.com[k + 1]
    x0 = init.x0 + np.array([0.0, y_aim - at[1], z_aim - at[2]])
    x0[2] = min(max(x0[2], aim.release_z[0]), aim.release_z[1])
    return dataclasses.replace(init, x0=x0)


def centre_of_mass(
    obj: ObjectSpec | str, x0: np.ndarray, q0: np.ndarray, internal_qpos: np.ndarray | None = None
) -> np.ndarray:
    """(3,) world position of the object's centre of mass (internal masses included) at a pose.

    Args:
        obj: object name or spec.
        x0: (3,) measurement-frame position, world (m).
        q0: (4,) orientation (w, x, y, z).
        internal_qpos: (k,) internal joint positions (water); default 0.
    """
    spec = _as_spec(obj)
    x0, q0 = _vec("x0", x0, 3), quat_normalize(torch.as_tensor(_vec("q0", q0, 4))).numpy()
    nint = len(spec.internal_joints)
    internal = np.zeros(nint) if internal_qpos is None else _vec("internal_qpos", internal_qpos, nint)
    model = _model(spec, 0.002, 0.0, 0.0)
    data = mujoco.MjData(model)
    qa = model.joint(spec.prefix + "free").qposadr[0]
    data.qpos[qa : qa + 3], data.qpos[qa + 3 : qa + 7] = x0, q0
    for j, name in enumerate(spec.internal_joints):
        data.qpos[model.joint(spec.prefix + name).qposadr[0]] = internal[j]
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    return data.subtree_com[model.body(spec.prefix + "main").id].copy()


@dataclasses.dataclass
class Flight:
    """True states of the measurement frame at every physics step of one throw (world frame, SI).

    Attributes:
        object: object name.
        t: (T,) time since release (s), a multiple of the timestep.
        pos: (T, 3) position p.
        quat: (T, 4) orientation q (w, x, y, z), unit, sign-continuous (MuJoCo integrates it).
        vel: (T, 3) linear velocity of the measurement-frame origin.
        omega: (T, 3) angular velocity.
        acc: (T, 3) linear acceleration of the measurement-frame origin.
        alpha: (T, 3) angular acceleration.
        com: (T, 3) centre of mass of the whole object (water included).
        internal_qpos: (T, k) internal joint positions (water), k may be 0.
        timestep: physics timestep (s).
    """

    object: str
    t: np.ndarray
    pos: np.ndarray
    quat: np.ndarray
    vel: np.ndarray
    omega: np.ndarray
    acc: np.ndarray
    alpha: np.ndarray
    com: np.ndarray
    internal_qpos: np.ndarray
    timestep: float

    def __len__(self) -> int:
        return len(self.t)

    @property
    def quat_dot(self) -> np.ndarray:
        """(T, 4) dq/dt = 0.5 [0, omega] (x) q."""
        q, w = torch.as_tensor(self.quat), torch.as_tensor(self.omega)
        return angular_velocity_to_quat_rate(q, w, frame="world").numpy()

    @property
    def quat_ddot(self) -> np.ndarray:
        """(T, 4) d2q/dt2 = 0.5 ([0, alpha] (x) q + [0, omega] (x) dq/dt)."""
        q = torch.as_tensor(self.quat)
        w, a = torch.as_tensor(self.omega), torch.as_tensor(self.alpha)
        zero = torch.zeros_like(w[..., :1])
        qd = angular_velocity_to_quat_rate(q, w, frame="world")
        qdd = 0.5 * (quat_mul(torch.cat([zero, a], -1), q) + quat_mul(torch.cat([zero, w], -1), qd))
        return qdd.numpy()

    @property
    def xi(self) -> np.ndarray:
        """(T, 7) [p; q] (paper eq. 1)."""
        return np.concatenate([self.pos, self.quat], axis=-1)

    @property
    def xi_dot(self) -> np.ndarray:
        """(T, 7) [dp/dt; dq/dt]."""
        return np.concatenate([self.vel, self.quat_dot], axis=-1)

    @property
    def xi_ddot(self) -> np.ndarray:
        """(T, 7) [d2p/dt2; d2q/dt2]."""
        return np.concatenate([self.acc, self.quat_ddot], axis=-1)


_MODELS: dict[tuple[str, float, float, float], mujoco.MjModel] = {}


def _model(spec: ObjectSpec, timestep: float, density: float, viscosity: float) -> mujoco.MjModel:
    key = (spec.name, timestep, density, viscosity)
    if key not in _MODELS:
        _MODELS[key] = mujoco.MjModel.from_xml_string(spec.scene_xml(density, viscosity, timestep))
    return _MODELS[key]


def _vec(name: str, value: np.ndarray | torch.Tensor | list[float], n: int) -> np.ndarray:
    arr = np.asarray(value.detach().cpu() if isinstance(value, torch.Tensor) else value, dtype=np.float64)
    if arr.shape != (n,):
        raise ShapeError(f"{name} must have shape ({n},), got {tuple(arr.shape)}")
    if not np.all(np.isfinite(arr)):
        raise ShapeError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def simulate_throw(
    obj: ObjectSpec | str,
    x0: np.ndarray,
    v0: np.ndarray,
    w0: np.ndarray,
    q0: np.ndarray | None = None,
    internal_qpos: np.ndarray | None = None,
    timestep: float = 0.002,
    max_time: float = 1.5,
    density: float = 1.2,
    viscosity: float = 1.8e-5,
    stop_below_z: float | None = 0.0,
) -> Flight:
    """Simulate one throw and return the true state at every physics step.

    Args:
        obj: object name or spec.
        x0: (3,) initial measurement-frame position, world (m).
        v0: (3,) initial velocity of the measurement-frame origin, world (m/s).
        w0: (3,) initial angular velocity, world (rad/s).
        q0: (4,) initial orientation (w, x, y, z); default identity (the modelled pose).
        internal_qpos: (k,) initial internal joint positions (water); default 0. Internal joints
            start at rest relative to the object.
        timestep: MuJoCo timestep (s).
        max_time: the flight ends at this time (s).
        density: air density (kg/m^3); 0 with ``viscosity=0`` gives a flight in vacuum.
        viscosity: air dynamic viscosity (Pa s).
        stop_below_z: the flight ends before the first step with measurement-frame z below this
            (m); None flies until ``max_time``.

    Returns:
        The :class:`Flight`, starting with the initial state at t = 0.
    """
    spec = _as_spec(obj)
    x0, v0, w0 = _vec("x0", x0, 3), _vec("v0", v0, 3), _vec("w0", w0, 3)
    q0 = np.array([1.0, 0.0, 0.0, 0.0]) if q0 is None else _vec("q0", q0, 4)
    q0 = quat_normalize(torch.as_tensor(q0)).numpy()
    nint = len(spec.internal_joints)
    internal = np.zeros(nint) if internal_qpos is None else _vec("internal_qpos", internal_qpos, nint)
    if not 0.0 < timestep <= 0.01:
        raise ConfigError(f"timestep must be in (0, 0.01] s, got {timestep}")

    model = _model(spec, timestep, density, viscosity)
    data = mujoco.MjData(model)
    root = model.body(spec.prefix + "main").id
    jnt = model.joint(spec.prefix + "free")
    qa, va = jnt.qposadr[0], jnt.dofadr[0]
    data.qpos[qa : qa + 3] = x0
    data.qpos[qa + 3 : qa + 7] = q0
    R0 = quat_to_matrix(torch.as_tensor(q0)).numpy()
    data.qvel[va : va + 3] = v0
    data.qvel[va + 3 : va + 6] = R0.T @ w0  # MuJoCo's free joint takes the angular velocity in the body frame
    for j, name in enumerate(spec.internal_joints):
        data.qpos[model.joint(spec.prefix + name).qposadr[0]] = internal[j]
    iadr = [model.joint(spec.prefix + n).qposadr[0] for n in spec.internal_joints]

    n_max = int(math.floor(max_time / timestep + 1e-9)) + 1
    qpos = np.empty((n_max, model.nq))
    qvel = np.empty((n_max, model.nv))
    qacc = np.empty((n_max, model.nv))
    com = np.empty((n_max, 3))
    n = 0
    for k in range(n_max):
        if stop_below_z is not None and data.qpos[qa + 2] < stop_below_z:
            break
        # After an RK4 step, qacc belongs to its last stage, not to the new state: recompute it.
        mujoco.mj_forward(model, data)
        qpos[k], qvel[k], qacc[k], com[k] = data.qpos, data.qvel, data.qacc, data.subtree_com[root]
        mujoco.mj_step(model, data)
        n = k + 1

    quat = qpos[:n, qa + 3 : qa + 7]
    R = quat_to_matrix(torch.as_tensor(quat)).numpy()
    omega = np.einsum("tij,tj->ti", R, qvel[:n, va + 3 : va + 6])
    # d/dt (R w_b) = R dw_b/dt + omega x omega, and the cross term vanishes.
    alpha = np.einsum("tij,tj->ti", R, qacc[:n, va + 3 : va + 6])
    return Flight(
        object=spec.name,
        t=np.arange(n) * timestep,
        pos=qpos[:n, qa : qa + 3].copy(),
        quat=quat.copy(),
        vel=qvel[:n, va : va + 3].copy(),
        omega=omega,
        acc=qacc[:n, va : va + 3].copy(),
        alpha=alpha,
        com=com[:n].copy(),
        internal_qpos=qpos[:n][:, iadr].copy(),
        timestep=timestep,
    )


def ballistic_deviation(
    obj: ObjectSpec | str,
    init: ThrowInit,
    at_time: float = 0.5,
    timestep: float = 0.002,
    density: float = 1.2,
    viscosity: float = 1.8e-5,
) -> float:
    """Distance (m) at ``at_time`` between the measurement frame in air and in vacuum, same initial state.

    The vacuum flight is the ballistic one (gravity and torque-free rotation, water still moving);
    the ground is ignored so that both flights reach ``at_time``.
    """
    kw = {"q0": init.q0, "internal_qpos": init.internal_qpos, "timestep": timestep, "max_time": at_time}
    air = simulate_throw(obj, init.x0, init.v0, init.w0, density=density, viscosity=viscosity,
                         stop_below_z=None, **kw)  # fmt: skip
    vac = simulate_throw(obj, init.x0, init.v0, init.w0, density=0.0, viscosity=0.0, stop_below_z=None, **kw)
    return float(np.linalg.norm(air.pos[-1] - vac.pos[-1]))
