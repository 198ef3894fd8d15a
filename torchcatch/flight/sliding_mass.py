r"""A rigid shell with a mass sliding inside it: the partially filled bottle, with the water as a hidden state.

The 100 g of water in the 33 g water bottle moves along the bottle and to its wall in flight. The
centre of mass moves with it. A state that puts the centre of mass in the wrong place gives it the
wrong velocity, ``omega x (c_rest - c)``: about 0.65 m/s at 10 rad/s and 6.5 cm off. The moving water
also changes the inertia. The 14-D state of :class:`~torchcatch.flight.ObjectDynamics` cannot hold
this, so its SVRs learn an average. Here the water is a state of its own.

The object's MJCF gives the physics: a point mass on three slide joints along the measurement
frame's axes, with joint damping and soft limits. The shell is everything else. The
:class:`SlidingMassModel` state (20-D) is

``x = [p (3), q (4), s (3), p_dot (3), q_dot (4), s_dot (3)]``,

with ``[p, q]`` the measurement frame's pose, as in the 14-D state, and ``s`` the slide offsets from
the joints' rest. In the object's axes (``omega`` the body angular velocity, ``F`` the joint force on the
mass, ``r = r0 + s - c_b`` the mass from the shell's centre of mass ``c_b``, ``F_a`` and ``tau_a`` the
air's force and torque on the shell):

.. math::
    I_b \alpha = -\omega \times I_b \omega - r \times F + \tau_a, \qquad
    a = g_b + (F_a - F) / m_b - \alpha \times c_b - \omega \times (\omega \times c_b),

    \ddot s = F / m_w - (F_a - F) / m_b - \alpha \times r - \omega \times (\omega \times r) - 2 \omega \times \dot s,

``F = -d \dot s`` plus, past a joint limit, a spring-damper on the reduced mass
``m_w m_b / (m_w + m_b)``. Its stiffness and damping are those of MuJoCo's reference acceleration for
the joint's ``solreflimit`` (time constant ``tc``, damping ratio ``z``) and ``solimp``'s ``dmax``:
``1 / (dmax^2 tc^2 z^2)`` and ``2 / (dmax tc)``. This approximates the soft constraint; it is not MuJoCo's
solver.

The air comes from a learned model of a rigid object with the same shell: the empty bottle's
:class:`~torchcatch.flight.ObjectDynamics`, fitted to that bottle's throws (same geoms; a test checks
that). Its SVR outputs are the residual of its rigid-body prior, which is the air. With that object's mass
``m_e``, centre of mass ``c_e`` and inertia ``I_e``, they give ``F_a = m_e (a_res + alpha_res x c_e)`` and
``tau_a = I_e alpha_res`` about ``c_e``. ``c_e`` is the shell's ``c_b``. Without an air model there is no
drag.

:class:`SlidingMassEKF` estimates the 20-D state from the pose measurements alone. The water is seen
through what it does to the bottle.

The air is evaluated once per RK4 step and held over its stages (:meth:`SlidingMassModel.step`), and the
filter's Jacobian leaves the air's own derivatives out (:meth:`SlidingMassModel.jacobian`): the SVRs are the cost.

Forecast from the true state (the water's from the true centre of mass), 0.1 s ahead: without air in the
simulator 0.45 cm / 1.5 deg (``tests/flight/test_sliding_mass.py``); with air, on the water bottle's test throws
(``eval.prediction``, ``svr_sliding_mass``), 0.61 cm / 3.4 deg, against 2.3 cm / 8.7 deg for its 14-D SVRs.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import torch
from torch import Tensor, nn

from torchcatch.exceptions import ConfigError, DataError, NotFittedError, ShapeError
from torchcatch.flight.dynamics import (
    ObjectDynamics,
    body_acceleration,
    body_features,
    body_targets,
    central_difference_jacobian,
    quadratic_prior,
)
from torchcatch.flight.ekf import (
    EKFConfig,
    _as_pose,
    _not_positive_definite,
    _pose_array,
    _valid_pose,
    check_numbers,
    init_from_measurements,
    pose_correction,
)
from torchcatch.geometry import quat_to_matrix

__all__ = ["SLIDING_STATE_DIM", "SlidingMassEKF", "SlidingMassModel", "SlidingMassNoise", "shell_geoms"]

SLIDING_STATE_DIM = 20
_CONF = 10  # configuration size [p, q, s]
_ZETA = np.r_[0:7, 10:17]  # the 14-D [p, q, p_dot, q_dot] inside the 20-D state


def _zeta(x: Tensor) -> Tensor:
    """The 14-D ``[p, q, p_dot, q_dot]`` part of 20-D states ``(B, 20)``."""
    return torch.cat([x[:, :7], x[:, 10:17]], 1)


def shell_geoms(spec: Any) -> list[tuple[Any, ...]]:
    """The object's geoms outside its internal bodies, as ``(type, size, pos, quat)``, sorted.

    Compared by the tests: the air model of a :class:`SlidingMassModel` must come from an object with the same shell.
    """
    model = mujoco.MjModel.from_xml_string(spec.scene_xml())
    internal = _internal_bodies(model, spec)
    out = []
    for g in range(model.ngeom):
        body = int(model.geom_bodyid[g])
        if body == 0 or body in internal or model.body_rootid[body] != model.body(spec.prefix + "main").id:
            continue
        out.append(
            (
                int(model.geom_type[g]),
                tuple(np.round(model.geom_size[g], 9)),
                tuple(np.round(model.geom_pos[g], 9)),
                tuple(np.round(model.geom_quat[g], 9)),
            )
        )
    return sorted(out)


def _internal_bodies(model: Any, spec: Any) -> set[int]:
    """Ids of the bodies that carry the object's internal joints (and their children)."""
    owners = {int(model.jnt_bodyid[model.joint(spec.prefix + j).id]) for j in spec.internal_joints}
    out = set(owners)
    for b in range(model.nbody):
        parent = b
        while parent > 0:
            if parent in owners:
                out.add(b)
                break
            parent = int(model.body_parentid[parent])
    return out


def _mass_properties(spec: Any) -> dict[str, np.ndarray | float]:
    """Shell and sliding-mass parameters of ``spec``'s MJCF, in the measurement frame (its root body at rest)."""
    if len(spec.internal_joints) != 3:
        raise ConfigError(
            f"SlidingMassModel: object {spec.name!r} needs three internal slide joints, has "
            f"{list(spec.internal_joints)}"
        )
    model = mujoco.MjModel.from_xml_string(spec.scene_xml())
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    root = model.body(spec.prefix + "main").id
    internal = _internal_bodies(model, spec)
    if len(internal) != 1:
        raise ConfigError(f"SlidingMassModel: object {spec.name!r}: the slide joints must move one body")
    (mass_body,) = internal
    shell = [
        b for b in range(model.nbody) if (b == root or model.body_rootid[b] == root) and b not in internal
    ]
    R0, p0 = data.xmat[root].reshape(3, 3), data.xpos[root]

    def local(x: np.ndarray) -> np.ndarray:
        return R0.T @ (x - p0)

    m_b = float(sum(model.body_mass[b] for b in shell))
    c_b = sum(model.body_mass[b] * local(data.xipos[b]) for b in shell) / m_b
    inertia = np.zeros((3, 3))
    for b in [
        *shell,
        mass_body,
    ]:  # the mass turns with the shell (slides only): its own inertia is the shell's
        Rb = R0.T @ data.ximat[b].reshape(3, 3)
        inertia += Rb @ np.diag(model.body_inertia[b]) @ Rb.T
        if b != mass_body:
            d = local(data.xipos[b]) - c_b
            inertia += model.body_mass[b] * (d @ d * np.eye(3) - np.outer(d, d))
    lo, hi, damping, tc, ratio, dmax = (np.zeros(3) for _ in range(6))
    for i, name in enumerate(spec.internal_joints):
        j = model.joint(spec.prefix + name).id
        axis = R0.T @ data.xaxis[j]
        if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_SLIDE or abs(abs(axis[i]) - 1.0) > 1e-9:
            raise ConfigError(
                f"SlidingMassModel: joint {name!r} of {spec.name!r} must be a slide along the measurement "
                f"frame's axis {'xyz'[i]}"
            )
        sign = math.copysign(1.0, axis[i])
        lo[i], hi[i] = sorted(sign * model.jnt_range[j]) if model.jnt_limited[j] else (-np.inf, np.inf)
        damping[i] = model.dof_damping[model.jnt_dofadr[j]]
        tc[i], ratio[i] = model.jnt_solref[j]
        dmax[i] = model.jnt_solimp[j][1]
    return {
        "m_b": m_b,
        "m_w": float(model.body_mass[mass_body]),
        "c_b": c_b,
        "I_b": inertia,
        "r0": local(data.xipos[mass_body]),
        "lo": lo,
        "hi": hi,
        "damping": damping,
        "kp": 1.0 / (dmax**2 * tc**2 * ratio**2),
        "kd": 2.0 / (dmax * tc),
    }


class SlidingMassModel(nn.Module):
    """Dynamics of a rigid shell with a point mass on three slide joints; the air from a learned model of the shell.

    Args:
        spec: the object (:func:`~torchcatch.sim.objects.get_object`), with three internal slide joints.
        air: the learned dynamics of a rigid object with the same shell (the empty bottle's), or None for no air.
        air_spec: that object's spec (its mass, centre of mass and inertia turn the SVRs' accelerations into
            the air's force and torque).
    """

    def __init__(self, spec: Any, air: ObjectDynamics | None = None, air_spec: Any | None = None):
        super().__init__()
        if (air is None) != (air_spec is None):
            raise ConfigError("SlidingMassModel: give both air and air_spec, or neither")
        if air is not None and (air.inputs != "body" or air.prior is None):
            raise ConfigError(
                "SlidingMassModel: the air model must have inputs 'body' and a rigid-body prior (its SVRs are "
                "then the air alone)"
            )
        self.object_name = spec.name
        p = _mass_properties(spec)
        self.m_b, self.m_w = float(p["m_b"]), float(p["m_w"])
        self.m_red = self.m_b * self.m_w / (self.m_b + self.m_w)
        f64 = dict(dtype=torch.float64)
        for name in ("c_b", "I_b", "r0", "lo", "hi", "damping", "kp", "kd"):
            self.register_buffer(name, torch.as_tensor(p[name], **f64))
        self.register_buffer("I_b_inv", torch.linalg.inv(self.I_b))
        self.air = air
        if air_spec is not None:
            self.air_mass = float(air_spec.mass)
            self.register_buffer("air_com", air_spec.com_in_measurement.to(torch.float64))
            self.register_buffer("air_inertia", air_spec.inertia.to(torch.float64))

    @classmethod
    def with_air_of(cls, spec: Any, air_spec: Any, model_dir: str | Path) -> SlidingMassModel:
        """The model of ``spec`` with the air of ``<model_dir>/<air_spec.name>.safetensors``.

        Raises:
            ConfigError: the two objects' shells differ (that air does not apply).  ModelFileError: as
                :meth:`ObjectDynamics.load`.
        """
        if shell_geoms(spec) != shell_geoms(air_spec):
            raise ConfigError(
                f"sliding_mass: {air_spec.name!r} has another shell than {spec.name!r}; its air model does not apply"
            )
        air = ObjectDynamics.load(Path(model_dir) / f"{air_spec.name}.safetensors", object_name=air_spec.name)
        return cls(spec, air, air_spec)

    def air_wrench(self, zeta: Tensor) -> tuple[Tensor, Tensor]:
        """``(B, 3)`` force and ``(B, 3)`` torque of the air on the shell (object axes; torque about ``c_b``)."""
        if self.air is None:
            zero = torch.zeros(zeta.shape[0], 3, dtype=zeta.dtype)
            return zero, zero
        y = body_targets(zeta, self.air(zeta)) - quadratic_prior(self.air.prior, body_features(zeta)[:, :3])
        alpha = y[:, 3:]
        force = self.air_mass * (y[:, :3] + torch.linalg.cross(alpha, self.air_com.expand_as(alpha)))
        return force, alpha @ self.air_inertia.T

    def joint_force(self, s: Tensor, s_dot: Tensor) -> Tensor:
        """``(B, 3)`` force of the shell on the mass (object axes): damping, and the limits past their range."""
        over = torch.clamp(s - self.hi, min=0.0) + torch.clamp(s - self.lo, max=0.0)
        limit = (over != 0).to(s.dtype) * self.m_red * (-self.kp * over - self.kd * s_dot)
        return -self.damping * s_dot + limit

    def forward(self, x: Tensor, air: tuple[Tensor, Tensor] | None = None) -> Tensor:
        """``(B, 20)`` states -> ``(B, 10)`` accelerations ``[p_ddot, q_ddot, s_ddot]``.

        ``air``: the air's force and torque (:meth:`air_wrench`) to use instead of the states' own.
        """
        zeta = _zeta(x)
        s, s_dot = x[:, 7:10], x[:, 17:20]
        feat = body_features(zeta)
        omega = feat[:, :3]
        F = self.joint_force(s, s_dot)
        Fa, tau = self.air_wrench(zeta) if air is None else air
        r = self.r0 + s - self.c_b
        cross = torch.linalg.cross
        alpha = (-cross(omega, omega @ self.I_b.T) - cross(r, F) + tau) @ self.I_b_inv.T
        c_b = self.c_b.expand_as(omega)
        specific = (Fa - F) / self.m_b - cross(alpha, c_b) - cross(omega, cross(omega, c_b))
        s_ddot = (
            F / self.m_w
            - (Fa - F) / self.m_b
            - cross(alpha, r)
            - cross(omega, cross(omega, r))
            - 2.0 * cross(omega, s_dot)
        )
        return torch.cat([body_acceleration(zeta, torch.cat([specific, alpha], 1)), s_ddot], 1)

    def jacobian(self, x: Tensor) -> Tensor:
        """``(B, 10, 20)`` Jacobian of :meth:`forward` by central differences, the air held at ``x``'s.

        The air's own derivatives are left out: its SVRs would cost 22 of the 40 probes' evaluations, for
        drag and lift terms that change the covariance over one 4-ms prediction by little.
        """
        Fa, tau = self.air_wrench(_zeta(x))
        k = 2 * x.shape[1]
        air = (Fa.repeat_interleave(k, 0), tau.repeat_interleave(k, 0))
        return central_difference_jacobian(lambda y: self(y, air), x)

    def step(self, x: Tensor, h: float) -> Tensor:
        """One classic RK4 step of ``[xi_dot; f(x)]`` from ``x (B, 20)``, the quaternion then renormalized.

        The air (:meth:`air_wrench`) is evaluated once, at ``x``, and held over the step's four stages: the
        stiff limits need 10-ms steps, the air changes over tens of ms, and its SVRs are the cost.
        """
        n = _CONF
        air = self.air_wrench(_zeta(x))

        def rate(y: Tensor) -> Tensor:
            return torch.cat([y[:, n:], self(y, air)], 1)

        k1 = rate(x)
        k2 = rate(x + 0.5 * h * k1)
        k3 = rate(x + 0.5 * h * k2)
        k4 = rate(x + h * k3)
        out = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return project_quaternion(out)

    def forecast(self, x: Tensor, horizon: float, dt: float = 0.01) -> tuple[Tensor, Tensor]:
        """States every ``dt`` up to ``horizon`` from ``x (B, 20)``: ``(t (T,), X (B, T, 20))``, ``t[0] = 0``.

        The last step is shortened to end at ``horizon``.
        """
        x = check_sliding_state(x)
        if not (math.isfinite(horizon) and horizon >= 0 and math.isfinite(dt) and dt > 0):
            raise ConfigError(f"forecast: horizon must be >= 0 and dt > 0, got {horizon!r}, {dt!r}")
        n = math.ceil(horizon / dt - 1e-9)
        times, states, t = [0.0], [x], 0.0
        with torch.no_grad():
            for _ in range(n):
                h = min(dt, horizon - t)
                x = self.step(x, h)
                t += h
                times.append(t)
                states.append(x)
        return torch.tensor(times, dtype=torch.float64), torch.stack(states, 1)

    def kernel_args(self, kernel_dtype: str = "float64") -> tuple:
        """The compiled kernels' arguments after the state (:mod:`torchcatch.flight._sliding_numba`): the air
        model's RBF expansion (support vectors in ``kernel_dtype``; a zero one without air) and :func:`pack`."""
        cache = self.__dict__.setdefault("_kernel_args", {})
        if kernel_dtype not in cache:
            from torchcatch.flight import _sliding_numba
            from torchcatch.flight.forecast import _numba_args, rbf_expansion

            if self.air is not None:
                args = _numba_args(self.air, rbf_expansion(self.air, torch.float64), None, kernel_dtype)
                if isinstance(args, str):
                    raise ConfigError(f"SlidingMassModel: the compiled path needs {args}")
                rbf = args[:7]
            else:
                dt = np.float32 if kernel_dtype == "float32" else np.float64
                rbf = (np.zeros((9, 1), dt), np.zeros(1, dt), np.zeros((6, 1), dt), np.zeros(6), np.ones(9),
                       np.zeros(9), 0.0)  # fmt: skip
            cache[kernel_dtype] = (*rbf, _sliding_numba.pack(self))
        return cache[kernel_dtype]

    def forecast_numpy(
        self, x0: np.ndarray, horizon: float, dt: float, t0: float, step: float | None = None,
        kernel_dtype: str = "float64",
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
        """Compiled forecast of one float64 state ``x0 (20,)``: ``(t (T,), X (N, 20), zeta (T, 14))``.

        RK4 steps of ``step`` (a whole multiple of ``dt``; None: ``dt``) give the states ``X`` at the step times;
        the slices every ``dt`` from ``t0`` are their 14-D ``[p, q, p_dot, q_dot]`` parts by cubic Hermite
        interpolation, as :func:`~torchcatch.flight.forecast.forecast_numpy` does for the 14-D models.

        The forecast ends early at a step that is not finite or has the mass 5 cm past its joint range (or
        faster than 10 m/s): the air model extrapolated far from its data can spin the light shell up until
        the water breaks through its soft limits (seen ~0.9 s ahead of a slow lob). Its slices then stop at
        the last step before.
        """
        from torchcatch.flight import _forecast_numba, _sliding_numba
        from torchcatch.flight.forecast import _slice_times, _step_count, _time_grid

        k = 1 if step is None else _step_count(step, dt)
        steps, node_t = _time_grid(float(horizon), float(k * dt))
        traj = np.empty((len(steps) + 1, SLIDING_STATE_DIM))
        traj[0] = x0
        done = _sliding_numba.sm_rk4(traj, steps, *self.kernel_args(kernel_dtype)) if len(steps) else 0
        node_t = node_t + t0
        if len(steps):
            node_t[-1] = t0 + horizon
        traj, node_t = traj[: done + 1], node_t[: done + 1]
        zeta = np.ascontiguousarray(traj[:, _ZETA])
        if k == 1 or done == 0:
            return node_t, traj, zeta
        out_t = _slice_times(horizon, dt, t0)
        out_t = out_t[out_t <= node_t[-1] + 1e-12]
        out = np.empty((1, out_t.shape[0], 14))
        _forecast_numba.hermite_slices(zeta[None], node_t, out_t, out)
        return out_t, traj, out[0]

    def true_state(self, xi: Any, xi_dot: Any, com: Any, t: Any) -> Tensor:
        """``(M, 20)`` states from a recording's true poses ``xi (M, 7)``, rates ``xi_dot (M, 7)``, whole-object
        centres of mass ``com (M, 3)`` (base frame) at times ``t (M,)``: the mass's offset from where the
        centre of mass puts it, its rate by finite differences."""
        xi, xi_dot, com = (torch.as_tensor(a, dtype=torch.float64) for a in (xi, xi_dot, com))
        t = np.asarray(t, dtype=np.float64)
        R = quat_to_matrix(xi[:, 3:7] / xi[:, 3:7].norm(dim=1, keepdim=True))
        c = torch.einsum("bji,bj->bi", R, com - xi[:, :3])  # the centre of mass in the object's axes
        total = self.m_b + self.m_w
        s = (total * c - self.m_b * self.c_b) / self.m_w - self.r0
        s_dot = torch.from_numpy(np.gradient(s.numpy(), t, axis=0)) if len(t) > 1 else torch.zeros_like(s)
        return torch.cat([xi, s, xi_dot, s_dot], 1)


def project_quaternion(x: Tensor) -> Tensor:
    """``q <- q / |q|`` and ``q_dot <- (I - q q^T) q_dot / |q|`` in states ``(B, 20)`` (a new tensor)."""
    x = x.clone()
    q, q_dot = x[:, 3:7], x[:, 13:17]
    norm = q.norm(dim=1, keepdim=True)
    q.div_(norm)
    q_dot.sub_(q * (q * q_dot).sum(dim=1, keepdim=True)).div_(norm)
    return x


def check_sliding_state(x: Any) -> Tensor:
    """``x`` as a ``(B, 20)`` float64 tensor (a single state gets a batch dimension), else a clear error."""
    x = torch.as_tensor(x, dtype=torch.float64)
    if x.ndim == 1:
        x = x[None]
    if x.ndim != 2 or x.shape[1] != SLIDING_STATE_DIM:
        raise ShapeError(f"sliding-mass state: expected shape (B, 20) or (20,), got {tuple(x.shape)}")
    if not bool(torch.isfinite(x).all()):
        raise DataError("sliding-mass state: contains NaN or infinite values")
    return x


@dataclasses.dataclass
class SlidingMassNoise:
    """The sliding mass's noise and prior in :class:`SlidingMassEKF` (the pose's are its :class:`EKFConfig`).

    Attributes:
        mass_accel_noise_std: std of the white noise on the mass's acceleration in the object's axes
            (m/s^2 per sqrt(Hz)): the joint model is approximate, the limits most of all.
        init_offset_std: prior std of the mass's offset from its rest (m) when the filter starts.
        init_offset_rate_std: prior std of its rate (m/s).
        offset_margin: after each correction the mass's offset is clipped to its joint range widened by this
            (m; the soft limits let it in ~1 cm), and
        max_offset_rate: its rate to this (m/s): a pose that jumps (the object hitting the hand) must not
            throw the estimate where the stiff limits make the prediction diverge.
    """

    mass_accel_noise_std: float = 0.5
    init_offset_std: float = 0.05
    init_offset_rate_std: float = 0.3
    offset_margin: float = 0.02
    max_offset_rate: float = 2.0

    def __post_init__(self) -> None:
        check_numbers(self, ("mass_accel_noise_std", "init_offset_std", "init_offset_rate_std", "offset_margin",
                             "max_offset_rate"))  # fmt: skip


class SlidingMassEKF:
    """EKF on the 20-D state of a :class:`SlidingMassModel` with pose measurements ``[p, q]``.

    The same filter as :class:`~torchcatch.flight.PoseEKF` (the same API for ``reset``, ``update``, ``predict``,
    ``state``, ``covariance``, ``forecast_numpy`` and the counters): RK4 prediction with
    ``F = I + h A + h^2 A^2 / 2`` from the model's Jacobian, continuous white process noise on each
    second derivative, the quaternion's sign matched to the state's in the innovation. A dropped
    measurement predicts only; a NaN or infinite one, or a zero quaternion, is rejected.
    The mass starts at its rest, with ``noise.init_offset_std``.

    Args:
        model: the sliding-mass dynamics.
        cfg: the pose's noise levels and the longest prediction step (as :class:`PoseEKF`'s).
        noise: the sliding mass's.
        backend: ``"numba"`` (compiled prediction and correction, :mod:`torchcatch.flight._sliding_numba`) or
            ``"torch"`` (the reference the tests compare it with).
    """

    def __init__(
        self,
        model: SlidingMassModel,
        cfg: EKFConfig | None = None,
        noise: SlidingMassNoise | None = None,
        backend: str = "numba",
    ):
        if backend not in ("numba", "torch"):
            raise ConfigError(f"SlidingMassEKF: backend must be 'numba' or 'torch', got {backend!r}")
        self.backend = backend
        self.model = model
        self.cfg = cfg or EKFConfig()
        self.noise = noise or SlidingMassNoise()
        n = SLIDING_STATE_DIM
        self._R = self.cfg.meas_var()
        level = torch.tensor(
            [self.cfg.accel_noise_std**2] * 3
            + [self.cfg.quat_accel_noise_std**2] * 4
            + [self.noise.mass_accel_noise_std**2] * 3,
            dtype=torch.float64,
        )
        self._level = level
        self._Rn = self._R.numpy()
        self._q_h, self._Qn = None, None
        self._s_lo = (model.lo - self.noise.offset_margin).numpy()
        self._s_hi = (model.hi + self.noise.offset_margin).numpy()
        self._eye = torch.eye(n, dtype=torch.float64)
        self._x = torch.zeros(n, dtype=torch.float64)
        self._P = torch.zeros(n, n, dtype=torch.float64)
        self.t: float | None = None
        self.n_updates = self.n_dropped = self.n_rejected = 0
        self.last_nis: float | None = None

    def reset(self, t0: Any, meas: Any) -> Tensor:
        """Start from one pose or a few (as :meth:`PoseEKF.reset <torchcatch.flight.PoseEKF.reset>`); the mass at rest."""
        meas_t = torch.as_tensor(meas, dtype=torch.float64)
        times = torch.as_tensor(t0, dtype=torch.float64)
        if meas_t.ndim == 1:
            _as_pose(meas_t, "SlidingMassEKF.reset")
            meas_t, times = meas_t[None], times.reshape(1)
        t, x14, P14 = init_from_measurements(times, meas_t, self.cfg)
        idx = torch.from_numpy(_ZETA)
        self._x.zero_()
        self._x[idx] = x14
        self._P.zero_()
        self._P[idx[:, None], idx[None, :]] = P14
        self._P[7:10, 7:10] = torch.eye(3, dtype=torch.float64) * self.noise.init_offset_std**2
        self._P[17:20, 17:20] = torch.eye(3, dtype=torch.float64) * self.noise.init_offset_rate_std**2
        self.t = t
        self.n_updates, self.n_dropped, self.n_rejected = meas_t.shape[0], 0, 0
        self.last_nis = None
        return self.state

    @property
    def state(self) -> Tensor:
        """``(20,)`` current estimate ``[p, q, s, p_dot, q_dot, s_dot]`` (a copy)."""
        self._need()
        return self._x.clone()

    @property
    def covariance(self) -> Tensor:
        """``(20, 20)`` current covariance (a copy)."""
        self._need()
        return self._P.clone()

    def _need(self) -> None:
        if self.t is None:
            raise NotFittedError("SlidingMassEKF: call reset(t0, meas) before update or reading the state")

    def predict(self, t: float) -> Tensor:
        """Propagate to ``t`` (>= the filter's time) without a measurement; returns the state.

        Raises:
            DataError: ``t`` not finite or before the filter's time; the model gave NaN or infinite values
                (the filter is then left as it was).
        """
        self._predict(t)
        return self.state

    def _predict(self, t: float) -> None:
        """:meth:`predict` without its returned copy of the state."""
        self._need()
        t = float(t)
        if not math.isfinite(t):
            raise DataError(f"SlidingMassEKF: time must be finite, got {t!r}")
        dt = t - self.t
        if dt < 0:
            raise DataError(
                f"SlidingMassEKF: time went backwards: filter at t={self.t}, measurement at t={t}"
            )
        if dt == 0:
            return
        n = max(1, math.ceil(dt / self.cfg.max_step - 1e-9))
        h = dt / n
        if self.backend == "numba":
            from torchcatch.flight._sliding_numba import sm_ekf_predict

            if (
                self._q_h != h
            ):  # rebuilt only when the step changes (rounding makes it differ at a fixed rate)
                block = np.array([[h**3 / 3.0, h**2 / 2.0], [h**2 / 2.0, h]])
                self._Qn, self._q_h = np.kron(block, np.diag(self._level.numpy())), h
            args = self.model.kernel_args()
            finite = sm_ekf_predict(self._x.numpy(), self._P.numpy(), h, n, self._Qn, *args, 1e-6)
        else:
            block = torch.tensor([[h**3 / 3.0, h**2 / 2.0], [h**2 / 2.0, h]], dtype=torch.float64)
            Q = torch.kron(block, torch.diag(self._level))
            x, P = self._x.clone(), self._P.clone()
            A = torch.zeros(SLIDING_STATE_DIM, SLIDING_STATE_DIM, dtype=torch.float64)
            A[:_CONF, _CONF:] = self._eye[:_CONF, :_CONF]
            with torch.no_grad():
                for _ in range(n):
                    A[_CONF:] = self.model.jacobian(x[None])[0]
                    F = self._eye + h * A + (0.5 * h * h) * (A @ A)
                    x = self.model.step(x[None], h)[0]
                    P = F @ P @ F.T + Q
            finite = bool(torch.isfinite(x).all()) and bool(torch.isfinite(P).all())
            if finite:
                self._x, self._P = x, 0.5 * (P + P.T)
        if not finite:  # the filter is left as it was
            raise DataError(
                f"SlidingMassEKF: the model gave NaN or infinite values predicting from t={self.t} to t={t}"
            )
        self.t = t

    def update(self, t: float, meas: Any | None) -> Tensor:
        """Predict to ``t`` and correct with the pose ``meas (7,)`` if it is usable (``None``: dropped).

        Raises:
            ShapeError: ``meas`` is not ``(7,)``.  DataError: as :meth:`predict`.
            torch.linalg.LinAlgError: the innovation covariance is not positive definite.
        """
        self.observe(t, meas)
        return self.state

    def observe(self, t: float, meas: Any | None) -> None:
        """:meth:`update` without its returned copy of the state (the online loop's path)."""
        self._predict(t)
        if meas is None:
            self.n_dropped += 1
            return
        if self.backend == "numba":  # NumPy in, the checks in the kernel: ~10 torch calls less a measurement
            from torchcatch.flight._sliding_numba import sm_ekf_correct

            z = _pose_array(meas, "SlidingMassEKF.update")
            status, nis = sm_ekf_correct(self._x.numpy(), self._P.numpy(), z, self._Rn)
            if status > 0:
                raise _not_positive_definite(
                    self.t, f"its leading minor of order {status} is not positive definite"
                )
            if status < 0:
                self.n_rejected += 1
                return
            self.last_nis = nis
            self.n_updates += 1
            self._clip()
            return
        z = _as_pose(meas, "SlidingMassEKF.update").detach()
        if not _valid_pose(z):
            self.n_rejected += 1
            return
        x, self._P, self.last_nis = pose_correction(self._x, self._P, z, torch.diag(self._R), self.t)
        self._x = project_quaternion(x[None])[0]
        self.n_updates += 1
        self._clip()

    def _clip(self) -> None:
        """The mass's offset into its widened joint range, its rate within ``max_offset_rate`` (in place)."""
        x, rate = self._x.numpy(), self.noise.max_offset_rate
        np.clip(x[7:10], self._s_lo, self._s_hi, out=x[7:10])
        np.clip(x[17:20], -rate, rate, out=x[17:20])

    @property
    def zeta(self) -> Tensor:
        """``(14,)`` the pose part ``[p, q, p_dot, q_dot]`` of the estimate, as :attr:`PoseEKF.state` (a copy)."""
        self._need()
        return torch.from_numpy(self._x.numpy()[_ZETA])

    def zeta_numpy(self) -> np.ndarray:
        """:attr:`zeta` as a float64 NumPy array ``(14,)`` (a copy), without a tensor."""
        self._need()
        return self._x.numpy()[_ZETA]

    def forecast_numpy(
        self, horizon: float, dt: float = 0.01, step: float | None = None, kernel_dtype: str = "float64"
    ) -> tuple[np.ndarray, np.ndarray]:
        """As :meth:`PoseEKF.forecast_numpy <torchcatch.flight.PoseEKF.forecast_numpy>`: ``(t (T,), zeta (T, 14))``
        from the filter's time, the 14-D parts of the compiled :meth:`SlidingMassModel.forecast_numpy`."""
        self._need()
        t, _, zeta = self.model.forecast_numpy(
            self._x.numpy().copy(), horizon, dt, float(self.t), step, kernel_dtype
        )
        return t, zeta

    def forecast(self, horizon: float, dt: float = 0.01) -> tuple[Tensor, Tensor]:
        """:meth:`SlidingMassModel.forecast` from the current estimate: ``(t (T,) from the filter's time, X (T, 20))``."""
        self._need()
        t, X = self.model.forecast(self._x[None], horizon, dt)
        return t + self.t, X[0]
