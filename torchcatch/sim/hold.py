"""Hold trials: does the closing hand keep an object while the arm shakes it?

A trial (issue 3, ``hold_success``): the object is placed at a grasp pose inside the open hand with
the arm at :data:`~torchcatch.sim.robot.HOME_QPOS`; gravity on the object is compensated while the
fingers close (``close_time``, the fingers need ~90 ms), then switched on; the arm then moves for
``duration`` seconds, every joint ``i`` following
``q_i(t) = q_home_i + sigma_i (v / w_i) (1 - cos(w_i t))`` with peak speed ``v = arm_speed`` rad/s,
random direction ``sigma_i = +-1`` and frequency ``w_i / 2 pi`` uniform in [0.5, 1] Hz (from ``seed``),
clipped into the conservative joint ranges. The object is held if, at the end, it still touches the
hand, never touched the floor, and has slipped less than ``max_slip`` in the palm frame since the
fingers closed.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import mujoco
import numpy as np

from torchcatch.exceptions import ConfigError, DataError, ShapeError
from torchcatch.sim.hand import finger_state, set_synergy
from torchcatch.sim.robot import ARM_JOINTS, HAND_PREFIX, HOME_QPOS, JointPositionServo, Scene, build_scene

__all__ = ["HoldResult", "grasp_pose_to_matrix", "hold_trial", "hold_trial_body", "power_grasp_pose"]

# Conservative joint ranges for the shaking motion: the IIWA model's, 5 deg inside (as torchcatch.robot.limits).
_MARGIN = math.radians(5.0)


@dataclasses.dataclass(frozen=True)
class HoldResult:
    """Outcome of one hold trial.

    Attributes:
        held: the object is held at the end (contact, no floor contact, slip below the threshold).
        in_contact: the object touches the hand at the end.
        touched_floor: the object touched the floor at some point.
        slip: displacement of the object's frame in the palm frame from the end of closing to the end, m.
        finger_state: finger state at the end (0 open, 1 closed).
        palm_travel: path length of the palm during the arm motion, m.
        warnings: MuJoCo warnings raised during the trial, by name.
    """

    held: bool
    in_contact: bool
    touched_floor: bool
    slip: float
    finger_state: float
    palm_travel: float
    warnings: dict[str, int]


def grasp_pose_to_matrix(grasp_pose: Sequence[float] | np.ndarray) -> np.ndarray:
    """Palm pose in the object frame, ``T_obj_palm``, from a 9-D pose vector or a 4x4 matrix.

    Args:
        grasp_pose: (9,) ``eta = [p; R[:, 0]; R[:, 1]]`` of the palm frame in the object's measurement
            frame (the graspable-space convention, eq. 4), or (4, 4) homogeneous ``T_obj_palm``.

    Returns:
        (4, 4) ``T_obj_palm`` with an orthonormal rotation (Gram-Schmidt on the two columns).

    Raises:
        ShapeError: neither (9,) nor (4, 4).
        DataError: non-finite values or degenerate rotation columns.
    """
    g = np.asarray(grasp_pose, dtype=np.float64)
    if not np.all(np.isfinite(g)):
        raise DataError(f"grasp_pose must be finite, got {g}")
    if g.shape == (4, 4):
        p, a, b = g[:3, 3], g[:3, 0], g[:3, 1]
    elif g.shape == (9,):
        p, a, b = g[:3], g[3:6], g[6:9]
    else:
        raise ShapeError(f"grasp_pose must be a (9,) pose vector or a (4, 4) matrix, got shape {g.shape}")
    na = np.linalg.norm(a)
    b = b - (a @ b) / max(na * na, 1e-300) * a
    nb = np.linalg.norm(b)
    if na < 1e-6 or nb < 1e-6:
        raise DataError(f"grasp_pose rotation columns are degenerate: {a}, {b}")
    x, y = a / na, b / nb
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, np.cross(x, y), p
    return T


def _unit(v: np.ndarray, what: str) -> np.ndarray:
    n = float(np.linalg.norm(v))
    if not (math.isfinite(n) and n > 1e-9):
        raise DataError(f"{what} must be a non-zero finite vector, got {v}")
    return v / n


def power_grasp_pose(
    part: object,
    along: float = 0.5,
    around: float = 0.0,
    gap: float = 0.001,
    palm_offset: float = 0.02,
    flip: bool = False,
) -> np.ndarray:
    """A nominal power grasp of a graspable part, as ``T_obj_palm`` (4, 4).

    The part's axis lies across the palm (palm ``y``), ``gap`` off the palm surface, ``palm_offset``
    towards the fingers from the palm centre (where the fingers wrap a handle best). For a cylinder the
    palm normal points at the axis from the direction at angle ``around`` about it (0 = the object's
    frame direction most orthogonal to the axis, ``x`` for axes along ``z``); for an edge it bisects the
    two outward face normals, so fingers and thumb wrap the two faces.

    Args:
        part: a ``torchcatch.sim.objects.GraspablePart`` (attributes ``kind``, ``start``, ``end``,
            ``radius``, ``normals``).
        along: where on the segment, 0 = ``start``, 1 = ``end``.
        around: angle about the axis, rad (cylinders only).
        gap: distance from the palm surface to the part's surface, m.
        palm_offset: shift of the part from the palm centre towards the fingers, m.
        flip: turn the hand by 180 deg about its normal (fingers on the other side).

    Returns:
        (4, 4) ``T_obj_palm``: palm frame in the object frame.

    Raises:
        ConfigError: unknown part kind, or ``along`` outside [0, 1].
    """
    kind = getattr(part, "kind", None)
    if kind not in ("cylinder", "edge"):
        raise ConfigError(f"graspable part kind {kind!r} is not supported; valid kinds: 'cylinder', 'edge'")
    if not 0.0 <= along <= 1.0:
        raise ConfigError(f"'along' must lie in [0, 1] (0 = start, 1 = end of the part), got {along}")
    start, end = np.asarray(part.start, dtype=np.float64), np.asarray(part.end, dtype=np.float64)
    axis = _unit(end - start, "graspable part axis")
    point = start + along * (end - start)
    if kind == "cylinder":
        ref = np.eye(3)[int(np.argmin(np.abs(axis)))]
        n0 = _unit(ref - (ref @ axis) * axis, "reference normal")
        out = math.cos(around) * n0 + math.sin(around) * np.cross(axis, n0)
        surface = float(part.radius)
    else:
        normals = np.asarray(part.normals, dtype=np.float64)
        if normals.shape != (2, 3):
            raise ConfigError(f"an edge part needs two face normals, got {normals.tolist()}")
        out = _unit(normals[0] + normals[1], "edge bisector")
        surface = 0.0
    x = -out
    y = -axis if flip else axis
    z = np.cross(x, y)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2] = x, y, z
    T[:3, 3] = point + out * (surface + gap) - z * palm_offset
    return T


def _object_bodies(model: mujoco.MjModel, root_body: int) -> np.ndarray:
    return np.array([b for b in range(model.nbody) if model.body_rootid[b] == root_body])


def _free_joint_of(model: mujoco.MjModel, body: int, name: str) -> int:
    for j in range(model.body_jntadr[body], model.body_jntadr[body] + model.body_jntnum[body]):
        if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE:
            return j
    raise ConfigError(f"object body {name!r} needs a free joint to be placed in the hand")


def _contacts(
    scene: Scene, obj_geoms: np.ndarray, hand_geoms: np.ndarray, floor_geoms: np.ndarray
) -> tuple[bool, bool]:
    d = scene.data
    g1, g2 = d.contact.geom1[: d.ncon], d.contact.geom2[: d.ncon]
    obj1, obj2 = np.isin(g1, obj_geoms), np.isin(g2, obj_geoms)
    hand = (obj1 & np.isin(g2, hand_geoms)) | (obj2 & np.isin(g1, hand_geoms))
    floor = (obj1 & np.isin(g2, floor_geoms)) | (obj2 & np.isin(g1, floor_geoms))
    return bool(hand.any()), bool(floor.any())


def hold_trial_body(
    body_xml: str,
    body_name: str,
    grasp_pose: Sequence[float] | np.ndarray,
    seed: int,
    duration: float = 2.0,
    arm_speed: float = 1.0,
    close_time: float = 0.2,
    max_slip: float = 0.05,
    fix_during_close: bool = True,
    robot: str = "iiwa",
    hand: str = "torchcatch_hand",
) -> HoldResult:
    """Run one hold trial with an object given as an MJCF body.

    Args:
        body_xml: MJCF ``<body>`` of the object with a free joint; its frame is the object frame that
            ``grasp_pose`` refers to.
        body_name: name of that body in ``body_xml``.
        grasp_pose: palm pose in the object frame, (9,) pose vector or (4, 4), see :func:`grasp_pose_to_matrix`.
        seed: seeds the arm motion (directions and frequencies).
        duration: length of the arm motion, s.
        arm_speed: peak speed of every arm joint, rad/s.
        close_time: time given to the fingers to close, with the object's gravity compensated, s.
        max_slip: largest slip in the palm frame that still counts as held, m.
        fix_during_close: keep the object's free joint at the grasp pose while the fingers close (the
            grasp forms around a still object; otherwise the first finger to touch may push it away).
        robot: robot name.
        hand: hand name.

    Returns:
        The :class:`HoldResult`.

    Raises:
        ConfigError: a non-positive time/speed/threshold, or the body has no free joint.
        ShapeError, DataError: a malformed grasp pose.
        UnknownNameError: unknown robot, hand or body name.
    """
    for name, value in (
        ("duration", duration),
        ("arm_speed", arm_speed),
        ("close_time", close_time),
        ("max_slip", max_slip),
    ):
        if not (math.isfinite(value) and value > 0.0):
            raise ConfigError(f"hold trial: '{name}' must be positive, got {value}")
    T_obj_palm = grasp_pose_to_matrix(grasp_pose)
    scene = build_scene(robot=robot, hand=hand, bodies=[body_xml], arm_qpos=HOME_QPOS)
    m, d = scene.model, scene.data
    try:
        root = m.body(body_name).id
    except KeyError:
        raise ConfigError(f"hold trial: body {body_name!r} is not in body_xml") from None
    jnt = _free_joint_of(m, root, body_name)

    # Place the object: T_world_obj = T_world_palm inv(T_obj_palm).
    p_palm, R_palm = scene.palm_pose()
    R_op, p_op = T_obj_palm[:3, :3], T_obj_palm[:3, 3]
    R_wo = R_palm @ R_op.T
    p_wo = p_palm - R_wo @ p_op
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, R_wo.flatten())
    adr = m.jnt_qposadr[jnt]
    d.qpos[adr : adr + 3], d.qpos[adr + 3 : adr + 7] = p_wo, quat
    d.qvel[m.jnt_dofadr[jnt] : m.jnt_dofadr[jnt] + 6] = 0.0
    mujoco.mj_forward(m, d)

    bodies = _object_bodies(m, root)
    obj_geoms = np.flatnonzero(np.isin(m.geom_bodyid, bodies))
    hand_bodies = [b for b in range(m.nbody) if m.body(b).name.startswith(HAND_PREFIX)]
    hand_geoms = np.flatnonzero(np.isin(m.geom_bodyid, hand_bodies))
    floor_geoms = np.flatnonzero(m.geom_bodyid == 0)

    rng = np.random.default_rng(seed)
    sigma = rng.choice([-1.0, 1.0], size=7)
    omega = 2.0 * math.pi * rng.uniform(0.5, 1.0, size=7)
    arm_ids = [m.joint(j).id for j in ARM_JOINTS]
    lo, hi = m.jnt_range[arm_ids, 0] + _MARGIN, m.jnt_range[arm_ids, 1] - _MARGIN

    servo = JointPositionServo(scene)
    dt = m.opt.timestep
    m.body_gravcomp[bodies] = 1.0
    set_synergy(m, d, 1.0)
    touched_floor = False
    dof = m.jnt_dofadr[jnt]
    for _ in range(int(round(close_time / dt))):
        servo.command(HOME_QPOS)
        mujoco.mj_step(m, d)
        if fix_during_close:
            d.qpos[adr : adr + 3], d.qpos[adr + 3 : adr + 7] = p_wo, quat
            d.qvel[dof : dof + 6] = 0.0
        touched_floor |= _contacts(scene, obj_geoms, hand_geoms, floor_geoms)[1]
    m.body_gravcomp[bodies] = 0.0

    def obj_in_palm() -> np.ndarray:
        p, R = scene.palm_pose()
        return R.T @ (d.xpos[root] - p)

    mujoco.mj_forward(m, d)
    start = obj_in_palm()
    palm_prev, palm_travel = scene.palm_pose()[0], 0.0
    steps = int(round(duration / dt))
    for k in range(1, steps + 1):
        t = k * dt
        q_target = np.clip(HOME_QPOS + sigma * (arm_speed / omega) * (1.0 - np.cos(omega * t)), lo, hi)
        servo.command(q_target)
        mujoco.mj_step(m, d)
        touched_floor |= _contacts(scene, obj_geoms, hand_geoms, floor_geoms)[1]
        palm_now = d.site_xpos[scene.palm_site]
        palm_travel += float(np.linalg.norm(palm_now - palm_prev))
        palm_prev = palm_now.copy()
    mujoco.mj_forward(m, d)
    in_contact, _ = _contacts(scene, obj_geoms, hand_geoms, floor_geoms)
    slip = float(np.linalg.norm(obj_in_palm() - start))
    return HoldResult(
        held=in_contact and not touched_floor and slip < max_slip,
        in_contact=in_contact,
        touched_floor=touched_floor,
        slip=slip,
        finger_state=finger_state(m, d, HAND_PREFIX),
        palm_travel=palm_travel,
        warnings=scene.warnings(),
    )


def hold_trial(
    object_name: str,
    grasp_pose: Sequence[float] | np.ndarray,
    seed: int,
    duration: float = 2.0,
    arm_speed: float = 1.0,
) -> bool:
    """Hold trial with one of the five objects of :mod:`torchcatch.sim.objects`.

    Args:
        object_name: object name (``torchcatch.sim.objects.object_names()``).
        grasp_pose: palm pose in the object's measurement frame, (9,) or (4, 4).
        seed: seeds the arm motion.
        duration: length of the arm motion, s.
        arm_speed: peak joint speed, rad/s.

    Returns:
        Whether the object is held (see :class:`HoldResult` for the criteria).

    Raises:
        UnknownNameError: unknown object name.
    """
    from torchcatch.sim.objects import get_object

    spec = get_object(object_name)
    result = hold_trial_body(
        spec.body_xml(), spec.prefix + "main", grasp_pose, seed, duration=duration, arm_speed=arm_speed
    )
    return result.held
