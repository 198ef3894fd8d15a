"""Benchmark of the object-dynamics stage: KernelSVR against sklearn's SVR (libsvm) on flight-like data.

``python -m eval.bench_dynamics --n_samples 2000`` fits seven RBF machines (14-D state -> 7-D acceleration,
the paper's eq. 1-3) with both solvers on the same standardized data and hyperparameters, in the same run,
on one thread, then runs the grouped cross-validated grid search (:func:`torchcatch.kernels.grid.grid_search_cv`)
against sklearn's SVR looped over the same candidates, folds and outputs, and writes ``metrics.json``
(see :func:`run`). ``--grid_samples 300 --grid_Cs "[1, 10]"`` etc. shrink the grid part for a quick run;
``--grid_samples 0`` skips it. The forecast part times one 1-s RK4 forecast (10 ms steps) of the shipped
model ``forecast_model`` from a recorded state of its object: the compiled numba path (the default), the
TorchScript one and the generic one (``--forecast_model ""`` skips it).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np
import torch
from torch import Tensor

from eval.common import emit_metrics, median, time_ms
from torchcatch.config import parse_cli


@dataclasses.dataclass
class BenchDynamicsConfig:
    seed: int = 0
    n_samples: int = 2000
    C: float = 10.0
    gamma: float = 0.1
    epsilon: float = 0.1
    repeats: int = 3
    tol: float = 1e-3  # KKT tolerance of both solvers, timed fits and grid search (libsvm's default)
    # Parity: both solvers fitted again at this tolerance (0 skips it). At 1e-3 each stops at its own
    # approximate point (their support-vector counts differ by ~3%); near the optimum they are one solution.
    parity_tol: float = 1e-5
    # grid search: the 12 candidates x 5 folds x 7 outputs on grid_samples samples (0 skips it)
    grid_samples: int = 2000
    grid_Cs: list[float] = dataclasses.field(default_factory=lambda: [1.0, 10.0, 100.0])
    grid_gammas: list[float] = dataclasses.field(default_factory=lambda: [0.05, 0.1])
    grid_epsilons: list[float] = dataclasses.field(default_factory=lambda: [0.05, 0.1])
    grid_folds: int = 5
    # forecast latency: a shipped model, a state of one of its object's recorded test throws
    forecast_model: str = "models/dynamics/bottle.safetensors"
    forecast_data: str = "data/bottle"
    forecast_horizon: float = 1.0
    forecast_dt: float = 0.01
    forecast_repeats: int = 50
    out_dir: str = "runs/bench_dynamics"


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def flight_like_data(n_samples: int, seed: int, rate: float = 100.0, per_throw: int = 100):
    """States ``[p, q, p_dot, q_dot]`` (N, 14) and accelerations ``[p_ddot, q_ddot]`` (N, 7) of free flights.

    A torque-free rigid body (inertia of a bottle-like cylinder) with gravity and quadratic drag, thrown
    with random position, velocity, orientation and body rate, sampled at ``rate`` Hz; a stand-in for
    recorded throws until the flight-data module provides them.
    """
    rng = np.random.default_rng(seed)
    inertia = np.array([0.02, 0.02, 0.005])
    drag, g = 0.05, np.array([0.0, 0.0, -9.81])
    sub = 10
    h = 1.0 / rate / sub
    X, Y = [], []
    for _ in range(int(np.ceil(n_samples / per_throw))):
        p = rng.uniform([-0.5, -0.5, 1.0], [0.5, 0.5, 1.5])
        v = rng.uniform([-1, 3, 2], [1, 6, 5])
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        w = rng.uniform(-8, 8, 3)
        for _ in range(per_throw):
            a = g - drag * np.linalg.norm(v) * v
            w_dot = -np.cross(w, inertia * w) / inertia
            q_dot = 0.5 * _quat_mul(q, np.r_[0.0, w])
            q_ddot = 0.5 * (_quat_mul(q_dot, np.r_[0.0, w]) + _quat_mul(q, np.r_[0.0, w_dot]))
            X.append(np.r_[p, q, v, q_dot])
            Y.append(np.r_[a, q_ddot])
            for _ in range(sub):  # explicit Euler substeps; accuracy is not the point of this data
                a = g - drag * np.linalg.norm(v) * v
                w_dot = -np.cross(w, inertia * w) / inertia
                p, v, w = p + h * v, v + h * a, w + h * w_dot
                q = q + h * 0.5 * _quat_mul(q, np.r_[0.0, w])
                q /= np.linalg.norm(q)
    return np.array(X)[:n_samples], np.array(Y)[:n_samples]


def grid_benchmark(cfg: BenchDynamicsConfig) -> dict:
    """Time :func:`grid_search_cv` against sklearn's SVR over the same grid, grouped folds and outputs.

    The data are ``cfg.grid_samples`` flight-like samples, 100 per throw; the folds are the ones
    :func:`grid_search_cv` draws, so both score the same splits. One run each (a full grid takes minutes).
    """
    from sklearn.svm import SVR

    from torchcatch.kernels.grid import grid_search_cv

    X, Y = flight_like_data(cfg.grid_samples, cfg.seed + 1)
    X = (X - X.mean(0)) / X.std(0)
    groups = np.arange(len(X)) // 100
    grid = {"Cs": cfg.grid_Cs, "gammas": cfg.grid_gammas, "epsilons": cfg.grid_epsilons}
    t0 = time.perf_counter()
    res = grid_search_cv(X, Y, groups, n_folds=cfg.grid_folds, tol=cfg.tol, seed=cfg.seed, **grid)
    ours = time.perf_counter() - t0
    folds = res.folds.numpy()
    sk_mse = np.zeros((len(res.candidates), Y.shape[1]))
    t0 = time.perf_counter()
    for k, cand in enumerate(res.candidates):
        for f in range(cfg.grid_folds):
            tr, va = folds != f, folds == f
            for d in range(Y.shape[1]):
                ref = SVR(kernel="rbf", tol=cfg.tol, **cand).fit(X[tr], Y[tr, d])
                sk_mse[k, d] += ((ref.predict(X[va]) - Y[va, d]) ** 2).sum()
    theirs = time.perf_counter() - t0
    sk_mse /= len(X)
    rel = np.abs(res.val_mse.numpy() - sk_mse) / np.maximum(sk_mse, 1e-12)
    return {
        "grid_time_ratio": ours / theirs,
        "grid_s": ours,
        "grid_s_sklearn": theirs,
        "grid_s_per_gamma": res.seconds_per_gamma,
        "grid_iterations": res.iterations,
        "grid_samples": len(X),
        "grid_candidates": len(res.candidates),
        "grid_folds": cfg.grid_folds,
        "grid_best": res.best,
        "grid_best_sklearn": res.candidates[int(sk_mse.mean(1).argmin())],
        "grid_max_rel_mse_diff": float(rel.max()),
    }


def forecast_inputs(cfg: BenchDynamicsConfig) -> tuple[Any, Tensor]:
    """The shipped model and a state of its object's first recorded test throw (loaded before any fit, so
    a missing model or dataset stops the benchmark at once)."""
    from torchcatch.data.dataset import load_recordings
    from torchcatch.exceptions import DataError
    from torchcatch.flight import ObjectDynamics

    model = ObjectDynamics.load(cfg.forecast_model)
    try:
        rec = load_recordings(cfg.forecast_data, "test")[0]
    except DataError as err:
        raise DataError(
            f"{err}: python -m train.throws --config configs/data/<object>.yaml records it, "
            "--forecast_model '' skips the forecast part"
        ) from err
    return model, torch.as_tensor(np.concatenate([rec.true_xi[:1], rec.true_xi_dot[:1]], 1))


def forecast_benchmark(cfg: BenchDynamicsConfig, model: Any, z0: Tensor) -> dict:
    """Latency of one forecast of ``model`` from ``z0 (1, 14)``: numba (the online loop's path), TorchScript,
    generic.

    All three in the same run, on one thread. The first call compiles the numba kernel (or loads it from
    numba's cache): ``forecast_compile_s`` is how long it took.
    """
    from torchcatch.flight import forecast

    kw = {"horizon": cfg.forecast_horizon, "dt": cfg.forecast_dt}
    t0 = time.perf_counter()
    forecast(model, z0, backend="numba", **kw)
    compile_s = time.perf_counter() - t0
    fused = time_ms(
        lambda: forecast(model, z0, backend="numba", **kw), repeats=cfg.forecast_repeats, warmup=5
    )
    script = time_ms(
        lambda: forecast(model, z0, backend="torch", **kw), repeats=cfg.forecast_repeats, warmup=5
    )
    generic = time_ms(
        lambda: forecast(model, z0, fused=False, **kw), repeats=max(5, cfg.forecast_repeats // 5)
    )
    return {
        "forecast_ms_median": median(fused),
        "forecast_ms_p90": float(np.percentile(fused, 90)),
        "forecast_ms_median_torch": median(script),
        "forecast_ms_p90_torch": float(np.percentile(script, 90)),
        "forecast_speedup_vs_torch": median(script) / median(fused),
        "forecast_compile_s": compile_s,
        "forecast_ms_generic_median": median(generic),
        "forecast_model": cfg.forecast_model,
        "forecast_inputs": model.inputs,
        "forecast_support_vectors": int(model.regressor.support_vectors.shape[0]),
        "forecast_steps": int(np.ceil(cfg.forecast_horizon / cfg.forecast_dt - 1e-9)),
    }


def _pred_diff(model, refs, X: np.ndarray, Y: np.ndarray) -> float:
    """Largest |KernelSVR - sklearn| prediction on X over all outputs, relative to each output's std."""
    ours = model.predict(torch.as_tensor(X)).numpy()
    return max(float(np.abs(ours[:, k] - r.predict(X)).max() / Y[:, k].std()) for k, r in enumerate(refs))


def _sv_diff(model, refs) -> float:
    """Largest relative difference of the support-vector counts over the outputs (sklearn's as reference)."""
    sk = np.array([int(r.n_support_[0]) for r in refs])
    return float(np.max(np.abs(np.asarray(model.n_support_) - sk) / sk))


def fit_both(
    X: np.ndarray, Y: np.ndarray, hyper: dict, tol: float, repeats: int
) -> tuple[Any, list, list, list]:
    """KernelSVR (all outputs at once) and one sklearn SVR per output, each fitted ``repeats`` times at ``tol``,
    alternating: ``(model, refs, fit_s, fit_s_sklearn)`` with the last fits and every fit's seconds."""
    from sklearn.svm import SVR  # a reference for benchmarks only

    from torchcatch.kernels import KernelSVR

    fit_s, fit_sk, model, refs = [], [], None, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        model = KernelSVR(**hyper, tol=tol).fit(X, Y)
        fit_s.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        refs = [SVR(kernel="rbf", tol=tol, **hyper).fit(X, Y[:, k]) for k in range(Y.shape[1])]
        fit_sk.append(time.perf_counter() - t0)
    return model, refs, fit_s, fit_sk


def parity_benchmark(cfg: BenchDynamicsConfig, X: np.ndarray, Y: np.ndarray, hyper: dict) -> dict:
    """Both solvers at ``cfg.parity_tol``, each fitted ``cfg.repeats`` times: the ``*_parity`` metrics."""
    model, refs, fit_s, fit_sk = fit_both(X, Y, hyper, cfg.parity_tol, cfg.repeats)
    return {
        "parity_tol": cfg.parity_tol,
        "n_support_parity": model.n_support_.tolist(),
        "n_support_sklearn_parity": [int(r.n_support_[0]) for r in refs],
        "n_support_max_rel_diff_parity": _sv_diff(model, refs),
        "max_abs_pred_diff_over_std_parity": _pred_diff(model, refs, X[:1000], Y),
        "fit_time_ratio_parity": median(fit_s) / median(fit_sk),
        "fit_s_median_parity": median(fit_s),
        "fit_s_sklearn_median_parity": median(fit_sk),
    }


def run(cfg: BenchDynamicsConfig) -> dict:
    """Measure fit time, support vectors and prediction latency of KernelSVR and sklearn's SVR.

    Returns:
        The metrics written to ``metrics.json``: ``fit_time_ratio`` (KernelSVR / sklearn, medians),
        ``fit_s_median``, ``fit_s_sklearn_median``, ``n_support``, ``n_support_sklearn``,
        ``predict_single_ms_median``, ``predict_batch_ms_median`` (1000 states), ``predict_single_ms_sklearn``,
        ``max_abs_pred_diff_over_std``, ``n_support_max_rel_diff`` and the iteration counts, all at ``tol``;
        with ``parity_tol > 0`` the same comparison with both solvers at that tolerance (``*_parity``:
        counts, their largest relative difference, the prediction difference, the fit times and their
        ratio); with ``grid_samples > 0`` also
        ``grid_time_ratio`` (our grid search / sklearn's loop), both times, the best candidates of both and
        ``grid_max_rel_mse_diff`` (largest relative difference of a candidate's validation MSE); with a
        ``forecast_model``, ``forecast_ms_median`` (one 1-s forecast, the numba path), the TorchScript path's
        ``forecast_ms_median_torch`` (and their ratio ``forecast_speedup_vs_torch``), the first numba call's
        ``forecast_compile_s`` and the generic path's ``forecast_ms_generic_median``.
    """
    torch.set_num_threads(1)
    fc_inputs = forecast_inputs(cfg) if cfg.forecast_model else None
    X, Y = flight_like_data(cfg.n_samples, cfg.seed)
    X = (X - X.mean(0)) / X.std(0)
    hyper = {"C": cfg.C, "gamma": cfg.gamma, "epsilon": cfg.epsilon}

    model, refs, fit_s, fit_sk = fit_both(X, Y, hyper, cfg.tol, cfg.repeats)
    Xq = torch.as_tensor(X[:1000])
    diff = _pred_diff(model, refs, X[:1000], Y)
    x1 = Xq[:1].clone()
    with torch.no_grad():
        single = time_ms(lambda: model.predict(x1), repeats=200, warmup=20)
        batch = time_ms(lambda: model.predict(Xq), repeats=20, warmup=3)
    single_sk = time_ms(lambda: [r.predict(X[:1]) for r in refs], repeats=50, warmup=5)

    metrics = {
        "n_samples": cfg.n_samples,
        **hyper,
        "fit_time_ratio": median(fit_s) / median(fit_sk),
        "fit_s_median": median(fit_s),
        "fit_s_sklearn_median": median(fit_sk),
        "tol": cfg.tol,
        "n_support": model.n_support_.tolist(),
        "n_support_sklearn": [int(r.n_support_[0]) for r in refs],
        "n_support_max_rel_diff": _sv_diff(model, refs),
        "iterations": model.fit_info.iterations,
        "iterations_sklearn": [int(np.ravel(r.n_iter_)[0]) for r in refs],
        "max_abs_pred_diff_over_std": diff,
        "predict_single_ms_median": median(single),
        "predict_batch_ms_median": median(batch),
        "predict_single_ms_sklearn": median(single_sk),
    }
    if cfg.parity_tol > 0:
        metrics.update(parity_benchmark(cfg, X, Y, hyper))
    if fc_inputs is not None:
        metrics.update(forecast_benchmark(cfg, *fc_inputs))
    if cfg.grid_samples > 0:
        metrics.update(grid_benchmark(cfg))
    emit_metrics(cfg.out_dir, metrics)
    return metrics


def main(argv: list[str] | None = None) -> dict:
    cfg = parse_cli(BenchDynamicsConfig, argv, prog="python -m eval.bench_dynamics", description=__doc__)
    return run(cfg)


if __name__ == "__main__":
    main()
