"""The robosuite catching environment: the IIWA with the torchcatch hand, a floor, and one thrown object.

:class:`CatchingEnv` is a robosuite ``ManipulationEnv`` written with robosuite's hooks
(``_load_model``, ``_setup_references``, ``_setup_observables``, ``_reset_internal``, ``_check_success``);
defining the class registers it, so ``suite.make("CatchingEnv", ...)`` works once this module is imported.

What it sets up (issue 9, item 1):

* robosuite's IIWA with :class:`~torchcatch.sim.hand.TorchcatchHand`, on a ``NullMount`` (no pedestal)
  whose root body is put at the world origin with identity orientation, so the robot base frame IS the
  world frame (a test checks the palm against :class:`torchcatch.robot.RobotChain` at home);
* an ``EmptyArena``: floor plane at z = 0 (the paper's table plane), no table;
* one object of :mod:`torchcatch.sim.objects` as a free body, thrown at every reset: its measurement
  frame gets the initial pose and velocity of a :class:`~torchcatch.sim.throws.ThrowInit`, drawn from
  the throw ranges with the env's seed or given by the caller (:meth:`CatchingEnv.set_next_throw`);
* ``control_freq=500`` with absolute ``JOINT_POSITION`` targets (:func:`torchcatch.sim.robot.controller_config`),
  the finger synergy as the gripper action: ``action = [q_target (7), synergy_to_action(s)]``;
* air (density 1.2, viscosity 1.8e-5: the throw config's, robosuite's density) switches MuJoCo's fluid
  model on for the object's ellipsoid geoms; no extra drag is added. The integrator is RK4 by default, the throw simulator's,
  so a flight far from the robot is the same flight as :func:`torchcatch.sim.throws.simulate_throw`
  (a test checks it); RK4 needs robosuite's full physics step (``lite_physics=False``).

Readouts (numpy, read from ``qpos`` and a fresh ``mj_forward`` state, never from stale ``xpos``):
:meth:`~CatchingEnv.arm_qpos`, :meth:`~CatchingEnv.palm_pose`, :meth:`~CatchingEnv.object_pose` (the true
measurement-frame pose, for evaluation), :meth:`~CatchingEnv.contacts` (hand/object, object/floor),
:meth:`~CatchingEnv.limit_flags` (joint range or motor torque saturated, which motors),
:meth:`~CatchingEnv.robot_floor_contact` (an arm link or the hand on the floor), and
:meth:`~CatchingEnv.free_flight` (the throw's true flight without the robot, for the truth-forecast diagnostic). The same figures are
robosuite observables (``object_pos``, ``object_quat``, ``palm_pos``, ``palm_quat``, ``hand_contact``,
``floor_contact``) for code that uses ``obs`` dicts.
"""

from __future__ import annotations

import dataclasses
import math
from collections import OrderedDict
from collections.abc import Sequence
from typing import Any, Literal

import mujoco
import numpy as np
import torch
from robosuite.environments.manipulation.manipulation_env import ManipulationEnv
from robosuite.models.arenas import EmptyArena
from robosuite.models.tasks import ManipulationTask
from robosuite.utils.observables import Observable, sensor

import torchcatch.sim.hand  # noqa: F401  (registers TorchcatchHand with robosuite)
from torchcatch.exceptions import ConfigError, DataError, ShapeError
from torchcatch.geometry import quat_to_matrix
from torchcatch.sim.hand import finger_state
from torchcatch.sim.objects import get_object
from torchcatch.sim.robot import (
    ARM_ACTUATORS,
    ARM_JOINTS,
    CONTROL_FREQ,
    HAND_PREFIX,
    HOME_QPOS,
    PALM_SITE,
    controller_config,
)
from torchcatch.sim.throws import Flight, ThrowConfig, ThrowInit, sample_throw, simulate_throw

__all__ = ["CatchingEnv", "Contacts", "LimitFlags", "INTEGRATORS", "HAND_PARTS"]

INTEGRATORS = ("RK4", "implicitfast", "Euler")

# A joint closer than this to the model's hard range is "at its limit" (rad): the IK keeps 5 deg inside.
_JOINT_LIMIT_MARGIN = 1e-3

_OBSERVABLES = ("object_pos", "object_quat", "palm_pos", "palm_quat", "hand_contact", "floor_contact")

# Geom classes for the contact readout.
_OTHER, _OBJECT, _HAND, _ARM, _FLOOR = range(5)

# The parts of the hand an object can touch (CatchingEnv.hand_parts_touching): the palm plate (and the wrist
# adapter), the three fingers, the thumb.
HAND_PARTS = ("palm", "finger", "thumb")


@dataclasses.dataclass(frozen=True)
class Contacts:
    """Which contacts the object has right now.

    Attributes:
        hand: the object touches a geom of the hand (palm or a finger).
        floor: the object touches the floor.
        robot: the object touches an arm link (not the hand).
    """

    hand: bool
    floor: bool
    robot: bool


@dataclasses.dataclass(frozen=True)
class LimitFlags:
    """Limits the arm is at right now.

    Attributes:
        joint: an arm joint is within 1e-3 rad of the model's hard joint range.
        torque: an arm motor's torque is saturated at its control range (robosuite clips it there).
        torque_motors: indices (0-6) of the saturated arm motors.
    """

    joint: bool
    torque: bool
    torque_motors: tuple[int, ...] = ()


class CatchingEnv(ManipulationEnv):
    """Throw one object at the IIWA + torchcatch hand; the robot base is the world frame.

    A catch is held (:meth:`_check_success`) when the object touches the hand and not the floor.
    The full success rule of issue 9 (held 1.0 s after the planned catch time) needs the plan and lives
    in :mod:`torchcatch.catching.online`.

    Args:
        object_name: one of :func:`torchcatch.sim.objects.object_names`.
        throw: how throws are drawn at reset (ranges, orientation spread) and the air (``density``,
            ``viscosity``, default 1.2 and 1.8e-5 as the throw simulator); its ``timestep`` is not used
            (the env runs robosuite's 2 ms step).
        robots: robosuite robot name; only ``"IIWA"`` is supported.
        gripper_types: robosuite gripper name; ``"TorchcatchHand"``.
        controller_configs: robosuite composite controller config; default
            :func:`~torchcatch.sim.robot.controller_config` (absolute joint positions, kp = 1000).
        home_qpos: (7,) arm configuration at reset, rad; default :data:`~torchcatch.sim.robot.HOME_QPOS`.
        integrator: MuJoCo integrator, one of :data:`INTEGRATORS`; RK4 matches the throw simulator.
        control_freq: control rate, Hz; 500 (one 2 ms physics step per action).
        horizon: episode length in actions (robosuite's ``horizon``).
        seed: seeds the throws drawn at reset (and robosuite's own rng).
        has_offscreen_renderer, render_camera, camera_names, camera_heights, camera_widths, use_camera_obs,
        has_renderer, ignore_done, hard_reset, renderer: as in robosuite.
        robot_observables: keep robosuite's robot observables (joint sin/cos, eef pose, ...) on; off by
            default, since robosuite updates them at every physics step and the catching loop reads the
            state directly.

    Raises:
        ConfigError: unsupported robot, gripper, integrator or control rate.
        UnknownNameError: unknown object name.
    """

    def __init__(
        self,
        object_name: str = "bottle",
        throw: ThrowConfig | None = None,
        robots: str | Sequence[str] = "IIWA",
        gripper_types: str = "TorchcatchHand",
        controller_configs: dict[str, Any] | None = None,
        home_qpos: Sequence[float] | np.ndarray | None = None,
        integrator: Literal["RK4", "implicitfast", "Euler"] = "RK4",
        control_freq: float = CONTROL_FREQ,
        horizon: int = 2000,
        seed: int | None = None,
        has_renderer: bool = False,
        has_offscreen_renderer: bool = False,
        render_camera: str | None = "frontview",
        use_camera_obs: bool = False,
        camera_names: str | Sequence[str] = "frontview",
        camera_heights: int = 240,
        camera_widths: int = 320,
        ignore_done: bool = True,
        hard_reset: bool = False,
        renderer: str = "mjviewer",
        robot_observables: bool = False,
    ) -> None:
        robot_list = [robots] if isinstance(robots, str) else list(robots)
        if robot_list != ["IIWA"]:
            raise ConfigError(f"CatchingEnv supports robots='IIWA' only, got {robots!r}")
        if gripper_types != "TorchcatchHand":
            raise ConfigError(
                f"CatchingEnv supports gripper_types='TorchcatchHand' only, got {gripper_types!r}"
            )
        if integrator not in INTEGRATORS:
            raise ConfigError(
                f"unknown integrator {integrator!r}; valid choices: {', '.join(repr(i) for i in INTEGRATORS)}"
            )
        if not (math.isfinite(control_freq) and control_freq > 0):
            raise ConfigError(f"control_freq must be a positive rate in Hz, got {control_freq}")
        self.spec = get_object(object_name)
        self.throw_config = throw if throw is not None else ThrowConfig()
        self.integrator = integrator
        home = HOME_QPOS if home_qpos is None else np.asarray(home_qpos, dtype=np.float64)
        if home.shape != (7,) or not np.all(np.isfinite(home)):
            raise ShapeError(f"home_qpos must be 7 finite joint angles, got {home!r}")
        self.home_qpos = home.copy()
        self._throw_rng = np.random.default_rng(seed)
        self._next_throw: ThrowInit | None = None
        self.throw_init: ThrowInit | None = None
        self._state_renderer: tuple[Any, ...] | None = None  # render_state's, made on first use
        super().__init__(
            robots=robot_list,
            env_configuration="default",
            controller_configs=controller_configs if controller_configs is not None else controller_config(),
            base_types="NullMount",
            gripper_types=gripper_types,
            initialization_noise=None,
            use_camera_obs=use_camera_obs,
            has_renderer=has_renderer,
            has_offscreen_renderer=has_offscreen_renderer,
            render_camera=render_camera,
            render_collision_mesh=False,
            render_visual_mesh=True,
            render_gpu_device_id=-1,
            control_freq=control_freq,
            # mj_step1/mj_step2 (robosuite's lite physics) do not support RK4.
            lite_physics=integrator != "RK4",
            horizon=horizon,
            ignore_done=ignore_done,
            hard_reset=hard_reset,
            camera_names=camera_names,
            camera_heights=camera_heights,
            camera_widths=camera_widths,
            camera_depths=False,
            camera_segmentations=None,
            renderer=renderer,
            renderer_config=None,
            seed=seed,
        )
        if not robot_observables:
            # robosuite updates every enabled observable at every physics step; the catching loop reads
            # the state directly, so only this env's own (cheap) observables stay on.
            for name, observable in self._observables.items():
                if name not in _OBSERVABLES:
                    observable.set_enabled(False)
                    observable.set_active(False)

    # ------------------------------------------------------------------ robosuite hooks
    def _load_model(self) -> None:
        super()._load_model()
        robot_model = self.robots[0].robot_model
        # Put the root body itself at the origin: set_base_xpos would subtract a model-specific offset.
        root = robot_model._elements["root_body"]
        root.set("pos", "0 0 0")
        root.set("quat", "1 0 0 0")
        arena = EmptyArena()
        arena.set_origin([0, 0, 0])
        self.object = self.spec.robosuite_object()
        self.model = ManipulationTask(
            mujoco_arena=arena,
            mujoco_robots=[robot.robot_model for robot in self.robots],
            mujoco_objects=self.object,
        )
        option = self.model.root.find("option")
        if option is None:  # pragma: no cover - robosuite's base.xml always has one
            raise RuntimeError("robosuite's world model has no <option> element")
        option.set("integrator", self.integrator)
        # The air of the throw simulator (robosuite's own is density 1.2, viscosity 2e-5).
        option.set("density", repr(float(self.throw_config.density)))
        option.set("viscosity", repr(float(self.throw_config.viscosity)))

    def _setup_references(self) -> None:
        super()._setup_references()
        m = self.sim.model._model
        self._mj_model = m
        self._mj_data = self.sim.data._data
        self.object_body = m.body(self.object.root_body).id
        free = m.joint(self.spec.prefix + "free")
        self._obj_qpos = int(free.qposadr[0])
        self._obj_qvel = int(free.dofadr[0])
        self._internal_qpos = [
            int(m.joint(self.spec.prefix + j).qposadr[0]) for j in self.spec.internal_joints
        ]
        self.measurement_site = m.site(self.spec.prefix + "measurement").id
        bodies = [b for b in range(m.nbody) if m.body_rootid[b] == self.object_body]
        self._object_geoms = np.flatnonzero(np.isin(m.geom_bodyid, bodies))
        hand_bodies = [b for b in range(m.nbody) if m.body(b).name.startswith(HAND_PREFIX)]
        self._hand_geoms = np.flatnonzero(np.isin(m.geom_bodyid, hand_bodies))
        arm_bodies = [
            b for b in range(m.nbody) if m.body(b).name.startswith("robot0_") and b not in hand_bodies
        ]
        self._arm_geoms = np.flatnonzero(np.isin(m.geom_bodyid, arm_bodies))
        self._floor_geoms = np.array([m.geom("floor").id])
        self._geom_class = np.zeros(m.ngeom, dtype=np.int8)
        self._hand_part = np.zeros(m.ngeom, dtype=np.int8)  # index into HAND_PARTS, for the hand's geoms
        for g in self._hand_geoms:
            name = (m.geom(int(g)).name or "").removeprefix(HAND_PREFIX)
            finger = name[:1] == "f" and name[1:2].isdigit()  # f1_proximal_collision, ...
            self._hand_part[g] = 2 if name.startswith("thumb") else 1 if finger else 0
        for cls, geoms in ((_OBJECT, self._object_geoms), (_HAND, self._hand_geoms), (_ARM, self._arm_geoms),
                           (_FLOOR, self._floor_geoms)):  # fmt: skip
            self._geom_class[geoms] = cls
        self._arm_qpos = np.array([m.joint(j).qposadr[0] for j in ARM_JOINTS])
        self._arm_dof = np.array([m.joint(j).dofadr[0] for j in ARM_JOINTS])
        arm_ids = [m.joint(j).id for j in ARM_JOINTS]
        self._arm_range = m.jnt_range[arm_ids].copy()
        self._arm_actuators = np.array([m.actuator(a).id for a in ARM_ACTUATORS])
        self._torque_range = m.actuator_ctrlrange[self._arm_actuators].copy()
        self.palm_site = m.site(PALM_SITE).id

    def _setup_observables(self) -> OrderedDict:
        observables = super()._setup_observables()
        modality = "object"

        @sensor(modality=modality)
        def object_pos(obs_cache: dict) -> np.ndarray:
            return self.object_pose()[0]

        @sensor(modality=modality)
        def object_quat(obs_cache: dict) -> np.ndarray:
            return self.object_pose()[1]

        @sensor(modality=modality)
        def palm_pos(obs_cache: dict) -> np.ndarray:
            return np.array(self.sim.data.site_xpos[self.palm_site])

        @sensor(modality=modality)
        def palm_quat(obs_cache: dict) -> np.ndarray:
            quat = np.zeros(4)
            mujoco.mju_mat2Quat(quat, np.array(self.sim.data.site_xmat[self.palm_site]).reshape(9))
            return quat

        @sensor(modality=modality)
        def hand_contact(obs_cache: dict) -> np.ndarray:
            return np.array([float(self.contacts().hand)])

        @sensor(modality=modality)
        def floor_contact(obs_cache: dict) -> np.ndarray:
            return np.array([float(self.contacts().floor)])

        for s in (object_pos, object_quat, palm_pos, palm_quat, hand_contact, floor_contact):
            observables[s.__name__] = Observable(name=s.__name__, sensor=s, sampling_rate=self.control_freq)
        return observables

    def _reset_internal(self) -> None:
        self.robots[0].init_qpos = self.home_qpos.copy()
        super()._reset_internal()
        init = self._next_throw
        if init is None:
            init = sample_throw(self.spec, self.throw_config, self._throw_rng)
        self._next_throw = None
        self.set_object_state(init)
        self.throw_init = init

    def _check_success(self) -> bool:
        """The object is held right now: it touches the hand and not the floor."""
        c = self.contacts()
        return c.hand and not c.floor

    def reward(self, action: np.ndarray | None = None) -> float:
        """1 while the object is held (:meth:`_check_success`), else 0."""
        return float(self._check_success())

    # ------------------------------------------------------------------ throws
    def set_next_throw(self, init: ThrowInit | None) -> None:
        """Use ``init`` at the next :meth:`reset` instead of drawing a throw (None: draw again)."""
        self._next_throw = init

    def set_object_state(self, init: ThrowInit) -> None:
        """Put the object's measurement frame at ``init`` (pose, velocities, water) and run ``mj_forward``."""
        x0, q0 = np.asarray(init.x0, dtype=np.float64), np.asarray(init.q0, dtype=np.float64)
        v0, w0 = np.asarray(init.v0, dtype=np.float64), np.asarray(init.w0, dtype=np.float64)
        for name, arr, n in (("x0", x0, 3), ("q0", q0, 4), ("v0", v0, 3), ("w0", w0, 3)):
            if arr.shape != (n,) or not np.all(np.isfinite(arr)):
                raise ShapeError(f"throw {name} must be {n} finite numbers, got {arr!r}")
        norm = float(np.linalg.norm(q0))
        if norm < 1e-9:
            raise DataError("throw q0 must be a non-zero quaternion (w, x, y, z)")
        q0 = q0 / norm
        d, a, v = self._mj_data, self._obj_qpos, self._obj_qvel
        d.qpos[a : a + 3], d.qpos[a + 3 : a + 7] = x0, q0
        R0 = quat_to_matrix(torch.as_tensor(q0)).numpy()
        d.qvel[v : v + 3] = v0
        d.qvel[v + 3 : v + 6] = R0.T @ w0  # MuJoCo's free joint takes the angular velocity in the body frame
        internal = np.asarray(init.internal_qpos, dtype=np.float64).reshape(-1)
        if internal.shape[0] != len(self._internal_qpos):
            raise ShapeError(
                f"{self.spec.name} has {len(self._internal_qpos)} internal joints, the throw gives "
                f"{internal.shape[0]} positions"
            )
        for adr, value in zip(self._internal_qpos, internal, strict=True):
            d.qpos[adr] = value
        for j in self.spec.internal_joints:  # the water starts at rest relative to the bottle
            d.qvel[self._mj_model.joint(self.spec.prefix + j).dofadr[0]] = 0.0
        mujoco.mj_forward(self._mj_model, d)

    def free_flight(self, max_time: float = 2.0) -> Flight:
        """The true flight of this episode's throw without the robot, from release to the floor.

        :func:`~torchcatch.sim.throws.simulate_throw` from :attr:`throw_init` with this env's physics
        timestep and air: the same physics (RK4) as the env, so up to the first contact with the robot
        it is the object's flight here (a test checks it). Used by ``forecast_source: truth``, the
        diagnostic in which the online loop is told the future instead of forecasting it.

        Args:
            max_time: the flight ends at this time at the latest (s); it stops before the floor (z < 0).

        Returns:
            The :class:`~torchcatch.sim.throws.Flight`, every physics step from t = 0.

        Raises:
            ConfigError: no throw yet (call :meth:`reset` first), or the env does not integrate with RK4.
        """
        init = self.throw_init
        if init is None:
            raise ConfigError("free_flight needs a throw: call reset() first")
        if self.integrator != "RK4":
            raise ConfigError(
                f"free_flight simulates with RK4, the throw simulator's integrator; this env uses {self.integrator!r}"
            )
        return simulate_throw(
            self.spec, init.x0, init.v0, init.w0, q0=init.q0, internal_qpos=init.internal_qpos,
            timestep=float(self._mj_model.opt.timestep), max_time=max_time, density=self.throw_config.density,
            viscosity=self.throw_config.viscosity, stop_below_z=0.0,
        )  # fmt: skip

    # ------------------------------------------------------------------ readouts
    @property
    def time(self) -> float:
        """Simulation time since the release of the throw (s)."""
        return float(self._mj_data.time)

    @property
    def dt(self) -> float:
        """Control period (s)."""
        return float(self.control_timestep)

    def forward(self) -> None:
        """``mj_forward``: positions, site frames and contacts of the current ``qpos``."""
        mujoco.mj_forward(self._mj_model, self._mj_data)

    def qpos(self) -> np.ndarray:
        """The whole scene's ``qpos`` (arm, hand, object), a copy: a state :meth:`render_state` can show."""
        return self._mj_data.qpos.copy()

    def arm_qpos(self) -> np.ndarray:
        """(7,) arm joint angles (rad)."""
        return self._mj_data.qpos[self._arm_qpos].copy()

    def arm_qvel(self) -> np.ndarray:
        """(7,) arm joint speeds (rad/s)."""
        return self._mj_data.qvel[self._arm_dof].copy()

    def object_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """True measurement-frame pose ``(p (3,), q (4,) (w, x, y, z))`` from the free joint's ``qpos``."""
        a = self._obj_qpos
        return self._mj_data.qpos[a : a + 3].copy(), self._mj_data.qpos[a + 3 : a + 7].copy()

    def object_velocity(self) -> tuple[np.ndarray, np.ndarray]:
        """``(v (3,), omega (3,))`` of the measurement frame, world frame."""
        v = self._obj_qvel
        R = quat_to_matrix(torch.as_tensor(self.object_pose()[1])).numpy()
        return self._mj_data.qvel[v : v + 3].copy(), R @ self._mj_data.qvel[v + 3 : v + 6]

    def palm_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """``(p (3,), R (3, 3))`` of the palm frame; call :meth:`forward` first after a step."""
        d = self._mj_data
        return d.site_xpos[self.palm_site].copy(), d.site_xmat[self.palm_site].reshape(3, 3).copy()

    def finger_state(self) -> float:
        """Measured finger state, 0 open .. 1 closed."""
        return finger_state(self._mj_model, self._mj_data, HAND_PREFIX)

    def contacts(self) -> Contacts:
        """Contacts of the object with the hand, the floor and the arm (from the last forward pass)."""
        d = self._mj_data
        n = d.ncon
        if n == 0:
            return Contacts(False, False, False)
        c1, c2 = self._geom_class[d.contact.geom1[:n]], self._geom_class[d.contact.geom2[:n]]
        # One side the object, the other side the class asked about.
        other = np.concatenate([c2[c1 == _OBJECT], c1[c2 == _OBJECT]])
        return Contacts(
            bool((other == _HAND).any()), bool((other == _FLOOR).any()), bool((other == _ARM).any())
        )

    def hand_parts_touching(self) -> tuple[str, ...]:
        """The parts of the hand (of :data:`HAND_PARTS`, in that order) the object touches right now, from
        the last forward pass; ``()`` when it touches none."""
        d = self._mj_data
        n = d.ncon
        if n == 0:
            return ()
        g1, g2 = d.contact.geom1[:n], d.contact.geom2[:n]
        c1, c2 = self._geom_class[g1], self._geom_class[g2]
        hand = np.concatenate([g2[(c1 == _OBJECT) & (c2 == _HAND)], g1[(c2 == _OBJECT) & (c1 == _HAND)]])
        touched = set(self._hand_part[hand].tolist())
        return tuple(part for i, part in enumerate(HAND_PARTS) if i in touched)

    def limit_flags(self) -> LimitFlags:
        """Whether an arm joint is at its hard range or a motor at its torque limit right now."""
        d = self._mj_data
        q = d.qpos[self._arm_qpos]
        lo, hi = self._arm_range[:, 0], self._arm_range[:, 1]
        joint = bool(np.any(q <= lo + _JOINT_LIMIT_MARGIN) or np.any(q >= hi - _JOINT_LIMIT_MARGIN))
        tau = d.ctrl[self._arm_actuators]
        tlo, thi = self._torque_range[:, 0], self._torque_range[:, 1]
        saturated = np.flatnonzero((tau <= tlo * (1 - 1e-9)) | (tau >= thi * (1 - 1e-9)))
        return LimitFlags(joint=joint, torque=saturated.size > 0, torque_motors=tuple(saturated.tolist()))

    def robot_floor_contact(self) -> bool:
        """Whether an arm link or the hand touches the floor (from the last forward pass)."""
        d = self._mj_data
        n = d.ncon
        if n == 0:
            return False
        c1, c2 = self._geom_class[d.contact.geom1[:n]], self._geom_class[d.contact.geom2[:n]]
        robot1, robot2 = (c1 == _HAND) | (c1 == _ARM), (c2 == _HAND) | (c2 == _ARM)
        return bool(((robot1 & (c2 == _FLOOR)) | (robot2 & (c1 == _FLOOR))).any())

    def warnings(self) -> dict[str, int]:
        """MuJoCo warning counters that are non-zero, by warning name."""
        d = self._mj_data
        return {
            name: int(d.warning[int(value)].number)
            for name, value in mujoco.mjtWarning.__members__.items()
            if int(value) < len(d.warning) and d.warning[int(value)].number > 0
        }

    def render_state(
        self, qpos: np.ndarray, lookat: np.ndarray, forward: np.ndarray, distance: float = 0.45,
        width: int = 480, height: int = 360,
    ) -> np.ndarray:  # fmt: skip
        """An RGB frame ``(height, width, 3)`` uint8 of the scene in configuration ``qpos`` (:meth:`qpos`), seen
        from ``distance`` m before ``lookat (3,)`` along the direction ``forward (3,)`` by a free camera (a close-up
        of the hand; ``MUJOCO_GL=egl``). The episode's own state is not touched."""
        f = np.asarray(forward, dtype=np.float64)
        f = f / max(float(np.linalg.norm(f)), 1e-12)
        key = (id(self._mj_model), width, height)  # robosuite may build a new model at a reset
        if self._state_renderer is None or self._state_renderer[0] != key:
            self._state_renderer = (
                key,
                mujoco.Renderer(self._mj_model, height, width),
                mujoco.MjData(self._mj_model),
            )
        _, renderer, data = self._state_renderer
        data.qpos[:] = qpos
        mujoco.mj_forward(self._mj_model, data)
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.lookat[:] = lookat
        cam.distance = distance
        cam.azimuth = math.degrees(math.atan2(f[1], f[0]))
        cam.elevation = math.degrees(math.asin(max(-0.99, min(0.99, f[2]))))
        renderer.update_scene(data, cam)
        return renderer.render().copy()

    def render_frame(self, camera: str = "frontview", width: int = 320, height: int = 240) -> np.ndarray:
        """One RGB frame ``(height, width, 3)`` uint8 from the offscreen renderer (``MUJOCO_GL=egl``)."""
        if not self.has_offscreen_renderer:
            raise ConfigError("render_frame needs has_offscreen_renderer=True")
        img = self.sim.render(camera_name=camera, width=width, height=height)
        return np.ascontiguousarray(img[::-1])  # MuJoCo's image origin is the bottom row
