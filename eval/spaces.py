"""Measure the graspable and reachable spaces (issue 6, item 6).

``python -m eval.spaces --config configs/eval/spaces.yaml`` writes ``metrics.json``. The reach part:

* ``reach_outside_fraction``: of ``reach_fresh`` (1,000,000) fresh uniform joint configurations,
  after the same z and palm filters the model was trained under (read from the model file), the
  fraction whose palm pose the model rejects (:meth:`ReachableSpace.accepts`: the density threshold,
  the filter and the wrist shell; the paper: 0.13% for the LWR 4+); ``reach_outside_fraction_density``
  is the density threshold's share alone and ``reach_fresh_infeasible`` the fraction the filter or
  the shell reject (a sound shell rejects none);
* ``reach_false_accept_rate``: of ``false_accept_samples`` poses drawn from the model (projected onto
  valid rotations) that the model accepts, the fraction DLS IK cannot reach within the joint limits
  (restarts from seeded random configurations); ``reach_false_accept_rate_filtered`` also counts the
  accepted poses that break the z or palm filter as false (the same figure now that acceptance
  includes the filter); ``reach_false_accept_rate_density_only`` is the paper's rule, the density
  threshold alone, on draws accepted by it;
* both at the model's own threshold, and ``reach_tradeoff``: the same two figures at the thresholds of
  the ``tradeoff_quantiles`` (taken on ``em_samples`` fresh reachable poses, not on the training set);
* ``em_fit_s`` / ``em_fit_s_sklearn``: EM on the same ``em_samples`` (200,000) reachable poses with
  K = ``em_components`` (22), torchcatch and sklearn, from the same k-means++ initialization, same
  ``tol``, ``max_iter`` and ``reg_covar``, both single-threaded, in this run; ``em_init_s`` is the
  shared initialization;
* ``peak_rss_mb``.

The grasp keys (``grasp_holdout_accept``, ``grasp_false_accept_rate``) are ``None`` until the
graspable stage exists; its helper fills them in :func:`grasp_metrics`.
"""

from __future__ import annotations

import dataclasses
import math
import resource
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from tqdm import tqdm

from eval.common import emit_metrics
from torchcatch import config
from torchcatch.catching.reachable import ReachableSpace, iter_reachable, reach_mask, reachable_samples
from torchcatch.exceptions import ConfigError
from torchcatch.geometry import pose9_to_pR
from torchcatch.mixtures import GaussianMixture
from torchcatch.robot.chain import RobotChain, RobotConfig
from torchcatch.robot.ik import DLSIK, IKConfig

__all__ = ["SpacesConfig", "reach_metrics", "em_timing", "grasp_metrics", "run", "main"]

_REPO = Path(__file__).resolve().parents[1]


@dataclasses.dataclass
class SpacesConfig:
    """Options of the spaces evaluation.

    Attributes:
        reach_model: the reachable-space model file (``train.reachable``); relative paths are tried
            from the current directory, then from the repository root.
        robot_config: YAML of the robot; its home configuration is the IK's start and its robot must
            be the model's (the hand, joint limits and filter are the model file's own).
        reach_fresh: fresh random configurations for ``reach_outside_fraction``.
        false_accept_samples: model-accepted poses checked with IK.
        tradeoff_quantiles: other thresholds to report both figures at (fractions of fresh
            reachable poses below them); ``[]`` skips the trade-off table.
        ik: IK options for the false-accept check.
        em_samples: reachable poses for the EM timing (and for the trade-off thresholds).
        em_components: K of the EM timing.
        em_tol, em_max_iter, em_reg_covar: EM options of both timed fits.
        em_sklearn: also time sklearn's EM (test-only dependency).
        em_timing: run the EM timing at all.
        chunk_size: configurations per FK call.
        out_dir: where ``metrics.json`` goes.
        seed: seeds every random draw of the evaluation (distinct from the training seed).
    """

    reach_model: Path = Path("models/reach/iiwa.safetensors")
    robot_config: Path = Path("configs/robot/iiwa.yaml")
    reach_fresh: int = 1_000_000
    false_accept_samples: int = 1000
    tradeoff_quantiles: list[float] = dataclasses.field(
        default_factory=lambda: [0.5, 0.2, 0.05, 0.01, 0.002, 0.0005]
    )
    ik: IKConfig = dataclasses.field(default_factory=IKConfig)
    em_samples: int = 200_000
    em_components: int = 22
    em_tol: float = 1e-3
    em_max_iter: int = 100
    em_reg_covar: float = 1e-6
    em_sklearn: bool = True
    em_timing: bool = True
    chunk_size: int = 10_000
    out_dir: Path = Path("runs/eval/spaces")
    seed: int = 12345
    grasp_objects: list[str] = dataclasses.field(
        default_factory=lambda: ["hammer", "racket", "bottle", "water_bottle", "box"]
    )
    grasp_config: str = "configs/grasp/{object}.yaml"
    grasp_model: str = "models/grasp/{object}.safetensors"
    grasp_false_accept: int = 100

    def __post_init__(self) -> None:
        for name in (
            "reach_fresh",
            "false_accept_samples",
            "em_samples",
            "em_components",
            "em_max_iter",
            "chunk_size",
        ):
            if getattr(self, name) < 1:
                raise ConfigError(f"key '{name}' must be >= 1, got {getattr(self, name)}")
        if self.em_samples < self.em_components:
            raise ConfigError(
                f"key 'em_samples' ({self.em_samples}) must be >= em_components ({self.em_components})"
            )
        for q in self.tradeoff_quantiles:
            if not 0.0 <= q < 1.0:
                raise ConfigError(f"key 'tradeoff_quantiles': every value must be in [0, 1), got {q}")


def _resolve(path: Path) -> Path:
    if not path.is_absolute() and not path.exists() and (_REPO / path).exists():
        return _REPO / path
    return path


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux reports KiB


def _fresh_log_likelihood(
    space: ReachableSpace, chain: RobotChain, n: int, gen: torch.Generator, chunk_size: int
) -> tuple[torch.Tensor, torch.Tensor, int]:
    """log p and :meth:`ReachableSpace.feasible` of the kept poses among ``n`` fresh uniform
    configurations, chunk by chunk: ``(M,)``, ``(M,)`` bool, drawn."""
    out, ok, drawn = [], [], 0
    with torch.no_grad():
        for eta, _, m in iter_reachable(chain, space.limits, n, space.filt, gen, chunk_size):
            eta = eta.to(torch.float64)
            out.append(space.log_prob(eta))
            ok.append(space.feasible(eta))
            drawn += m
    return torch.cat(out), torch.cat(ok), drawn


def _false_accept(
    space: ReachableSpace,
    ik: DLSIK,
    home: torch.Tensor,
    n: int,
    gen: torch.Generator,
    log_threshold: float,
    density_only: bool = False,
) -> dict[str, Any]:
    """Draw ``n`` accepted poses from the model and solve IK for each: the fraction not reached.

    ``density_only`` accepts on the density threshold alone (without the filter and the shell)."""
    eta = space.sample_accepted(n, gen, log_threshold=log_threshold, density_only=density_only)
    eta = eta.to(torch.float64)
    p, R = pose9_to_pR(eta)
    t0 = time.perf_counter()
    _, info = ik.solve(p, R, home.expand(n, -1).clone())
    ik_s = time.perf_counter() - t0
    unreached = ~info.converged
    outside_filter = ~reach_mask(p, R, space.filt)
    return {
        "false_accept_rate": float(unreached.double().mean()),
        "false_accept_rate_filtered": float((unreached | outside_filter).double().mean()),
        "filter_violation_rate": float(outside_filter.double().mean()),
        "ik_median_pos_err_m_unreached": float(info.pos_err[unreached].median()) if unreached.any() else None,
        "ik_s": ik_s,
    }


def reach_metrics(
    cfg: SpacesConfig, space: ReachableSpace, chain: RobotChain, em_X: torch.Tensor | None = None
) -> dict[str, Any]:
    """The reach figures at the model's threshold and at the trade-off quantiles.

    Args:
        cfg: the evaluation's options.
        space: the reachable-space model.
        chain: the palm chain of the model's robot and hand.
        em_X: ``(N, 9)`` fresh reachable poses to take the trade-off thresholds from (drawn if ``None``).
    """
    robot = config.load(RobotConfig, _resolve(cfg.robot_config))
    if robot.robot != space.robot:
        raise ConfigError(f"robot_config is for robot {robot.robot!r}, the reach model for {space.robot!r}")
    ik = DLSIK(chain, space.limits, cfg.ik)
    home = robot.home_tensor(1)
    gen = torch.Generator().manual_seed(cfg.seed)

    t0 = time.perf_counter()
    ll, feasible, drawn = _fresh_log_likelihood(space, chain, cfg.reach_fresh, gen, cfg.chunk_size)
    fresh_s = time.perf_counter() - t0
    thr = space.log_threshold
    metrics: dict[str, Any] = {
        "reach_model": str(cfg.reach_model),
        "reach_n_components": space.n_components,
        "reach_threshold_quantile": space.threshold_quantile,
        "reach_log_threshold": thr,
        "reach_shell": None if space.shell is None else space.shell.to_dict(),
        "reach_fresh_configs": drawn,
        "reach_fresh_kept": int(ll.numel()),
        "reach_outside_fraction": float(((ll < thr) | ~feasible).double().mean()),
        "reach_outside_fraction_density": float((ll < thr).double().mean()),
        "reach_fresh_infeasible": float((~feasible).double().mean()),
        "reach_fresh_s": fresh_s,
    }
    fa = _false_accept(space, ik, home, cfg.false_accept_samples, gen, thr)
    metrics.update(
        reach_false_accept_rate=fa["false_accept_rate"],
        reach_false_accept_rate_filtered=fa["false_accept_rate_filtered"],
        reach_false_accept_filter_violation=fa["filter_violation_rate"],
        reach_false_accept_ik_s=fa["ik_s"],
        reach_false_accept_samples=cfg.false_accept_samples,
    )
    if space.shell is not None:
        fa_d = _false_accept(space, ik, home, cfg.false_accept_samples, gen, thr, density_only=True)
        metrics["reach_false_accept_rate_density_only"] = fa_d["false_accept_rate"]
    if cfg.tradeoff_quantiles:
        if em_X is None:
            em_X = reachable_samples(
                chain, space.limits, n_samples=cfg.em_samples, filt=space.filt, generator=gen
            ).eta.to(torch.float64)
        with torch.no_grad():
            ref = space.log_prob(em_X)
        rows = []
        for q in cfg.tradeoff_quantiles:
            k = int(math.floor(q * (ref.numel() - 1))) + 1
            thr_q = float(torch.kthvalue(ref, k).values)
            fa_q = _false_accept(space, ik, home, cfg.false_accept_samples, gen, thr_q)
            rows.append(
                {
                    "quantile": q,
                    "log_threshold": thr_q,
                    "outside_fraction": float(((ll < thr_q) | ~feasible).double().mean()),
                    "false_accept_rate": fa_q["false_accept_rate"],
                    "false_accept_rate_filtered": fa_q["false_accept_rate_filtered"],
                }
            )
        metrics["reach_tradeoff"] = rows
    return metrics


def em_timing(cfg: SpacesConfig, X: torch.Tensor) -> dict[str, Any]:
    """EM fit time of torchcatch and sklearn on ``X (N, 9)``, from one shared k-means++ initialization.

    sklearn gets the initial weights, means and precisions (``weights_init`` and so on); its own
    initialization pass runs inside its timed ``fit`` and is then overridden. torchcatch's timed fit
    starts from the same parameters (``init="current"``). Both run with one thread.
    """
    kw = dict(reg_covar=cfg.em_reg_covar, tol=cfg.em_tol, max_iter=cfg.em_max_iter, seed=cfg.seed)
    start = GaussianMixture(cfg.em_components, **kw)
    t0 = time.perf_counter()
    start.init_em(X)
    init_s = time.perf_counter() - t0
    w0, m0, c0 = (t.detach().clone() for t in (start.weights, start.means, start.covariances))
    gmm = GaussianMixture.from_parameters(w0, m0, c0, **kw)
    t0 = time.perf_counter()
    info = gmm.fit(X, init="current")
    out: dict[str, Any] = {
        "em_fit_s": time.perf_counter() - t0,
        "em_init_s": init_s,
        "em_n_samples": int(X.shape[0]),
        "em_components": cfg.em_components,
        "em_n_iter": info.n_iter,
        "em_converged": info.converged,
        "em_mean_log_likelihood": gmm.score(X),
        "em_fit_s_sklearn": None,
    }
    if cfg.em_sklearn:
        from sklearn.mixture import GaussianMixture as SkGaussianMixture
        from threadpoolctl import threadpool_limits

        sk = SkGaussianMixture(
            cfg.em_components,
            covariance_type="full",
            tol=cfg.em_tol,
            reg_covar=cfg.em_reg_covar,
            max_iter=cfg.em_max_iter,
            init_params="random_from_data",
            weights_init=w0.numpy(),
            means_init=m0.numpy(),
            precisions_init=torch.linalg.inv(c0).numpy(),
            random_state=cfg.seed,
        )
        Xn = X.numpy()
        with threadpool_limits(limits=1):
            t0 = time.perf_counter()
            sk.fit(Xn)
            out["em_fit_s_sklearn"] = time.perf_counter() - t0
        out.update(
            em_n_iter_sklearn=int(sk.n_iter_),
            em_converged_sklearn=bool(sk.converged_),
            em_mean_log_likelihood_sklearn=float(sk.score(Xn)),
        )
    return out


def grasp_metrics(cfg: SpacesConfig) -> dict[str, Any]:
    """Per-object graspable-space figures: held-out acceptance and simulated false accepts.

    The held-out grasps are the very ones ``train.graspable`` kept out of training: its config
    (``configs/grasp/<object>.yaml``) gives the demonstration cache, the split fraction and the seed.
    """
    from torchcatch.catching.graspable import collect_grasps
    from torchcatch.catching.graspable import grasp_metrics as object_grasp_metrics
    from train.graspable import GraspStageConfig, split_holdout

    out: dict[str, dict[str, Any]] = {}
    for obj in tqdm(cfg.grasp_objects, desc="grasp spaces", unit="object"):
        stage = config.load(GraspStageConfig, _resolve(Path(str(cfg.grasp_config).format(object=obj))))
        c = stage.collect
        demos = collect_grasps(
            obj,
            n_accept=c.n_accept,
            seed=stage.seed,
            cache_dir=c.cache_dir,
            sampling=stage.sampling,
            trial=stage.trial,
            workers=c.workers,
            batch_size=c.batch_size,
            max_trials=c.max_trials,
            progress=False,
        )
        _, held_out = split_holdout(demos.accepted, stage.holdout_fraction, stage.seed)
        model = _resolve(Path(str(cfg.grasp_model).format(object=obj)))
        out[obj] = object_grasp_metrics(
            obj, model, held_out, n_false_accept=cfg.grasp_false_accept, seed=cfg.seed, trial=stage.trial
        )
    keys = ("grasp_holdout_accept", "grasp_false_accept_rate")
    result: dict[str, Any] = {k: {obj: m[k] for obj, m in out.items()} for k in keys}
    result["grasp_details"] = out
    return result


def run(cfg: SpacesConfig) -> dict[str, Any]:
    """Measure everything and write ``metrics.json`` to ``cfg.out_dir``."""
    torch.set_num_threads(1)  # both EM timings single-threaded, and the machine is shared
    t0 = time.perf_counter()
    space = ReachableSpace.load(_resolve(cfg.reach_model))
    chain = RobotChain.from_name(space.robot, space.hand)
    chain.check_limits(space.limits)
    em_X = None
    if cfg.em_timing or cfg.tradeoff_quantiles:
        gen = torch.Generator().manual_seed(cfg.seed + 1)
        em_X = reachable_samples(
            chain,
            space.limits,
            n_samples=cfg.em_samples,
            filt=space.filt,
            generator=gen,
            chunk_size=cfg.chunk_size,
        ).eta.to(torch.float64)
    metrics: dict[str, Any] = reach_metrics(cfg, space, chain, em_X)
    if cfg.em_timing and em_X is not None:
        metrics.update(em_timing(cfg, em_X))
    metrics.update(grasp_metrics(cfg))
    metrics["total_s"] = time.perf_counter() - t0
    metrics["peak_rss_mb"] = _peak_rss_mb()
    emit_metrics(cfg.out_dir, metrics)
    return metrics


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    cfg = config.parse_cli(SpacesConfig, argv, prog="python -m eval.spaces", description=__doc__)
    return run(cfg)


if __name__ == "__main__":
    main(sys.argv[1:])
