"""The arm: robosuite's IIWA with the torchcatch hand, a fixed base at the origin and a floor at z = 0.

This module is the one place that assembles the robot, so that the simulator and the kinematics
(``torchcatch.robot``, which builds its pytorch-kinematics chain from :func:`robot_mjcf`) see the
very same MJCF:

* :func:`robot_model` - the robosuite ``IIWA`` model with the hand added (``add_gripper``), exactly as a
  robosuite env builds it (robot id 0, gripper id ``"0_right"``, hence the name prefixes below).
* :func:`robot_mjcf` - that model alone, as a standalone MJCF string plus its mesh assets.
* :func:`build_scene` - a raw MuJoCo scene (robosuite's world options, ``EmptyArena`` floor at z = 0,
  the robot base at a fixed pose, extra object bodies), used by tests and hold trials.
* :func:`controller_config` - robosuite's ``JOINT_POSITION`` controller with absolute targets, for envs
  run at 500 Hz; :class:`JointPositionServo` is the same control law for raw MuJoCo scenes.
* :func:`clip_joint_targets` - joint-velocity limits enforced on position commands.

The robot base frame is the world frame (base at the origin, identity orientation) unless
``base_pos`` / ``base_quat`` say otherwise; the floor z = 0 is then the paper's table plane (Sec. II-B2).
Physics runs at robosuite's 2 ms step (``robosuite.macros.SIMULATION_TIMESTEP``): 500 Hz control is one
substep, and the hand's contact parameters keep 7 m/s objects from tunnelling at that step (see the
hand MJCF header), so the step is not lowered.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from torchcatch.exceptions import ConfigError, DataError, ShapeError, unknown
from torchcatch.robot.limits import IIWA_HOME, VELOCITY_PRESETS
from torchcatch.sim.hand import RAW_FINGER_JOINTS, hand_class

__all__ = [
    "ARM_ACTUATORS",
    "ARM_JOINTS",
    "CONTROL_FREQ",
    "DEFAULT_VELOCITY_LIMITS",
    "HAND_JOINTS",
    "HAND_PREFIX",
    "HOME_QPOS",
    "JointPositionServo",
    "PALM_BODY",
    "PALM_SITE",
    "ROBOTS",
    "Scene",
    "SYNERGY_ACTUATOR",
    "build_scene",
    "clip_joint_targets",
    "controller_config",
    "robot_mjcf",
    "robot_model",
    "robot_names",
    "servo_lag",
]

# robosuite's naming: robot id 0 -> "robot0_", its right-arm gripper id "0_right" -> "gripper0_right_".
ROBOT_PREFIX = "robot0_"
HAND_PREFIX = "gripper0_right_"
ARM_JOINTS: tuple[str, ...] = tuple(f"{ROBOT_PREFIX}joint_{i}" for i in range(1, 8))
ARM_ACTUATORS: tuple[str, ...] = tuple(f"{ROBOT_PREFIX}torq_j{i}" for i in range(1, 8))
HAND_JOINTS: tuple[str, ...] = tuple(HAND_PREFIX + j for j in RAW_FINGER_JOINTS)
PALM_BODY = HAND_PREFIX + "palm"
PALM_SITE = HAND_PREFIX + "palm"
SYNERGY_ACTUATOR = HAND_PREFIX + "synergy"

CONTROL_FREQ = 500  # Hz, the paper's joint-position control rate (Sec. III-B)

# KUKA LWR 4+ joint speeds (the paper's robot), the "lwr4" preset of the configurable JointLimits.
DEFAULT_VELOCITY_LIMITS = np.radians(VELOCITY_PRESETS["lwr4"])

# Ready-to-catch posture (defined once, in torchcatch.robot.limits).
HOME_QPOS = np.array(IIWA_HOME)


def _iiwa() -> Any:
    from robosuite.models.robots import IIWA  # robosuite is slow to import; keep module import light

    return IIWA


ROBOTS: dict[str, Any] = {"iiwa": _iiwa}


def robot_names() -> list[str]:
    """Names accepted wherever a robot is chosen, sorted."""
    return sorted(ROBOTS)


def robot_model(robot: str = "iiwa", hand: str = "torchcatch_hand") -> Any:
    """robosuite's arm model with the hand mounted on its flange, as a robosuite env assembles it.

    Args:
        robot: robot name, one of :func:`robot_names`.
        hand: hand name, one of :func:`torchcatch.sim.hand.hand_names`.

    Returns:
        A ``robosuite.models.robots.ManipulatorModel`` with its base at the origin.

    Raises:
        UnknownNameError: unknown robot or hand name.
    """
    if robot not in ROBOTS:
        raise unknown("robot", robot, ROBOTS)
    gripper_cls = hand_class(hand)
    model = ROBOTS[robot]()(idn=0)
    model.add_gripper(gripper_cls(idn="0_right"), model.eef_name["right"])
    _place_root(model, np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]))
    return model


def _place_root(model: Any, pos: np.ndarray, quat: np.ndarray) -> None:
    # Set the root body's pose directly: robosuite's set_base_xpos subtracts a model-specific
    # bottom offset and set_base_ori takes Euler angles.
    root = model._elements["root_body"]
    root.set("pos", " ".join(repr(float(v)) for v in pos))
    root.set("quat", " ".join(repr(float(v)) for v in quat))


def _world() -> Any:
    from robosuite.models.world import MujocoWorldBase

    return MujocoWorldBase()


def _externalize_files(root: ET.Element) -> dict[str, bytes]:
    """Replace absolute ``file=`` paths of assets by short keys; return the key -> bytes map."""
    assets: dict[str, bytes] = {}
    for node in root.iter():
        file = node.get("file")
        if file is None:
            continue
        path = Path(file)
        key = f"{path.parent.name}/{path.name}"
        if key in assets and assets[key] != path.read_bytes():  # pragma: no cover - robosuite layout
            raise RuntimeError(f"two different asset files map to the key {key!r}")
        assets[key] = path.read_bytes()
        node.set("file", key)
    return assets


def robot_mjcf(hand: str = "torchcatch_hand", robot: str = "iiwa") -> tuple[str, dict[str, bytes]]:
    """Standalone MJCF of the arm + hand, with its meshes as an assets dict.

    Same bodies, joints and kinematics as :func:`build_scene` and robosuite envs (robosuite's world
    options, base at the origin), without floor or objects. Use it as
    ``pytorch_kinematics.build_chain_from_mjcf(xml, assets=assets)`` or
    ``mujoco.MjModel.from_xml_string(xml, assets)``; the palm frame is the body :data:`PALM_BODY`, the
    arm joints are :data:`ARM_JOINTS`.

    Args:
        hand: hand name.
        robot: robot name.

    Returns:
        ``(xml, assets)``: MJCF text, and mesh file name -> file bytes.

    Raises:
        UnknownNameError: unknown robot or hand name.
    """
    world = _world()
    world.merge(robot_model(robot, hand))
    root = copy.deepcopy(world.root)
    compiler = root.find("compiler")
    if compiler is not None:
        compiler.attrib.pop("meshdir", None)  # files are looked up by their asset key
    assets = _externalize_files(root)
    ET.indent(root, space="  ")
    return ET.tostring(root, encoding="unicode"), assets


@dataclasses.dataclass
class Scene:
    """A compiled MuJoCo scene with the index bookkeeping for the arm and hand.

    Attributes:
        model: the compiled model.
        data: its data.
        xml: the MJCF text it was compiled from (asset paths are absolute on this machine).
        robot: robot name, or ``None`` for a hand on a fixed mount.
        arm_qpos: (7,) qpos addresses of :data:`ARM_JOINTS` (empty without robot).
        arm_dof: (7,) dof addresses of the arm joints.
        arm_actuators: (7,) actuator ids of the arm's torque motors.
        hand_qpos: (11,) qpos addresses of the finger joints.
        synergy_actuator: actuator id of the hand's synergy.
        palm_body: body id of the palm frame.
        palm_site: site id of the palm frame.
    """

    model: mujoco.MjModel
    data: mujoco.MjData
    xml: str
    robot: str | None
    arm_qpos: np.ndarray
    arm_dof: np.ndarray
    arm_actuators: np.ndarray
    hand_qpos: np.ndarray
    synergy_actuator: int
    palm_body: int
    palm_site: int

    def set_arm_qpos(self, q: Sequence[float] | np.ndarray) -> None:
        """Put the arm at joint angles ``q: (7,)`` at rest and recompute positions (``mj_forward``)."""
        q = _as_vector(q, 7, "arm configuration q")
        self.data.qpos[self.arm_qpos] = q
        self.data.qvel[self.arm_dof] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def palm_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """``(p (3,), R (3, 3))`` of the palm frame in the world, from the last ``mj_forward``/step."""
        return self.data.site_xpos[self.palm_site].copy(), self.data.site_xmat[self.palm_site].reshape(
            3, 3
        ).copy()

    def warnings(self) -> dict[str, int]:
        """MuJoCo warning counters that are non-zero, by warning name."""
        return {
            name: int(self.data.warning[int(value)].number)
            for name, value in mujoco.mjtWarning.__members__.items()
            if int(value) < len(self.data.warning) and self.data.warning[int(value)].number > 0
        }


def _as_vector(x: Any, n: int, what: str) -> np.ndarray:
    arr = np.asarray(x, dtype=np.float64)
    if arr.shape != (n,):
        raise ShapeError(f"{what} must have shape ({n},), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise DataError(f"{what} must be finite, got {arr}")
    return arr


def _quat_wxyz(quat: Sequence[float]) -> np.ndarray:
    q = _as_vector(quat, 4, "base_quat (w, x, y, z)")
    norm = float(np.linalg.norm(q))
    if norm < 1e-9:
        raise DataError("base_quat must be a non-zero quaternion (w, x, y, z)")
    return q / norm


def build_scene(
    robot: str | None = "iiwa",
    hand: str = "torchcatch_hand",
    bodies: Sequence[str] = (),
    base_pos: Sequence[float] = (0.0, 0.0, 0.0),
    base_quat: Sequence[float] = (1.0, 0.0, 0.0, 0.0),
    floor: bool = True,
    arm_qpos: Sequence[float] | np.ndarray | None = None,
) -> Scene:
    """Compile a scene: robosuite's world options, floor at z = 0, the robot on a fixed base, extra bodies.

    Args:
        robot: robot name, or ``None`` for the hand alone on a fixed mount at ``base_pos``/``base_quat``
            (the mount frame plays the role of the flange, robosuite's ``right_hand`` body).
        hand: hand name.
        bodies: MJCF ``<body>`` fragments to add to the world body (e.g. objects with a free joint,
            ``torchcatch.sim.objects.get_object(name).body_xml()``).
        base_pos: (3,) robot base (or hand mount) position in the world, m.
        base_quat: (4,) its orientation, (w, x, y, z).
        floor: include robosuite's ``EmptyArena`` (floor plane at z = 0, lights, cameras).
        arm_qpos: (7,) initial arm configuration; default :data:`HOME_QPOS`.

    Returns:
        The compiled :class:`Scene`, after one ``mj_forward``.

    Raises:
        UnknownNameError: unknown robot or hand name.
        ConfigError: a body fragment is not valid XML or not a ``<body>``.
        ShapeError: ``base_pos``, ``base_quat`` or ``arm_qpos`` has the wrong length.
    """
    pos = _as_vector(base_pos, 3, "base_pos")
    quat = _quat_wxyz(base_quat)
    world = _world()
    if floor:
        from robosuite.models.arenas import EmptyArena

        world.merge(EmptyArena())
    if robot is None:
        gripper = hand_class(hand)(idn="0_right")
        mount = ET.SubElement(world.worldbody, "body", name="hand_mount")
        mount.set("pos", " ".join(repr(float(v)) for v in pos))
        mount.set("quat", " ".join(repr(float(v)) for v in quat))
        world.merge(gripper, merge_body="hand_mount")
    else:
        model = robot_model(robot, hand)
        _place_root(model, pos, quat)
        world.merge(model)
    for i, text in enumerate(bodies):
        try:
            element = ET.fromstring(text)
        except ET.ParseError as err:
            raise ConfigError(f"bodies[{i}] is not valid XML: {err}") from None
        if element.tag != "body":
            raise ConfigError(f"bodies[{i}] must be a <body> element, got <{element.tag}>")
        world.worldbody.append(element)
    xml = world.get_xml()
    mj_model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(mj_model)
    if robot is None:
        arm_q = arm_d = arm_a = np.zeros(0, dtype=int)
    else:
        arm_q = np.array([mj_model.joint(j).qposadr[0] for j in ARM_JOINTS])
        arm_d = np.array([mj_model.joint(j).dofadr[0] for j in ARM_JOINTS])
        arm_a = np.array([mj_model.actuator(a).id for a in ARM_ACTUATORS])
    scene = Scene(
        model=mj_model,
        data=data,
        xml=xml,
        robot=robot,
        arm_qpos=arm_q,
        arm_dof=arm_d,
        arm_actuators=arm_a,
        hand_qpos=np.array([mj_model.joint(j).qposadr[0] for j in HAND_JOINTS]),
        synergy_actuator=mj_model.actuator(SYNERGY_ACTUATOR).id,
        palm_body=mj_model.body(PALM_BODY).id,
        palm_site=mj_model.site(PALM_SITE).id,
    )
    if robot is not None:
        scene.set_arm_qpos(HOME_QPOS if arm_qpos is None else arm_qpos)
    else:
        mujoco.mj_forward(mj_model, data)
    return scene


def clip_joint_targets(
    q_target: np.ndarray,
    q_current: np.ndarray,
    dt: float,
    vel_limits: Sequence[float] | np.ndarray | None = None,
) -> np.ndarray:
    """Limit a position command so that no joint is asked to move faster than its velocity limit.

    ``q_cmd = q_current + clip(q_target - q_current, -v_max dt, v_max dt)``, joint by joint.

    Args:
        q_target: (..., 7) desired joint positions, rad.
        q_current: (..., 7) current joint positions (or the previous command), rad.
        dt: control period, s (1 / 500 at the paper's rate).
        vel_limits: (7,) maximum joint speeds, rad/s; default :data:`DEFAULT_VELOCITY_LIMITS` (LWR 4+).

    Returns:
        (..., 7) clipped joint targets.

    Raises:
        ShapeError: the arrays do not end in 7 joints or do not broadcast.
        DataError: ``dt`` or a velocity limit is not positive, or an input is not finite.
    """
    q_target = np.asarray(q_target, dtype=np.float64)
    q_current = np.asarray(q_current, dtype=np.float64)
    v = DEFAULT_VELOCITY_LIMITS if vel_limits is None else np.asarray(vel_limits, dtype=np.float64)
    for name, arr in (("q_target", q_target), ("q_current", q_current), ("vel_limits", v)):
        if arr.ndim == 0 or arr.shape[-1] != 7:
            raise ShapeError(f"{name} must have shape (..., 7), got shape {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise DataError(f"{name} must be finite, got {arr}")
    if v.ndim != 1:
        raise ShapeError(f"vel_limits must have shape (7,), got shape {v.shape}")
    if not (math.isfinite(dt) and dt > 0.0):
        raise DataError(f"dt must be a positive time step in s, got {dt}")
    if np.any(v <= 0.0):
        raise DataError(f"vel_limits must be positive on every joint, got {v}")
    try:
        step = np.broadcast_arrays(q_target, q_current)
    except ValueError:
        raise ShapeError(
            f"q_target {q_target.shape} and q_current {q_current.shape} do not broadcast"
        ) from None
    delta = np.clip(step[0] - step[1], -v * dt, v * dt)
    return step[1] + delta


def controller_config(kp: float = 1000.0, damping_ratio: float = 1.0) -> dict[str, Any]:
    """robosuite composite controller config: absolute ``JOINT_POSITION`` for the arm, ``GRIP`` for the hand.

    Pass it as ``suite.make(..., robots="IIWA", gripper_types="TorchcatchHand", controller_configs=cfg,
    control_freq=CONTROL_FREQ)``. The arm action is then 7 absolute joint targets (rad) followed by
    the hand action (``torchcatch.sim.hand.synergy_to_action``). robosuite's law is
    ``tau = M(q) (kp (q* - q) - 2 damping_ratio sqrt(kp) qdot) + bias(q, qdot)``, clipped to the
    motors' torque range; each joint behaves like a critically damped unit mass with natural frequency
    ``sqrt(kp)`` (31.6 rad/s for the default ``kp``: a 1 rad/s ramp lags by ~0.06 rad).

    Args:
        kp: joint stiffness (1/s^2), > 0.
        damping_ratio: > 0.

    Raises:
        ConfigError: a non-positive gain.
    """
    if not (kp > 0.0 and damping_ratio > 0.0):
        raise ConfigError(f"controller gains must be positive, got kp={kp}, damping_ratio={damping_ratio}")
    # The in-memory layout of robosuite 1.5 (what load_composite_controller_config returns): the JSON
    # files' "arms": {"right": ...} level is flattened into body_parts["right"].
    return {
        "type": "BASIC",
        "body_parts": {
            "right": {
                "type": "JOINT_POSITION",
                "input_type": "absolute",
                # Unused for absolute targets (robosuite scales only deltas); the joint range for clarity.
                "input_max": math.pi,
                "input_min": -math.pi,
                "output_max": math.pi,
                "output_min": -math.pi,
                "kp": kp,
                "damping_ratio": damping_ratio,
                "impedance_mode": "fixed",
                "kp_limits": [0, 2 * kp],
                "damping_ratio_limits": [0, 10],
                "qpos_limits": None,
                "interpolation": None,
                "ramp_ratio": 0.2,
                "gripper": {"type": "GRIP"},
            }
        },
    }


def servo_lag(kp: float = 1000.0, damping_ratio: float = 1.0) -> float:
    """How far (s) the joint-position servo of :func:`controller_config` lags behind a ramp of its target.

    With ``tau = M (kp (q* - q) - kd q_dot)`` a target moving at a constant speed ``v`` is followed at
    the same speed ``kd v / kp`` behind, ``kd / kp = 2 damping_ratio / sqrt(kp)`` seconds (0.0632 s at the
    default kp, 0.0365 s at 3000). A target sent that much ahead of the desired joints, ``q + lag q_dot``,
    turns the law into ``kp (q - q_arm) + kd (q_dot - q_dot_arm)``: velocity feed-forward, no lag on a ramp
    (:class:`torchcatch.catching.online.MotionConfig`'s ``servo_lead``).
    """
    controller_config(kp, damping_ratio)  # validates the gains
    return 2.0 * damping_ratio / math.sqrt(kp)


class JointPositionServo:
    """robosuite's ``JOINT_POSITION`` law for a raw MuJoCo :class:`Scene`, plus velocity-limited targets.

    ``tau = M_arm(q) (kp (q_cmd - q) - kd qdot) + qfrc_bias_arm``, ``kd = 2 damping_ratio sqrt(kp)``,
    clipped to the motors' ``ctrlrange``; ``q_cmd`` is the target after :func:`clip_joint_targets`
    against the previous command, so commanded joint speeds never exceed ``vel_limits``.

    Args:
        scene: a scene with a robot.
        kp: joint stiffness (1/s^2).
        damping_ratio: damping ratio.
        vel_limits: (7,) rad/s; default :data:`DEFAULT_VELOCITY_LIMITS`.
        dt: control period, s; default the model's timestep (one physics step per command, 500 Hz).
    """

    def __init__(
        self,
        scene: Scene,
        kp: float = 1000.0,
        damping_ratio: float = 1.0,
        vel_limits: Sequence[float] | np.ndarray | None = None,
        dt: float | None = None,
    ) -> None:
        if scene.robot is None:
            raise ConfigError("JointPositionServo needs a scene with a robot arm, got a hand-only scene")
        controller_config(kp, damping_ratio)  # validates the gains
        self.scene = scene
        self.kp = float(kp)
        self.kd = 2.0 * damping_ratio * math.sqrt(kp)
        self.vel_limits = (
            DEFAULT_VELOCITY_LIMITS if vel_limits is None else _as_vector(vel_limits, 7, "vel_limits")
        )
        self.dt = float(scene.model.opt.timestep if dt is None else dt)
        self.q_cmd = scene.data.qpos[scene.arm_qpos].copy()
        self._full_m = np.zeros((scene.model.nv, scene.model.nv))
        self._lo = scene.model.actuator_ctrlrange[scene.arm_actuators, 0]
        self._hi = scene.model.actuator_ctrlrange[scene.arm_actuators, 1]

    def command(self, q_target: Sequence[float] | np.ndarray) -> np.ndarray:
        """Set the arm torques in ``data.ctrl`` for the absolute target ``q_target: (7,)``; returns ``q_cmd``."""
        m, d, s = self.scene.model, self.scene.data, self.scene
        q_target = _as_vector(q_target, 7, "q_target")
        self.q_cmd = clip_joint_targets(q_target, self.q_cmd, self.dt, self.vel_limits)
        mujoco.mj_fullM(m, self._full_m, d.qM)
        mass = self._full_m[np.ix_(s.arm_dof, s.arm_dof)]
        q, qd = d.qpos[s.arm_qpos], d.qvel[s.arm_dof]
        tau = mass @ (self.kp * (self.q_cmd - q) - self.kd * qd) + d.qfrc_bias[s.arm_dof]
        d.ctrl[s.arm_actuators] = np.clip(tau, self._lo, self._hi)
        return self.q_cmd.copy()
