"""The online catching loop: measurement -> EKF -> forecast -> plan -> timed DS + CDS -> IK -> filter -> joints.

One :class:`Catcher` composes the real stages of DESIGN.md's data flow (paper Fig. 2, Sec. II and III-B):

1. :class:`Mocap` turns the true measurement-frame pose into mocap-like measurements at 240 Hz with the
   noise, dropout and visibility model of :class:`torchcatch.data.recording.RecordingConfig` (the same
   figures as the recorded training throws), seen only within 3.5 m of the robot base;
2. every measurement updates a :class:`~torchcatch.flight.PoseEKF` whose process model is the learned
   object dynamics (SVR, eq. 1-3), or a :class:`~torchcatch.flight.SlidingMassEKF` when they are a
   :class:`~torchcatch.flight.SlidingMassModel` (the water bottle: the water a state of the filter, the air
   from the learned model of the same shell), then the flight is forecast by integration to its end
   (:func:`~torchcatch.flight.forecast`, cut where it reaches the floor), and the
   :class:`~torchcatch.catching.CatchPlanner` picks the best catching pose eta* and time t* (eq. 5-12),
   until the predicted time to contact falls below 0.09 s (:func:`~torchcatch.catching.should_replan`);
3. every 2 ms control tick moves a desired palm pose with the timed SEDS position and orientation DS
   (``x_dot = nu f(x - x*)``, the boost nu from :class:`~torchcatch.ds.TimingController` so the hand
   arrives at t*), sets the fingers with CDS (Algorithm 1: the finger state inferred from the hand's
   distance to the target), solves one damped-least-squares IK step (:meth:`ArmKinematics.dls_step`,
   :meth:`~torchcatch.robot.DLSIK.dls_step` in numpy), filters the joints with the
   :class:`~torchcatch.robot.CriticallyDampedFilter` and clips the joint targets to the joint velocity
   limits (:func:`~torchcatch.sim.robot.clip_joint_targets`). The tick runs in numpy (frozen GMRs,
   MuJoCo kinematics): torch's per-call overhead on 3- and 7-vectors cost ~2.5 ms per tick.

``forecast_source: truth`` (:class:`CatcherConfig`) is a DIAGNOSTIC: stage 2's EKF and forecast are
replaced by the true free flight (:meth:`Catcher.set_true_flight`), so that failures of the control
stages can be told from forecast errors. ``true_state`` keeps the learned dynamics and forecasts them
from the true state instead of the EKF's, telling the estimate's errors from the model's. Neither is
ever the system's result.

The loop is plain tensors and numpy arrays in, joint targets and a finger state out, so it can drive
any simulator or robot at 500 Hz; :func:`run_throw` drives :class:`~torchcatch.sim.catching_env.CatchingEnv`
and classifies the outcome (:class:`ThrowResult`). Per-stage wall-clock times are kept
(:attr:`Catcher.timings`): ``plan_ms`` (one measurement: EKF update, forecast and planner) and
``tick_ms`` (one control tick, :meth:`Catcher.control`: DS and boost update, CDS, IK, filter, clip;
not the measurement path, which ``plan_ms`` times, nor the simulator's step).

Frames and conventions. Everything is in the robot base frame (the env's world frame). The position DS
sees the desired palm position relative to the planned one, ``x = p - p*`` in base axes
(``position_frame="base"``) or in the target's axes ``R*^T (p - p*)`` (``"target"``); the orientation DS
sees the scaled axis-angle ``xi_o = log(R*^T R)`` (paper Sec. III-B); both have their attractor at 0.
The finger state of CDS is measured from the closed hand, ``xi_f = 1 - s`` with ``s`` the synergy
(0 open, 1 closed), so its attractor is 0 as Algorithm 1 assumes.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from typing import Any, Literal, NamedTuple

import mujoco
import numpy as np
import torch

from torchcatch.catching import _slices_numba as _slices
from torchcatch.catching.planner import CatchPlanner, PlanResult, as_float64
from torchcatch.catching.replanning import ReplanConfig, should_replan
from torchcatch.data.recording import RecordingConfig
from torchcatch.ds import CDS, TimingController, _gmr_numba
from torchcatch.exceptions import ConfigError, DataError, ShapeError
from torchcatch.flight import EKFConfig, PoseEKF, SlidingMassEKF, SlidingMassModel, SlidingMassNoise
from torchcatch.flight.dynamics import GRAVITY
from torchcatch.flight.forecast import Forecast, forecast_numpy, step_multiple
from torchcatch.geometry import (
    axis_angle_to_matrix,
    matrix_to_axis_angle,
    pose9_from_pR,
    quat_to_matrix,
)
from torchcatch.robot import DLSIK, IIWA_HOME, CriticallyDampedFilter, IKConfig, JointLimits, RobotChain

__all__ = [
    "FAILURE_CLASSES",
    "FORECAST_SOURCES",
    "PALM_VELOCITIES",
    "APPROACHES",
    "CONTACT_DIRECTIONS",
    "MotionConfig",
    "CatcherConfig",
    "ClassifyConfig",
    "Mocap",
    "Target",
    "TickOutput",
    "Catcher",
    "ThrowResult",
    "classify",
    "contact_direction",
    "first_touch",
    "point_velocity",
    "run_throw",
]

# Outcome classes of one throw (issue 9, item 3); "unreachable" throws are excluded from success rates.
FAILURE_CLASSES = ("unreachable", "late", "bounced", "limits", "other")

# Where the online loop's flight forecast comes from (CatcherConfig.forecast_source); all but "model" are diagnostics.
FORECAST_SOURCES = ("model", "truth", "true_state")

# Which way a thrown object met the hand (contact_direction), by its velocity in the palm frame.
CONTACT_DIRECTIONS = ("toward_tips", "toward_wrist", "across", "head_on")

# Which part of the hand a thrown object touched first (first_touch): one of CatchingEnv's HAND_PARTS, or several.
FIRST_TOUCHES = ("palm", "finger", "thumb", "several")

# Which velocity the palm constraint opposes (CatcherConfig.palm_velocity).
PALM_VELOCITIES = ("object", "grasp_point")

# How the arm is driven to the target (MotionConfig.approach): the paper's timed DS, or straight in joint space.
APPROACHES = ("ds", "joint")

DS = Callable[[torch.Tensor], torch.Tensor]

# joint_reach.samples: damping of the velocity-scaled Jacobian's pseudo-inverse (m^2), and how many samples per
# DLS check are scored against the reach mixture (nearest first by the linearized joint time)
_PROXY_DAMPING = 1e-3
_SAMPLE_SHORTLIST = 8


def _check_keys(cfg: Any, positive: Sequence[str], counts: Sequence[str]) -> None:
    """Raise :class:`ConfigError` naming the key unless each ``positive`` field is a finite number > 0
    and each ``counts`` field an int >= 1."""
    for name in positive:
        value = getattr(cfg, name)
        if not (math.isfinite(value) and value > 0):
            raise ConfigError(f"key '{name}': expected a positive number, got {value!r}")
    for name in counts:
        if getattr(cfg, name) < 1:
            raise ConfigError(f"key '{name}': expected an int >= 1, got {getattr(cfg, name)!r}")


@dataclasses.dataclass
class MotionConfig:
    """How the planned pose is turned into joint targets.

    Attributes:
        position_frame: coordinates of the position DS: ``"base"`` (``p - p*`` in base axes) or
            ``"target"`` (``R*^T (p - p*)``), as the position DS was trained.
        reach_radius: the timing controller counts the hand as arrived within this distance, m.
        orientation_radius: the same for the orientation DS, rad.
        timing_gain: proportional gain of the boost update (dimensionless, 1 = Newton step).
        boost_max: largest boost of both DS.
        timing_period: ticks between boost updates; the update integrates the DS forward, so it runs
            at 500 / timing_period Hz and the ticks in between reuse the boost.
        arrival_lead: the DS aim to arrive this long before t* (s): the joint filter (``2 / filter_omega``
            behind a ramp) and, without ``servo_lead``, the robot's position servo lag behind the commanded
            pose.
        close_lead: if set, the fingers are commanded closed from ``t* - close_lead`` on (s), whatever
            CDS infers; None leaves the fingers to CDS alone (the paper).
        preshape: with ``close_lead`` set, the finger command is at most this (0 open .. 1 closed)
            before ``t* - close_lead``: the hand waits half open for the object instead of closing as
            soon as the desired palm pose nears the target (the DS arrives ``arrival_lead`` early, and
            fingers closed before the contact knock the object away). None: no cap.
        max_speed: the desired palm moves at most this fast (m/s); None: as fast as the boosted DS asks.
            The timing controller's boost can ask for 10 m/s; the arm cannot follow, the IK state runs
            ahead of the real arm, and the arm chases targets at its joint-velocity limits, sometimes
            the long way round.
        max_angular_speed: the same for the desired palm rotation (rad/s).
        ik_iters: DLS updates per tick.
        ik: IK options (damping, orientation weight, ...).
        filter_omega: natural frequency of the critically damped joint filter, rad/s.
        servo_lead: the joint targets sent to the robot lead the filtered command by this many seconds
            of its velocity, ``q_cmd + servo_lead * q_cmd_dot`` (within the joint limits): velocity
            feed-forward through a position servo. For robosuite's ``kp (q* - q) - kd q_dot`` it is
            ``kd / kp = 2 damping_ratio / sqrt(kp)`` (0.0365 s at kp 3000), and the servo then follows a
            ramp of the command without lag. 0: the command as filtered (the servo lags a ramp by that
            time).
        approach: ``"ds"`` (the paper): the timed SEDS position and orientation DS move the desired palm
            and the IK follows it a DLS step per tick. ``"joint"``: the IK state goes straight in joint
            space to the target's DLS solution (``joint_iters`` updates from where it is, again when the
            target changes), all joints synchronized at ``joint_speed_fraction`` of their velocity limits,
            the path the joint-reach check times; the desired palm is its forward kinematics.
        joint_iters: DLS updates of the ``"joint"`` approach's solution.
        joint_speed_fraction: fraction of the velocity limits the ``"joint"`` approach moves at.
    """

    position_frame: Literal["base", "target"] = "base"
    reach_radius: float = 0.005
    orientation_radius: float = 0.02
    timing_gain: float = 1.0
    boost_max: float = 50.0
    timing_period: int = 5
    arrival_lead: float = 0.05
    close_lead: float | None = None
    preshape: float | None = None
    max_speed: float | None = 1.5
    max_angular_speed: float | None = 4.0
    ik_iters: int = 1
    ik: IKConfig = dataclasses.field(default_factory=IKConfig)
    filter_omega: float = 60.0
    servo_lead: float = 0.0
    approach: Literal["ds", "joint"] = "ds"
    joint_iters: int = 40
    joint_speed_fraction: float = 0.9

    def __post_init__(self) -> None:
        if self.approach not in APPROACHES:
            raise ConfigError(
                f"key 'approach': unknown choice {self.approach!r}; valid choices: "
                + ", ".join(map(repr, APPROACHES))
            )
        if not 0.0 < self.joint_speed_fraction <= 1.0:
            raise ConfigError(
                f"key 'joint_speed_fraction': expected a fraction in (0, 1], got {self.joint_speed_fraction!r}"
            )
        if self.position_frame not in ("base", "target"):
            raise ConfigError(
                f"key 'position_frame': unknown choice {self.position_frame!r}; valid choices: 'base', 'target'"
            )
        _check_keys(
            self, ("reach_radius", "orientation_radius", "timing_gain", "boost_max", "filter_omega"),
            ("timing_period", "ik_iters", "joint_iters"),
        )  # fmt: skip
        for name in ("arrival_lead", "servo_lead"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"key '{name}': expected a time >= 0 (s), got {value!r}")
        if self.close_lead is not None and not (math.isfinite(self.close_lead) and self.close_lead >= 0):
            raise ConfigError(f"key 'close_lead': expected null or a time >= 0 (s), got {self.close_lead!r}")
        for name in ("max_speed", "max_angular_speed"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ConfigError(f"key '{name}': expected null or a positive speed, got {value!r}")
        if self.preshape is not None and not (0.0 <= self.preshape <= 1.0):
            raise ConfigError(
                f"key 'preshape': expected null or a finger state in [0, 1], got {self.preshape!r}"
            )


@dataclasses.dataclass
class JointReachConfig:
    """The joint-space check of a plan: can the arm get from where it is to the pose in time?

    Attributes:
        iters: DLS updates from the commanded joints toward the pose.
        pos_tol: they must end this close to the pose's position (m) ...
        rot_tol: ... and orientation (rad).
        speed_fraction: no joint may need more than this fraction of the time left at its velocity
            limit (the joints accelerate, the servo lags, and the IK path is not straight in joint space).
        candidates: feasible slices tried, the planner's choice first, then by likelihood.
        first_target_excess: without a target yet, when no candidate is in time, the one whose joint time
            exceeds its budget least becomes the target if that excess is at most this (s); None: none.
        samples: without a target yet, when none of the planner's slices is in time, grasps drawn from
            the graspable space (:meth:`~torchcatch.catching.planner.CatchPlanner.grasp_samples`, this
            many draws) are moved to the forecast slices and the feasible ones the arm is nearest to in
            joint time are checked as above; 0: off. The ascent's optimum is one grasp per slice, and
            the arm may get in time to another grasp of the same object.
        sample_slices: the slices the samples are moved to, evenly spaced among those with time left.
        sample_checks: the samples checked (DLS) at most, nearest first by a linearized joint time.
        null_gain: the null-space pull to the rest posture in these updates (None: the IK's,
            ``motion.ik.null_gain``). The arm's own IK (one update a tick, hundreds before t*) ends where the
            pull vanishes; a check of ``iters`` updates only gets there if the pull is strong enough: with
            0.1 it takes ~40 (0.9^40 = 0.015 of the rest offset left), with 0.3 ~15 (0.005).
        target_slack: with a target the arm is itself late for by this check (it was taken up to
            ``first_target_excess`` late, or the arm fell behind), a new plan or a ``follow_object``
            correction is taken if it is no later than the target plus this slack (s), instead of only if
            in time (which the target itself is not: the arm then stays on the first, least informed plan).
            None: only ones in time.
    """

    iters: int = 40
    pos_tol: float = 0.01
    rot_tol: float = 0.1
    speed_fraction: float = 1.0
    candidates: int = 8
    first_target_excess: float | None = None
    samples: int = 0
    sample_slices: int = 8
    sample_checks: int = 8
    null_gain: float | None = None
    target_slack: float | None = None

    def __post_init__(self) -> None:
        _check_keys(
            self,
            ("pos_tol", "rot_tol", "speed_fraction"),
            ("iters", "candidates", "sample_slices", "sample_checks"),
        )
        if isinstance(self.samples, bool) or not isinstance(self.samples, int) or self.samples < 0:
            raise ConfigError(f"key 'samples': expected an int >= 0 (0: off), got {self.samples!r}")
        x = self.first_target_excess
        if x is not None and not (math.isfinite(x) and x >= 0):
            raise ConfigError(f"key 'first_target_excess': expected null or a time >= 0 (s), got {x!r}")
        g = self.null_gain
        if g is not None and (isinstance(g, bool) or not isinstance(g, (int, float)) or not 0 <= g <= 1):
            raise ConfigError(f"key 'null_gain': expected null or a number in [0, 1], got {g!r}")
        x = self.target_slack
        if x is not None and (isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x)):
            raise ConfigError(f"key 'target_slack': expected null or a time (s), got {x!r}")


@dataclasses.dataclass
class CatcherConfig:
    """Options of the online loop.

    Attributes:
        measurement: the mocap model (rate, noise, dropouts, visibility range, robot base).
        ekf: EKF noise levels.
        ekf_init_frames: measurements used to start the EKF (least-squares velocity).
        forecast_dt: spacing of the planner's slices, s.
        forecast_step: RK4 step of the forecast, s, a whole multiple of ``forecast_dt`` (the slices between
            steps interpolated, :func:`~torchcatch.flight.forecast`); None: ``forecast_dt``. 20 ms (the
            default) costs ~0.6 of 10 ms steps and moves a 0.6-s forecast by < 0.1 mm.
        forecast_kernel_dtype: ``"float32"``: the forecast's RBF loops in float32 (~1.5x faster forecasts;
            :func:`~torchcatch.flight.forecast`'s ``kernel_dtype``), ``"float64"``: all float64.
        sliding_mass_step: RK4 step of a :class:`~torchcatch.flight.SlidingMassModel`'s forecast (the water
            bottle's, when the dynamics are one), s, a whole multiple of ``forecast_dt``: its soft joint limits
            are stiff (RK4 at 30 ms diverges past them).
        sliding_mass_noise: the sliding mass's noise and prior in its :class:`~torchcatch.flight.SlidingMassEKF`.
        forecast_horizon: the forecast runs at most this long past the measurement, s, then is cut where
            the object reaches ``floor_z`` (the end of the flight).
        horizon_margin: with a number (s), the forecast stops this long after the estimated state, flown
            ballistically, has left the ``max_slice_distance`` sphere or reached ``floor_z``: slices past
            that cannot be planned on, and the forecast is most of the planning time. None: always the
            full ``forecast_horizon``.
        floor_z: height where a forecast flight ends, m.
        max_slice_distance: slices farther than this from the robot base are not planned on (no hand
            pose of the arm gets there), m.
        min_catch_height: slices lower than this (measurement frame z, m) are not planned on, and a
            plan whose palm lies lower is not followed: a palm there puts the fingers or the wrist on
            the floor (the robot stands on it). None: no cut.
        reach_center: (3,) centre of the arm's kinematic reach in the base frame, m: the IIWA's shoulder
            (joints 1-3 meet 0.34 m above the base).
        max_palm_reach: a plan whose palm position lies farther than this from ``reach_center`` is not
            followed (m); the straight arm puts the palm 0.985-1.0 m from the shoulder, so a plan beyond
            it only drives the arm into its stretched singularity. None switches the check off.
        palm_speed: once the arm has a target, a slice is planned on only if the palm can get there in
            time at this mean speed (m/s): its time must be at least
            ``stop_before_contact + |p_slice - p_arm| / palm_speed`` ahead (``p_arm``: the commanded
            joints' palm), so a late replan cannot switch to a target the arm has no time to reach. The first plan prefers such slices and
            falls back to every slice in range. None keeps only the ``stop_before_contact`` cut.
        replan: when replanning stops (0.09 s before the predicted contact).
        joint_reach: a feasible plan becomes the arm's target only if the arm can get to it in time
            from its current joints (:class:`JointReachConfig`); else the next most likely feasible
            slice is tried. None: the planner's choice is followed (the paper).
        follow_object: when a measurement's plan does not replace the target (nothing feasible the arm
            can get to in time), the target is moved with the object: the same pose relative to the
            object, at the object's pose the new forecast gives for t*, if that pose is feasible
            (:meth:`~torchcatch.catching.CatchPlanner.pose_feasible`) and the arm gets there in time
            (``joint_reach``). Without it an early target whose forecast was off is kept until the freeze.
        follow_late: how late (s) a ``follow_object`` correction may be by the joint-time check and still
            be taken: the arm then gets only part of the way by t*, which still moves the palm toward the
            object's newest forecast instead of leaving it on a stale one. 0: only corrections in time.
            The IK must still converge to the corrected pose (``joint_reach``'s tolerances).
        follow_palm_d: the palm cone (eq. 12's cosine d) a ``follow_object`` correction must meet, in
            place of the planner's ``palm_d`` (None: the planner's). The other rules stay. A correction
            keeps the grasp the arm is already heading to; once the forecast has turned the object by
            tens of degrees, that grasp's palm leaves the planner's cone, and the target stays on the
            stale forecast. 0: the palm at most square to the incoming direction.
        restart_search: while the arm has no target, a plan that gives it none is made again from another
            start: the ascent of every slice from the product component nearest one of the reach components'
            means (the next one each time, nearest the ready palm first). A plan with no feasible slice is
            replaced by the restarted one if that has one; a feasible plan with no slice the arm gets to in
            time (``joint_reach``), if that has one. The ascent is local: from the arm's palm it can climb to
            an infeasible maximum on every slice of a throw whose flight passes through the catchable space
            (:meth:`Catcher.catchable` starts from every mean at once), or to poses of one grasp mode that
            are all too far for the joints. At most two more plans a measurement, none once there is a target.
        palm_velocity: the velocity the palm must oppose (eq. 12) on every slice the loop plans on or
            checks. ``"object"``: the object frame's linear velocity (the paper). ``"grasp_point"``: the
            velocity ``v + omega x R r_g`` of the object's point at the graspable space's mean palm
            position ``r_g`` (:attr:`~torchcatch.catching.CatchPlanner.grasp_point`), where the palm meets
            it: a handle held 0.1-0.3 m from the frame of a spinning object sweeps sideways at up to
            3 m/s, and a palm turned against ``v`` alone meets it edge-on.
        motion: DS, IK and filter options.
        control_dt: control period, s (500 Hz).
        limits: joint position and velocity limits of the IK, the filter and the clipping.
        forecast_source: where the flight forecast comes from. ``"model"`` (default, the system):
            EKF on the mocap measurements and the learned dynamics. ``"truth"``: a DIAGNOSTIC ablation,
            the true future of the free flight (:meth:`Catcher.set_true_flight`, from the simulator's
            physics) sampled at ``forecast_dt`` from each measurement on, so control failures can be told
            from forecast failures; the measurements still decide when the planner runs (rate, dropouts,
            visibility), the EKF is not run. ``"true_state"``: a DIAGNOSTIC too, the learned dynamics
            forecast from the true state of the free flight at each measurement (interpolated on its
            grid) instead of the EKF's estimate, which keeps running: the gap to ``"model"`` is the state
            estimate's, the gap to ``"truth"`` the dynamics model's. Never the result.
    """

    measurement: RecordingConfig = dataclasses.field(default_factory=RecordingConfig)
    ekf: EKFConfig = dataclasses.field(default_factory=EKFConfig)
    ekf_init_frames: int = 3
    forecast_dt: float = 0.01
    forecast_step: float | None = 0.02
    forecast_kernel_dtype: Literal["float64", "float32"] = "float32"
    sliding_mass_step: float = 0.01
    sliding_mass_noise: SlidingMassNoise = dataclasses.field(default_factory=SlidingMassNoise)
    forecast_horizon: float = 1.0
    horizon_margin: float | None = 0.1
    floor_z: float = 0.05
    max_slice_distance: float = 1.5
    min_catch_height: float | None = 0.25
    reach_center: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.34])
    max_palm_reach: float | None = 0.97
    palm_speed: float | None = 1.5
    replan: ReplanConfig = dataclasses.field(default_factory=ReplanConfig)
    joint_reach: JointReachConfig | None = dataclasses.field(default_factory=JointReachConfig)
    follow_object: bool = False
    follow_late: float = 0.0
    follow_palm_d: float | None = None
    restart_search: bool = False
    palm_velocity: Literal["object", "grasp_point"] = "object"
    motion: MotionConfig = dataclasses.field(default_factory=MotionConfig)
    control_dt: float = 0.002
    limits: JointLimits = dataclasses.field(default_factory=JointLimits)
    forecast_source: Literal["model", "truth", "true_state"] = "model"

    def __post_init__(self) -> None:
        if self.forecast_source not in FORECAST_SOURCES:
            raise ConfigError(
                f"key 'forecast_source': unknown choice {self.forecast_source!r}; valid choices: "
                + ", ".join(repr(c) for c in FORECAST_SOURCES)
            )
        if self.palm_velocity not in PALM_VELOCITIES:
            raise ConfigError(
                f"key 'palm_velocity': unknown choice {self.palm_velocity!r}; valid choices: "
                + ", ".join(repr(c) for c in PALM_VELOCITIES)
            )
        if self.ekf_init_frames < 1:
            raise ConfigError(f"key 'ekf_init_frames': expected an int >= 1, got {self.ekf_init_frames!r}")
        if not (self.follow_late >= 0):  # inf allowed: any correction the IK converges to
            raise ConfigError(f"key 'follow_late': expected a time >= 0 (s), got {self.follow_late!r}")
        if self.follow_palm_d is not None and not (-1.0 <= self.follow_palm_d <= 1.0):
            raise ConfigError(
                f"key 'follow_palm_d': expected null or a cosine in [-1, 1], got {self.follow_palm_d!r}"
            )
        for name in ("forecast_dt", "forecast_horizon", "max_slice_distance", "control_dt"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"key '{name}': expected a positive number, got {value!r}")
        if self.forecast_kernel_dtype not in ("float64", "float32"):
            raise ConfigError(
                f"key 'forecast_kernel_dtype': unknown choice {self.forecast_kernel_dtype!r}; "
                "valid choices: 'float64', 'float32'"
            )
        if step_multiple(self.sliding_mass_step, self.forecast_dt) == 0:
            raise ConfigError(
                f"key 'sliding_mass_step': expected a whole multiple of forecast_dt ({self.forecast_dt!r} s), "
                f"got {self.sliding_mass_step!r}"
            )
        if self.forecast_step is not None and step_multiple(self.forecast_step, self.forecast_dt) == 0:
            raise ConfigError(
                f"key 'forecast_step': expected null or a whole multiple of forecast_dt "
                f"({self.forecast_dt!r} s), got {self.forecast_step!r}"
            )
        if self.horizon_margin is not None and not (
            math.isfinite(self.horizon_margin) and self.horizon_margin >= 0
        ):
            raise ConfigError(
                f"key 'horizon_margin': expected null or a number of seconds >= 0, got {self.horizon_margin!r}"
            )
        if len(self.reach_center) != 3 or not all(math.isfinite(float(v)) for v in self.reach_center):
            raise ConfigError(f"key 'reach_center': expected 3 finite numbers (m), got {self.reach_center!r}")
        if self.min_catch_height is not None and not math.isfinite(self.min_catch_height):
            raise ConfigError(
                f"key 'min_catch_height': expected null or a height (m), got {self.min_catch_height!r}"
            )
        if self.palm_speed is not None and not (math.isfinite(self.palm_speed) and self.palm_speed > 0):
            raise ConfigError(
                f"key 'palm_speed': expected null or a positive speed (m/s), got {self.palm_speed!r}"
            )
        if self.max_palm_reach is not None and not (
            math.isfinite(self.max_palm_reach) and self.max_palm_reach > 0
        ):
            raise ConfigError(
                f"key 'max_palm_reach': expected null or a positive distance (m), got {self.max_palm_reach!r}"
            )


def plannable_slices(pos: torch.Tensor, cfg: CatcherConfig) -> torch.Tensor:
    """``(T,)`` which slices of a flight at positions ``pos (T, 3)`` the loop plans on.

    Those before the flight first reaches ``floor_z`` (where it ends), within ``max_slice_distance`` of
    the base (farther, no hand pose of the arm gets there) and not below ``min_catch_height``.
    """
    return torch.from_numpy(_plannable(pos.detach().cpu().numpy(), cfg))


def _plannable(pos: np.ndarray, cfg: CatcherConfig) -> np.ndarray:
    """:func:`plannable_slices` on a NumPy ``(T, 3)`` array (:func:`~torchcatch.catching._slices_numba.near_slices`,
    the kernel the online loop's own slice choice starts from)."""
    idx = np.empty(len(pos), dtype=np.int64)
    n = _slices.near_slices(
        np.asarray(pos, dtype=np.float64), cfg.floor_z, cfg.max_slice_distance**2,
        -np.inf if cfg.min_catch_height is None else cfg.min_catch_height, idx,
    )  # fmt: skip
    ok = np.zeros(len(pos), dtype=bool)
    ok[idx[:n]] = True
    return ok


# follow_object skips corrections smaller than 1 mm and 0.01 rad (trace(D) = 1 + 2 cos(angle))
_FOLLOW_MIN_SHIFT = 1e-3
_FOLLOW_MIN_TRACE = 1.0 + 2.0 * math.cos(0.01)


def _quat_matrices(q: np.ndarray) -> np.ndarray:
    """``(T, 3, 3)`` rotation matrices of the quaternions ``q (T, 4)`` (w, x, y, z), as
    :func:`~torchcatch.geometry.quat_to_matrix` (a non-unit ``q`` gives the matrix of ``q / |q|``); compiled
    (:func:`torchcatch.catching._slices_numba.quat_matrices`: its NumPy version's array ops took ~40 us)."""
    q = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    out = np.empty((q.shape[0], 3, 3))
    _slices.quat_matrices(q, np.arange(q.shape[0]), q.shape[0], out)
    return out


def point_velocity(
    v: np.ndarray, q: np.ndarray, q_dot: np.ndarray, R: np.ndarray, r: np.ndarray
) -> np.ndarray:
    """``(T, 3)`` velocity ``v + omega x R r`` of the object point ``r (3,)`` (object frame, m).

    Args:
        v: (T, 3) linear velocity of the object frame's origin (m/s).
        q: (T, 4) orientation quaternions (w, x, y, z); q_dot: (T, 4) their rates (1/s).
        R: (T, 3, 3) the rotations of ``q``.
        r: (3,) the point in the object frame.

    ``omega = 2 vec(q_dot (x) q*) / |q|^2`` is the world-frame angular velocity, as
    :func:`~torchcatch.geometry.quat_rate_to_angular_velocity` (exact for non-unit ``q`` too).
    """
    w, x, y, z = q.T
    a, b, c, d = q_dot.T
    k = 2.0 / np.einsum("ij,ij->i", q, q)
    ox, oy, oz = (
        (-a * x + b * w - c * z + d * y) * k,
        (-a * y + b * z + c * w - d * x) * k,
        (-a * z - b * y + c * x + d * w) * k,
    )
    ux, uy, uz = (R @ r).T
    out = np.array(v, dtype=np.float64)  # omega x u written out: np.cross costs ~0.1 ms on 40 rows
    out[:, 0] += oy * uz - oz * uy
    out[:, 1] += oz * ux - ox * uz
    out[:, 2] += ox * uy - oy * ux
    return out


def plan_true_flight(
    planner: CatchPlanner, cfg: CatcherConfig, flight: Any, hand_eta: torch.Tensor, start: float = 0.0
) -> PlanResult | None:
    """The planner run once on a true flight, on the slices the loop would plan on.

    The flight (a :class:`~torchcatch.sim.throws.Flight`) is taken every ``cfg.forecast_dt`` from time
    ``start`` on and cut to :func:`plannable_slices`.

    Args:
        planner: the catch planner.
        cfg: the loop's options (slice spacing and range).
        flight: the true flight, on a uniform time grid from 0.
        hand_eta: (9,) the hand pose the ascent starts from.
        start: the first slice time (s).

    Returns:
        The :class:`PlanResult`, or None when no slice is in range.
    """
    slices = true_flight_slices(cfg, flight, start, planner.grasp_point)
    return None if slices is None else planner.plan(*slices, hand_eta)


def true_flight_slices(
    cfg: CatcherConfig, flight: Any, start: float = 0.0, grasp_point: np.ndarray | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor] | None:
    """The planner's inputs ``(t (T,), p (T, 3), R (T, 3, 3), v (T, 3))`` from a true flight, for
    :func:`plan_true_flight`: every ``cfg.forecast_dt`` from ``start`` on, cut to :func:`plannable_slices`;
    None when no slice is in range. ``v`` is the velocity of ``cfg.palm_velocity``: with
    ``"grasp_point"``, that of the object point ``grasp_point (3,)`` (object frame; required then)."""
    if cfg.palm_velocity == "grasp_point" and grasp_point is None:
        raise ConfigError("palm_velocity 'grasp_point' needs the grasp_point (CatchPlanner.grasp_point)")
    t = np.asarray(flight.t, dtype=np.float64)
    step = float(t[1] - t[0]) if t.shape[0] > 1 else cfg.forecast_dt
    idx = np.arange(0, t.shape[0], max(1, int(round(cfg.forecast_dt / step))))
    idx = idx[t[idx] >= start - 1e-9]
    pos = torch.from_numpy(np.asarray(flight.pos, dtype=np.float64)[idx])
    keep = plannable_slices(pos, cfg).numpy()
    idx = idx[keep]
    if idx.size == 0:
        return None
    quat = np.asarray(flight.quat, dtype=np.float64)[idx]
    R = quat_to_matrix(torch.from_numpy(quat))
    v = np.asarray(flight.vel, dtype=np.float64)[idx]
    if cfg.palm_velocity == "grasp_point":
        v = point_velocity(
            v, quat, np.asarray(flight.quat_dot, dtype=np.float64)[idx], R.numpy(), grasp_point
        )
    return torch.from_numpy(t[idx]), pos[torch.from_numpy(keep)], R, torch.from_numpy(v)


def _quat_mul_rotvec(q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """``q (x) exp(r / 2)`` for one quaternion ``q (4,)`` and rotation vector ``r (3,)``, in numpy.

    The same as ``quat_mul(q, axis_angle_to_quat(r))`` of :mod:`torchcatch.geometry` (a test checks it),
    without torch's per-call overhead on 4-vectors.
    """
    angle = float(np.linalg.norm(r))
    half = 0.5 * angle
    s = 0.5 - angle * angle / 48.0 if angle < 1e-6 else math.sin(half) / angle  # sin(a/2)/a near 0
    w2, v2 = math.cos(half), s * r
    w1, v1 = q[0], q[1:]
    return np.concatenate([[w1 * w2 - v1 @ v2], w1 * v2 + w2 * v1 + np.cross(v1, v2)])


class Mocap:
    """Online mocap-like measurements with the noise model of :class:`~torchcatch.data.recording.RecordingConfig`.

    Frames are due on the grid ``k / rate_hz``; a frame is taken at the first call at or after its
    time, with that call's time stamp (the control loop's clock). Each frame is

    * unseen when the measurement frame is farther than ``visibility_range_m`` from ``robot_base``;
    * dropped while a dropout lasts: at each frame a dropout starts with probability ``dropout_prob``
      and lasts 1 to ``dropout_max_frames`` frames;
    * else ``p + N(0, position_noise_m^2 I)`` and ``q (x) exp(N(0, orientation_noise^2 I))`` (noise in
      the object frame), as :func:`torchcatch.data.recording.record`.

    Args:
        cfg: the measurement model.
        rng: random generator of noise and dropouts.
    """

    def __init__(self, cfg: RecordingConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng
        self.period = 1.0 / cfg.rate_hz
        self.reset()

    def reset(self, rng: np.random.Generator | None = None) -> None:
        """Start a new throw: the first frame is due at t = 0."""
        if rng is not None:
            self.rng = rng
        self.next_frame = 0
        self.dropout_left = 0
        self.n_frames = self.n_seen = self.n_dropped = self.n_invisible = 0

    def due(self, t: float) -> bool:
        """Whether a frame is due at time ``t`` (s)."""
        return t >= self.next_frame * self.period - 1e-9

    def measure(self, t: float, p: np.ndarray, q: np.ndarray) -> np.ndarray | None:
        """Take the frame due at ``t`` from the true pose ``p (3,)``, ``q (4,)``.

        Returns:
            ``(7,)`` measured ``[p, q]``, or None if the object is not visible or the frame dropped out.
        """
        cfg = self.cfg
        self.next_frame = int(math.floor(t / self.period + 1e-9)) + 1
        self.n_frames += 1
        if np.linalg.norm(np.asarray(p) - np.asarray(cfg.robot_base)) > cfg.visibility_range_m:
            self.n_invisible += 1
            return None
        if self.dropout_left > 0:
            self.dropout_left -= 1
            self.n_dropped += 1
            return None
        if self.rng.uniform() < cfg.dropout_prob:
            self.dropout_left = int(self.rng.integers(1, cfg.dropout_max_frames + 1)) - 1
            self.n_dropped += 1
            return None
        noisy_p = np.asarray(p, dtype=np.float64) + self.rng.normal(scale=cfg.position_noise_m, size=3)
        rotvec = self.rng.normal(scale=math.radians(cfg.orientation_noise_deg), size=3)
        self.n_seen += 1
        return np.concatenate([noisy_p, _quat_mul_rotvec(np.asarray(q, dtype=np.float64), rotvec)])


@dataclasses.dataclass(frozen=True)
class Target:
    """The catching configuration the arm is driven to.

    Attributes:
        p: (3,) palm position, m.  R: (3, 3) palm rotation.  t: catching time t* (s).
        plan: the planner's result it came from.
        object_p: (3,) and object_R: (3, 3) the object's pose at t* in the forecast the target was set
            on (None when not known).
    """

    p: torch.Tensor
    R: torch.Tensor
    t: float
    plan: PlanResult
    object_p: np.ndarray | None = None
    object_R: np.ndarray | None = None


# What the loop did at a measurement, in :class:`LoopTrace` ``decisions``: a plan's slice became the target,
# the target moved with the object (follow_object), a feasible plan had no slice the arm gets to in time, the
# plan had no feasible slice, no forecast slice was in range, or replanning stopped (0.09 s before t*).
DECISIONS = ("set", "followed", "not_in_time", "infeasible", "no_slices", "frozen")
# Why ``follow_object`` moved the target or not: no target (or no object pose), t* past the forecast, the forecast
# barely moved, the moved palm out of the arm's reach, the moved pose not feasible (the planner's test: both
# thresholds, the palm cone, the wrist shell), the joints not there in time, or moved.
FOLLOW_OUTCOMES = (
    "no_target",
    "past_forecast",
    "unchanged",
    "out_of_reach",
    "infeasible",
    "not_in_time",
    "moved",
)


@dataclasses.dataclass
class LoopTrace:
    """A record of one throw's online loop, for tracing why it was caught or missed (``eval.trace_throw``).

    Off unless set: ``catcher.trace = LoopTrace()`` before a throw; :meth:`Catcher.reset` then starts an
    empty one for each throw.

    Attributes:
        decisions: one dict per measurement from the first plan on: ``t``, ``kind`` (one of
            :data:`DECISIONS`) and, with a target after it, the target's ``t_star``, ``palm_p (3,)``,
            ``palm_R (3, 3)``, the forecast object pose at t* it was set on (``object_p``, ``object_R``, None
            if not known) and this measurement's forecast of it (``newest_p``, ``newest_R`` at its slice nearest
            t*, ``newest_t``, within half a slice; None if t* is past the forecast); ``excess`` with ``set``: how
            late the arm is for it by the joint check (s), with ``not_in_time``: how late for the least late of
            the plan's candidates whose IK converged (absent if none did); ``follow`` where ``follow_object``
            ran: why it moved the target or not (one of :data:`FOLLOW_OUTCOMES`), and with ``infeasible`` the
            planner's rules the moved pose broke (``follow_failed``,
            :attr:`~torchcatch.catching.planner.PoseFigures.failed`).
        ticks: ``(t, distance m, angle deg)`` of the commanded joints' palm from the target, each control
            tick with a target.
    """

    decisions: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    ticks: list[tuple[float, float, float]] = dataclasses.field(default_factory=list)


class _Choice(NamedTuple):
    """A catching pose the loop may take as its target: time t*, pose ``eta (9,)``, its index ``k`` in the
    planned slices, and by how much the arm's joint time exceeds the time left (s; <= 0: in time)."""

    t: float
    eta: torch.Tensor
    k: int
    excess: float


@dataclasses.dataclass
class TickOutput:
    """One control tick's command.

    Attributes:
        q: (7,) joint position targets for the robot, rad.
        synergy: finger state command, 0 open .. 1 closed.
        measured: a measurement was taken at this tick.
        planned: the planner ran at this tick.
    """

    q: np.ndarray
    synergy: float
    measured: bool
    planned: bool


def _vector(x: Any, n: int, name: str) -> np.ndarray:
    arr = np.asarray(x, dtype=np.float64)
    if arr.shape != (n,):
        raise ShapeError(f"{name} must have shape ({n},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise DataError(f"{name} must be finite, got {arr}")
    return arr


class FrozenGMR:
    """A fitted :class:`~torchcatch.ds.gmr.ZeroBiasGMR` (SEDS, CDS coupling) evaluated in numpy for the 500 Hz loop.

    ``y = sum_k h_k(x) A_k (x - x0)`` exactly as the model's ``forward``, with every derived parameter
    (gains, input Cholesky factors, priors) computed once: the module recomputes them from its raw
    parameters at every call, which costs about 0.5 ms per call in torch, against ~20 us here.

    Args:
        model: a fitted ZeroBiasGMR (or subclass).
    """

    def __init__(self, model: Any) -> None:
        with torch.no_grad():
            chol = model.cholesky()
            d = model.d_in
            l11 = chol[:, :d, :d]
            self.inv_l11 = torch.linalg.inv(l11).numpy().copy()
            self.log_const = (
                (
                    torch.log_softmax(model.logits, 0)
                    - torch.log(torch.diagonal(l11, dim1=-2, dim2=-1)).sum(-1)
                )
                .numpy()
                .copy()
            )
            self.gains = model.gains_normalized().numpy().copy()
            self.mu = model.mu_in.detach().numpy().copy()
            self.origin = model.origin.numpy().copy()
            self.in_scale = float(model.in_scale)
            self.out_scale = float(model.out_scale)
        self.d_in, self.d_out = d, model.d_out
        # The compiled kernels' model arguments (reach_time's after (e, boost, h, t_end, radius), gmr_eval's
        # after x): built once, they run every tick.
        origin = np.broadcast_to(np.asarray(self.origin, dtype=np.float64), (d,))
        self._kernel_args = (
            np.ascontiguousarray(origin), self.in_scale, self.out_scale,
            *(np.ascontiguousarray(a, dtype=np.float64) for a in (self.mu, self.inv_l11, self.log_const, self.gains)),
        )  # fmt: skip
        self._scratch = (np.empty(d), np.empty(self.mu.shape[0]))

    def reach_time(self, e: np.ndarray, boost: float, h: float, t_end: float, radius: float) -> float:
        """The reach-time integration of :meth:`~torchcatch.ds.TimingController.predict_reach_time` on this
        DS, compiled (:func:`torchcatch.ds._gmr_numba.reach_time`): midpoint steps of ``h`` of
        ``e_dot = boost f(e)`` from ``e (d_in,)`` until within ``radius`` of 0 (inf if not by ``t_end``)."""
        return float(
            _gmr_numba.reach_time(
                np.ascontiguousarray(e, dtype=np.float64), float(boost), float(h), float(t_end), float(radius),
                *self._kernel_args,
            )
        )  # fmt: skip

    def one(self, x: np.ndarray) -> np.ndarray:
        """``x (d_in,) -> (d_out,)``, one state through the compiled kernel
        (:func:`torchcatch.ds._gmr_numba.gmr_eval`): ~1.5 us, against ~28 for :meth:`numpy` on a batch of one.
        The 500 Hz tick evaluates four DS."""
        x = np.ascontiguousarray(x, dtype=np.float64)
        if x.shape != (self.d_in,):
            raise ShapeError(f"x must have shape ({self.d_in},), got {x.shape}")
        out = np.empty(self.d_out)
        _gmr_numba.gmr_eval(x, *self._kernel_args, *self._scratch, out)
        return out

    def numpy(self, x: np.ndarray) -> np.ndarray:
        """``x: (..., d_in) -> (..., d_out)`` in numpy float64."""
        x = np.asarray(x, dtype=np.float64)
        z = (x - self.origin) / self.in_scale
        diff = z[..., None, :] - self.mu  # (..., K, d)
        sol = np.matmul(self.inv_l11, diff[..., None])[..., 0]
        logw = self.log_const - 0.5 * (sol * sol).sum(-1)
        h = np.exp(logw - logw.max(-1, keepdims=True))
        h /= h.sum(-1, keepdims=True)
        gz = np.matmul(self.gains, z[..., None, :, None])[..., 0]  # (..., K, d_out)
        return (h[..., None] * gz).sum(-2) * self.out_scale

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        """The same on a tensor (float64 result in ``x``'s dtype)."""
        return torch.from_numpy(self.numpy(x.detach().cpu().numpy())).to(x.dtype)


def _no_overshoot(x: np.ndarray, x_dot: np.ndarray, dt: float) -> np.ndarray:
    """Shorten an Euler step ``x_dot dt`` that would carry ``x`` past the attractor 0.

    A strongly boosted DS (``nu |A| dt > 2``) makes the explicit 2 ms step unstable; a step never
    needs to be longer than the distance left, so it is cut to ``|x|``.
    """
    step = math.sqrt(float(x_dot @ x_dot)) * dt
    dist = math.sqrt(float(x @ x))
    return x_dot * (dist / step) if step > dist > 0.0 else x_dot


def _cap_speed(v: np.ndarray, vmax: float | None) -> np.ndarray:
    """``v`` shortened to norm ``vmax`` if longer (None: unchanged)."""
    if vmax is None:
        return v
    n = math.sqrt(float(v @ v))
    return v * (vmax / n) if n > vmax else v


def _log_rotation(R: np.ndarray) -> np.ndarray:
    """Scaled axis-angle ``(3,)`` of a rotation matrix ``(3, 3)``, angle in [0, pi], in numpy.

    Through MuJoCo's matrix-to-quaternion and an ``atan2`` of the half angle, accurate near 0 and pi,
    as :func:`torchcatch.geometry.matrix_to_axis_angle` (a test checks they agree).
    """
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(R, dtype=np.float64).reshape(9))
    if quat[0] < 0.0:
        quat = -quat
    v = quat[1:]
    sin_half = math.sqrt(float(v @ v))
    if sin_half < 1e-12:
        return 2.0 * v
    return v * (2.0 * math.atan2(sin_half, quat[0]) / sin_half)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise ``a x b`` of ``(N, 3)`` arrays, written out (``np.cross`` costs ~50 us a call)."""
    return np.stack(
        (
            a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
            a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0],
        ),
        axis=-1,
    )


def _angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """The angle (deg) of the rotation ``Ra^T Rb`` between two rotation matrices ``(3, 3)``."""
    cos = (float(np.trace(Ra.T @ Rb)) - 1.0) / 2.0
    return math.degrees(math.acos(min(max(cos, -1.0), 1.0)))


def _log_rotations(R: np.ndarray) -> np.ndarray:
    """Scaled axis-angle ``(N, 3)`` of rotation matrices ``R (N, 3, 3)``, vectorized in NumPy (for ranking;
    :func:`_log_rotation` is the accurate one: here the axis of a half turn comes from ``R + I``)."""
    w = 0.5 * np.stack((R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]), axis=-1)
    s = np.sqrt(np.einsum("ij,ij->i", w, w))
    c = 0.5 * (np.trace(R, axis1=1, axis2=2) - 1.0)
    angle = np.arctan2(s, c)
    out = w * (angle / np.maximum(s, 1e-12))[:, None]
    flip = (s < 1e-6) & (c < 0.0)
    if flip.any():  # near a half turn: the axis is the largest column of (R + I) / 2
        B = 0.5 * (R[flip] + np.eye(3))
        j = np.argmax(np.einsum("nii->ni", B), axis=1)
        axis = B[np.arange(len(j)), :, j]
        out[flip] = np.pi * axis / np.linalg.norm(axis, axis=1, keepdims=True)
    return out


def _gram_schmidt(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """:func:`torchcatch.geometry.gram_schmidt` of one pair of 3-vectors, in numpy (a test checks they agree)."""
    R = np.empty((3, 3))
    e1 = x / max(math.sqrt(float(x @ x)), 1e-12)
    u2 = y - float(e1 @ y) * e1
    e2 = u2 / max(math.sqrt(float(u2 @ u2)), 1e-12)
    R[:, 0], R[:, 1] = e1, e2
    R[0, 2] = e1[1] * e2[2] - e1[2] * e2[1]  # e1 x e2 written out: np.cross costs ~50 us
    R[1, 2] = e1[2] * e2[0] - e1[0] * e2[2]
    R[2, 2] = e1[0] * e2[1] - e1[1] * e2[0]
    return R


def _exp_rotation(r: np.ndarray) -> np.ndarray:
    """Rotation matrix ``(3, 3)`` of a rotation vector ``r (3,)`` (Rodrigues), in numpy."""
    angle = math.sqrt(float(r @ r))
    K = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
    if angle < 1e-8:  # second order: I + K + K^2 / 2
        return np.eye(3) + K + 0.5 * (K @ K)
    a = math.sin(angle) / angle
    b = (1.0 - math.cos(angle)) / (angle * angle)
    return np.eye(3) + a * K + b * (K @ K)


def _spd_solve(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``A^-1 B`` for a small symmetric positive definite ``A (n, n)`` and ``B (n, k)``.

    MuJoCo's Cholesky routines: single-threaded C, where LAPACK's solve through a multi-threaded
    OpenBLAS costs up to a millisecond per call on a loaded machine.
    """
    L = np.array(A, dtype=np.float64)
    mujoco.mju_cholFactor(L, 0.0)
    out = np.empty((B.shape[0], B.shape[1]))
    col = np.empty(B.shape[0])
    for j in range(B.shape[1]):
        mujoco.mju_cholSolve(col, L, np.ascontiguousarray(B[:, j]))
        out[:, j] = col
    return out


class ArmKinematics:
    """Palm forward kinematics, Jacobian and the online DLS step in numpy, for the 500 Hz tick.

    The same palm frame as :class:`~torchcatch.robot.RobotChain` (the chain's own MuJoCo model:
    ``mj_kinematics`` + ``mj_jacBody``), and :meth:`dls_step` is :meth:`torchcatch.robot.DLSIK.dls_step`
    (fixed damping, limit projection, null-space pull toward the rest posture, step cap), so the loop
    does not pay torch's per-call overhead on 7-vectors (about 1 ms per tick, against ~50 us here; a
    test checks both agree).

    Args:
        ik: the DLS solver whose chain, limits and options are used.
    """

    def __init__(self, ik: DLSIK) -> None:
        chain = ik.chain
        self.model = m = chain.model
        self.data = mujoco.MjData(m)
        frame = chain.end_frame
        try:
            self.body = m.body(frame).id  # the body, if a body and a site share the name (RobotChain)
            self.site = None
        except KeyError:
            self.body, self.site = None, m.site(frame).id
        self.qpos_adr = np.asarray(chain.qpos_adr)
        self.dof_adr = np.asarray([m.jnt_dofadr[m.joint(n).id] for n in chain.joint_names])
        cfg = ik.config
        self.cfg = cfg
        lower, upper = ik.limits.tensors(torch.float64)
        self.lower, self.upper = lower.numpy().copy(), upper.numpy().copy()
        self.rest = (
            0.5 * (self.lower + self.upper) if cfg.rest is None else np.asarray(cfg.rest, dtype=np.float64)
        )
        self.w = np.array([1.0, 1.0, 1.0, cfg.rot_weight, cfg.rot_weight, cfg.rot_weight])
        # the damping of an update's second pass (IKConfig.limit_damping: at least the first pass's)
        self.limit_damping = max(cfg.damping, cfg.damping if cfg.limit_damping is None else cfg.limit_damping)
        self._jacp = np.zeros((3, m.nv))
        self._jacr = np.zeros((3, m.nv))
        self._poe = self._product_of_exponentials()

    # ------------------------------------------------------------------ compiled path
    def _product_of_exponentials(self) -> tuple[np.ndarray, ...] | None:
        """The chain as hinge axes and points at the reference configuration and the palm pose there, for the
        compiled kernels (:mod:`torchcatch.catching._arm_numba`); None (MuJoCo and NumPy are used) without
        numba, for a joint that is not a hinge, or if the kernels disagree with MuJoCo by over 1e-9."""
        m = self.model
        joints = [int(m.jnt_qposadr.tolist().index(a)) for a in self.qpos_adr]
        if any(int(m.jnt_type[j]) != mujoco.mjtJoint.mjJNT_HINGE for j in joints):
            return None
        try:
            from torchcatch.catching import _arm_numba
        except ImportError:  # pragma: no cover - numba is a dependency
            return None
        q0 = m.qpos0[self.qpos_adr].astype(np.float64)
        p0, R0, _ = self._fk_jacobian_mj(q0)
        d = self.data
        poe = (
            q0, np.ascontiguousarray(d.xaxis[joints], dtype=np.float64),
            np.ascontiguousarray(d.xanchor[joints], dtype=np.float64), p0, np.ascontiguousarray(R0),
        )  # fmt: skip
        rng = np.random.default_rng(0)
        p, R, J = np.empty(3), np.empty((3, 3)), np.empty((6, q0.shape[0]))
        for _ in range(5):
            q = rng.uniform(self.lower, self.upper)
            _arm_numba.fk_jacobian(q, *poe, p, R, J)
            p_m, R_m, J_m = self._fk_jacobian_mj(q)
            if max(np.abs(p - p_m).max(), np.abs(R - R_m).max(), np.abs(J - J_m).max()) > 1e-9:
                return None
        self._nb = _arm_numba
        return poe

    @property
    def compiled(self) -> bool:
        """Whether :meth:`fk_jacobian` and :meth:`dls_step` run the compiled kernels."""
        return self._poe is not None

    def fk_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``p (3,), R (3, 3), J (6, 7)`` of the palm at joint angles ``q (7,)`` (base frame)."""
        if self._poe is None:
            return self._fk_jacobian_mj(q)
        p, R, J = np.empty(3), np.empty((3, 3)), np.empty((6, len(self.qpos_adr)))
        self._nb.fk_jacobian(np.ascontiguousarray(q, dtype=np.float64), *self._poe, p, R, J)
        return p, R, J

    def dls_step(
        self, q: np.ndarray, target_p: np.ndarray, target_R: np.ndarray, iters: int = 1
    ) -> np.ndarray:
        """``iters`` DLS updates of ``q (7,)`` toward the palm pose ``(target_p (3,), target_R (3, 3))``."""
        if self._poe is None:
            return self._dls_step_numpy(q, target_p, target_R, iters)
        cfg = self.cfg
        return self._nb.dls_step(
            np.ascontiguousarray(q, dtype=np.float64), np.ascontiguousarray(target_p, dtype=np.float64),
            np.ascontiguousarray(target_R, dtype=np.float64), int(iters), *self._poe, self.lower, self.upper,
            self.rest, self.w, float(cfg.damping), float(self.limit_damping), float(cfg.null_gain),
            float(cfg.max_step),
        )  # fmt: skip

    def first_in_time(
        self, q: np.ndarray, etas: np.ndarray, budgets: np.ndarray, iters: int, vel: np.ndarray,
        pos_tol: float, rot_tol: float, needs: np.ndarray | None = None, null_gain: float | None = None,
    ) -> int:  # fmt: skip
        """The first ``k`` whose palm pose ``etas[k] (9,)`` the arm gets to from ``q (7,)`` within
        ``budgets[k]`` seconds at the joint speeds ``vel (7,)``, or -1: ``iters`` :meth:`dls_step` updates from
        ``q`` must end within ``pos_tol`` (m) and ``rot_tol`` (rad) of the pose, and no joint may need more
        than the budget (the online loop's joint-reach check; compiled, all the candidates in one call).
        ``needs (K,)``, if given, gets each tried pose's slowest-joint time (inf: not reached). ``null_gain``:
        the updates' null-space pull to the rest posture (None: the IK's)."""
        etas = np.ascontiguousarray(etas, dtype=np.float64).reshape(-1, 9)
        budgets = np.ascontiguousarray(budgets, dtype=np.float64).reshape(-1)
        cfg = self.cfg
        null_gain = cfg.null_gain if null_gain is None else null_gain
        if self._poe is None:
            return self._first_in_time_numpy(q, etas, budgets, iters, vel, pos_tol, rot_tol, needs, null_gain)
        return int(
            self._nb.first_in_time(
                np.ascontiguousarray(q, dtype=np.float64), etas, budgets, int(iters), *self._poe, self.lower,
                self.upper, self.rest, self.w, float(cfg.damping), float(self.limit_damping), float(null_gain),
                float(cfg.max_step),
                np.ascontiguousarray(vel, dtype=np.float64), float(pos_tol), float(rot_tol),
                np.empty(len(etas)) if needs is None else needs,
            )
        )  # fmt: skip

    # ------------------------------------------------------------------ MuJoCo + NumPy path (the reference)
    def _first_in_time_numpy(
        self, q: np.ndarray, etas: np.ndarray, budgets: np.ndarray, iters: int, vel: np.ndarray,
        pos_tol: float, rot_tol: float, needs: np.ndarray | None = None, null_gain: float | None = None,
    ) -> int:  # fmt: skip
        needs = np.empty(len(etas)) if needs is None else needs
        for k, eta in enumerate(etas):
            p, R = eta[:3], _gram_schmidt(eta[3:6], eta[6:9])
            q_k = self._dls_step_numpy(q, p, R, iters, null_gain)
            e_p, e_r = self._pose_errors(q_k, p, R)
            if e_p > pos_tol or e_r > rot_tol:
                needs[k] = np.inf
                continue
            needs[k] = float(np.max(np.abs(q_k - q) / vel))
            if needs[k] <= budgets[k]:
                return k
        return -1

    def _pose_errors(self, q: np.ndarray, p: np.ndarray, R: np.ndarray) -> tuple[float, float]:
        """``(|p(q) - p|, angle of R R(q)^T)`` of the palm at ``q`` (MuJoCo)."""
        p_q, R_q, _ = self._fk_jacobian_mj(q)
        return float(np.linalg.norm(p_q - p)), float(np.linalg.norm(_log_rotation(R @ R_q.T)))

    def _fk_jacobian_mj(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        m, d = self.model, self.data
        d.qpos[self.qpos_adr] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        if self.body is not None:
            p, R = d.xpos[self.body].copy(), d.xmat[self.body].reshape(3, 3).copy()
            mujoco.mj_jacBody(m, d, self._jacp, self._jacr, self.body)
        else:
            p, R = d.site_xpos[self.site].copy(), d.site_xmat[self.site].reshape(3, 3).copy()
            mujoco.mj_jacSite(m, d, self._jacp, self._jacr, self.site)
        J = np.concatenate([self._jacp[:, self.dof_adr], self._jacr[:, self.dof_adr]])
        return p, R, J

    def _dls_step_numpy(
        self, q: np.ndarray, target_p: np.ndarray, target_R: np.ndarray, iters: int = 1,
        null_gain: float | None = None,
    ) -> np.ndarray:  # fmt: skip
        cfg = self.cfg
        null_gain = cfg.null_gain if null_gain is None else null_gain
        lower, upper = self.lower, self.upper
        q = np.minimum(np.maximum(q, lower), upper)
        for _ in range(iters):
            p, R, J = self._fk_jacobian_mj(q)
            e = np.concatenate([target_p - p, cfg.rot_weight * _log_rotation(target_R @ R.T)])
            Jw = J * self.w[:, None]
            free = np.ones(7)
            for lam in (cfg.damping, self.limit_damping):  # the second pass without the joints the first
                Jf = Jw * free[None, :]  # pushed past a limit
                A = Jf @ Jf.T + lam**2 * np.eye(6)
                sol = _spd_solve(A, np.concatenate([e[:, None], Jf], axis=1))
                dq = Jf.T @ sol[:, 0]
                if null_gain > 0:
                    P = np.eye(7) - Jf.T @ sol[:, 1:]
                    dq = dq + P @ (null_gain * (self.rest - q) * free)
                blocked = ((q <= lower) & (dq < 0)) | ((q >= upper) & (dq > 0))
                if not blocked.any():
                    break
                free = free * (~blocked)
            scale = min(cfg.max_step / max(float(np.abs(dq).max()), 1e-12), 1.0)
            q = np.minimum(np.maximum(q + scale * dq, lower), upper)
        return q


def _one_state_np(ds: Any) -> Callable[[np.ndarray], np.ndarray]:
    """``(d,) -> (d,)`` in numpy: a :class:`FrozenGMR`'s compiled :meth:`~FrozenGMR.one`, else through torch
    on a batch of one."""
    if isinstance(ds, FrozenGMR):
        return ds.one
    return lambda x: ds(torch.from_numpy(np.asarray(x, dtype=np.float64)[None])).detach().numpy()[0]


def _single_state(ds: Any) -> Callable[[torch.Tensor], torch.Tensor]:
    """``(d,) -> (d,)`` for the timing controller: a :class:`FrozenGMR` itself (it takes any leading shape and
    has the compiled ``reach_time``), another DS through a batch of one."""
    if isinstance(ds, FrozenGMR):
        return ds
    return lambda e: ds(e[None])[0]


def _frozen(ds: Any) -> Any:
    from torchcatch.ds.gmr import ZeroBiasGMR

    return FrozenGMR(ds) if isinstance(ds, ZeroBiasGMR) and bool(ds.fitted) else ds


class Catcher:
    """The online catching loop of the paper (Fig. 2; Sec. II-A to II-C, III-B), one stage per module.

    At each measurement: ``x_k = EKF(x_{k-1}, z_k)`` with the learned dynamics ``xi_ddot = f(xi, xi_dot)``
    (eq. 1-3), forecast ``zeta(t)`` to the end of the flight, ``(eta*, t*) = argmax_t max_eta
    P(eta | M_joint(t))`` (eq. 5-12). At each 2 ms tick: ``x_dot = nu f_h(x - x*)`` (SEDS, boost nu of the
    timing controller), ``xi_o_dot = nu_o f_o(xi_o)``, ``xi_f`` from CDS (Algorithm 1), then
    ``q <- DLS-IK(q, p, R)``, the critically damped filter and the velocity clip.

    Args:
        chain: kinematic chain of the palm frame (the simulator's own MJCF).
        planner: the catch planner (grasp and reach models of the object and robot).
        dynamics: the object's acceleration model (an :class:`~torchcatch.flight.ObjectDynamics`).
        position_ds: SEDS of the palm position, attractor 0, ``(..., 3) -> (..., 3)``.
        orientation_ds: SEDS of the palm orientation (scaled axis-angle), attractor 0.
        cds: the hand-finger coupling (its ``inference`` and ``slave`` are used; the hand velocity is
            the timed position DS's).
        cfg: loop options.
        home_qpos: (7,) the start configuration, rad.
        seed: seeds the measurement noise and dropouts.

    Raises:
        ConfigError: a DS of the wrong dimension, or a home outside the limits.
    """

    def __init__(
        self,
        chain: RobotChain,
        planner: CatchPlanner,
        dynamics: Any,
        position_ds: DS,
        orientation_ds: DS,
        cds: CDS,
        cfg: CatcherConfig | None = None,
        home_qpos: Sequence[float] | np.ndarray | None = None,
        seed: int = 0,
    ) -> None:
        self.cfg = cfg = cfg if cfg is not None else CatcherConfig()
        self.chain = chain
        self.planner = planner
        self._grasp_point = planner.grasp_point if cfg.palm_velocity == "grasp_point" else None
        self.dynamics = dynamics
        if isinstance(dynamics, SlidingMassModel) and cfg.forecast_source == "true_state":
            raise ConfigError(
                "forecast_source 'true_state' needs 14-D dynamics: the true flight has no state for the sliding "
                "mass of a SlidingMassModel"
            )
        # the forecasts' RK4 step: a sliding mass's stiff limits need their own
        sliding = isinstance(dynamics, SlidingMassModel)
        self._forecast_step = cfg.sliding_mass_step if sliding else cfg.forecast_step
        self.cds = cds
        # SEDS and the CDS coupling evaluated from frozen parameters (same values, ~25x faster).
        self.position_ds = _frozen(position_ds)
        self.orientation_ds = _frozen(orientation_ds)
        self._inference = _frozen(cds.inference)
        self._slave = _frozen(cds.slave)
        for name, ds in (("position_ds", position_ds), ("orientation_ds", orientation_ds)):
            try:
                out = ds(torch.zeros(1, 3, dtype=torch.float64))
            except Exception as err:  # a DS of another dimension fails inside its own checks
                raise ConfigError(f"{name} must map (..., 3) to (..., 3): {err}") from err
            if tuple(out.shape) != (1, 3):
                raise ConfigError(
                    f"{name} must map (..., 3) to (..., 3), got output shape {tuple(out.shape)}"
                )
        home = np.asarray(IIWA_HOME if home_qpos is None else home_qpos, dtype=np.float64)
        self.home = _vector(home, 7, "home_qpos")
        lower, upper = np.asarray(cfg.limits.lower), np.asarray(cfg.limits.upper)
        if np.any(self.home < lower) or np.any(self.home > upper):
            raise ConfigError(f"home_qpos {self.home.tolist()} lies outside the joint limits")
        self.vel_limits = np.asarray(cfg.limits.velocity_rad_s)
        # torchcatch.sim.robot imports robosuite (seconds); only its numpy clip is needed here.
        from torchcatch.sim.robot import clip_joint_targets

        self._clip = clip_joint_targets
        self.ik = DLSIK(chain, cfg.limits, cfg.motion.ik)
        self.kin = ArmKinematics(self.ik)
        self._position_np = _one_state_np(self.position_ds)
        self._orientation_np = _one_state_np(self.orientation_ds)
        self._inference_np = _one_state_np(self._inference)
        self._slave_np = _one_state_np(self._slave)
        self.seed = int(seed)
        self.mocap = Mocap(cfg.measurement, np.random.default_rng(seed))
        m = cfg.motion
        dt = cfg.control_dt
        # A FrozenGMR goes to the controllers itself: its compiled reach_time does their forward integration
        # (~0.1 ms, against 5-25 ms per prediction through torch).
        self.position_timing = TimingController(
            _single_state(self.position_ds), dt=dt * m.timing_period, reach_radius=m.reach_radius,
            gain=m.timing_gain, boost_max=m.boost_max,
        )  # fmt: skip
        self.orientation_timing = TimingController(
            _single_state(self.orientation_ds), dt=dt * m.timing_period,
            reach_radius=m.orientation_radius, gain=m.timing_gain, boost_max=m.boost_max,
        )  # fmt: skip
        self._reach_center = np.asarray(cfg.reach_center, dtype=np.float64)
        jr = cfg.joint_reach
        # joint_reach.samples: grasps in the object frame, drawn once (the same seed, the same samples)
        self._samples = (
            planner.grasp_samples(jr.samples, seed=planner.cfg.seed)
            if jr is not None and jr.samples
            else None
        )
        self._starts: np.ndarray | None = None  # _reach_starts, made on first use
        # _catch_window's time grid and the fall under gravity at its times
        t = np.arange(0.0, cfg.forecast_horizon + 1e-9, 0.02)
        self._window_grid = (t, 0.5 * GRAVITY * t**2)
        self.timings: dict[str, list[float]] = {}
        self.trace: LoopTrace | None = None  # set a LoopTrace to record each throw's decisions
        self.reset(self.home)

    # ------------------------------------------------------------------ episode state
    def reset(self, q0: Sequence[float] | np.ndarray, seed: int | None = None) -> None:
        """Start a new throw from the arm configuration ``q0 (7,)`` (fingers open).

        Args:
            q0: (7,) measured joint angles, rad.
            seed: reseeds the measurement noise (default: keep the generator running).
        """
        q0 = _vector(q0, 7, "q0")
        self.mocap.reset(None if seed is None else np.random.default_rng(seed))
        self.ekf: PoseEKF | SlidingMassEKF = (
            SlidingMassEKF(self.dynamics, self.cfg.ekf, self.cfg.sliding_mass_noise)
            if isinstance(self.dynamics, SlidingMassModel)
            else PoseEKF(self.dynamics, self.cfg.ekf)
        )
        self._init_t: list[float] = []
        self._init_z: list[np.ndarray] = []
        self.target: Target | None = None
        self._allowance: tuple[tuple[float, float] | None, float] = (None, 0.0)  # _target_allowance's cache
        self._follow_outcome: str | None = None  # why the last follow_object call moved the target or not
        self._follow_failed: tuple[str, ...] = ()  # with a trace: the planner's rules its moved pose broke
        self._refused_excess = math.inf  # how late a refused plan's least late candidate was (the trace's)
        self.last_plan: PlanResult | None = None
        self.frozen = False
        self.ever_feasible = False
        self.n_plans = self.n_feasible = 0
        self.n_empty_forecasts = 0  # forecasts with no slice in range before the floor
        self._true: tuple[float, float, torch.Tensor] | None = None  # forecast_source "truth"
        self.first_plan_time: float | None = None
        self._q = q0.copy()
        self._p, self._R, _ = self.kin.fk_jacobian(self._q)
        self._xi_f = np.ones((1, 1))  # open hand: 1 away from closed
        self._tgt_np: tuple[Any, np.ndarray, np.ndarray] = (None, np.zeros(3), np.eye(3))
        self._joint_goal: tuple[Any, np.ndarray] = (None, self._q)  # approach "joint": (target, its solution)
        self.synergy = 0.0
        self.filter = CriticallyDampedFilter(
            self.cfg.motion.filter_omega, self.vel_limits, dt=self.cfg.control_dt,
            acc_limits=self.cfg.limits.acceleration,
        )  # fmt: skip
        self.filter.reset(torch.from_numpy(self._q.copy())[None])
        self.q_cmd = q0.copy()
        self.at_velocity_limit = False  # the last command moved a joint at its velocity limit
        self.at_joint_limit = False  # the IK's joints sit on a configured position limit
        self.position_timing.reset()
        self.orientation_timing.reset()
        self._tick = 0
        self.n_not_in_time = 0  # feasible plans no slice of which the arm could get to in time
        self.n_followed = 0  # targets moved with the object (follow_object)
        self.n_sampled = 0  # targets set from joint_reach.samples
        self.n_restarted = 0  # plans taken from restart_search's starts
        self._restart_next = 0  # the next of them
        self.timings = {
            k: [] for k in ("plan_ms", "ekf_ms", "forecast_ms", "planner_ms", "joint_check_ms", "tick_ms")
        }
        if self.trace is not None:
            self.trace = LoopTrace()

    # ------------------------------------------------------------------ one 500 Hz tick
    def tick(self, t: float, obj_p: np.ndarray, obj_q: np.ndarray) -> TickOutput:
        """One control tick at time ``t``: take the mocap frame if one is due, plan, and command the arm.

        Args:
            t: time since release (s), the simulator's clock.
            obj_p: (3,) true measurement-frame position (what the mocap system looks at), m.
            obj_q: (4,) true orientation (w, x, y, z).

        Returns:
            :class:`TickOutput` with the joint targets and the finger command.
        """
        measured = planned = False
        if self.mocap.due(t):
            z = self.mocap.measure(t, _vector(obj_p, 3, "obj_p"), _vector(obj_q, 4, "obj_q"))
            if z is not None:
                measured = True
                planned = self.on_measurement(t, z)
        t0 = time.perf_counter()
        q, s = self.control(t)
        self.timings["tick_ms"].append((time.perf_counter() - t0) * 1e3)
        return TickOutput(q, s, measured, planned)

    def on_measurement(self, t: float, z: np.ndarray) -> bool:
        """EKF update with the pose ``z (7,)`` at ``t``, forecast and (until 0.09 s before contact) plan.

        Returns:
            Whether the planner ran.
        """
        t_start = time.perf_counter()
        source = self.cfg.forecast_source
        truth = source == "truth"
        if source != "model" and self._true is None:
            raise ConfigError(
                f"forecast_source {source!r} needs the true flight: call Catcher.set_true_flight after reset"
            )
        if not truth:  # with the true flight the EKF is not run
            if self.ekf.t is None or self._init_t:
                self._init_t.append(float(t))
                self._init_z.append(np.asarray(z, dtype=np.float64))
                if len(self._init_t) < self.cfg.ekf_init_frames:
                    return False
                self.ekf.reset(np.asarray(self._init_t), np.stack(self._init_z))
                self._init_t, self._init_z = [], []
            else:
                self.ekf.observe(float(t), np.asarray(z, dtype=np.float64))  # NumPy: no torch call
        t_ekf = time.perf_counter()
        if (
            self.target is not None
            and not self.frozen
            and not should_replan(self.target.t - t, self.cfg.replan)
        ):
            self.frozen = True
            self._record(t, "frozen")
        if self.frozen:
            return False
        if truth:
            fc = self._true_forecast(float(t))
            zeta = fc.zeta[0].detach().cpu().numpy().astype(np.float64, copy=False)
            times = fc.t.detach().cpu().numpy().astype(np.float64, copy=False)
        elif source == "true_state":
            times, zeta = self._forecast_from(self._true_state(float(t)), float(t))
        else:  # NumPy in and out: torch's checks and tensors were ~0.2 ms of a ~0.5 ms forecast
            times, zeta = self.ekf.forecast_numpy(
                self._catch_window(), dt=self.cfg.forecast_dt, step=self._forecast_step,
                kernel_dtype=self.cfg.forecast_kernel_dtype,
            )  # fmt: skip
        # The slices planned on (those of :func:`_plannable`, compiled: in NumPy these steps took ~0.1 ms).
        # A slice closer in time than the replanning cut-off cannot be reached any more: planning on it
        # would switch the arm to a target it has no time to get to, and then freeze there.
        # Distances and the ascent's start are the commanded arm's palm (where the arm is), not the
        # desired pose (which leads it). Without a target yet, a throw that is in reach but too fast is
        # still planned on (with ``classify.unreachable_from: loop`` it then counts as late, not
        # unreachable; ``joint_reach`` drops its slices that have no time left); with one, only slices the
        # palm can get to in time.
        cfg = self.cfg
        zeta = np.ascontiguousarray(zeta, dtype=np.float64)
        pos = zeta[:, :3]
        p_arm, R_arm, J_arm = self.kin.fk_jacobian(self.q_cmd)
        idx = np.empty(len(times), dtype=np.int64)
        n = _slices.plan_slices(
            np.ascontiguousarray(times, dtype=np.float64), pos, float(t), p_arm, cfg.floor_z,
            cfg.max_slice_distance**2, -np.inf if cfg.min_catch_height is None else cfg.min_catch_height,
            cfg.replan.stop_before_contact, 0.0 if cfg.palm_speed is None else cfg.palm_speed,
            self.target is not None, idx,
        )  # fmt: skip
        idx = idx[:n]
        t_fc = time.perf_counter()
        self.timings["ekf_ms"].append((t_ekf - t_start) * 1e3)
        self.timings["forecast_ms"].append((t_fc - t_ekf) * 1e3)
        if idx.size == 0:
            self.n_empty_forecasts += 1
            self._record(t, "no_slices", forecast=(times, zeta))
            self.timings["plan_ms"].append((t_fc - t_start) * 1e3)
            return False
        # eta = [p; R e1; R e2] in NumPy (pose9_from_pR's checks and torch ops took ~30 us); the planner
        # takes the arrays as they are (tensors made here went back to arrays in it: ~10 us a plan)
        hand_eta = np.concatenate((p_arm, R_arm[:, 0], R_arm[:, 1]))
        slice_t = times[idx]
        slice_R = np.empty((n, 3, 3))
        _slices.quat_matrices(zeta[:, 3:7], idx, n, slice_R)
        slice_v = self._palm_velocity(zeta[idx], slice_R)
        plan = self.planner.plan(slice_t, pos[idx], slice_R, slice_v, hand_eta)
        feasible = plan.feasible and self._within_reach(plan.eta)
        restart = cfg.restart_search and self.target is None
        if not feasible and restart:
            again = self._restarted_plan(slice_t, pos[idx], slice_R, slice_v)
            if again is not None:
                plan, feasible = again, True
                self.n_restarted += 1
        t_plan = time.perf_counter()
        self.n_plans += 1
        if self.first_plan_time is None:
            self.first_plan_time = float(t)
        chosen = None
        self._refused_excess = math.inf
        t_late = 0.0  # s of the restart after the joint check (restart_search)
        sampling = self._samples is not None and self.target is None
        if feasible:
            self.n_feasible += 1
            self.ever_feasible = True
            chosen = self._reachable_slice(plan, slice_t, float(t), late_ok=not sampling)
            if chosen is None and restart:
                t_again = time.perf_counter()
                again = self._restarted_plan(slice_t, pos[idx], slice_R, slice_v)
                t_late = time.perf_counter() - t_again  # a planner call: timed as one
                late = (
                    None if again is None else self._reachable_slice(again, slice_t, float(t), not sampling)
                )
                if late is not None:
                    plan, chosen = again, late
                    self.n_restarted += 1
        self.last_plan = plan
        if sampling and (chosen is None or chosen.excess > 0.0):
            sampled = self._sampled_slice(slice_t, pos[idx], slice_R, slice_v, float(t), p_arm, R_arm, J_arm)
            if sampled is not None and (chosen is None or sampled.excess < chosen.excess):
                chosen = sampled
            limit = self.cfg.joint_reach.first_target_excess
            if chosen is not None and chosen.excess > (0.0 if limit is None else limit):
                chosen = None
            if chosen is not None:
                self.ever_feasible = True
                self.n_sampled += chosen is sampled
        if chosen is not None:
            self._set_target(chosen, plan, pos[idx], slice_R)
        elif feasible:
            self.n_not_in_time += 1
        followed, self._follow_outcome = False, None
        if chosen is None and self.cfg.follow_object:  # the plan did not replace the target
            followed = self._follow_object(times, zeta, float(t))
        t_end = time.perf_counter()
        if self.trace is not None:
            if chosen is not None:
                self._record(t, "set", chosen.excess, (times, zeta))
            else:
                kind = "followed" if followed else "not_in_time" if feasible else "infeasible"
                late = (
                    self._refused_excess
                    if kind == "not_in_time" and math.isfinite(self._refused_excess)
                    else None
                )
                self._record(t, kind, late, forecast=(times, zeta))
        self.timings["planner_ms"].append((t_plan - t_fc + t_late) * 1e3)
        self.timings["joint_check_ms"].append((t_end - t_plan - t_late) * 1e3)
        self.timings["plan_ms"].append((t_end - t_start) * 1e3)
        return True

    def _restarted_plan(
        self, ts: np.ndarray, obj_p: np.ndarray, obj_R: np.ndarray, obj_v: np.ndarray
    ) -> PlanResult | None:
        """``restart_search``: the plan of the slices ``ts (T,)``, ``obj_p (T, 3)``, ``obj_R (T, 3, 3)``, ``obj_v
        (T, 3)`` from the next start in turn, if it is feasible within reach; else None."""
        starts = self._reach_starts()[1:]  # the ready palm is where the loop's own plans start near
        start = starts[self._restart_next % len(starts)]
        self._restart_next += 1
        plan = self.planner.plan(ts, obj_p, obj_R, obj_v, start)
        return plan if plan.feasible and self._within_reach(plan.eta) else None

    def _reach_starts(self) -> np.ndarray:
        """``(1 + L, 9)`` the hand poses a search is started from when one start is not enough (restart_search,
        :meth:`catchable`): the ready posture's palm, then the reach components' means, nearest it first."""
        if self._starts is None:
            p_home, R_home, _ = self.kin.fk_jacobian(self.home)
            home9 = np.concatenate((p_home, R_home[:, 0], R_home[:, 1]))
            means = self.planner.reach.means.detach().to(torch.float64).numpy()
            order = np.argsort(((means - home9) ** 2).sum(axis=1), kind="stable")
            self._starts = np.concatenate((home9[None], means[order]))
        return self._starts

    def _record(
        self, t: float, kind: str, excess: float | None = None,
        forecast: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> None:  # fmt: skip
        """Append a decision at ``t`` to :attr:`trace` (if it is on), with the target as it is after it and the
        object's pose at its t* in this measurement's ``forecast`` (``times (T,)``, ``zeta (T, 14)``)."""
        if self.trace is None:
            return
        d: dict[str, Any] = {"t": float(t), "kind": kind}
        tgt = self.target
        if tgt is not None:
            d.update(
                t_star=float(tgt.t), palm_p=tgt.p.numpy().copy(), palm_R=tgt.R.numpy().copy(),
                object_p=None if tgt.object_p is None else np.array(tgt.object_p),
                object_R=None if tgt.object_R is None else np.array(tgt.object_R), newest_t=None, newest_p=None,
                newest_R=None,
            )  # fmt: skip
            k = None if forecast is None else self._slice_at(forecast[0], tgt.t)
            if k is not None:
                times, zeta = forecast
                d["newest_t"], d["newest_p"] = float(times[k]), zeta[k, :3].copy()
                d["newest_R"] = _quat_matrices(zeta[k : k + 1, 3:7])[0]
        if excess is not None:
            d["excess"] = float(excess)
        if kind in ("followed", "not_in_time", "infeasible") and self._follow_outcome is not None:
            d["follow"] = self._follow_outcome
            if self._follow_outcome == "infeasible":
                d["follow_failed"] = self._follow_failed
        self.trace.decisions.append(d)

    def _set_target(self, choice: _Choice, plan: PlanResult, obj_p: np.ndarray, obj_R: np.ndarray) -> None:
        """Make ``choice`` the target; ``obj_p (T, 3)``, ``obj_R (T, 3, 3)``: the planned slices' object poses."""
        e = choice.eta.numpy()  # NumPy: torch's gram_schmidt and clone took ~0.15 ms of a plan
        self.target = Target(
            p=torch.from_numpy(e[:3].copy()), R=torch.from_numpy(_gram_schmidt(e[3:6], e[6:9])), t=choice.t,
            plan=plan, object_p=obj_p[choice.k].copy(), object_R=obj_R[choice.k],
        )  # fmt: skip

    def _slice_at(self, times: np.ndarray, t_star: float) -> int | None:
        """The forecast slice of ``times (T,)`` nearest ``t_star``, if within half a slice of it; else None."""
        k = int(np.argmin(np.abs(times - t_star)))
        return k if abs(times[k] - t_star) <= 0.5 * self.cfg.forecast_dt + 1e-9 else None

    def _follow_object(self, times: np.ndarray, zeta: np.ndarray, t: float) -> bool:
        """``follow_object``: move the target with the object's new forecast pose at t*; whether it moved.

        Why it did or did not is left in ``_follow_outcome`` (one of :data:`FOLLOW_OUTCOMES`, for the trace).
        """
        tgt = self.target
        if tgt is None or tgt.object_p is None:
            self._follow_outcome = "no_target"
            return False
        k = self._slice_at(times, tgt.t)
        if k is None:
            self._follow_outcome = "past_forecast"
            return False
        R_obj = _quat_matrices(zeta[k : k + 1, 3:7])[0]
        D = R_obj @ tgt.object_R.T  # the object's change of pose at t*, applied to the palm
        shift = zeta[k, :3] - tgt.object_p
        if float(shift @ shift) < _FOLLOW_MIN_SHIFT**2 and float(np.trace(D)) > _FOLLOW_MIN_TRACE:
            self._follow_outcome = "unchanged"
            return False  # the forecast barely moved: no correction worth an IK
        p = D @ (tgt.p.numpy() - tgt.object_p) + zeta[k, :3]
        R = D @ tgt.R.numpy()
        eta = np.concatenate((p, R[:, 0], R[:, 1]))
        t_star = float(times[k])
        v_obj = self._palm_velocity(zeta[k : k + 1], R_obj[None])[0]
        if not self._within_reach(eta):
            self._follow_outcome = "out_of_reach"
        elif not self.planner.pose_feasible(
            eta, zeta[k, :3], R_obj, v_obj, palm_d=self.cfg.follow_palm_d
        ):  # a few us (arrays), before the IK
            self._follow_outcome = "infeasible"
            if self.trace is not None:  # which of the planner's rules the moved pose breaks
                self._follow_failed = self.planner.pose_figures(
                    eta, zeta[k, :3], R_obj, v_obj, palm_d=self.cfg.follow_palm_d
                ).failed
        elif not self._in_time(eta, t_star, t, late=self.cfg.follow_late, slack=True):
            self._follow_outcome = "not_in_time"
        else:
            self._follow_outcome = "moved"
            self.target = Target(
                p=torch.from_numpy(p), R=torch.from_numpy(R), t=t_star, plan=tgt.plan,
                object_p=zeta[k, :3].copy(), object_R=R_obj,
            )  # fmt: skip
            self.n_followed += 1
            return True
        return False

    def _palm_velocity(self, zeta: np.ndarray, R: np.ndarray) -> np.ndarray:
        """``(T, 3)`` the velocity eq. 12 opposes (``palm_velocity``) on states ``zeta (T, 14)`` with rotations ``R``."""
        if self._grasp_point is None:
            return zeta[:, 7:10]
        return point_velocity(zeta[:, 7:10], zeta[:, 3:7], zeta[:, 10:14], R, self._grasp_point)

    def _target_allowance(self, t: float) -> float:
        """How late (s of joint time, ``joint_reach.target_slack``) a replacement of the target may be at ``t``:
        the target's own excess over its time left plus the slack where the target is late, else 0."""
        jr = self.cfg.joint_reach
        tgt = self.target
        if jr is None or jr.target_slack is None or tgt is None:
            return 0.0
        if self._allowance[0] == (t, tgt.t):  # once per measurement: a plan and a follow check share it
            return self._allowance[1]
        R = tgt.R.numpy()
        eta = np.concatenate((tgt.p.numpy(), R[:, 0], R[:, 1]))
        need = np.full(1, np.inf)
        self._first_in_time(eta[None], np.array([-np.inf]), need)  # never in time: only its need
        excess = need[0] - jr.speed_fraction * (tgt.t - t - self.cfg.motion.arrival_lead)
        allow = excess + jr.target_slack if math.isfinite(excess) and excess > 0.0 else 0.0
        self._allowance = ((t, tgt.t), max(allow, 0.0))
        return self._allowance[1]

    def _in_time(
        self, eta: np.ndarray, t_star: float, t: float, late: float = 0.0, slack: bool = False
    ) -> bool:
        """Whether the arm gets from its commanded joints to the pose ``eta (9,)`` by ``t*`` (``joint_reach``),
        or at most ``late`` seconds after; with ``slack``, or at most :meth:`_target_allowance` after (looked up
        only if it is not in time otherwise: it costs the target's own check)."""
        jr = self.cfg.joint_reach
        if jr is None:
            return True
        budget = t_star - t - self.cfg.motion.arrival_lead
        need = np.full(1, np.inf)
        if self._first_in_time(eta[None], np.array([budget + late]), need) == 0:
            return True
        if not slack or not math.isfinite(need[0]):  # (not reached: no need of the target's own check)
            return False
        # Late by no more than the allowance, in the units _first_choice compares it in (need - fraction x budget);
        # an allowance below ``late`` passes nothing the check above did not.
        return need[0] - jr.speed_fraction * budget <= self._target_allowance(t)

    def _first_in_time(self, etas: np.ndarray, budgets: np.ndarray, needs: np.ndarray | None = None) -> int:
        """:meth:`ArmKinematics.first_in_time` from the commanded joints with ``joint_reach``'s options;
        ``budgets (K,)`` are the times left (``t* - t - arrival_lead``), scaled here by ``speed_fraction``."""
        jr = self.cfg.joint_reach
        return self.kin.first_in_time(
            self.q_cmd, etas, jr.speed_fraction * budgets, jr.iters, self.vel_limits, jr.pos_tol, jr.rot_tol,
            needs, jr.null_gain,
        )  # fmt: skip

    def _reachable_slice(
        self, plan: PlanResult, ts: np.ndarray, t: float, late_ok: bool = True
    ) -> _Choice | None:
        """The most likely feasible slice whose pose the arm can get to in time; ``ts (T,)``: the plan's slice
        times.

        The reachable-space density says a pose is reachable by *some* configuration; the arm has to
        get there from the one it is in. From the commanded joints, ``joint_reach.iters`` DLS updates
        solve for the pose; it is taken if they converge and no joint needs more than
        ``speed_fraction`` of the time left (``t* - t - arrival_lead``) at its velocity limit. The
        planner's choice is tried first, then the other feasible slices by likelihood, at most
        ``joint_reach.candidates`` in all. None: none passes (the current target is kept).
        Without ``joint_reach`` the planner's choice is returned.

        Without a target and none in time, the least late candidate is returned instead if it is at most
        ``first_target_excess`` late; with ``late_ok`` False, whatever its lateness (``excess`` says it,
        for the caller to weigh against other candidates).
        """
        jr = self.cfg.joint_reach
        if jr is None:
            return _Choice(float(plan.t), plan.eta.to(torch.float64), int(plan.index), 0.0)
        # Compiled, on views of the plan's tensors (in NumPy and lists the ranking took ~25 us). Slices with
        # no time left at all are not worth an IK.
        cand = np.empty(len(ts), dtype=np.int64)
        n = _slices.candidate_slices(
            plan.slice_feasible.numpy(), plan.slice_log_likelihood.numpy(), int(plan.index), ts,
            t + self.cfg.motion.arrival_lead, jr.candidates, cand,
        )  # fmt: skip
        cand = cand[:n]
        etas = plan.slice_eta.numpy()[cand].astype(np.float64)
        ok = self._within_reach_many(etas)
        cand, etas = cand[ok], etas[ok]
        if cand.size == 0:
            return None
        return self._first_choice(cand, etas, ts[cand], t, late_ok)

    def _first_choice(
        self, cand: np.ndarray, etas: np.ndarray, ts: np.ndarray, t: float, late_ok: bool
    ) -> _Choice | None:
        """The first of the poses ``etas (K, 9)`` at slices ``cand (K,)`` (times ``ts (K,)``) the arm gets to
        in time from ``t``, else, without a target, the least late one as :meth:`_reachable_slice` says."""
        jr = self.cfg.joint_reach
        budgets = ts - (t + self.cfg.motion.arrival_lead)
        needs = np.full(len(cand), np.inf)
        i = self._first_in_time(etas, budgets, needs)
        excess = needs - jr.speed_fraction * budgets
        if i != 0 and self.target is not None and jr.target_slack is not None:
            # The first candidate no later than the target plus the slack, if before the first in time (the
            # needs of those before it are known). Looked up only then: it costs the target's own check.
            tried = len(cand) if i < 0 else i
            within = np.flatnonzero(excess[:tried] <= self._target_allowance(t))
            if within.size:
                i = int(within[0])
        if i < 0 and self.target is None and (jr.first_target_excess is not None or not late_ok):
            # No target yet and none in time: the arm standing still misses for certain, so it starts
            # toward the pose it is least late for, if not later than first_target_excess.
            k = int(np.argmin(excess))
            if np.isfinite(excess[k]) and (not late_ok or excess[k] <= jr.first_target_excess):
                i = k
        if i < 0:
            if self.trace is not None:
                self._refused_excess = min(self._refused_excess, float(excess.min()))
            return None
        return _Choice(float(ts[i]), torch.from_numpy(etas[i]), int(cand[i]), float(excess[i]))

    def _sampled_slice(
        self, ts: np.ndarray, pos: np.ndarray, R: np.ndarray, v: np.ndarray, t: float,
        p_arm: np.ndarray, R_arm: np.ndarray, J: np.ndarray,
    ) -> _Choice | None:  # fmt: skip
        """``joint_reach.samples``: the first grasp sample the arm gets to in time, else the least late one.

        The samples are moved to up to ``sample_slices`` of the planned slices ``ts (T,)`` with time left
        (object poses ``pos (T, 3)``, ``R (T, 3, 3)``, velocities ``v (T, 3)`` of eq. 12), kept where
        they are feasible (the palm cone, the wrist shell, the reach threshold; the grasp threshold holds
        by construction) and within reach, and ranked by a linearized joint time from the commanded
        joints: ``max_i |dq_i| / vmax_i`` with ``dq = V (J V)^+ dx``, ``J (6, 7)`` the palm Jacobian there
        and ``dx`` the pose error from the palm ``(p_arm, R_arm)``. The ``sample_checks`` nearest are
        checked by DLS as the planner's candidates are. None: no sample is feasible.
        """
        jr, planner = self.cfg.joint_reach, self.planner
        left = np.flatnonzero(ts - t - self.cfg.motion.arrival_lead > 0.0)
        if left.size == 0:
            return None
        sel = np.unique(
            left[np.linspace(0, left.size - 1, min(jr.sample_slices, left.size)).round().astype(np.int64)]
        )
        S = self._samples.shape[0]
        etas = planner.moved_samples(self._samples, pos[sel], R[sel]).reshape(-1, 9)
        k = np.repeat(sel, S)
        ok = self._within_reach_many(etas) & planner.samples_feasible(etas, v[k])
        etas, k = etas[ok], k[ok]
        if k.size == 0:
            return None
        # linearized joint time: the joint-velocity-scaled Jacobian's damped pseudo-inverse
        Rt = np.empty((k.size, 3, 3))
        Rt[:, :, 0], Rt[:, :, 1] = etas[:, 3:6], etas[:, 6:9]
        Rt[:, :, 2] = _cross(etas[:, 3:6], etas[:, 6:9])
        dx = np.concatenate((etas[:, :3] - p_arm, _log_rotations(Rt @ R_arm.T)), axis=1)
        JV = J * self.vel_limits
        A = _spd_solve(JV @ JV.T + _PROXY_DAMPING * np.eye(6), JV)  # (6, 7): u = dx @ A
        need = np.abs(dx @ A).max(axis=1)
        budget = jr.speed_fraction * (ts[k] - t - self.cfg.motion.arrival_lead)
        order = np.argsort(need - budget, kind="stable")[: _SAMPLE_SHORTLIST * jr.sample_checks]
        etas, k = etas[order], k[order]
        ok = planner.samples_feasible(etas, v[k], planner.reach_log_prob(etas))
        etas, k = etas[ok][: jr.sample_checks], k[ok][: jr.sample_checks]
        if k.size == 0:
            return None
        return self._first_choice(k, etas, ts[k], t, late_ok=False)

    def _catch_window(self) -> float:
        """Forecast horizon (s): the full one, or until the ballistic flight of the estimate has left the
        slice sphere (after entering it) or reached the floor, plus ``horizon_margin``."""
        cfg = self.cfg
        if cfg.horizon_margin is None:
            return cfg.forecast_horizon
        x = self.ekf.zeta_numpy()
        t, fall = self._window_grid
        # compiled: the same grid in NumPy took ~50 us
        i = _slices.window_end(x, t, fall, cfg.max_slice_distance**2, cfg.floor_z)
        if i < 0:
            return cfg.forecast_horizon
        return float(min(cfg.forecast_horizon, t[i] + cfg.horizon_margin))

    def set_true_flight(self, flight: Any) -> None:
        """Give the true free flight of this throw, for ``forecast_source: truth`` (a diagnostic).

        Call after :meth:`reset` (which forgets it). The flight is the object's state without the robot
        (e.g. :meth:`torchcatch.sim.catching_env.CatchingEnv.free_flight`): what a perfect forecast would
        predict.

        Args:
            flight: a :class:`~torchcatch.sim.throws.Flight` (``t``, ``pos``, ``quat``, ``vel``,
                ``quat_dot`` on a uniform time grid from 0).

        Raises:
            ShapeError: arrays of mismatched lengths, or fewer than 2 states.
        """
        t = np.asarray(flight.t, dtype=np.float64)
        zeta = np.concatenate(
            [flight.pos, flight.quat, flight.vel, flight.quat_dot], axis=-1, dtype=np.float64
        )
        if t.ndim != 1 or t.shape[0] < 2 or zeta.shape != (t.shape[0], 14):
            raise ShapeError(
                f"the true flight needs T >= 2 times and (T, 14) states, got t {t.shape}, states {zeta.shape}"
            )
        self._true = (float(t[0]), float(t[1] - t[0]), torch.from_numpy(zeta))

    def catchable(self, flight: Any, slices: tuple[torch.Tensor, ...] | None = None) -> bool:
        """Whether the true flight ever enters the catchable space: the paper's test for excluding a throw.

        The planner is run on the whole flight (every ``forecast_dt`` from release to the floor, the
        slices the loop would plan on: within ``max_slice_distance``, above ``min_catch_height``); the
        throw is catchable if a slice is feasible (both thresholds, the palm cone, the wrist shell) with
        its palm within ``max_palm_reach``. Neither the forecast nor the arm's speed enter: a throw that
        passes through the space counts, whether or not the loop gets there. The ascent is local (it starts
        from the product component nearest the hand), so it is started from the ready posture's palm and
        from each reach component's mean (every hand pose the arm can be in), on every slice (no slice
        pruning), until one finds a feasible slice: from the ready palm alone, 2 of 23 throws judged
        unreachable in 50 had feasible slices. Call after :meth:`reset`.

        Args:
            flight: the throw's :class:`~torchcatch.sim.throws.Flight` without the robot.
            slices: its :func:`true_flight_slices` with this catcher's options, if the caller has them.
        """
        planner = self.planner.with_search_options(prune_slices=False, slice_stride=1)
        if slices is None:  # the same for every start
            slices = true_flight_slices(self.cfg, flight, grasp_point=self._grasp_point)
        if slices is None:
            return False
        for hand in self._reach_starts():
            plan = planner.plan(*slices, hand)
            if self._within_reach_many(plan.slice_eta[plan.slice_feasible]).any():
                return True
        return False

    def _true_state(self, t: float) -> np.ndarray:
        """``(14,)`` the true free flight's state at ``t``, linear between its grid points (unit quaternion)."""
        t0, step, zeta = self._true
        u = min(max((t - t0) / step, 0.0), zeta.shape[0] - 1.0)
        i = min(int(u), zeta.shape[0] - 2)
        w = u - i
        x = ((1.0 - w) * zeta[i] + w * zeta[i + 1]).numpy().astype(np.float64)
        x[3:7] /= np.linalg.norm(x[3:7])
        return x

    def _forecast_from(self, x: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
        """``(t (T,), zeta (T, 14))``: the learned dynamics forecast from the state ``x (14,)`` at ``t``, on the
        loop's slices and steps (``forecast_source: true_state``)."""
        cfg = self.cfg
        return forecast_numpy(
            self.dynamics,
            x,
            self._catch_window(),
            cfg.forecast_dt,
            t,
            cfg.forecast_step,
            cfg.forecast_kernel_dtype,
        )

    def _true_forecast(self, t: float) -> Forecast:
        """The true flight from ``t`` on, every ``forecast_dt`` for ``forecast_horizon`` (to its end)."""
        t0, step, zeta = self._true
        cfg = self.cfg
        n = int(math.floor(cfg.forecast_horizon / cfg.forecast_dt + 1e-9)) + 1
        times = t + cfg.forecast_dt * np.arange(n)
        idx = np.rint((times - t0) / step).astype(np.int64)
        keep = idx < zeta.shape[0]
        if not keep.any():  # past the end of the flight: one last slice, below the floor anyway
            keep[0], idx[0] = True, zeta.shape[0] - 1
        idx = torch.from_numpy(idx[keep])
        return Forecast(torch.as_tensor(t0 + step * idx.to(torch.float64)), zeta[idx][None])

    def _within_reach_many(self, etas: torch.Tensor | np.ndarray) -> np.ndarray:
        """Whether each planned palm position (``etas[:, :3]``, ``etas (K, 9)``) lies within
        ``max_palm_reach`` of the shoulder and above ``min_catch_height``, as a boolean ``(K,)``.

        The reachable-space GMM is a smooth density and leaks past the edge of the workspace; a palm
        target beyond the stretched arm would leave the IK stuck short of it (the elbow straight), and
        one near the floor puts the hand on it.
        """
        etas = as_float64(etas).reshape(-1, 9)
        out = np.empty(etas.shape[0], dtype=np.bool_)
        cfg = self.cfg
        _slices.within_reach(  # compiled: in NumPy its ~6 calls took ~40 us
            etas, self._reach_center, math.inf if cfg.max_palm_reach is None else cfg.max_palm_reach,
            -math.inf if cfg.min_catch_height is None else cfg.min_catch_height, out,
        )  # fmt: skip
        return out

    def _within_reach(self, eta: torch.Tensor | np.ndarray) -> bool:
        """:meth:`_within_reach_many` of one pose ``eta (9,)``."""
        return bool(self._within_reach_many(eta)[0])

    # ------------------------------------------------------------------ desired palm pose and IK state
    @property
    def p_des(self) -> torch.Tensor:
        """(3,) desired palm position of the timed DS, m (a copy)."""
        return torch.from_numpy(self._p.copy())

    @property
    def R_des(self) -> torch.Tensor:
        """(3, 3) desired palm rotation (a copy)."""
        return torch.from_numpy(self._R.copy())

    @property
    def q_ik(self) -> torch.Tensor:
        """(1, 7) the IK's joint angles, before the filter, rad (a copy)."""
        return torch.from_numpy(self._q.copy())[None]

    @torch.no_grad()
    def control(self, t: float) -> tuple[np.ndarray, float]:
        """The 500 Hz part: timed DS toward the target, CDS fingers, IK step, filter, velocity clip.

        Returns:
            ``(q (7,), synergy)``: joint position targets and the finger command (0 open, 1 closed).
        """
        cfg, m = self.cfg, self.cfg.motion
        dt = cfg.control_dt
        tgt = self.target
        if tgt is not None:
            if tgt is not self._tgt_np[0]:
                self._tgt_np = (tgt, tgt.p.numpy().astype(np.float64), tgt.R.numpy().astype(np.float64))
            _, tp, tR = self._tgt_np
            time_left = tgt.t - m.arrival_lead - t
            if m.approach == "joint":
                self._joint_approach(tgt, tp, tR)
            else:
                self._ds_approach(tp, tR, time_left)
            # Fingers: one tick of Algorithm 1 (CDS.step with the timed hand velocity), on the frozen
            # inference and slave models: xi_f~ = E[xi_f | |x + x_dot dt|], xi_f += alpha f_f(beta (xi_f - xi_f~)) dt.
            c = self.cds.config
            step = self._p - tp  # x + x_dot dt, in base axes (same norm in either frame)
            psi = np.array([math.sqrt(float(step @ step))])
            f_dot = self._slave_np(c.beta * (self._xi_f[0] - self._inference_np(psi)))
            self._xi_f = np.clip(self._xi_f + c.alpha * f_dot * dt, 0.0, 1.0)
            s = float(1.0 - self._xi_f[0, 0])
            if m.close_lead is not None:
                if t >= tgt.t - m.close_lead:
                    s = 1.0
                elif m.preshape is not None:
                    s = min(s, m.preshape)
            self.synergy = min(max(s, 0.0), 1.0)
        self._tick += 1
        if tgt is None or m.approach == "ds":
            self._q = self.kin.dls_step(self._q, self._p, self._R, iters=m.ik_iters)
        q_f = self.filter.step_numpy(self._q)
        q_prev = self.q_cmd
        self.q_cmd = self._clip(q_f, q_prev, dt, self.vel_limits)
        self.at_velocity_limit = bool(
            np.any(np.abs(self.q_cmd - q_prev) >= self.vel_limits * dt * (1 - 1e-6))
        )
        self.at_joint_limit = bool(
            np.any(self._q <= self.kin.lower + 1e-6) or np.any(self._q >= self.kin.upper - 1e-6)
        )
        if self.trace is not None and tgt is not None:
            p_cmd, R_cmd, _ = self.kin.fk_jacobian(self.q_cmd)
            _, tp, tR = self._tgt_np
            self.trace.ticks.append((float(t), float(np.linalg.norm(p_cmd - tp)), _angle_deg(tR, R_cmd)))
        if m.servo_lead > 0.0:  # velocity feed-forward: the servo's lag behind a ramp taken out
            lead = self.q_cmd + (m.servo_lead / dt) * (self.q_cmd - q_prev)
            return np.clip(lead, self.kin.lower, self.kin.upper), self.synergy
        return self.q_cmd.copy(), self.synergy

    def _joint_approach(self, tgt: Target, tp: np.ndarray, tR: np.ndarray) -> None:
        """``approach: joint``: one tick of the IK state straight toward the target's DLS solution, every
        joint synchronized at ``joint_speed_fraction`` of its limit; the desired palm follows by FK."""
        m = self.cfg.motion
        if self._joint_goal[0] is not tgt:  # a new target: solve for it from where the IK state is
            self._joint_goal = (tgt, self.kin.dls_step(self._q, tp, tR, iters=m.joint_iters))
        goal = self._joint_goal[1]
        d = goal - self._q
        ticks = float(np.max(np.abs(d) / (m.joint_speed_fraction * self.vel_limits * self.cfg.control_dt)))
        if ticks <= 1.0:  # there: from now on one DLS update a tick refines the solution
            self._q = goal
            self._joint_goal = (tgt, self.kin.dls_step(goal, tp, tR, iters=1))
        else:
            self._q = self._q + d / ticks
        self._p, self._R, _ = self.kin.fk_jacobian(self._q)

    def _ds_approach(self, tp: np.ndarray, tR: np.ndarray, time_left: float) -> None:
        """``approach: ds``: one tick of the timed position and orientation DS moving the desired palm."""
        m, dt = self.cfg.motion, self.cfg.control_dt
        update = self._tick % m.timing_period == 0 and time_left > dt
        # Position: x = p - p* (base or target axes).
        e = self._p - tp
        x = tR.T @ e if m.position_frame == "target" else e
        if update:
            zero = torch.zeros(3, dtype=torch.float64)
            x_dot = self.position_timing.step(torch.from_numpy(x), zero, time_left).x_dot.numpy()
        else:
            x_dot = self.position_timing.boost * self._position_np(x)
        x_dot = _no_overshoot(x, x_dot, dt)
        v = _cap_speed(tR @ x_dot if m.position_frame == "target" else x_dot, m.max_speed)
        self._p = self._p + v * dt
        # Orientation: xi_o = log(R*^T R), in the target frame.
        xi_o = _log_rotation(tR.T @ self._R)
        if update:
            zero = torch.zeros(3, dtype=torch.float64)
            w = self.orientation_timing.step(torch.from_numpy(xi_o), zero, time_left).x_dot.numpy()
        else:
            w = self.orientation_timing.boost * self._orientation_np(xi_o)
        w = _cap_speed(_no_overshoot(xi_o, w, dt), m.max_angular_speed)
        self._R = tR @ _exp_rotation(xi_o + w * dt)


# ---------------------------------------------------------------------- outcome of a throw
@dataclasses.dataclass
class ClassifyConfig:
    """Thresholds of the success rule and the failure classes.

    Attributes:
        hold_time: the object must be held this long after the planned catch time t* (s).
        held_window: at the check the hand contact may have flickered: the object counts as held if it
            touched the hand in any of the last this-many seconds and the floor in none of them (s).
        late_position: the arm was late if the palm was farther than this from the planned position
            at t* (m).
        late_angle_deg: ... or its orientation more than this from the planned one (deg).
        torque_steps: a motor saturated for this many consecutive control ticks of the approach (before
            t* and before the first hand contact: the impact's own spike is not a limit) counts as a
            torque limit.
        velocity_steps: a joint commanded at its velocity limit for this many consecutive ticks of the
            approach counts as a velocity limit (the arm could not move faster).
        max_time: the episode ends here if nothing was planned (s).
        unreachable_from: what decides that a throw is ``unreachable`` (excluded): ``"flight"``, its true
            flight never entered the catchable space (:meth:`Catcher.catchable`; the paper excluded the
            throws that never entered the reachable space), or ``"loop"``, no plan of the loop was ever
            feasible (a forecast error can then count a throw that was never catchable, or exclude one
            that was).
    """

    hold_time: float = 1.0
    held_window: float = 0.02
    late_position: float = 0.03
    late_angle_deg: float = 20.0
    torque_steps: int = 5
    velocity_steps: int = 25
    max_time: float = 2.0
    unreachable_from: Literal["flight", "loop"] = "flight"

    def __post_init__(self) -> None:
        if self.unreachable_from not in ("flight", "loop"):
            raise ConfigError(
                f"key 'unreachable_from': unknown choice {self.unreachable_from!r}; valid choices: 'flight', 'loop'"
            )
        _check_keys(
            self, ("hold_time", "held_window", "late_position", "late_angle_deg", "max_time"),
            ("torque_steps", "velocity_steps"),
        )  # fmt: skip


@dataclasses.dataclass
class ThrowResult:
    """Outcome of one throw.

    Attributes:
        outcome: ``"success"`` or one of :data:`FAILURE_CLASSES`.
        success: ``outcome == "success"``.
        catch_time: t* of the last plan followed (s), or None.
        plans: planner runs; feasible_plans: those with a feasible slice.
        hand_contact_time: first time the object touched the hand (s), or None.
        floor_contact_time: first time the object touched the floor (s), or None.
        palm_error_at_catch: palm distance to the planned position at t* (m), or None.
        palm_angle_at_catch_deg: palm angle to the planned orientation at t* (deg), or None.
        palm_error_at_contact: the same at the first hand contact (m), or None without one.
        palm_angle_at_contact_deg: the same (deg).
        contact_velocity_palm: the object's velocity (m/s) in the palm frame (+x the normal, +z toward the
            finger tips) at the tick before the first hand contact: which way it met the hand
            (:func:`contact_direction`). None without a contact, or one without a target or more than
            0.15 s before t*.
        first_contact_parts: the parts of the hand (``palm``, ``finger``, ``thumb``) the object touched at its
            first hand contact (:func:`first_touch` names it); None without a contact.
        joint_limit: an arm joint reached its hard range on the approach; torque_limit: a motor
            saturated for ``torque_steps`` ticks on the approach; velocity_limit: a joint ran at its
            velocity limit for ``velocity_steps`` ticks on the approach (the approach: before t* and
            before the first hand contact).
        torque_saturated_ticks: ticks of the approach with a saturated motor;
        torque_saturated_ticks_impact: ticks with one from the first hand contact on;
        torque_saturated_joints: the motors (0-6) saturated on the approach;
        first_torque_saturation_time: when a motor first saturated (s), or None;
        velocity_limited_ticks: ticks of the approach with a joint at its velocity limit.
        robot_floor_time: first time an arm link or the hand touched the floor (s), or None.
        first_target_distance: palm distance to the first followed target when it was set (m);
        first_target_lead: its t* minus the time it was set (s).
        catchable: the true flight entered the catchable space (:meth:`Catcher.catchable`); None when
            not checked (``unreachable_from: loop``).
        loop_feasible: a plan of the loop itself was feasible (on its forecasts).
        targets_followed: targets moved with the object (``follow_object``).
        targets_sampled: targets set from grasp samples (``joint_reach.samples``).
        plans_restarted: plans taken from another start than the arm's palm (``restart_search``).
        plans_not_in_time: feasible plans of which no slice could be reached in time from the arm's
            joints (``joint_reach``), so the target was not changed.
        stage_ms: median time of each stage of a measurement (``ekf_ms``, ``forecast_ms``,
            ``planner_ms``, ``joint_check_ms``) over this throw, ms.
        plan_ms: per-measurement times of EKF + forecast + planner; tick_ms: per-tick control times.
        steps: control ticks simulated.
        warnings: MuJoCo warnings, by name.
        frames: rendered RGB frames (when asked for).
        snapshots: ``(t, qpos)`` of the whole scene every ``snapshot_every`` ticks (when asked for), to render
            afterwards (:meth:`~torchcatch.sim.catching_env.CatchingEnv.render_state`).
    """

    outcome: str
    success: bool
    catch_time: float | None
    plans: int
    feasible_plans: int
    hand_contact_time: float | None
    floor_contact_time: float | None
    palm_error_at_catch: float | None
    palm_angle_at_catch_deg: float | None
    joint_limit: bool
    torque_limit: bool
    plan_ms: list[float]
    tick_ms: list[float]
    steps: int
    warnings: dict[str, int]
    palm_error_at_contact: float | None = None
    palm_angle_at_contact_deg: float | None = None
    contact_velocity_palm: list[float] | None = None
    first_contact_parts: list[str] | None = None
    velocity_limit: bool = False
    torque_saturated_ticks: int = 0
    torque_saturated_ticks_impact: int = 0
    torque_saturated_joints: list[int] = dataclasses.field(default_factory=list)
    first_torque_saturation_time: float | None = None
    velocity_limited_ticks: int = 0
    robot_floor_time: float | None = None
    first_target_distance: float | None = None
    first_target_lead: float | None = None
    catchable: bool | None = None
    loop_feasible: bool = False
    plans_not_in_time: int = 0
    targets_followed: int = 0
    targets_sampled: int = 0
    plans_restarted: int = 0
    stage_ms: dict[str, float] = dataclasses.field(default_factory=dict)
    frames: list[np.ndarray] = dataclasses.field(default_factory=list)
    snapshots: list[tuple[float, np.ndarray]] = dataclasses.field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        """The scalar fields, for JSON."""
        skip = ("plan_ms", "tick_ms", "frames", "snapshots")
        return {k: v for k, v in dataclasses.asdict(self).items() if k not in skip}


_CONTACT_WINDOW = 0.15  # s before t*: from then on the loop keeps the object's velocity in the palm frame
_CONTACT_SIDEWAYS = 0.4  # a component of more than 0.4 of the speed along an axis of the palm plane: along it


def contact_direction(v_palm: Sequence[float] | np.ndarray) -> str:
    """Which way an object met the hand, from its velocity ``v_palm (3,)`` in the palm frame
    (:attr:`ThrowResult.contact_velocity_palm`): ``toward_tips`` or ``toward_wrist`` when its component
    along the fingers (+z) is more than 0.4 of its speed, else ``across`` when the one across the palm
    (y) is, else ``head_on``."""
    v = np.asarray(v_palm, dtype=np.float64)
    if v.shape != (3,) or not np.isfinite(v).all():
        raise ShapeError(f"v_palm must be a finite (3,) velocity, got {v!r}")
    s = float(np.linalg.norm(v))
    if s == 0.0:
        return "head_on"
    if abs(v[2]) > _CONTACT_SIDEWAYS * s:
        return "toward_tips" if v[2] > 0.0 else "toward_wrist"
    return "across" if abs(v[1]) > _CONTACT_SIDEWAYS * s else "head_on"


def first_touch(parts: Sequence[str]) -> str:
    """Which part of the hand an object touched first (:data:`FIRST_TOUCHES`), from the parts it touched at its
    first hand contact (:attr:`ThrowResult.first_contact_parts`): that part, or ``several`` at once."""
    parts = list(parts)
    bad = [p for p in parts if p not in FIRST_TOUCHES[:-1]]
    if not parts or bad:
        raise DataError(
            f"first contact parts must be a non-empty list of {FIRST_TOUCHES[:-1]}, got {parts!r}"
        )
    return parts[0] if len(set(parts)) == 1 else "several"


def classify(
    ever_feasible: bool,
    held: bool,
    hand_contact: bool,
    limit_hit: bool,
    palm_error: float | None,
    palm_angle_deg: float | None,
    cfg: ClassifyConfig | None = None,
) -> str:
    """The outcome class of a throw, by the cause of the failure, decided in this order.

    ``palm_error`` and ``palm_angle_deg`` are the palm's distance and angle to the planned pose when
    the catch was decided: at t*, or at the first hand contact if that came earlier and the palm was
    closer to the plan then (:func:`run_throw`); a late arm that meets the object on its way has
    touched it, but it failed because it was not there.

    1. ``unreachable`` (``ever_feasible`` False): the throw never entered the catchable space (by
       default judged on its true flight, :attr:`ClassifyConfig.unreachable_from`). Reported and
       excluded, as in the paper.
    2. ``success``: held ``hold_time`` after t* (object touching palm or fingers, not the floor).
    3. the palm was not at the planned pose (farther than ``late_position`` or ``late_angle_deg``, or
       never measured): ``limits`` if on the way there an arm joint reached its hard range, a motor
       torque saturated or a joint ran at its velocity limit for the configured number of ticks (the
       arm could not go faster), else ``late`` (the motion itself did not get there on time).
    4. ``bounced``: the palm was there and the object touched the hand but was not held.
    5. ``other``: the palm was at the planned pose on time and the object missed it (prediction or
       planning error), or anything else.
    """
    cfg = cfg if cfg is not None else ClassifyConfig()
    if not ever_feasible:
        return "unreachable"
    if held:
        return "success"
    off = palm_error is None or palm_error > cfg.late_position or (palm_angle_deg or 0.0) > cfg.late_angle_deg
    if off:
        return "limits" if limit_hit else "late"
    if hand_contact:
        return "bounced"
    return "other"


def _pose_error_rank(err: float, angle_deg: float | None, cfg: ClassifyConfig) -> float:
    """How far a palm error is past the ``late`` thresholds, as a fraction of them (<= 1: there)."""
    return max(err / cfg.late_position, (angle_deg or 0.0) / cfg.late_angle_deg)


def run_throw(
    env: Any,
    catcher: Catcher,
    init: Any | None = None,
    cfg: ClassifyConfig | None = None,
    seed: int | None = None,
    render_every: int = 0,
    render_size: tuple[int, int] = (320, 240),
    camera: str = "frontview",
    snapshot_every: int = 0,
) -> ThrowResult:
    """Run one throw in a :class:`~torchcatch.sim.catching_env.CatchingEnv` with ``catcher`` and classify it.

    The episode ends ``hold_time`` after the last planned t*, or early: when nothing is planned by
    ``max_time``, or when the object touches the floor once the catch time has passed.

    Args:
        env: the catching env.
        catcher: the loop.
        init: the throw (a :class:`~torchcatch.sim.throws.ThrowInit`); None draws one from the env's ranges.
        cfg: thresholds of the success rule and the classes.
        seed: reseeds the measurement noise.
        render_every: render an RGB frame every this many ticks (0: none).
        render_size: (width, height) of the frames.
        camera: camera of the frames.
        snapshot_every: keep the scene's ``qpos`` every this many ticks (0: none), in ``snapshots``.

    Returns:
        The :class:`ThrowResult`.
    """
    from torchcatch.sim.hand import synergy_to_action  # robosuite-side helper, imported with the env

    cfg = cfg if cfg is not None else ClassifyConfig()
    env.set_next_throw(init)
    env.reset()
    catcher.reset(env.arm_qpos(), seed=seed)
    true_flight = None
    if catcher.cfg.forecast_source != "model" or cfg.unreachable_from == "flight":
        true_flight = env.free_flight(max_time=cfg.max_time + cfg.hold_time)
    if catcher.cfg.forecast_source != "model":  # diagnostic: the loop is told the true free flight
        catcher.set_true_flight(true_flight)
    catchable = catcher.catchable(true_flight) if cfg.unreachable_from == "flight" else None
    dt = env.dt
    window = max(1, int(round(cfg.held_window / dt)))
    recent_hand: list[bool] = []
    recent_floor: list[bool] = []
    hand_time = floor_time = robot_floor_time = None
    joint_limit = torque_limit = velocity_limit = False
    torque_run = velocity_run = joint_run = 0
    sat_ticks = sat_ticks_impact = vel_ticks = 0
    sat_joints: set[int] = set()
    first_sat = None
    palm_err = palm_ang = contact_err = contact_ang = None
    first_target: Target | None = None
    first_dist = first_lead = None
    pre_contact_v = contact_v = None  # the object's velocity in the palm frame, the tick before a contact
    first_parts = None  # the hand parts it touched first
    checked_catch = False
    frames: list[np.ndarray] = []
    snapshots: list[tuple[float, np.ndarray]] = []
    steps = 0

    def palm_error(tgt: Target) -> tuple[float, float]:
        env.forward()
        p, R = env.palm_pose()
        return float(np.linalg.norm(p - tgt.p.numpy())), _angle_deg(tgt.R.numpy(), R)

    while True:
        t = env.time
        obj_p, obj_q = env.object_pose()
        out = catcher.tick(t, obj_p, obj_q)
        tgt = catcher.target
        if tgt is not None and first_target is None:
            first_target = tgt
            first_dist = float(torch.linalg.vector_norm(catcher.chain.fk(catcher.q_ik)[0][0] - tgt.p))
            first_lead = tgt.t - t
        if hand_time is None and tgt is not None and t >= tgt.t - _CONTACT_WINDOW:
            pre_contact_v = env.palm_pose()[1].T @ env.object_velocity()[0]
        env.step(np.concatenate([out.q, [float(synergy_to_action(out.synergy))]]))
        steps += 1
        t = env.time
        contacts = env.contacts()
        if contacts.hand and hand_time is None:
            hand_time = t
            contact_v = None if pre_contact_v is None else [float(x) for x in pre_contact_v]
            first_parts = list(env.hand_parts_touching())
            if tgt is not None and t < tgt.t:  # the catch is decided here, before t*
                contact_err, contact_ang = palm_error(tgt)
        if contacts.floor and floor_time is None:
            floor_time = t
        if robot_floor_time is None and env.robot_floor_contact():
            robot_floor_time = t
        recent_hand = (recent_hand + [contacts.hand])[-window:]
        recent_floor = (recent_floor + [contacts.floor])[-window:]
        flags = env.limit_flags()
        if flags.torque and first_sat is None:
            first_sat = t
        if tgt is not None and t <= tgt.t and hand_time is None:  # the approach
            joint_limit |= flags.joint
            torque_run = torque_run + 1 if flags.torque else 0
            torque_limit |= torque_run >= cfg.torque_steps
            velocity_run = velocity_run + 1 if catcher.at_velocity_limit else 0
            velocity_limit |= velocity_run >= cfg.velocity_steps
            joint_run = joint_run + 1 if catcher.at_joint_limit else 0
            joint_limit |= joint_run >= cfg.velocity_steps  # the IK held on a configured limit
            sat_ticks += flags.torque
            vel_ticks += catcher.at_velocity_limit
            sat_joints.update(flags.torque_motors)
        elif hand_time is not None:
            sat_ticks_impact += flags.torque
        if tgt is not None and not checked_catch and t >= tgt.t:
            palm_err, palm_ang = palm_error(tgt)
            checked_catch = True
        if render_every and steps % render_every == 1:
            frames.append(env.render_frame(camera, *render_size))
        if snapshot_every and steps % snapshot_every == 0:
            snapshots.append((t, env.qpos()))
        if tgt is not None and t >= tgt.t + cfg.hold_time:
            break
        if tgt is None and t >= cfg.max_time:
            break
        if floor_time is not None and (tgt is None or t > tgt.t) and hand_time is None:
            break  # on the floor without ever touching the hand: nothing can change any more
    held = any(recent_hand) and not any(recent_floor) and tgt is not None and t >= tgt.t + cfg.hold_time
    # The palm was there if it was at the planned pose at t* or at an earlier first hand contact.
    decided_err, decided_ang = palm_err, palm_ang
    if contact_err is not None and (palm_err is None or _pose_error_rank(contact_err, contact_ang, cfg) <
                                    _pose_error_rank(palm_err, palm_ang, cfg)):  # fmt: skip
        decided_err, decided_ang = contact_err, contact_ang
    outcome = classify(
        catcher.ever_feasible if catchable is None else catchable,
        held,
        hand_time is not None,
        joint_limit or torque_limit or velocity_limit,
        decided_err,
        decided_ang,
        cfg,
    )
    return ThrowResult(
        outcome=outcome,
        success=outcome == "success",
        catch_time=None if tgt is None else tgt.t,
        plans=catcher.n_plans,
        feasible_plans=catcher.n_feasible,
        hand_contact_time=hand_time,
        floor_contact_time=floor_time,
        palm_error_at_catch=palm_err,
        palm_angle_at_catch_deg=palm_ang,
        joint_limit=joint_limit,
        torque_limit=torque_limit,
        plan_ms=list(catcher.timings["plan_ms"]),
        tick_ms=list(catcher.timings["tick_ms"]),
        steps=steps,
        warnings=env.warnings(),
        palm_error_at_contact=contact_err,
        palm_angle_at_contact_deg=contact_ang,
        contact_velocity_palm=contact_v,
        first_contact_parts=first_parts,
        velocity_limit=velocity_limit,
        torque_saturated_ticks=sat_ticks,
        torque_saturated_ticks_impact=sat_ticks_impact,
        torque_saturated_joints=sorted(sat_joints),
        first_torque_saturation_time=first_sat,
        velocity_limited_ticks=vel_ticks,
        robot_floor_time=robot_floor_time,
        first_target_distance=first_dist,
        first_target_lead=first_lead,
        catchable=catchable,
        loop_feasible=catcher.ever_feasible,
        plans_not_in_time=catcher.n_not_in_time,
        targets_followed=catcher.n_followed,
        targets_sampled=catcher.n_sampled,
        plans_restarted=catcher.n_restarted,
        stage_ms={
            k: float(np.median(v))
            for k, v in catcher.timings.items()
            if k not in ("plan_ms", "tick_ms") and v
        },
        frames=frames,
        snapshots=snapshots,
    )


# ---------------------------------------------------------------------- motion models from IK demonstrations
@dataclasses.dataclass
class MotionDemos:
    """Reaching demonstrations in the target frames (attractor 0), one tensor per demonstration.

    Attributes:
        t: (T,) time stamps, s.
        position: list of (T, 3) palm positions relative to the target, ``p - p*`` in base axes.
        position_dot: list of (T, 3) their velocities.
        orientation: list of (T, 3) scaled axis-angle ``log(R*^T R)``.
        orientation_dot: list of (T, 3) their rates.
        targets: (N, 9) the target poses eta* in the base frame.
    """

    t: torch.Tensor
    position: list[torch.Tensor]
    position_dot: list[torch.Tensor]
    orientation: list[torch.Tensor]
    orientation_dot: list[torch.Tensor]
    targets: torch.Tensor


def reach_demonstrations(
    chain: RobotChain,
    limits: JointLimits | None = None,
    home_qpos: Sequence[float] | None = None,
    n_demos: int = 8,
    duration: float = 0.5,
    n_samples: int = 100,
    offset: float = 0.25,
    max_angle_deg: float = 40.0,
    seed: int = 0,
) -> MotionDemos:
    """Minimum-jerk straight-line reaches from the home palm pose, made feasible by the IK.

    Targets are the home palm pose moved by a uniform offset in ``[-offset, offset]^3`` and turned by up
    to ``max_angle_deg`` about a random axis; a target the IK (from home) cannot reach is redrawn.
    Along each reach, ``p(s) = p0 + s (p* - p0)`` and ``R(s) = R* exp((1 - s) log(R*^T R0))`` with the
    minimum-jerk ``s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5``; the waypoints are solved with the IK and
    the demonstration is the FK of the solutions, so every demonstrated pose is one the arm reaches.

    Args:
        chain: kinematic chain of the palm.
        limits: joint limits of the IK (default :class:`~torchcatch.robot.JointLimits`).
        home_qpos: (7,) start configuration; default :data:`~torchcatch.robot.IIWA_HOME`.
        n_demos: number of demonstrations.
        duration: length of a reach, s.
        n_samples: samples per reach.
        offset: half-width of the box of target positions around the home palm, m.
        max_angle_deg: largest rotation of a target from the home orientation, deg.
        seed: seeds the targets.

    Returns:
        :class:`MotionDemos` (float64).
    """
    limits = limits if limits is not None else JointLimits()
    home = torch.tensor(IIWA_HOME if home_qpos is None else home_qpos, dtype=torch.float64)[None]
    ik = DLSIK(chain, limits, IKConfig(restarts=0, max_iters=200))
    gen = torch.Generator().manual_seed(seed)
    p0, R0 = chain.fk(home)
    p0, R0 = p0[0], R0[0]
    tau = torch.linspace(0.0, 1.0, n_samples, dtype=torch.float64)
    s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    t = tau * duration
    out = MotionDemos(t, [], [], [], [], torch.zeros(0, 9, dtype=torch.float64))
    targets = []
    for _ in range(50 * n_demos):
        if len(targets) == n_demos:
            break
        dp = (2 * torch.rand(3, generator=gen, dtype=torch.float64) - 1) * offset
        axis = torch.randn(3, generator=gen, dtype=torch.float64)
        angle = math.radians(max_angle_deg) * torch.rand((), generator=gen, dtype=torch.float64)
        R_t = axis_angle_to_matrix(axis / axis.norm() * angle) @ R0
        p_t = p0 + dp
        xi0 = matrix_to_axis_angle(R_t.T @ R0)
        path_p = p0 + s[:, None] * (p_t - p0)
        path_R = R_t @ axis_angle_to_matrix((1 - s)[:, None] * xi0)
        q, info = ik.solve(path_p, path_R, home.expand(n_samples, 7))
        if not bool(info.converged.all()):
            continue
        fp, fR = chain.fk(q)
        x = fp - p_t
        xo = matrix_to_axis_angle(R_t.T @ fR)
        for dst, arr in ((out.position, x), (out.orientation, xo)):
            dst.append(arr)
        out.position_dot.append(torch.gradient(x, spacing=(t,), dim=0)[0])
        out.orientation_dot.append(torch.gradient(xo, spacing=(t,), dim=0)[0])
        targets.append(pose9_from_pR(p_t, R_t))
    if len(targets) < n_demos:
        raise DataError(
            f"the IK reached only {len(targets)} of {n_demos} demonstration targets; lower 'offset'"
        )
    out.targets = torch.stack(targets)
    return out


def fit_motion_models(
    demos: MotionDemos,
    n_position: int = 3,
    n_orientation: int = 3,
    closing_distance: float = 0.1,
    cds_dt: float = 0.002,
    seed: int = 0,
    seds_options: dict[str, Any] | None = None,
) -> tuple[Any, Any, CDS]:
    """Fit the position and orientation SEDS and the CDS finger coupling on reaching demonstrations.

    The CDS inference and slave models are fitted on :func:`torchcatch.ds.hand_finger_demonstrations`
    (fingers closing with the hand's distance to the target, ``closing_distance``), with the position
    SEDS as master, as the paper separates the arm and the finger demonstrations (Sec. III-B).

    Args:
        demos: the reaching demonstrations.
        n_position: Gaussians of the position SEDS.
        n_orientation: Gaussians of the orientation SEDS.
        closing_distance: the fingers close within this hand-target distance in the finger demos, m.
        cds_dt: integration step of the CDS (the control period).
        seed: seeds every initialization.
        seds_options: extra keyword arguments of every SEDS (e.g. ``max_outer``, ``max_inner``).

    Returns:
        ``(position_ds, orientation_ds, cds)``; both SEDS are checked stable.

    Raises:
        ConvergenceError: a SEDS fit violates its stability constraints.
    """
    from torchcatch.ds import SEDS, CDSConfig, hand_finger_demonstrations

    opts = {"seed": seed, **(seds_options or {})}
    zero = torch.zeros(3, dtype=torch.float64)
    pos = SEDS(n_position, **opts)
    pos.fit(demos.position, demos.position_dot, attractor=zero)
    pos.check_constraints()
    ori = SEDS(n_orientation, **opts)
    ori.fit(demos.orientation, demos.orientation_dot, attractor=zero)
    ori.check_constraints()
    fingers = hand_finger_demonstrations(
        n_demos=6, n_samples=100, duration=float(demos.t[-1]), closing_distance=closing_distance, seed=seed
    )
    cds, _ = CDS.fit(
        fingers, master=pos, n_inference=3, n_slave=2, config=CDSConfig(dt=cds_dt), seed=seed,
        seds_options={k: v for k, v in opts.items() if k != "seed"}, inference_iters=100,
    )  # fmt: skip
    return pos, ori, cds
