"""Train the catching-motion models: hand position SEDS, hand orientation SEDS, and the CDS fingers.

``python -m train.motion --config configs/motion/iiwa.yaml`` (paper Sec. II-C, III-B, Fig. 14-15)

1. generate the reaching demonstrations from the ready posture to catching poses in simulation
   (:func:`torchcatch.ds.demos.reach_demonstrations`: minimum-jerk references tracked by the DLS IK at
   500 Hz within the joint speed limits), cached in ``cache`` so reruns skip them;
2. fit, in the target's frame (attractor at the origin), the position SEDS on ``x_h = p - p*`` and the
   orientation SEDS on ``x_o = log(R*^T R)``; each augmented-Lagrangian outer iteration is one
   Lightning training step (:func:`train.base.fit_solver`) whose objective, constraint violation,
   multipliers and penalty go to TensorBoard under ``<trainer.log_dir>/motion/<name>/version_N``;
3. fit the CDS of Algorithm 1: the position SEDS is the master, the slave SEDS moves the fingers and
   the inference model ``E[xi_f | Psi(x_h)]`` couples them (hand-finger demonstrations in which the
   fingers close as the hand nears the target, :func:`torchcatch.ds.demos.finger_demonstrations`);
4. check the constraints of every SEDS before writing it (a violating model is not written and the run
   fails with :class:`~torchcatch.exceptions.ConvergenceError`), write
   ``<model_dir>/{position,orientation,fingers_slave,fingers_inference}.safetensors``, the figures
   (demonstrations, streamlines and rollouts like Fig. 15, finger coupling, timing) and ``summary.json``;
5. check that rollouts from the demonstrations' starts reach the attractor and that the timing
   controller driving the learned position DS brings the hand to catching poses at the desired times.

``models`` selects which of the three to train (``configs/motion/{position,orientation,fingers}.yaml``);
the fingers alone reuse the position model already in ``model_dir`` as their master.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from torchcatch import config, provenance
from torchcatch.ds import (
    CDS,
    SEDS,
    ALStepInfo,
    CDSConfig,
    CouplingModel,
    HandFingerDemos,
    TimingController,
)
from torchcatch.ds.cds import load_cds, load_coupling, save_coupling
from torchcatch.ds.demos import ReachDemoConfig, ReachDemos, finger_demonstrations, reach_demonstrations
from torchcatch.exceptions import ConfigError, ConvergenceError, DataError
from torchcatch.io import write_json
from torchcatch.robot.chain import RobotChain, RobotConfig
from train.base import TrainerConfig, fit_solver, log_figure, make_logger

__all__ = [
    "SEDSOptions",
    "FingerOptions",
    "CheckOptions",
    "MotionStageConfig",
    "fit_seds",
    "save_coupling",
    "load_coupling",
    "load_cds",
    "run",
    "main",
]

_REPO = Path(__file__).resolve().parents[1]
MODEL_NAMES = ("position", "orientation", "fingers")


@dataclasses.dataclass
class SEDSOptions:
    """One SEDS fit (see :class:`torchcatch.ds.SEDS` for the meaning of each option)."""

    n_components: int = 3
    objective: Literal["likelihood", "mse"] = "mse"
    margin: float = 0.05
    max_outer: int = 30
    max_inner: int = 100
    penalty: float = 10.0
    penalty_growth: float = 10.0
    feasibility_tol: float = 1e-3
    objective_tol: float = 1e-6
    em_iters: int = 200

    def __post_init__(self) -> None:
        if self.n_components < 1 or self.max_outer < 1 or self.max_inner < 1:
            raise ConfigError(
                f"n_components, max_outer and max_inner must be >= 1, got {self.n_components}, "
                f"{self.max_outer}, {self.max_inner}"
            )
        if not 0 < self.feasibility_tol < self.margin:
            raise ConfigError(
                f"need 0 < feasibility_tol < margin, got {self.feasibility_tol} and {self.margin}"
            )

    def build(self, seed: int) -> SEDS:
        return SEDS(**dataclasses.asdict(self), seed=seed)


def _slave_options() -> SEDSOptions:
    return SEDSOptions(n_components=2)


@dataclasses.dataclass
class FingerOptions:
    """The CDS (Algorithm 1) and its hand-finger demonstrations.

    Attributes:
        slave: the finger SEDS.
        inference_components: Gaussians of the coupling model ``P(Psi, xi_f)``.
        inference_iters: L-BFGS iterations of its likelihood fit.
        still_fraction: finger samples slower than this fraction of their demonstration's peak finger
            speed are left out of the slave's data (as :meth:`torchcatch.ds.CDS.fit` does).
        finger_open: open finger state ``o`` (``xi_f = 1 - s`` of the hand's synergy ``s``).
        closing_distance: the fingers are mostly closed within this distance of the target, m.
        cds: alpha, beta, dt, epsilon, max_steps of Algorithm 1.
    """

    slave: SEDSOptions = dataclasses.field(default_factory=_slave_options)
    inference_components: int = 3
    inference_iters: int = 200
    still_fraction: float = 0.05
    finger_open: float = 1.0
    closing_distance: float = 0.1
    cds: CDSConfig = dataclasses.field(default_factory=lambda: CDSConfig(dt=0.002, max_steps=6000))

    def __post_init__(self) -> None:
        if self.inference_components < 1 or self.inference_iters < 1:
            raise ConfigError("fingers: inference_components and inference_iters must be >= 1")
        if not 0 <= self.still_fraction < 1:
            raise ConfigError(f"fingers: 'still_fraction' must be in [0, 1), got {self.still_fraction}")


@dataclasses.dataclass
class CheckOptions:
    """The checks run after fitting.

    Attributes:
        dt: Euler step of the rollouts and control period of the timing controller, s.
        horizon: length of the rollouts from the demonstrations' starts, s.
        position_tol: a position rollout has reached the attractor within this distance, m ...
        orientation_tol: ... an orientation rollout within this angle, rad.
        timing_targets: how many of the demonstrations' catching poses the timing check uses.
        desired_times: desired arrival times t*, s.
        jump: the target also jumps by this much (along +y) halfway to t*, m; 0 skips those runs.
        reach_radius: the hand has arrived when this close to the target, m.
        time_tol: largest accepted arrival-time error, s ...
        position_error_tol: ... and distance to the target at t*, m.
    """

    dt: float = 0.002
    horizon: float = 4.0
    position_tol: float = 0.01
    orientation_tol: float = 0.02
    timing_targets: int = 4
    desired_times: list[float] = dataclasses.field(default_factory=lambda: [0.3, 0.55, 0.8])
    jump: float = 0.1
    reach_radius: float = 0.005
    time_tol: float = 0.010
    position_error_tol: float = 0.01

    def __post_init__(self) -> None:
        for name in ("dt", "horizon", "position_tol", "orientation_tol", "reach_radius", "time_tol"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"check: '{name}' must be > 0, got {getattr(self, name)}")
        if self.timing_targets < 0 or self.jump < 0:
            raise ConfigError("check: 'timing_targets' and 'jump' must be >= 0")
        if not all(t > 0 for t in self.desired_times):
            raise ConfigError(f"check: 'desired_times' must be > 0, got {self.desired_times}")


@dataclasses.dataclass
class MotionStageConfig:
    """Options of the motion stage (``configs/motion/iiwa.yaml``).

    Attributes:
        name: run name: TensorBoard logs in ``<trainer.log_dir>/motion/<name>/version_N``.
        models: which models to train, of ``position``, ``orientation``, ``fingers``.
        robot_config: YAML of the robot (:class:`~torchcatch.robot.chain.RobotConfig`: robot, hand, home
            configuration, joint limits); a relative path is also tried from the repository root.
        demos: how the demonstrations are made (seeded by ``demos.seed``).
        cache: demonstrations file; reused when it was made with the same ``demos``, robot config and arm and
            hand MJCF (:func:`~torchcatch.robot.chain.model_digest`),
            regenerated (and overwritten) otherwise; null: always generate.
        subsample: fit on every n-th sample of the 500 Hz records.
        position: the hand position SEDS.
        orientation: the hand orientation SEDS.
        fingers: the CDS.
        check: rollout and timing checks.
        model_dir: where the model files go.
        plots: draw the figures.
        trainer: the Lightning loop's options (``max_steps`` caps every fit's outer iterations too).
        seed: seeds the EM initializations of the fits.
    """

    name: str = "iiwa"
    models: list[Literal["position", "orientation", "fingers"]] = dataclasses.field(
        default_factory=lambda: list(MODEL_NAMES)
    )
    robot_config: Path = Path("configs/robot/iiwa.yaml")
    demos: ReachDemoConfig = dataclasses.field(default_factory=ReachDemoConfig)
    cache: Path | None = Path("data/motion/iiwa.npz")
    subsample: int = 5
    position: SEDSOptions = dataclasses.field(default_factory=lambda: SEDSOptions(n_components=6))
    orientation: SEDSOptions = dataclasses.field(default_factory=SEDSOptions)
    fingers: FingerOptions = dataclasses.field(default_factory=FingerOptions)
    check: CheckOptions = dataclasses.field(default_factory=CheckOptions)
    model_dir: Path = Path("models/motion")
    plots: bool = True
    trainer: TrainerConfig = dataclasses.field(default_factory=TrainerConfig)
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.models:
            raise ConfigError(f"'models' must name at least one of {', '.join(MODEL_NAMES)}")
        if len(set(self.models)) != len(self.models):
            raise ConfigError(f"'models' lists a model twice: {self.models}")
        if self.subsample < 1:
            raise ConfigError(f"'subsample' must be >= 1, got {self.subsample}")


# ---------------------------------------------------------------------------------------------- fitting
def fit_seds(
    name: str,
    x: list[torch.Tensor],
    x_dot: list[torch.Tensor],
    opts: SEDSOptions,
    trainer: TrainerConfig,
    logger: Any,
    seed: int = 0,
) -> SEDS:
    """Fit a SEDS with its attractor at the origin, one augmented-Lagrangian outer iteration per step.

    Args:
        name: TensorBoard prefix (``<name>/objective``, ``<name>/violation``, ``<name>/multipliers/k``, ...).
        x: list of (T_i, d) demonstrations ending at the origin.
        x_dot: their velocities.
        opts: the SEDS options.
        trainer: the Lightning loop's options.
        logger: TensorBoard logger or None.
        seed: seeds the EM initialization.

    Returns:
        The fitted model with ``fit_info`` set (not yet checked against its constraints). When the
        outer loop stops without converging, the best feasible iterate is kept if it was better.

    Raises:
        ConvergenceError: the augmented Lagrangian broke down numerically.
    """
    model = opts.build(seed)
    t0 = time.perf_counter()
    solver = model.make_solver(x, x_dot, attractor=torch.zeros(x[0].shape[-1], dtype=torch.float64))
    cap = min(opts.max_outer, trainer.max_steps)
    last: list[ALStepInfo] = []

    def step() -> dict[str, Any]:
        info = solver.step()
        last[:] = [info]
        # The loop stops on `converged`. Lightning's max_steps counts optimizer steps and the solver has
        # none, so the outer-iteration cap is enforced here: `converged` means "stop", `al_converged`
        # whether the augmented Lagrangian met its tolerances.
        return {
            **dataclasses.asdict(info),
            "al_converged": info.converged,
            "converged": info.converged or info.iteration >= cap,
        }

    try:
        fit_solver(model, step, trainer, logger, prefix=f"{name}/", max_steps=cap)
    except torch.linalg.LinAlgError as err:
        raise ConvergenceError(
            f"{name} SEDS: the augmented Lagrangian broke down at outer iteration {solver.iteration + 1} "
            f"({err}); try another n_components, objective or seed"
        ) from err
    (info,) = last
    model.finish_fit(solver, info, t0)
    return model


def _checked_save(model: SEDS, name: str, path: Path, meta: dict[str, Any]) -> Path:
    try:
        return model.save(path, meta=meta)
    except ConvergenceError as err:
        raise ConvergenceError(f"{name} SEDS was not saved to {path}: {err}") from err


def _slave_data(
    demos: HandFingerDemos, still_fraction: float
) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    # Fingers waiting open while the hand is far say "zero velocity at the open posture"; only the
    # samples in which they move describe the finger dynamics (the rule of CDS.fit).
    fingers, fingers_dot = [], []
    for f, fd in zip(demos.fingers, demos.fingers_dot, strict=True):
        speed = torch.linalg.vector_norm(fd, dim=-1)
        keep = speed > still_fraction * speed.max()
        keep[-1] = True
        fingers.append(f[keep])
        fingers_dot.append(fd[keep])
    return fingers, fingers_dot


# ---------------------------------------------------------------------------------------------- checks
@torch.no_grad()
def rollout(ds: Any, starts: torch.Tensor, dt: float, steps: int) -> torch.Tensor:
    """Euler rollouts ``x <- x + dt f(x)`` from ``starts (B, d)``; returns ``(steps + 1, B, d)``."""
    xs = [starts]
    x = starts
    for _ in range(steps):
        x = x + dt * ds(x)
        xs.append(x)
    return torch.stack(xs)


def _rollout_check(
    model: SEDS, demos_x: list[torch.Tensor], check: CheckOptions, tol: float
) -> tuple[dict, torch.Tensor]:
    starts = torch.stack([x[0] for x in demos_x])
    traj = rollout(model, starts, check.dt, int(round(check.horizon / check.dt)))
    final = traj[-1].norm(dim=-1)
    return {
        "rollout_final_max": float(final.max()),
        "rollout_reached_fraction": float((final < tol).double().mean()),
    }, traj


def _velocity_error(model: SEDS, xs: list[torch.Tensor], vs: list[torch.Tensor]) -> dict[str, float]:
    with torch.no_grad():
        x, v = torch.cat(xs), torch.cat(vs)
        pred = model(x)
        rmse = float((pred - v).pow(2).sum(-1).mean().sqrt())
        cos = torch.nn.functional.cosine_similarity(pred, v, dim=-1)
        moving = v.norm(dim=-1) > 1e-3 * v.norm(dim=-1).max()
    return {
        "velocity_rmse": rmse,
        "velocity_rmse_relative": rmse / float(v.pow(2).sum(-1).mean().sqrt()),
        "edot": float((1 - cos[moving]).abs().mean()),
    }


def timing_check(
    model: SEDS, start: torch.Tensor, targets: torch.Tensor, check: CheckOptions
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Drive the learned position DS with the timing controller from ``start (3,)`` to each target.

    For each target, desired time t* and (if ``check.jump``) a 10 cm jump of the target halfway: the
    arrival-time error (first tick within ``reach_radius`` minus t*) and the distance at t*.
    The hand integrates ``x += dt x_dot`` explicitly, as the control loop does.
    """
    runs: list[dict[str, Any]] = []
    jumps = [0.0] + ([check.jump] if check.jump > 0 else [])
    for i, target0 in enumerate(targets):
        for t_star in check.desired_times:
            for jump in jumps:
                ctrl = TimingController(model, dt=check.dt, reach_radius=check.reach_radius)
                x, target = start.clone(), target0.clone()
                t, arrival, at_t_star, jumped, dist = 0.0, None, None, False, []
                for _ in range(int(round((t_star + 0.1) / check.dt))):
                    if jump > 0 and not jumped and t >= 0.5 * t_star:
                        target, jumped = target + target.new_tensor([0.0, jump, 0.0]), True
                    x = x + check.dt * ctrl.step(x, target, t_star - t).x_dot
                    t += check.dt
                    gap = float((x - target).norm())
                    dist.append(gap)
                    if arrival is None and gap < check.reach_radius:
                        arrival = t
                    if at_t_star is None and t >= t_star - 1e-9:
                        at_t_star = gap
                runs.append({
                    "target": i, "t_star": t_star, "jump": jump,
                    "time_error": math.inf if arrival is None else arrival - t_star,
                    "position_error": at_t_star, "distance": dist,
                })  # fmt: skip
    if not runs:
        return {"n_runs": 0}, runs
    time_err = max(abs(r["time_error"]) for r in runs)
    pos_err = max(r["position_error"] for r in runs)
    return {
        "n_runs": len(runs),
        "time_error_max_s": time_err,
        "position_error_max_m": pos_err,
        "passed": bool(time_err < check.time_tol and pos_err < check.position_error_tol),
    }, runs


# ---------------------------------------------------------------------------------------------- figures
def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def demos_figure(demos: ReachDemos) -> Any:
    """Palm paths in the base frame (x-z, x-y), palm speed and rotation angle to the target over time."""
    plt = _plt()
    fig, axes = plt.subplots(1, 4, figsize=(19, 4.5))
    for i in range(len(demos)):
        p, t = demos.p[i].numpy(), demos.times(i).numpy()
        axes[0].plot(p[:, 0], p[:, 2], lw=1)
        axes[1].plot(p[:, 0], p[:, 1], lw=1)
        axes[2].plot(t, demos.v_pos[i].norm(dim=-1).numpy(), lw=1)
        axes[3].plot(t, np.degrees(demos.x_ori[i].norm(dim=-1).numpy()), lw=1)
    tp, p0 = demos.target_p.numpy(), demos.p[0][0].numpy()
    for ax, (a, b), labels in ((axes[0], (0, 2), ("x [m]", "z [m]")), (axes[1], (0, 1), ("x [m]", "y [m]"))):
        ax.scatter(tp[:, a], tp[:, b], c="k", marker="x", label="catching poses")
        ax.scatter([p0[a]], [p0[b]], c="r", marker="o", label="start (home)")
        # The palm normals at the targets, 5 cm long.
        n = demos.target_R[:, :, 0].numpy()
        ax.quiver(tp[:, a], tp[:, b], n[:, a], n[:, b], scale=20, width=0.003, color="tab:blue")
        ax.set_xlabel(labels[0])
        ax.set_ylabel(labels[1])
        ax.set_aspect("equal")
        ax.legend(fontsize=7)
    axes[0].set_title("palm paths (side view)")
    axes[1].set_title("palm paths (top view)")
    axes[2].set(title="palm speed", xlabel="t [s]", ylabel="|p_dot| [m/s]")
    axes[3].set(title="rotation to the target", xlabel="t [s]", ylabel="|log(R*^T R)| [deg]")
    fig.tight_layout()
    return fig


def streamlines_figure(
    model: SEDS, xs: list[torch.Tensor], rollouts: torch.Tensor, labels: Sequence[str], title: str
) -> Any:
    """Streamlines of a 3-D DS in the three coordinate planes through the attractor, with the
    demonstrations and the rollouts from their starts projected onto each plane (like Fig. 15)."""
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(16, 5))
    pts = torch.cat(xs)
    half = float(pts.abs().max()) * 1.15
    g = np.linspace(-half, half, 40)
    for ax, (i, j) in zip(axes, [(0, 1), (0, 2), (1, 2)], strict=True):
        A, B = np.meshgrid(g, g, indexing="xy")
        grid = np.zeros(A.shape + (3,))
        grid[..., i], grid[..., j] = A, B
        with torch.no_grad():
            vel = model(torch.as_tensor(grid)).numpy()
        ax.streamplot(A, B, vel[..., i], vel[..., j], density=1.2, color="0.6", linewidth=0.6, arrowsize=0.7)
        for k, x in enumerate(xs):
            ax.plot(
                x[:, i].numpy(),
                x[:, j].numpy(),
                "k-",
                lw=1.5,
                alpha=0.6,
                label="demonstrations" if k == 0 else None,
            )
        r = rollouts.numpy()
        for k in range(r.shape[1]):
            ax.plot(r[:, k, i], r[:, k, j], "r--", lw=1, label="reproductions" if k == 0 else None)
        ax.plot([0], [0], "b*", ms=12, label="attractor")
        ax.set(xlabel=labels[i], ylabel=labels[j], xlim=(-half, half), ylim=(-half, half))
        ax.set_title(f"{labels[3 - i - j]} = 0 plane")
        ax.set_aspect("equal")
    axes[0].legend(fontsize=7, loc="lower left")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def fingers_figure(cds: CDS, hf: HandFingerDemos, runs: Any, dt: float) -> Any:
    """Finger state against the distance to the target (demonstrations, E[xi_f | Psi]) and CDS rollouts."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for k, (h, f) in enumerate(zip(hf.hand, hf.fingers, strict=True)):
        axes[0].plot(
            h.norm(dim=-1).numpy(),
            f[:, 0].numpy(),
            "k-",
            lw=1,
            alpha=0.5,
            label="demonstrations" if k == 0 else None,
        )
    psi = torch.linspace(0, max(float(h.norm(dim=-1).max()) for h in hf.hand), 200, dtype=torch.float64)
    with torch.no_grad():
        axes[0].plot(
            psi.numpy(), cds.inference(psi[:, None])[:, 0].numpy(), "r-", lw=2, label="E[xi_f | Psi]"
        )
    axes[0].set(xlabel="Psi = |x_h| [m]", ylabel="xi_f (1 open, 0 closed)", title="hand-finger coupling")
    axes[0].legend(fontsize=8)
    t = np.arange(runs.xi_h.shape[0]) * dt
    for k in range(runs.xi_h.shape[1]):
        axes[1].plot(
            t, runs.xi_h[:, k].norm(dim=-1).numpy(), "b-", lw=1, label="|x_h| [m]" if k == 0 else None
        )
        axes[1].plot(t, runs.xi_f[:, k, 0].numpy(), "r-", lw=1, label="xi_f" if k == 0 else None)
    axes[1].set(xlabel="t [s]", title="CDS rollouts (Algorithm 1) from the demonstrations' starts")
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    return fig


def timing_figure(runs: list[dict[str, Any]], dt: float) -> Any:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for r in runs:
        t = dt * np.arange(1, len(r["distance"]) + 1)
        ax.plot(t, r["distance"], lw=1, color="tab:red" if r["jump"] else "tab:blue", alpha=0.7)
        ax.axvline(r["t_star"], color="0.7", lw=0.5)
    ax.set(xlabel="t [s]", ylabel="distance to target [m]", yscale="log",
           title="timing controller on the learned position DS (red: target jumps halfway)")  # fmt: skip
    fig.tight_layout()
    return fig


# ---------------------------------------------------------------------------------------------- stage
def _robot(cfg: MotionStageConfig) -> RobotConfig:
    path = cfg.robot_config
    if not path.is_absolute() and not path.is_file() and (_REPO / path).is_file():
        path = _REPO / path
    return config.load(RobotConfig, path)


def _demonstrations(cfg: MotionStageConfig, robot: RobotConfig) -> tuple[ReachDemos, bool]:
    key = _jsonable({
        "demos": config.to_dict(cfg.demos), "robot": config.to_dict(robot),
        "models": provenance.arm_digest(robot.robot, robot.hand),  # the arm and hand the demonstrations were made with
    })  # fmt: skip
    if cfg.cache is not None and cfg.cache.is_file():
        try:
            demos, made_with = ReachDemos.load(cfg.cache)
        except DataError:
            made_with = None
        if made_with == key:
            return demos, True
    chain = RobotChain.from_config(robot)
    demos = reach_demonstrations(
        cfg.demos, chain, robot.limits, torch.tensor(robot.home, dtype=torch.float64)
    )
    if cfg.cache is not None:
        demos.save(cfg.cache, key)
    return demos, False


def _jsonable(value: Any) -> Any:
    import json

    return json.loads(json.dumps(value, default=str))


def _fit_report(model: SEDS) -> dict[str, Any]:
    info = model.fit_info
    return {
        "n_components": model.n_components,
        "objective": model.objective.value,
        "status": info.status,
        "outer_iterations": info.iterations,
        "fit_s": info.seconds,
        "worst_violation": info.violation,
        "max_eigenvalue": info.max_eigenvalue,
    }


def run(cfg: MotionStageConfig) -> dict[str, Any]:
    """Generate (or load) the demonstrations, fit the selected models, check, write files and figures.

    Raises:
        ConvergenceError: a SEDS does not meet its stability constraints (it is not written).
    """
    t_start = time.perf_counter()
    torch.set_num_threads(1)
    robot = _robot(cfg)
    t0 = time.perf_counter()
    demos, from_cache = _demonstrations(cfg, robot)
    summary: dict[str, Any] = {
        "demos": {**demos.summary(), "from_cache": from_cache, "seconds": time.perf_counter() - t0},
        "models": {},
    }
    fit = demos.subsample(cfg.subsample)
    logger = make_logger(cfg.trainer, "motion", cfg.name)
    run_dir = Path(logger.log_dir)
    model_dir = cfg.model_dir
    meta = {"robot": robot.robot, "hand": robot.hand, "frame": "target", "n_demos": len(demos)}
    # the arm's and hand's MJCF, kept next to each model file written (torchcatch.provenance)
    mjcf = provenance.arm_digest(robot.robot, robot.hand)
    plt = _plt() if cfg.plots else None
    if plt is not None:
        fig = demos_figure(demos)
        log_figure(logger, "motion/demonstrations", fig, run_dir / "demonstrations.png")
        plt.close(fig)

    position: SEDS | None = None
    spaces = {
        "position": (fit.x_pos, fit.v_pos, cfg.position, cfg.check.position_tol, ("x [m]", "y [m]", "z [m]")),
        "orientation": (fit.x_ori, fit.v_ori, cfg.orientation, cfg.check.orientation_tol, ("r_x [rad]", "r_y [rad]", "r_z [rad]")),
    }  # fmt: skip
    for name in ("position", "orientation"):
        if name not in cfg.models:
            continue
        xs, vs, opts, tol, labels = spaces[name]
        model = fit_seds(name, xs, vs, opts, cfg.trainer, logger, cfg.seed)
        report = _fit_report(model)
        path = _checked_save(model, name, model_dir / f"{name}.safetensors", {**meta, "state": name})
        provenance.record(path, mjcf)
        checks, traj = _rollout_check(model, xs, cfg.check, tol)
        report.update(checks)
        report.update(_velocity_error(model, xs, vs))
        report["model_path"] = str(path)
        summary["models"][name] = report
        if plt is not None:
            fig = streamlines_figure(
                model, xs, traj, labels, f"{name} SEDS (K = {model.n_components}) in the target frame"
            )
            log_figure(logger, f"motion/{name}", fig, run_dir / f"{name}.png")
            plt.close(fig)
        if name == "position":
            position = model

    if "fingers" in cfg.models:
        if position is None:
            path = model_dir / "position.safetensors"
            if not path.is_file():
                raise ConfigError(
                    f"the fingers' CDS uses the position SEDS as its master, but {path} does not exist: "
                    "train 'position' first (or in the same run)"
                )
            position = SEDS.load(path)
        fo = cfg.fingers
        hf = finger_demonstrations(fit, fo.finger_open, fo.closing_distance)
        fingers, fingers_dot = _slave_data(hf, fo.still_fraction)
        slave = fit_seds("fingers_slave", fingers, fingers_dot, fo.slave, cfg.trainer, logger, cfg.seed)
        slave_report = _fit_report(slave)
        _checked_save(
            slave, "fingers_slave", model_dir / "fingers_slave.safetensors", {**meta, "state": "fingers"}
        )
        provenance.record(model_dir / "fingers_slave.safetensors", mjcf)
        t0 = time.perf_counter()
        inference = CouplingModel(fo.inference_components, max_iter=fo.inference_iters, seed=cfg.seed)
        psi = torch.cat([h.norm(dim=-1, keepdim=True) for h in hf.hand])
        loglik = inference.fit(psi, torch.cat(hf.fingers))
        if logger is not None:
            logger.experiment.add_scalar("fingers_inference/mean_log_likelihood", loglik, 0)
        save_coupling(model_dir / "fingers_inference.safetensors", inference, fo.cds, meta)
        provenance.record(model_dir / "fingers_inference.safetensors", mjcf)
        cds = CDS(position, inference, slave, fo.cds)
        starts_h = torch.stack([h[0] for h in hf.hand])
        starts_f = torch.stack([f[0] for f in hf.fingers])
        roll = cds.rollout(starts_h, starts_f)
        with torch.no_grad():
            at_zero = float(inference(torch.zeros(1, 1, dtype=torch.float64)).abs().max())
        summary["models"]["fingers"] = {
            "slave": slave_report,
            "inference": {"n_components": fo.inference_components, "mean_log_likelihood": loglik,
                          "fit_s": time.perf_counter() - t0, "output_at_psi_0": at_zero},
            "cds_converged": roll.converged,
            "cds_steps": roll.steps,
            "cds_final_hand_max": float(roll.xi_h[-1].norm(dim=-1).max()),
            "cds_final_fingers_max": float(roll.xi_f[-1].abs().max()),
        }  # fmt: skip
        if plt is not None:
            fig = fingers_figure(cds, hf, roll, fo.cds.dt)
            log_figure(logger, "motion/fingers", fig, run_dir / "fingers.png")
            plt.close(fig)

    if position is not None and "position" in cfg.models and cfg.check.timing_targets > 0:
        t0 = time.perf_counter()
        targets = demos.target_p[: cfg.check.timing_targets]
        timing, runs = timing_check(position, demos.p[0][0], targets, cfg.check)
        timing["seconds"] = time.perf_counter() - t0
        summary["timing"] = timing
        if plt is not None and runs:
            fig = timing_figure(runs, cfg.check.dt)
            log_figure(logger, "motion/timing", fig, run_dir / "timing.png")
            plt.close(fig)
    if logger is not None:
        logger.experiment.flush()
    summary["run_dir"] = str(run_dir)
    summary["total_s"] = time.perf_counter() - t_start
    write_json(run_dir / "summary.json", summary)
    return summary


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    cfg = config.parse_cli(MotionStageConfig, argv, prog="python -m train.motion", description=__doc__)
    summary = run(cfg)
    print(summary, flush=True)
    return summary


if __name__ == "__main__":
    main(sys.argv[1:])
