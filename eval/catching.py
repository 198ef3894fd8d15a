"""Closed-loop catching in robosuite: success rate per object, failure classes and loop latencies (issue 9).

``python -m eval.catching --config configs/eval/catching.yaml [--object bottle] [--throws 50] [--seed 1000]
[--workers 2]`` throws objects at the IIWA + torchcatch hand in :class:`~torchcatch.sim.catching_env.CatchingEnv`
and catches them with :class:`~torchcatch.catching.online.Catcher`. It writes to ``out_dir``:

* ``metrics.json`` (also printed as the last stdout line): ``success_rate`` per object and
  ``success_rate_overall`` (unreachable throws excluded, as in the paper), ``failures`` (counts per class,
  per object and overall), ``excluded_unreachable``, ``plan_ms_median`` / ``plan_ms_p99`` (one
  measurement: EKF + forecast + planner + joint-reach check; ``plan_ms_median_counted`` /
  ``plan_ms_p99_counted`` over the counted throws only) and ``tick_ms_median`` / ``tick_ms_p99`` (one 500 Hz control
  tick: the wall-clock time of :meth:`~torchcatch.catching.online.Catcher.control`, i.e. DS, timing
  boost, CDS, IK, filter and clip; neither the measurement path nor robosuite's physics step),
  ``forecast_source``, the number of throws, the wall-clock time and which model files were used;
* ``throws.jsonl``: one line per throw (seed, outcome, catch time, contacts, palm error at t*, ...);
* TensorBoard scalars under ``out_dir/tb`` and ``catching.mp4``, ``video_throws`` throws rendered offscreen.

Throw ``i`` of the object with index ``j`` in :func:`torchcatch.sim.objects.object_names` draws its initial
state and its measurement noise from ``numpy.random.SeedSequence([seed, j, i])``: the same seed gives the
same throws, whatever the number of workers. ``--workers N`` runs the throws through Lightning's predict
loop with a DDP strategy on N CPU processes (a Dataset of throw seeds; ``predict_step`` runs one throw).

``--catcher.forecast_source truth`` is a diagnostic ablation, not the result: the online loop is told the
true free flight of each throw (:meth:`~torchcatch.sim.catching_env.CatchingEnv.free_flight`, the
simulator's physics from the same initial state) instead of forecasting it with the EKF and the learned
dynamics, so that control failures (limits, bounced, late) can be told from forecast failures.
``--catcher.forecast_source true_state`` keeps the learned dynamics but forecasts them from the true state at
each measurement instead of the EKF's estimate: between the two, state-estimation and model errors are told apart.
``metrics.json`` says which source was used (``forecast_source``; for either diagnostic also ``diagnostic``).

Model files (``models``): the object's learned dynamics, its graspable space, the robot's reachable space
and the motion models. ``allow_stand_ins: true`` replaces a missing file by a stated stand-in (ballistic
dynamics, a grasp mixture fitted on nominal power grasps of the graspable part, SEDS fitted on IK
reaching demonstrations) and says so in ``metrics.json`` under ``models``; ``false`` makes a missing file
an error.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import time
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Literal

import lightning as L
import numpy as np
import torch
import yaml
from torch.utils.data import DataLoader, Dataset

from eval.common import (
    RECORD_FREE,
    count_by_kind,
    emit_metrics,
    median,
    settings_diff,
    wilson_interval,
)
from torchcatch import config, provenance
from torchcatch.catching.online import (
    APPROACHES,
    CONTACT_DIRECTIONS,
    FAILURE_CLASSES,
    FIRST_TOUCHES,
    CatcherConfig,
    ClassifyConfig,
    contact_direction,
    first_touch,
)
from torchcatch.catching.planner import PlannerConfig
from torchcatch.exceptions import ConfigError, ModelFileError, unknown
from torchcatch.io import digest, write_text
from torchcatch.sim.throws import ThrowAim, ThrowConfig

_REPO = Path(__file__).resolve().parents[1]
_ALL_OBJECTS = ["bottle", "box", "hammer", "racket", "water_bottle"]
# Every 7th tick goes into the overall tick latency: 7 is coprime with the boost update's period (every
# 5th tick, ``catcher.motion.timing_period``), so the sample holds the update ticks in their true share
# (a stride of 10 sampled only update ticks).
_TICK_SAMPLE = 7


@dataclasses.dataclass
class ModelPaths:
    """Where the trained models are (relative paths: from the current directory, then the repository).

    Attributes:
        dynamics_dir: ``<dir>/<object>.safetensors``, :class:`~torchcatch.flight.ObjectDynamics` files.
        grasp_dir: ``<dir>/<object>.safetensors``, graspable-space models.
        reach: the robot's reachable-space model (:class:`~torchcatch.catching.reachable.ReachableSpace`).
        motion_dir: ``position.safetensors`` and ``orientation.safetensors`` (SEDS files).
    """

    dynamics_dir: Path = Path("models/dynamics")
    grasp_dir: Path = Path("models/grasp")
    reach: Path = Path("models/reach/iiwa.safetensors")
    motion_dir: Path = Path("models/motion")


@dataclasses.dataclass
class StandInConfig:
    """Stand-ins for missing model files (used only with ``allow_stand_ins``).

    Attributes:
        grasp_components: Gaussians of the grasp mixture fitted on nominal power grasps.
        grasp_samples: nominal power grasps drawn along and around the graspable part.
        motion_demos: IK reaching demonstrations for the SEDS stand-ins.
        motion_components: Gaussians of each SEDS stand-in.
        closing_distance: the stand-in CDS closes the fingers within this hand-target distance, m.
        seds_max_outer: augmented-Lagrangian iterations of each stand-in SEDS fit.
        seds_max_inner: L-BFGS iterations per outer iteration.
    """

    grasp_components: int = 6
    grasp_samples: int = 600
    motion_demos: int = 6
    motion_components: int = 2
    closing_distance: float = 0.1
    seds_max_outer: int = 15
    seds_max_inner: int = 40


@dataclasses.dataclass
class CatchingEvalConfig:
    """Options of the catching evaluation.

    Attributes:
        objects: objects to throw.
        object: when set, only this object (the ``--object`` flag).
        throws: throws per object.
        workers: processes of the Lightning predict loop (DDP on CPU when > 1).
        throw: throw ranges (``preset`` paper_sim or table1), used for every object when ``throw_source`` is
            "config".
        throw_source: "data" (default): each object is thrown from the ranges its dynamics were trained on,
            the ``throw`` section of ``data_config`` (Table I for the real objects, as in the paper);
            "config": the ``throw`` section above for all objects.
        data_config: the per-object dataset config, ``{object}`` replaced by the object's name.
        aim: where the thrower aims (:class:`~torchcatch.sim.throws.ThrowAim`): each drawn throw keeps
            its velocity, spin, orientation and release distance, and its release point is moved
            sideways and up or down so that it crosses this window in front of the arm. Table I's
            positions are in the paper's motion-capture frame, whose placement relative to the robot
            is not given. None: the release points as drawn.
        catcher: the online loop (measurement model, EKF, forecast, replanning, motion, joint limits).
        close_lead: per-object ``catcher.motion.close_lead`` (s before t* the fingers are commanded
            closed), for the objects named; the others keep ``catcher``'s. How early a hand must start
            closing depends on what it closes on (the paper's finger coupling is learned per object from
            human catches): a thin neck needs the fingers further closed when it arrives than a wide box.
        ekf_init_frames: per-object ``catcher.ekf_init_frames`` (measurements the EKF starts from, and so the
            first plan's), for the objects named. The hammer's first target, set from 3 frames, sends the arm
            where later forecasts cannot bring it back from in time; the other objects need the early start.
        approach: per-object ``catcher.motion.approach`` (``"ds"``: the paper's timed SEDS DS; ``"joint"``:
            straight in joint space to the target's IK solution, the path the joint-reach check times), for
            the objects named.
        palm_lean: per-object ``planner.palm_lean_deg`` (eq. 12's axis turned from the palm normal toward the
            fingers, degrees), for the objects named. A box that slides toward the open finger tips leaves the hand
            (the thumb, open toward the wrist, meets it on the way in); one that comes toward the wrist is stopped
            by the thumb and held.
        sliding_mass: objects whose dynamics are a :class:`~torchcatch.flight.SlidingMassModel` (the water as
            a hidden state), each mapped to the object whose learned model gives the air on the same shell
            (``{water_bottle: bottle}``); the others use ``<dynamics_dir>/<object>.safetensors``.
        planner: the catch planner.
        classify: success rule and failure thresholds.
        models: model files.
        allow_stand_ins: replace missing model files by stand-ins (see the module docstring).
        stand_ins: how the stand-ins are made.
        home_qpos: the ready posture (7 joint angles, rad) the arm waits in and every throw starts from;
            None: :data:`~torchcatch.robot.IIWA_HOME` (palm at (-0.55, 0, 0.79) facing the thrower). The
            null-space pull of the IK is ``catcher.motion.ik.rest``, set it alike.
        servo_kp: stiffness of robosuite's joint-position servo, 1/s^2
            (:func:`torchcatch.sim.robot.controller_config`; natural frequency ``sqrt(kp)``).
        servo_damping_ratio: its damping ratio.
        servo_feedforward: send the joint targets ahead of the filtered command by the servo's lag behind a
            ramp (``catcher.motion.servo_lead`` = :func:`torchcatch.sim.robot.servo_lag` of these gains):
            velocity feed-forward, so that the arm follows the command without that lag.
        video_throws: throws of the first object rendered into ``catching.mp4`` (0: no video).
        video_fps: frames per second of the video (simulated time).
        video_size: width and height of the video, pixels.
        camera: robosuite camera of the video.
        out_dir: output folder.
        progress_bar: show a tqdm bar.
        resume: keep the records that an interrupted run of the same settings left in ``out_dir/throws`` (one
            file a throw, written as it finishes) and run only the missing throws. Its ``throws/config.yaml``
            must equal this run's in every setting but :data:`~eval.common.RECORD_FREE`, and the code and model
            files must be the same (:func:`code_digest`); otherwise this raises ``ConfigError`` naming what
            differs, and removes nothing. False: every throw runs again.
        seed: seeds the throws and the measurement noise (held-out seeds: not the training ones).
    """

    objects: list[str] = dataclasses.field(default_factory=lambda: list(_ALL_OBJECTS))
    object: str | None = None
    throws: int = 50
    workers: int = 1
    throw: ThrowConfig = dataclasses.field(default_factory=ThrowConfig)
    throw_source: Literal["data", "config"] = "data"
    data_config: str = "configs/data/{object}.yaml"
    aim: ThrowAim | None = dataclasses.field(default_factory=ThrowAim)
    catcher: CatcherConfig = dataclasses.field(default_factory=CatcherConfig)
    close_lead: dict[str, float] = dataclasses.field(default_factory=dict)
    ekf_init_frames: dict[str, int] = dataclasses.field(default_factory=dict)
    approach: dict[str, str] = dataclasses.field(default_factory=dict)
    palm_lean: dict[str, float] = dataclasses.field(default_factory=dict)
    sliding_mass: dict[str, str] = dataclasses.field(default_factory=dict)
    planner: PlannerConfig = dataclasses.field(default_factory=lambda: PlannerConfig(palm_axis="+x"))
    classify: ClassifyConfig = dataclasses.field(default_factory=ClassifyConfig)
    models: ModelPaths = dataclasses.field(default_factory=ModelPaths)
    allow_stand_ins: bool = False
    stand_ins: StandInConfig = dataclasses.field(default_factory=StandInConfig)
    home_qpos: list[float] | None = None
    servo_kp: float = 1000.0
    servo_damping_ratio: float = 1.0
    servo_feedforward: bool = False
    video_throws: int = 2
    video_fps: float = 25.0
    video_size: list[int] = dataclasses.field(default_factory=lambda: [320, 240])
    camera: str = "frontview"
    out_dir: Path = Path("runs/eval/catching")
    progress_bar: bool = True
    resume: bool = False
    seed: int = 1000

    def __post_init__(self) -> None:
        for name in self.objects + ([self.object] if self.object is not None else []):
            if name not in _ALL_OBJECTS:
                raise ConfigError(str(unknown("object", name, _ALL_OBJECTS)))
        if self.throws < 1 or self.workers < 1:
            raise ConfigError(f"'throws' and 'workers' must be >= 1, got {self.throws} and {self.workers}")
        if self.video_throws < 0 or len(self.video_size) != 2:
            raise ConfigError("'video_throws' must be >= 0 and 'video_size' two integers (width, height)")
        for name, lead in _per_object("close_lead", self.close_lead):
            if not (math.isfinite(lead) and lead >= 0):
                raise ConfigError(f"key 'close_lead.{name}': expected a time >= 0 (s), got {lead!r}")
        for name, frames in _per_object("ekf_init_frames", self.ekf_init_frames):
            if isinstance(frames, bool) or not isinstance(frames, int) or frames < 1:
                raise ConfigError(f"key 'ekf_init_frames.{name}': expected an int >= 1, got {frames!r}")
        for name, way in _per_object("approach", self.approach):
            if way not in APPROACHES:
                raise ConfigError(f"key 'approach.{name}': {unknown('approach', way, APPROACHES)}")
        for name, _ in _per_object("palm_lean", self.palm_lean):
            try:
                self.planner_for(name)
            except (ConfigError, TypeError, ValueError) as err:
                raise ConfigError(f"key 'palm_lean.{name}': {err}") from err
        for name, air in self.sliding_mass.items():
            for key, value in ((name, name), (f"{name}: {air}", air)):
                if value not in _ALL_OBJECTS:
                    raise ConfigError(f"key 'sliding_mass.{key}': {unknown('object', value, _ALL_OBJECTS)}")
        if self.servo_feedforward and self.catcher.motion.servo_lead != 0.0:
            raise ConfigError(
                "servo_feedforward sets catcher.motion.servo_lead from the servo's gains; got both (servo_lead "
                f"{self.catcher.motion.servo_lead!r}): set one of them"
            )
        if self.sliding_mass and self.catcher.forecast_source == "true_state":
            raise ConfigError(
                "catcher.forecast_source 'true_state' forecasts 14-D dynamics from the true flight, which has no "
                "state for a sliding mass: add --sliding_mass '{}' (every object its own learned model)"
            )

    def catcher_for(self, name: str) -> CatcherConfig:
        """The online loop's config for object ``name``: ``catcher`` with its ``close_lead``, ``approach`` and
        ``ekf_init_frames`` if they are set and the servo's lag as ``motion.servo_lead`` with
        ``servo_feedforward``."""
        changes: dict[str, Any] = {}
        if name in self.close_lead:
            changes["close_lead"] = self.close_lead[name]
        if name in self.approach:
            changes["approach"] = self.approach[name]
        if self.servo_feedforward:
            from torchcatch.sim.robot import servo_lag

            changes["servo_lead"] = servo_lag(self.servo_kp, self.servo_damping_ratio)
        catcher = self.catcher
        if name in self.ekf_init_frames:
            catcher = dataclasses.replace(catcher, ekf_init_frames=self.ekf_init_frames[name])
        if not changes:
            return catcher
        return dataclasses.replace(catcher, motion=dataclasses.replace(catcher.motion, **changes))

    def planner_for(self, name: str) -> PlannerConfig:
        """The catch planner's config for object ``name``: ``planner`` with its ``palm_lean`` if it is set."""
        if name in self.palm_lean:
            return dataclasses.replace(self.planner, palm_lean_deg=float(self.palm_lean[name]))
        return self.planner

    @property
    def object_list(self) -> list[str]:
        return [self.object] if self.object is not None else list(self.objects)


def _per_object(key: str, values: dict[str, Any]) -> Iterator[tuple[str, Any]]:
    """The ``(object, value)`` pairs of the per-object setting ``key``; an unknown object raises ``ConfigError``."""
    for name, value in values.items():
        if name not in _ALL_OBJECTS:
            raise ConfigError(f"key '{key}': {unknown('object', name, _ALL_OBJECTS)}")
        yield name, value


def _resolve(path: Path) -> Path:
    if not path.is_absolute() and not path.exists() and (_REPO / path).exists():
        return _REPO / path
    return path


# ---------------------------------------------------------------------- models
def _stand_in(cfg: CatchingEvalConfig, what: str, path: Path) -> None:
    if not cfg.allow_stand_ins:
        raise ModelFileError(
            f"missing {what} model file {path} (set allow_stand_ins: true to use a stand-in)"
        )
    warnings.warn(f"{what}: {path} not found, using a stand-in", stacklevel=3)


def _grasp_stand_in(name: str, sc: StandInConfig, seed: int) -> Any:
    """A graspable-space mixture fitted on nominal power grasps of the object's graspable part, spread over
    its copies under the object's symmetries (:meth:`~torchcatch.sim.objects.ObjectSpec.symmetry_transforms`:
    the box's other end) as the trained models are."""
    from torchcatch.geometry import pose9_from_pR
    from torchcatch.mixtures import GaussianMixture
    from torchcatch.sim.hold import power_grasp_pose
    from torchcatch.sim.objects import get_object

    spec = get_object(name)
    part, copies = spec.graspable_part, spec.symmetry_transforms()
    rng = np.random.default_rng(seed)
    poses = []
    for _ in range(sc.grasp_samples):
        around = rng.uniform(-math.pi, math.pi) if part.kind == "cylinder" else 0.0  # an edge: one quadrant
        pose = power_grasp_pose(part, along=rng.uniform(0.1, 0.9), around=around, flip=bool(rng.integers(2)))
        poses.append(copies[rng.integers(len(copies))] @ pose)
    T = torch.as_tensor(np.stack(poses))
    eta = pose9_from_pR(T[:, :3, 3], T[:, :3, :3]) + 1e-3 * torch.randn(len(poses), 9, dtype=torch.float64)
    gmm = GaussianMixture(sc.grasp_components, dim=9, seed=seed, reg_covar=1e-5)
    gmm.fit(eta)
    gmm.fit_threshold(eta, 0.01)
    return gmm


def _load_grasp(cfg: CatchingEvalConfig, name: str, used: dict[str, str]) -> Any:
    path = _resolve(cfg.models.grasp_dir) / f"{name}.safetensors"
    if path.is_file():
        provenance.check(
            path,
            provenance.grasp_digest(name),
            f"python -m train.graspable --config configs/grasp/{name}.yaml",
        )
        try:
            from torchcatch.catching.graspable import GraspableSpace  # written by the grasp helper

            model = GraspableSpace.load(path, object_name=name)
            used[f"grasp/{name}"] = str(path)
            return model
        except (ImportError, ModelFileError):
            from torchcatch.mixtures import GaussianMixture

            used[f"grasp/{name}"] = str(path)
            return GaussianMixture.load(path)
    _stand_in(cfg, f"grasp/{name}", path)
    used[f"grasp/{name}"] = "stand-in: GMM on nominal power grasps (torchcatch.sim.hold.power_grasp_pose)"
    return _grasp_stand_in(name, cfg.stand_ins, cfg.seed)


def _load_dynamics(cfg: CatchingEvalConfig, name: str, used: dict[str, str]) -> Any:
    from torchcatch.flight import BallisticModel, ObjectDynamics, SlidingMassModel
    from torchcatch.sim.objects import get_object

    air = cfg.sliding_mass.get(name)
    if air is not None:  # the water as a hidden state; the air from the learned model of the same shell
        model_dir = _resolve(cfg.models.dynamics_dir)
        provenance.check(
            model_dir / f"{air}.safetensors", provenance.object_digest(air), _retrain_dynamics(air)
        )
        model = SlidingMassModel.with_air_of(get_object(name), get_object(air), model_dir)
        used[f"dynamics/{name}"] = (
            f"SlidingMassModel: the MJCF's sliding mass, the air of {model_dir / air}.safetensors"
        )
        return model
    path = _resolve(cfg.models.dynamics_dir) / f"{name}.safetensors"
    if path.is_file():
        provenance.check(path, provenance.object_digest(name), _retrain_dynamics(name))
        used[f"dynamics/{name}"] = str(path)
        return ObjectDynamics.load(path, object_name=name)
    _stand_in(cfg, f"dynamics/{name}", path)
    used[f"dynamics/{name}"] = "stand-in: BallisticModel (gravity only)"
    return BallisticModel()


def _retrain_dynamics(name: str) -> str:
    return f"python -m train.dynamics --config configs/dynamics/{name}.yaml"


def _load_motion(cfg: CatchingEvalConfig, chain: Any, used: dict[str, str]) -> tuple[Any, Any, Any]:
    from torchcatch.ds import SEDS

    d = _resolve(cfg.models.motion_dir)
    files = [
        d / f"{n}.safetensors" for n in ("position", "orientation", "fingers_slave", "fingers_inference")
    ]
    if all(f.is_file() for f in files):
        from torchcatch.ds.cds import load_cds

        for f in files:
            provenance.check(
                f, provenance.arm_digest(), "python -m train.motion --config configs/motion/iiwa.yaml"
            )

        used["motion"] = ", ".join(str(f) for f in files)
        return SEDS.load(files[0]), SEDS.load(files[1]), load_cds(d)
    from torchcatch.catching.online import fit_motion_models, reach_demonstrations

    _stand_in(cfg, "motion", d)
    sc = cfg.stand_ins
    demos = reach_demonstrations(
        chain, cfg.catcher.limits, n_demos=sc.motion_demos, n_samples=60, seed=cfg.seed
    )
    used["motion"] = (
        f"stand-in: SEDS (K={sc.motion_components}) on {sc.motion_demos} IK minimum-jerk reaches; "
        "CDS on synthetic hand-finger demonstrations"
    )
    return fit_motion_models(
        demos, sc.motion_components, sc.motion_components, sc.closing_distance, cfg.catcher.control_dt, cfg.seed,
        seds_options={"max_outer": sc.seds_max_outer, "max_inner": sc.seds_max_inner},
    )  # fmt: skip


class ThrowRunner:
    """Builds the env and the catcher of each object once per process and runs throws by index."""

    def __init__(self, cfg: CatchingEvalConfig) -> None:
        self.cfg = cfg
        self.used: dict[str, str] = {}
        self._built: dict[tuple[str, bool], tuple[Any, Any]] = {}
        self._shared: tuple[Any, ...] | None = None

    def _shared_parts(self) -> tuple[Any, ...]:
        if self._shared is None:
            from torchcatch.catching.reachable import ReachableSpace
            from torchcatch.robot import RobotChain

            chain = RobotChain.from_name("iiwa", "torchcatch_hand")
            path = _resolve(self.cfg.models.reach)
            if not path.is_file():
                raise ModelFileError(f"missing reachable-space model {path} (python -m train.reachable)")
            provenance.check(
                path, provenance.arm_digest(), "python -m train.reachable --config configs/reach/iiwa.yaml"
            )
            reach = ReachableSpace.load(path, robot="iiwa", hand="torchcatch_hand")
            self.used["reach"] = str(path)
            self._shared = (chain, reach, *_load_motion(self.cfg, chain, self.used))
        return self._shared

    def parts(self, name: str, render: bool = False) -> tuple[Any, Any]:
        key = (name, render)
        if key not in self._built:
            import robosuite as suite

            import torchcatch.sim.catching_env  # noqa: F401  (registers CatchingEnv)
            from torchcatch.catching import CatchPlanner
            from torchcatch.catching.online import Catcher

            chain, reach, pos, ori, cds = self._shared_parts()
            planner = CatchPlanner(_load_grasp(self.cfg, name, self.used), reach, self.cfg.planner_for(name))
            dynamics = _load_dynamics(self.cfg, name, self.used)
            catcher = Catcher(
                chain,
                planner,
                dynamics,
                pos,
                ori,
                cds,
                self.cfg.catcher_for(name),
                home_qpos=self.cfg.home_qpos,
            )
            w, h = self.cfg.video_size
            from torchcatch.sim.robot import controller_config

            env = suite.make(
                "CatchingEnv", object_name=name, throw=throw_for(self.cfg, name), has_offscreen_renderer=render,
                camera_widths=w, camera_heights=h, seed=self.cfg.seed,
                controller_configs=controller_config(self.cfg.servo_kp, self.cfg.servo_damping_ratio),
                home_qpos=self.cfg.home_qpos,
            )  # fmt: skip
            self._built[key] = (env, catcher)
        return self._built[key]

    def throw_init(self, name: str, index: int) -> tuple[Any, int]:
        """Throw ``index`` of object ``name``: its :class:`~torchcatch.sim.throws.ThrowInit` (drawn from the
        object's ranges, aimed) and the seed of its measurement noise, both from ``SeedSequence([seed, j,
        index])``."""
        from torchcatch.sim.throws import aim_throw, sample_throw

        j = _ALL_OBJECTS.index(name)
        ss = np.random.SeedSequence([self.cfg.seed, j, index])
        throw_seed, noise_seed, aim_seed = (int(s.generate_state(1)[0]) for s in ss.spawn(3))
        throw = throw_for(self.cfg, name)  # reads the object's data config
        init = sample_throw(name, throw, np.random.default_rng(throw_seed))
        if self.cfg.aim is not None:
            init = aim_throw(name, init, self.cfg.aim, np.random.default_rng(aim_seed), throw)
        return init, noise_seed

    def run(
        self, name: str, index: int, render_every: int = 0, snapshot_every: int = 0
    ) -> tuple[dict[str, Any], Any]:
        """Run throw ``index`` of object ``name``; returns its record and the :class:`ThrowResult` (with the
        scene's state every ``snapshot_every`` ticks, if > 0, in its ``snapshots``)."""
        from torchcatch.catching.online import run_throw

        env, catcher = self.parts(name, render=render_every > 0)
        init, noise_seed = self.throw_init(name, index)
        t0 = time.perf_counter()
        res = run_throw(
            env, catcher, init, self.cfg.classify, seed=noise_seed, render_every=render_every,
            render_size=tuple(self.cfg.video_size), camera=self.cfg.camera, snapshot_every=snapshot_every,
        )  # fmt: skip
        record = {"object": name, "index": index, **res.summary(), "wall_s": time.perf_counter() - t0,
                  "init": init.to_dict(), "plan_ms": res.plan_ms, "tick_ms_median": _safe_median(res.tick_ms),
                  "tick_ms_p99": _quantile(res.tick_ms, 0.99), "tick_ms_sample": res.tick_ms[::_TICK_SAMPLE]}  # fmt: skip
        return record, res


def _safe_median(xs: list[float]) -> float | None:
    return median(xs) if xs else None


def _quantile(xs: list[float], q: float) -> float | None:
    return float(np.quantile(np.asarray(xs), q)) if xs else None


# ---------------------------------------------------------------------- the Lightning predict loop
class ThrowDataset(Dataset):
    """The throws to run, by index into ``jobs`` (``(object, throw index)`` pairs)."""

    def __init__(self, jobs: list[tuple[str, int]]) -> None:
        self.jobs = jobs

    def __len__(self) -> int:
        return len(self.jobs)

    def __getitem__(self, i: int) -> int:
        return i


class CatchModule(L.LightningModule):
    """``predict_step`` runs one throw and writes its record (:meth:`record`) to ``throw_dir/<object>_<index>.json``.

    Module-level (not a closure) so that ``ddp_spawn`` can pickle it into the worker processes; each
    process builds its envs and catchers once (:class:`ThrowRunner`). A subclass that overrides :meth:`record`
    measures something else of the same throws through the same loop (``eval.catch_ceiling``).
    """

    def __init__(self, cfg: CatchingEvalConfig, jobs: list[tuple[str, int]], throw_dir: Path) -> None:
        super().__init__()
        self.cfg, self.jobs, self.throw_dir = cfg, jobs, throw_dir
        self.runner: ThrowRunner | None = None

    def predict_step(self, batch: Any, batch_idx: int) -> int:
        # Lightning predicts under inference mode; stand-in fits (and eval.catch_ceiling's search) need autograd.
        with torch.inference_mode(False), torch.enable_grad():
            return self._run(batch)

    def threads(self) -> int:
        """Torch threads of each process: one (the loop's latencies are those of one core)."""
        return 1

    def _run(self, batch: Any) -> int:
        torch.set_num_threads(self.threads())
        if self.runner is None:
            self.runner = ThrowRunner(self.cfg)
        for i in torch.as_tensor(batch).reshape(-1).tolist():
            name, index = self.jobs[i]
            path = self.throw_dir / f"{name}_{index:05d}.json"
            if path.is_file():  # DistributedSampler pads with repeats: same seed, same result
                continue
            write_text(path, json.dumps(self.record(self.runner, name, index)))  # atomically
        return 0

    def record(self, runner: ThrowRunner, name: str, index: int) -> dict[str, Any]:
        """The record of throw ``index`` of object ``name``: the closed loop's (:meth:`ThrowRunner.run`)."""
        record, _ = runner.run(name, index)
        record["models"] = runner.used
        return record


def _records_config(cfg: CatchingEvalConfig) -> str:
    """``cfg``'s YAML with the :data:`RECORD_FREE` settings at their defaults: what a throw's record depends on."""
    defaults = type(cfg)()
    return config.dump(dataclasses.replace(cfg, **{k: getattr(defaults, k) for k in RECORD_FREE}))


def code_digest(cfg: CatchingEvalConfig) -> str:
    """SHA-256 of what a throw's record depends on besides its settings: the Python sources of ``torchcatch/`` and
    ``eval/``, the MJCF of the arm's hand and the objects (``torchcatch/sim/assets``), the objects' data configs the
    throws are drawn from (``throw_source: data``) and the files of ``cfg.models`` (its folders and the reach
    model), each by its path and bytes."""
    m = cfg.models
    files = [f for d in ("torchcatch", "eval") for f in (_REPO / d).rglob("*.py")]
    files += [f for f in (_REPO / "torchcatch" / "sim" / "assets").rglob("*") if f.is_file()]
    if cfg.throw_source == "data":
        files += [p for p in (_data_config_path(cfg, name) for name in cfg.object_list) if p.is_file()]
    for d in (m.dynamics_dir, m.grasp_dir, m.motion_dir):
        root = _resolve(Path(d))
        files += [f for f in root.rglob("*") if f.is_file()] if root.is_dir() else []
    reach = _resolve(Path(m.reach))
    files += [reach] if reach.is_file() else []
    parts = []
    for f in sorted(set(files)):
        name = f.relative_to(_REPO) if f.is_relative_to(_REPO) else f  # the same in another checkout
        parts += [str(name), f.read_bytes()]
    return digest(*parts)


def _prepare_throw_dir(cfg: CatchingEvalConfig, throw_dir: Path) -> None:
    """Make ``throw_dir`` ready for the records of ``cfg``: with ``resume``, check that the records there are of
    the same settings and code (:func:`code_digest`) and keep them; else remove them. Its ``config.yaml`` and
    ``code.sha256`` say which settings and code they are of."""
    throw_dir.mkdir(parents=True, exist_ok=True)
    stamp, ran = throw_dir / "config.yaml", _records_config(cfg)
    code_file, code = throw_dir / "code.sha256", code_digest(cfg)
    old = sorted(throw_dir.glob("*.json"))
    if cfg.resume and old:
        if not (stamp.is_file() and code_file.is_file()):
            raise ConfigError(
                f"resume: the {len(old)} records in {throw_dir} do not say which settings and code they are of "
                "(no config.yaml or code.sha256, an older version's run); run without --resume to start over"
            )
        if code_file.read_text().strip() != code:
            raise ConfigError(
                f"resume: the records in {throw_dir} were written by other code or models (the SHA-256 of the "
                "torchcatch/ and eval/ sources, the MJCF assets, the data configs and the model files differs); run "
                "without --resume to start over"
            )
        there, now = (config.flat_keys(yaml.safe_load(text) or {}) for text in (stamp.read_text(), ran))
        diff = config.describe_diff(settings_diff(there, now))
        if diff:
            raise ConfigError(
                f"resume: the records in {throw_dir} are of other settings ({'; '.join(diff)}); resume with "
                "theirs or run without --resume to start over"
            )
        return
    for path in old:
        path.unlink()
    write_text(stamp, ran)
    write_text(code_file, code + "\n")


def predict_records(
    cfg: CatchingEvalConfig,
    jobs: list[tuple[str, int]],
    throw_dir: Path,
    module: type[CatchModule] = CatchModule,
) -> list[dict[str, Any]]:
    """The records of every job ``(object, throw index)``, in their order: ``module``'s :meth:`~CatchModule.record`
    of each, run through ``L.Trainer.predict`` (DDP on CPU processes when ``workers > 1``). Each record is written
    to ``throw_dir`` as its throw finishes. The records of an earlier run there are removed first, or with
    ``cfg.resume`` kept (those throws do not run again)."""
    _prepare_throw_dir(cfg, throw_dir)
    trainer = L.Trainer(
        accelerator="cpu",
        devices=cfg.workers,
        strategy="ddp_spawn" if cfg.workers > 1 else "auto",
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=cfg.progress_bar,
        enable_model_summary=False,
    )
    loader = DataLoader(ThrowDataset(jobs), batch_size=1, shuffle=False)
    trainer.predict(module(cfg, jobs, throw_dir), loader, return_predictions=False)
    return [json.loads((throw_dir / f"{n}_{i:05d}.json").read_text()) for n, i in jobs]


# ---------------------------------------------------------------------- metrics
def _metrics(cfg: CatchingEvalConfig, records: list[dict[str, Any]], wall: float) -> dict[str, Any]:
    out: dict[str, Any] = {"objects": cfg.object_list, "throws_per_object": cfg.throws, "seed": cfg.seed}
    rates, failures, intervals = {}, {}, {}
    total_ok = total_counted = 0
    for name in cfg.object_list:
        recs = [r for r in records if r["object"] == name]
        counts = {c: sum(r["outcome"] == c for r in recs) for c in FAILURE_CLASSES}
        ok = sum(r["outcome"] == "success" for r in recs)
        counted = len(recs) - counts["unreachable"]
        rates[name] = ok / counted if counted else None
        intervals[name] = wilson_interval(ok, counted)
        failures[name] = counts
        total_ok += ok
        total_counted += counted
    out["success_rate"] = rates
    out["success_rate_overall"] = total_ok / total_counted if total_counted else None
    # 95% Wilson intervals: 30 counted throws at 0.5 give 0.33-0.67; differences between runs within them
    # are what another seed can undo (python -m eval.compare_catching pairs two runs throw by throw)
    out["success_rate_ci95"] = intervals
    out["success_rate_overall_ci95"] = wilson_interval(total_ok, total_counted)
    out["successes"] = total_ok
    out["counted_throws"] = total_counted
    out["failures"] = {c: sum(f[c] for f in failures.values()) for c in FAILURE_CLASSES}
    out["failures_per_object"] = failures
    out["excluded_unreachable"] = out["failures"]["unreachable"]
    out["unreachable_from"] = cfg.classify.unreachable_from
    # How the loop's own forecasts disagreed with the true flights' catchability (unreachable_from flight).
    checked = [r for r in records if r.get("catchable") is not None]
    out["excluded_but_loop_feasible"] = sum(not r["catchable"] and r["loop_feasible"] for r in checked)
    out["catchable_never_loop_feasible"] = sum(r["catchable"] and not r["loop_feasible"] for r in checked)
    out["plans_not_in_time"] = sum(r.get("plans_not_in_time", 0) for r in records)
    out["targets_followed"] = sum(r.get("targets_followed", 0) for r in records)
    out["targets_sampled"] = sum(r.get("targets_sampled", 0) for r in records)
    out["plans_restarted"] = sum(r.get("plans_restarted", 0) for r in records)
    # Which way the counted throws met the hand (their velocity in the palm frame the tick before the first
    # contact): an object sliding toward the open finger tips leaves the hand more often than one coming head-on.
    out["contact_direction"] = count_by_kind(
        (
            (contact_direction(r["contact_velocity_palm"]), r["outcome"])
            for r in records
            if r.get("contact_velocity_palm") is not None and r["outcome"] != "unreachable"
        ),
        CONTACT_DIRECTIONS,
    )
    # Which part of the hand the counted throws touched first (palm, finger, thumb, or several at once).
    out["first_touch"] = count_by_kind(
        (
            (first_touch(r["first_contact_parts"]), r["outcome"])
            for r in records
            if r.get("first_contact_parts") and r["outcome"] != "unreachable"
        ),
        FIRST_TOUCHES,
    )
    out["aim"] = None if cfg.aim is None else config.to_dict(cfg.aim)
    out["home_qpos"] = cfg.home_qpos
    plan = [x for r in records for x in r["plan_ms"]]
    ticks = [x for r in records for x in r["tick_ms_sample"]]
    out["plan_ms_median"] = _safe_median(plan)
    out["plan_ms_p99"] = _quantile(plan, 0.99)
    # The same over the counted throws only: the excluded ones are mostly cheap plans with nothing feasible
    # (no joint-reach check), so the figure over all throws understates the cost of a throw being caught.
    counted = [x for r in records if r["outcome"] != "unreachable" for x in r["plan_ms"]]
    out["plan_ms_median_counted"] = _safe_median(counted)
    out["plan_ms_p99_counted"] = _quantile(counted, 0.99)
    stages = sorted({k for r in records for k in r.get("stage_ms", {})})
    out["stage_ms_median"] = {k: _safe_median([r["stage_ms"][k] for r in records if k in r.get("stage_ms", {})])
                              for k in stages}  # fmt: skip  # medians over throws of each throw's median
    out["tick_ms_median"] = _safe_median(ticks)
    out["tick_ms_p99"] = _quantile(ticks, 0.99)
    out["forecast_source"] = cfg.catcher.forecast_source
    if cfg.catcher.forecast_source == "truth":
        out["diagnostic"] = (
            "forecast_source truth: the online loop was told the true free flight instead of forecasting it "
            "(EKF + learned dynamics); a diagnostic that separates control from forecast failures, not the result"
        )
    elif cfg.catcher.forecast_source == "true_state":
        out["diagnostic"] = (
            "forecast_source true_state: the learned dynamics forecast from the true state instead of the EKF's "
            "estimate; a diagnostic that separates state-estimation from dynamics-model errors, not the result"
        )
    out["servo_kp"] = cfg.servo_kp
    out["velocity_preset"] = cfg.catcher.limits.velocity_preset
    out["throw_preset"] = {name: throw_for(cfg, name).preset for name in cfg.object_list}
    out["close_lead"] = {name: cfg.catcher_for(name).motion.close_lead for name in cfg.object_list}
    out["ekf_init_frames"] = {name: cfg.catcher_for(name).ekf_init_frames for name in cfg.object_list}
    out["approach"] = {name: cfg.catcher_for(name).motion.approach for name in cfg.object_list}
    out["palm_lean_deg"] = {name: cfg.planner_for(name).palm_lean_deg for name in cfg.object_list}
    out["servo_lead"] = cfg.catcher_for(cfg.object_list[0]).motion.servo_lead  # the same for every object
    out["workers"] = cfg.workers
    out["wall_s"] = wall
    out["models"] = {k: v for r in records for k, v in r.get("models", {}).items()}  # every object's files
    out["warnings"] = sorted({w for r in records for w in r.get("warnings", {})})
    return out


def _tensorboard(cfg: CatchingEvalConfig, records: list[dict[str, Any]], metrics: dict[str, Any]) -> None:
    from torch.utils.tensorboard import SummaryWriter

    writer = SummaryWriter(str(cfg.out_dir / "tb"))
    for k, r in enumerate(records):
        writer.add_scalar(f"throw/{r['object']}/success", float(r["success"]), r["index"])
        if r["plan_ms"]:
            writer.add_scalar("latency/plan_ms_median", median(r["plan_ms"]), k)
        if r["tick_ms_median"] is not None:
            writer.add_scalar("latency/tick_ms_median", r["tick_ms_median"], k)
    for name, rate in metrics["success_rate"].items():
        if rate is not None:
            writer.add_scalar(f"success_rate/{name}", rate, 0)
    if metrics["success_rate_overall"] is not None:
        writer.add_scalar("success_rate/overall", metrics["success_rate_overall"], 0)
    for c, n in metrics["failures"].items():
        writer.add_scalar(f"failures/{c}", n, 0)
    writer.close()


def _video(cfg: CatchingEvalConfig, runner: ThrowRunner) -> Path | None:
    if cfg.video_throws == 0:
        return None
    import imageio.v2 as imageio

    name = cfg.object_list[0]
    every = max(1, int(round(1.0 / (cfg.video_fps * cfg.catcher.control_dt))))
    path = cfg.out_dir / "catching.mp4"
    with imageio.get_writer(path, fps=cfg.video_fps, macro_block_size=8) as writer:
        for i in range(min(cfg.video_throws, cfg.throws)):
            _, res = runner.run(name, i, render_every=every)
            for frame in res.frames:
                writer.append_data(frame)
    return path


def throw_for(cfg: CatchingEvalConfig, name: str) -> ThrowConfig:
    """The throw ranges of object ``name``: its dataset's (``throw_source: data``) or ``cfg.throw``."""
    if cfg.throw_source == "config":
        return cfg.throw
    from train.throws import DataConfig

    return config.load(DataConfig, _data_config_path(cfg, name)).throw


def _data_config_path(cfg: CatchingEvalConfig, name: str) -> Path:
    """Object ``name``'s data config (``cfg.data_config``); a relative path is also tried from the repository root."""
    path = Path(cfg.data_config.format(object=name))
    if not path.is_absolute() and not path.exists():
        path = _REPO / path
    return path


def run(cfg: CatchingEvalConfig) -> dict[str, Any]:
    """Run the evaluation of ``cfg``, write its outputs in ``cfg.out_dir`` and return the metrics."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    cfg.out_dir.mkdir(parents=True, exist_ok=True)
    write_text(cfg.out_dir / "config.yaml", config.dump(cfg))  # what ran (eval.compare_catching diffs it)
    jobs = [(name, i) for name in cfg.object_list for i in range(cfg.throws)]
    records = predict_records(cfg, jobs, cfg.out_dir / "throws")
    lines = (
        json.dumps({k: v for k, v in r.items() if k not in ("plan_ms", "tick_ms_sample")}) for r in records
    )
    write_text(cfg.out_dir / "throws.jsonl", "".join(line + "\n" for line in lines))  # atomically
    wall = time.perf_counter() - t0
    metrics = _metrics(cfg, records, wall)
    _tensorboard(cfg, records, metrics)
    video = _video(cfg, ThrowRunner(cfg))
    metrics["video"] = None if video is None else str(video)
    emit_metrics(cfg.out_dir, metrics)
    return metrics


def main(argv: list[str] | None = None) -> dict[str, Any]:
    cfg = config.parse_cli(CatchingEvalConfig, argv, prog="python -m eval.catching", description=__doc__)
    print(f"eval.catching: {len(cfg.object_list)} object(s) x {cfg.throws} throws", file=sys.stderr)
    return run(cfg)


if __name__ == "__main__":
    main()
