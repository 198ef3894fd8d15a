"""Hold trials: does the closing hand keep an object while the arm shakes it?

A trial (issue 3, ``hold_success``): the object is placed at a grasp pose inside the open hand with
the arm at :data:`~torchcatch.sim.robot.HOME_QPOS`; gravity on the object is compensated while the
fingers close (``close_time``, the fingers need ~90 ms), then switched on; the arm then moves for
``duration`` seconds, every joint ``i`` following
``q_i(t) = q_home_i + sigma_i (v / w_i) (1 - cos(w_i t))`` with peak speed ``v = arm_speed`` rad/s,
random direction ``sigma_i = +-1`` and frequency ``w_i / 2 pi`` uniform in [0.5, 1] Hz (from ``seed``),
clipped into the conservative joint ranges. The object is held if, at the end, it still touches the
hand, never touched the floor, and has slipped less than ``max_slip`` in the palm frame since the
fingers closed. The slip is the displacement of one point of the object in the palm frame: by default
the origin of the object's frame, or any ``slip_point`` (a grasp point on the handle, say: far from the
hand, the origin of a long object moves a lot when the object merely turns a little about the grasp);
optionally the object's rotation in the palm frame is bounded too (``max_rotation``).

Before anything moves, the placement is checked: ``start_penetration`` is the deepest overlap of the
object with the robot (hand or arm) in the open hand. A real hand cannot start inside the object, so
a caller can reject such poses (``max_start_penetration``) without simulating them.

:class:`HoldRig` compiles the scene once and resets it between trials (compiling costs ~0.3 s, as
much as a short trial); :func:`hold_trial_body` and :func:`hold_trial` are one-trial conveniences.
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

__all__ = [
    "NOMINAL_GRASPS",
    "HoldResult",
    "HoldRig",
    "grasp_pose_to_matrix",
    "hold_success_rate",
    "hold_trial",
    "hold_trial_body",
    "nominal_grasp_pose",
    "power_grasp_pose",
]

# Conservative joint ranges for the shaking motion: the IIWA model's, 5 deg inside (as torchcatch.robot.limits).
_MARGIN = math.radians(5.0)

# The grasp each object is held with in ``hold_success`` (keyword arguments of power_grasp_pose).
# Bottles: the middle of the body, 2 mm off it. Box: palm 1.5 cm off
# the end face, fingers over one large face, thumb on the other, the mid-plane 5 mm towards the fingers.
NOMINAL_GRASPS: dict[str, dict[str, float]] = {
    "hammer": {"along": 0.5},
    "racket": {"along": 0.5},
    "bottle": {"along": 0.5, "gap": 0.002},
    "water_bottle": {"along": 0.5, "gap": 0.002},
    "box": {"along": 0.5, "gap": 0.015, "palm_offset": 0.005},
}


@dataclasses.dataclass(frozen=True)
class HoldResult:
    """Outcome of one hold trial.

    Attributes:
        held: the object is held at the end (contact, no floor contact, slip below the threshold and,
            with ``max_rotation``, rotation below that).
        in_contact: the object touches the hand at the end.
        touched_floor: the object touched the floor at some point.
        slip: displacement of the slip point (default the object frame's origin) in the palm frame from the
            end of closing to the end, m (``inf`` when the trial was not run because the start pose
            overlaps the robot).
        finger_state: finger state at the end (0 open, 1 closed).
        palm_travel: path length of the palm during the arm motion, m.
        warnings: MuJoCo warnings raised during the trial, by name.
        start_penetration: deepest overlap of the object with the robot in the open hand, m (0: none).
        simulated: False when the trial was skipped for a start overlap above ``max_start_penetration``.
        rotation: angle of the object's rotation in the palm frame over the same interval, rad (``inf``
            when not simulated).
    """

    held: bool
    in_contact: bool
    touched_floor: bool
    slip: float
    finger_state: float
    palm_travel: float
    warnings: dict[str, int]
    start_penetration: float = 0.0
    simulated: bool = True
    rotation: float = 0.0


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


def _rot(axis: int, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def power_grasp_pose(
    part: object,
    along: float = 0.5,
    around: float = 0.0,
    gap: float = 0.001,
    palm_offset: float = 0.02,
    flip: bool = False,
    roll: float = 0.0,
    tilt: float = 0.0,
) -> np.ndarray:
    """A power grasp of a graspable part, as ``T_obj_palm`` (4, 4).

    The nominal hand (``roll = tilt = 0``) has the part's axis across the palm (palm ``y``), the
    grasp centre (the axis point at ``along``) ``surface + gap`` in front of the palm surface and
    ``palm_offset`` towards the fingers from the palm centre. The palm normal points at the grasp centre
    from the outward direction ``out``:

    * ``cylinder``: ``out`` at angle ``around`` about the axis (0 = the object's frame direction most
      orthogonal to the axis, ``x`` for axes along ``z``); ``surface`` = the radius.
    * ``edge``: ``out`` bisects the two outward face normals (turned by ``around`` about the edge), so
      fingers and thumb wrap the two faces; ``surface`` = 0.
    * ``slab``: ``out`` is the first normal, that of the end face the palm lies against (turned by
      ``around``); the segment is the face's midline and ``radius`` the slab's half thickness, the
      second normal the thickness direction: fingers on one face, the thumb under the other;
      ``surface`` = 0, and ``palm_offset`` places the mid-plane along the fingers.

    The hand is then turned about the grasp centre, ``R = R_nominal Rx(roll) Rz(tilt)``: ``roll`` about
    the palm normal (the axis no longer square across the palm), ``tilt`` about the finger direction
    (one end of the axis closer to the palm). The grasp centre stays at palm coordinates
    ``(surface + gap, 0, palm_offset)``.

    Args:
        part: a ``torchcatch.sim.objects.GraspablePart`` (attributes ``kind``, ``start``, ``end``,
            ``radius``, ``normals``).
        along: where on the segment, 0 = ``start``, 1 = ``end``.
        around: angle about the axis, rad.
        gap: distance from the palm surface to the part's surface, m.
        palm_offset: shift of the grasp centre from the palm centre towards the fingers, m.
        flip: turn the hand by 180 deg about its normal (fingers on the other side).
        roll: rotation about the palm normal, rad.
        tilt: rotation about the finger direction, rad.

    Returns:
        (4, 4) ``T_obj_palm``: palm frame in the object frame.

    Raises:
        ConfigError: unknown part kind, ``along`` outside [0, 1], or malformed normals.
    """
    kind = getattr(part, "kind", None)
    if kind not in ("cylinder", "edge", "slab"):
        raise ConfigError(
            f"graspable part kind {kind!r} is not supported; valid kinds: 'cylinder', 'edge', 'slab'"
        )
    if not 0.0 <= along <= 1.0:
        raise ConfigError(f"'along' must lie in [0, 1] (0 = start, 1 = end of the part), got {along}")
    start, end = np.asarray(part.start, dtype=np.float64), np.asarray(part.end, dtype=np.float64)
    axis = _unit(end - start, "graspable part axis")
    point = start + along * (end - start)
    if kind == "cylinder":
        ref = np.eye(3)[int(np.argmin(np.abs(axis)))]
        n0 = _unit(ref - (ref @ axis) * axis, "reference normal")
        surface = float(part.radius)
    else:
        normals = np.asarray(part.normals, dtype=np.float64)
        if normals.shape != (2, 3):
            raise ConfigError(f"an {kind} part needs two face normals, got {normals.tolist()}")
        n0 = (
            _unit(normals[0] + normals[1], "edge bisector")
            if kind == "edge"
            else _unit(normals[0], "face normal")
        )
        surface = 0.0
    out = math.cos(around) * n0 + math.sin(around) * np.cross(axis, n0)
    x = -out
    y = -axis if flip else axis
    R = np.stack([x, y, np.cross(x, y)], axis=1) @ _rot(0, roll) @ _rot(2, tilt)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = point - R @ np.array([surface + gap, 0.0, palm_offset])
    return T


def nominal_grasp_pose(object_name: str) -> np.ndarray:
    """The grasp ``T_obj_palm`` (4, 4) that ``hold_success`` uses for a shipped object (:data:`NOMINAL_GRASPS`).

    Raises:
        UnknownNameError: unknown object name.
    """
    from torchcatch.sim.objects import get_object

    spec = get_object(object_name)
    return power_grasp_pose(spec.graspable_part, **NOMINAL_GRASPS.get(object_name, {}))


def _object_bodies(model: mujoco.MjModel, root_body: int) -> np.ndarray:
    return np.array([b for b in range(model.nbody) if model.body_rootid[b] == root_body])


def _free_joint_of(model: mujoco.MjModel, body: int, name: str) -> int:
    for j in range(model.body_jntadr[body], model.body_jntadr[body] + model.body_jntnum[body]):
        if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE:
            return j
    raise ConfigError(f"object body {name!r} needs a free joint to be placed in the hand")


def _check_positive(**values: float) -> None:
    for name, value in values.items():
        if not (math.isfinite(value) and value > 0.0):
            raise ConfigError(f"hold trial: '{name}' must be positive, got {value}")


class HoldRig:
    """A compiled scene (robot, hand, one object with a free joint) reused for many hold trials.

    Each :meth:`trial` resets the simulation (``mj_resetData``), so a trial's outcome depends only on
    its arguments: the same grasp pose and seed give the same :class:`HoldResult` as a fresh scene.

    Args:
        body_xml: MJCF ``<body>`` of the object with a free joint; its frame is the object frame that
            grasp poses refer to.
        body_name: name of that body in ``body_xml``.
        robot: robot name.
        hand: hand name.

    Raises:
        ConfigError: the body is missing or has no free joint.
        UnknownNameError: unknown robot or hand name.
    """

    def __init__(
        self, body_xml: str, body_name: str, robot: str = "iiwa", hand: str = "torchcatch_hand"
    ) -> None:
        self.scene: Scene = build_scene(robot=robot, hand=hand, bodies=[body_xml], arm_qpos=HOME_QPOS)
        m = self.scene.model
        try:
            self.root = m.body(body_name).id
        except KeyError:
            raise ConfigError(f"hold trial: body {body_name!r} is not in body_xml") from None
        jnt = _free_joint_of(m, self.root, body_name)
        self._qadr, self._dof = int(m.jnt_qposadr[jnt]), int(m.jnt_dofadr[jnt])
        self._bodies = _object_bodies(m, self.root)
        self._obj = np.isin(m.geom_bodyid, self._bodies)
        hand_bodies = [b for b in range(m.nbody) if m.body(b).name.startswith(HAND_PREFIX)]
        self._hand = np.isin(m.geom_bodyid, hand_bodies)
        self._floor = m.geom_bodyid == 0
        arm_ids = [m.joint(j).id for j in ARM_JOINTS]
        self._lo = m.jnt_range[arm_ids, 0] + _MARGIN
        self._hi = m.jnt_range[arm_ids, 1] - _MARGIN

    @classmethod
    def for_object(cls, object_name: str, robot: str = "iiwa", hand: str = "torchcatch_hand") -> HoldRig:
        """A rig with one of the shipped objects (:mod:`torchcatch.sim.objects`).

        Raises:
            UnknownNameError: unknown object name.
        """
        from torchcatch.sim.objects import get_object

        spec = get_object(object_name)
        return cls(spec.body_xml(), spec.prefix + "main", robot=robot, hand=hand)

    def _contacts(self) -> tuple[bool, bool]:
        d = self.scene.data
        g1, g2 = d.contact.geom1[: d.ncon], d.contact.geom2[: d.ncon]
        o1, o2 = self._obj[g1], self._obj[g2]
        hand = (o1 & self._hand[g2]) | (o2 & self._hand[g1])
        floor = (o1 & self._floor[g2]) | (o2 & self._floor[g1])
        return bool(hand.any()), bool(floor.any())

    def place(self, grasp_pose: Sequence[float] | np.ndarray) -> float:
        """Reset, put the arm at home with the hand open and the object at ``grasp_pose``.

        Args:
            grasp_pose: palm pose in the object frame, (9,) or (4, 4), see :func:`grasp_pose_to_matrix`.

        Returns:
            The start penetration: deepest overlap of the object with any robot geom, m (0 if none).
        """
        T_obj_palm = grasp_pose_to_matrix(grasp_pose)
        s = self.scene
        m, d = s.model, s.data
        mujoco.mj_resetData(m, d)
        m.body_gravcomp[self._bodies] = 0.0
        s.set_arm_qpos(HOME_QPOS)
        # T_world_obj = T_world_palm inv(T_obj_palm).
        p_palm, R_palm = s.palm_pose()
        R_wo = R_palm @ T_obj_palm[:3, :3].T
        p_wo = p_palm - R_wo @ T_obj_palm[:3, 3]
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, R_wo.flatten())
        a = self._qadr
        d.qpos[a : a + 3], d.qpos[a + 3 : a + 7] = p_wo, quat
        d.qvel[self._dof : self._dof + 6] = 0.0
        mujoco.mj_forward(m, d)
        self._pose = (p_wo.copy(), quat.copy())
        g1, g2 = d.contact.geom1[: d.ncon], d.contact.geom2[: d.ncon]
        robot = ~self._obj & ~self._floor
        mixed = (self._obj[g1] & robot[g2]) | (self._obj[g2] & robot[g1])
        if not mixed.any():
            return 0.0
        return max(0.0, -float(d.contact.dist[: d.ncon][mixed].min()))

    def trial(
        self,
        grasp_pose: Sequence[float] | np.ndarray,
        seed: int,
        duration: float = 2.0,
        arm_speed: float = 1.0,
        close_time: float = 0.2,
        max_slip: float = 0.05,
        fix_during_close: bool = True,
        max_start_penetration: float | None = None,
        slip_point: Sequence[float] | np.ndarray | None = None,
        max_rotation: float | None = None,
    ) -> HoldResult:
        """Run one hold trial (see the module docstring).

        Args:
            grasp_pose: palm pose in the object frame, (9,) or (4, 4), see :func:`grasp_pose_to_matrix`.
            seed: seeds the arm motion (directions and frequencies).
            duration: length of the arm motion, s.
            arm_speed: peak speed of every arm joint, rad/s.
            close_time: time given to the fingers to close, with the object's gravity compensated, s.
            max_slip: largest slip in the palm frame that still counts as held, m.
            fix_during_close: keep the object's free joint at the grasp pose while the fingers close (the
                grasp forms around a still object; otherwise the first finger to touch may push it away).
            max_start_penetration: when the object starts deeper than this inside the robot (m), the
                trial is not simulated and counts as not held; ``None`` runs every trial.
            slip_point: ``(3,)`` point in the object frame whose displacement in the palm frame is the
                slip, m; ``None``: the object frame's origin.
            max_rotation: when given, the object also has to turn less than this in the palm frame, rad.

        Returns:
            The :class:`HoldResult`.

        Raises:
            ConfigError: a non-positive time, speed or threshold.
            ShapeError, DataError: a malformed grasp pose or slip point.
        """
        _check_positive(duration=duration, arm_speed=arm_speed, close_time=close_time, max_slip=max_slip)
        if max_rotation is not None:
            _check_positive(max_rotation=max_rotation)
        point = np.zeros(3) if slip_point is None else np.asarray(slip_point, dtype=np.float64)
        if point.shape != (3,):
            raise ShapeError(
                f"hold trial: 'slip_point' must be a (3,) point in the object frame, got shape {point.shape}"
            )
        if not np.all(np.isfinite(point)):
            raise DataError(f"hold trial: 'slip_point' must be finite, got {point}")
        if max_start_penetration is not None and not (max_start_penetration >= 0.0):
            raise ConfigError(
                f"hold trial: 'max_start_penetration' must be >= 0 or None, got {max_start_penetration}"
            )
        penetration = self.place(grasp_pose)
        s = self.scene
        m, d = s.model, s.data
        if max_start_penetration is not None and penetration > max_start_penetration:
            return HoldResult(
                False, True, False, math.inf, 0.0, 0.0, {}, penetration, simulated=False, rotation=math.inf
            )
        p_wo, quat = self._pose
        a, dof = self._qadr, self._dof

        rng = np.random.default_rng(seed)
        sigma = rng.choice([-1.0, 1.0], size=7)
        omega = 2.0 * math.pi * rng.uniform(0.5, 1.0, size=7)
        servo = JointPositionServo(s)
        dt = m.opt.timestep
        m.body_gravcomp[self._bodies] = 1.0
        set_synergy(m, d, 1.0)
        touched_floor = False
        for _ in range(int(round(close_time / dt))):
            servo.command(HOME_QPOS)
            mujoco.mj_step(m, d)
            if fix_during_close:
                d.qpos[a : a + 3], d.qpos[a + 3 : a + 7] = p_wo, quat
                d.qvel[dof : dof + 6] = 0.0
            touched_floor |= self._contacts()[1]
        m.body_gravcomp[self._bodies] = 0.0

        def obj_in_palm() -> tuple[np.ndarray, np.ndarray]:
            # The slip point and the object's orientation in the palm frame.
            p, R = s.palm_pose()
            R_obj = d.xmat[self.root].reshape(3, 3)
            return R.T @ (d.xpos[self.root] + R_obj @ point - p), R.T @ R_obj

        mujoco.mj_forward(m, d)
        start, R_start = obj_in_palm()
        palm_prev, palm_travel = s.palm_pose()[0], 0.0
        for k in range(1, int(round(duration / dt)) + 1):
            t = k * dt
            q_target = np.clip(
                HOME_QPOS + sigma * (arm_speed / omega) * (1.0 - np.cos(omega * t)), self._lo, self._hi
            )
            servo.command(q_target)
            mujoco.mj_step(m, d)
            touched_floor |= self._contacts()[1]
            palm_now = d.site_xpos[s.palm_site]
            palm_travel += float(np.linalg.norm(palm_now - palm_prev))
            palm_prev = palm_now.copy()
        mujoco.mj_forward(m, d)
        in_contact, _ = self._contacts()
        end, R_end = obj_in_palm()
        slip = float(np.linalg.norm(end - start))
        rotation = math.acos(min(1.0, max(-1.0, (float(np.trace(R_end @ R_start.T)) - 1.0) / 2.0)))
        turned = max_rotation is not None and not rotation < max_rotation
        return HoldResult(
            held=in_contact and not touched_floor and slip < max_slip and not turned,
            in_contact=in_contact,
            touched_floor=touched_floor,
            slip=slip,
            finger_state=finger_state(m, d, HAND_PREFIX),
            palm_travel=palm_travel,
            warnings=s.warnings(),
            start_penetration=penetration,
            rotation=rotation,
        )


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
    """Run one hold trial with an object given as an MJCF body (a fresh :class:`HoldRig`).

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
        fix_during_close: see :meth:`HoldRig.trial`.
        robot: robot name.
        hand: hand name.

    Returns:
        The :class:`HoldResult`.

    Raises:
        ConfigError: a non-positive time/speed/threshold, or the body has no free joint.
        ShapeError, DataError: a malformed grasp pose.
        UnknownNameError: unknown robot, hand or body name.
    """
    _check_positive(duration=duration, arm_speed=arm_speed, close_time=close_time, max_slip=max_slip)
    grasp_pose_to_matrix(grasp_pose)  # reject a malformed pose before compiling the scene
    rig = HoldRig(body_xml, body_name, robot=robot, hand=hand)
    return rig.trial(grasp_pose, seed, duration, arm_speed, close_time, max_slip, fix_during_close)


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


def hold_success_rate(
    object_name: str,
    n_trials: int = 20,
    seed: int = 0,
    duration: float = 2.0,
    arm_speed: float = 1.0,
    grasp_pose: Sequence[float] | np.ndarray | None = None,
) -> tuple[float, list[HoldResult]]:
    """``hold_success`` of issue 3: the fraction of ``n_trials`` hold trials in which the object is held.

    Every trial places the object at the same grasp (default :func:`nominal_grasp_pose`) and shakes the
    arm with its own seed ``seed + k`` (directions and frequencies of the joint motion).

    Args:
        object_name: a shipped object.
        n_trials: number of trials (issue 3: 20).
        seed: seed of the first trial.
        duration: length of the arm motion, s (issue 3: 2 s).
        arm_speed: peak joint speed, rad/s (issue 3: 1 rad/s).
        grasp_pose: palm pose in the object frame, (9,) or (4, 4); default the object's nominal grasp.

    Returns:
        ``(fraction held, results)``.

    Raises:
        ConfigError: ``n_trials < 1``.
        UnknownNameError: unknown object name.
    """
    if isinstance(n_trials, bool) or not isinstance(n_trials, int) or n_trials < 1:
        raise ConfigError(f"hold_success_rate: 'n_trials' must be a positive integer, got {n_trials!r}")
    pose = nominal_grasp_pose(object_name) if grasp_pose is None else grasp_pose
    rig = HoldRig.for_object(object_name)
    results = [rig.trial(pose, seed + k, duration=duration, arm_speed=arm_speed) for k in range(n_trials)]
    return sum(r.held for r in results) / n_trials, results
