"""Catch-planner latency and agreement: ``python -m eval.bench_planner --config configs/eval/bench_planner.yaml``.

Protocol (issue 7): one full search over ``n_slices`` forecast slices with a K-component grasp
mixture and an L-component reach mixture, timed on one thread; the same search in a plain
vectorized NumPy implementation (kept here as the reference: the explicit J = K x L product of
eq. 8-10, fixed-point ascent on all J components with the planner's palm-cone step ``cone_step``,
float64) timed in the same run. On ``n_problems`` random throws both are run and compared: they
agree when they pick the same slice and poses within ``agree_cm`` and ``agree_deg``.

The shipped config uses the trained models (``grasp_model`` / ``reach_model``: graspable or reachable
space files, or GaussianMixture files; the bottle's K = 4 and the IIWA's L = 48). With them set to null
the mixtures are built here, of the paper's sizes (``n_grasp`` ~ 15, ``n_reach`` ~ 22): the grasp mixture
from poses around a cylindrical handle (palm facing the handle axis), the reach mixture from arm-like
poses in a shell in front of the base, each component fitted to local samples (sample mean and
covariance), so the covariances have the near-singular orientation structure of real 9-D pose data.

``metrics.json``: ``planner_ms_median``, ``planner_ms_p99``, ``numpy_ms_median``, ``speedup``,
``agree_rate``, ``feasible_rate``, the CPU-time medians ``planner_cpu_ms_median`` and
``numpy_cpu_ms_median`` (less disturbed by other processes) and the settings.

``--baseline REV`` (a git revision) also times the planner module at that revision in the same run, problem by
problem with this tree's, alternating which goes first (``baseline_rounds`` x best of ``baseline_best_of``):
``baseline_ms_median``, ``planner_ms_median_interleaved``, ``ratio_vs_baseline`` (the median of the per-call
ratios; on this shared machine the load moves separate runs by 20-40%, the ratio by a few percent) and
``baseline_same_plan_rate`` (problems where both give the same plan).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import torch
from threadpoolctl import threadpool_limits

from eval.common import emit_metrics, median
from torchcatch.catching.planner import CatchPlanner, PlannerConfig, RawMixture
from torchcatch.config import dump, parse_cli
from torchcatch.exceptions import ConfigError
from torchcatch.io import write_text

_LOG_2PI = math.log(2.0 * math.pi)


@dataclasses.dataclass
class BenchPlannerConfig:
    """Options of the planner benchmark."""

    seed: int = 0
    planner: PlannerConfig = dataclasses.field(default_factory=PlannerConfig)
    grasp_model: Path | None = None  # a GaussianMixture file; None builds a handle mixture
    reach_model: Path | None = None  # a GaussianMixture file; None builds an arm-like mixture
    n_grasp: int = 15  # K of the built grasp mixture
    n_reach: int = 22  # L of the built reach mixture
    n_slices: int = 50
    n_problems: int = 200  # random throws for the agreement rate
    repeats: int = 300  # timed planner calls
    numpy_repeats: int = 10
    numpy_steps: int = 20  # ascent steps of the NumPy reference
    agree_cm: float = 1.0
    agree_deg: float = 5.0
    threads: int = 1
    out_dir: Path = Path("runs/bench_planner")
    # A git revision (e.g. HEAD, a commit): the planner module at it is timed against this tree's in the same run,
    # problem by problem, alternating which goes first; metrics then hold baseline_* and ratio_vs_baseline.
    baseline: str | None = None
    baseline_rounds: int = 3  # interleaved rounds over the problems, each call the best of baseline_best_of
    baseline_best_of: int = 3

    def __post_init__(self) -> None:
        for key in (
            "n_grasp",
            "n_reach",
            "n_slices",
            "n_problems",
            "repeats",
            "numpy_repeats",
            "numpy_steps",
            "threads",
            "baseline_rounds",
            "baseline_best_of",
        ):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"key '{key}': expected an int >= 1, got {value!r}")


# ---------------------------------------------------------------------- problems
def _rotvec_to_matrix(w: np.ndarray) -> np.ndarray:
    """Rodrigues, w (..., 3) -> (..., 3, 3)."""
    theta = np.linalg.norm(w, axis=-1, keepdims=True)[..., None]
    k = w / np.maximum(np.linalg.norm(w, axis=-1, keepdims=True), 1e-12)
    K = np.zeros(w.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -k[..., 2], k[..., 1], -k[..., 0]
    K = K - np.swapaxes(K, -1, -2)
    return np.eye(3) + np.sin(theta) * K + (1 - np.cos(theta)) * (K @ K)


def _pose9(p: np.ndarray, R: np.ndarray) -> np.ndarray:
    return np.concatenate([p, R[..., :, 0], R[..., :, 1]], axis=-1)


def _local_mixture(
    centers_p: np.ndarray,
    centers_R: np.ndarray,
    pos_std: float,
    rot_std: float,
    rng: np.random.Generator,
    n: int = 200,
) -> RawMixture:
    """A mixture whose component c is fitted to n poses perturbed around (centers_p[c], centers_R[c])."""
    C = centers_p.shape[0]
    p = centers_p[:, None] + pos_std * rng.standard_normal((C, n, 3))
    R = centers_R[:, None] @ _rotvec_to_matrix(rot_std * rng.standard_normal((C, n, 3)))
    X = _pose9(p, R)
    mean = X.mean(1)
    diff = X - mean[:, None]
    cov = np.einsum("cni,cnj->cij", diff, diff) / (n - 1) + 1e-6 * np.eye(9)
    w = rng.uniform(0.5, 1.5, C)
    return RawMixture(*(torch.as_tensor(a) for a in (w / w.sum(), mean, cov)))


def handle_mixture(K: int, rng: np.random.Generator) -> RawMixture:
    """Grasps of a cylindrical handle along the object's z axis (radius 4 cm, |z| <= 8 cm).

    The palm normal -R[:, 0] points at the handle axis and R[:, 1] runs along the handle.
    """
    a = rng.uniform(-0.75 * math.pi, 0.75 * math.pi, K)
    z = rng.uniform(-0.08, 0.08, K)
    radial = np.stack([np.cos(a), np.sin(a), np.zeros(K)], -1)
    along = np.tile([0.0, 0.0, 1.0], (K, 1))
    R = np.stack([radial, along, np.cross(radial, along)], -1)
    return _local_mixture(0.04 * radial + z[:, None] * along, R, 0.012, 0.15, rng)


def reach_mixture(L: int, rng: np.random.Generator) -> RawMixture:
    """Arm-like reachable poses: positions in a shell 0.35-0.8 m in front of the base, broad orientations."""
    az = rng.uniform(-1.2, 1.2, L)
    el = rng.uniform(-0.2, 0.9, L)
    r = rng.uniform(0.35, 0.8, L)
    p = np.stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), 0.3 + r * np.sin(el)], -1)
    # Palm (-R[:, 0]) roughly facing forward (+x, toward incoming throws), with wide spread.
    R0 = _rotvec_to_matrix(np.array([0.0, 0.0, math.pi]))  # R[:, 0] = -x
    R = R0 @ _rotvec_to_matrix(0.7 * rng.standard_normal((L, 3)))
    return _local_mixture(p, R, 0.12, 0.45, rng)


def log_threshold(mix: RawMixture, rng: np.random.Generator, n: int = 4000) -> float:
    """1% quantile of the mixture's log-density over its own samples (the paper's 99% rule)."""
    w, m, c = (x.numpy() for x in mix)
    comp = rng.choice(len(w), n, p=w)
    X = m[comp] + np.einsum("nij,nj->ni", np.linalg.cholesky(c[comp]), rng.standard_normal((n, 9)))
    return float(np.quantile(_mixture_log_prob(w, m, c, X), 0.01))


def throw(T: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Forecast of a ballistic throw toward the robot's workspace, spinning at a constant rate."""
    g = np.array([0.0, 0.0, -9.81])
    target = np.array([rng.uniform(0.3, 0.7), rng.uniform(-0.4, 0.4), rng.uniform(0.4, 0.9)])
    t_flight = rng.uniform(0.5, 0.8)
    start = np.array([rng.uniform(2.5, 3.5), rng.uniform(-0.8, 0.8), rng.uniform(1.0, 1.6)])
    v0 = (target - start - 0.5 * g * t_flight**2) / t_flight
    t = np.linspace(t_flight - 0.45, t_flight + 0.05, T)
    p = start + v0 * t[:, None] + 0.5 * g * t[:, None] ** 2
    v = v0 + g * t[:, None]
    R0 = _rotvec_to_matrix(rng.standard_normal(3) * 2.0)
    omega = rng.standard_normal(3) * 3.0
    R = R0 @ _rotvec_to_matrix(omega * t[:, None])
    hand = _pose9(np.array([0.4, 0.0, 0.5]), _rotvec_to_matrix(np.array([0.0, 0.0, math.pi])))
    return {"t": t, "p": p, "R": R, "v": v, "hand": hand}


# ---------------------------------------------------------------------- the NumPy reference
def _mixture_log_prob(w: np.ndarray, m: np.ndarray, c: np.ndarray, x: np.ndarray) -> np.ndarray:
    """log sum_k w_k N(x | m_k, c_k): w (..., K), m (..., K, D), c (..., K, D, D), x (..., D)."""
    chol = np.linalg.cholesky(c)
    diff = x[..., None, :] - m
    z = np.linalg.solve(chol, diff[..., None])[..., 0]
    log_det = 2 * np.log(np.diagonal(chol, axis1=-2, axis2=-1)).sum(-1)
    comp = np.log(w) - 0.5 * (m.shape[-1] * _LOG_2PI + log_det + (z**2).sum(-1))
    top = comp.max(-1, keepdims=True)
    return top[..., 0] + np.log(np.exp(comp - top).sum(-1))


def _skew(r: np.ndarray) -> np.ndarray:
    out = np.zeros(r.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2], out[..., 1, 2] = -r[..., 2], r[..., 1], -r[..., 0]
    return out - np.swapaxes(out, -1, -2)


def _gram_schmidt(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    e1 = x / np.linalg.norm(x, axis=-1, keepdims=True)
    u = y - (e1 * y).sum(-1, keepdims=True) * e1
    e2 = u / np.linalg.norm(u, axis=-1, keepdims=True)
    return np.stack([e1, e2, np.cross(e1, e2)], -1)


def _project_palm(R: np.ndarray, inc: np.ndarray, d: float, axis: str) -> np.ndarray:
    col, sign = "xyz".index(axis[1]), (-1.0 if axis[0] == "-" else 1.0)
    n = sign * R[..., :, col]
    c = np.clip((n * inc).sum(-1), -1, 1)
    phi = np.maximum(np.arccos(c) - math.acos(min(d + 1e-4, 1.0)), 0.0)
    a = np.cross(n, inc)
    an = np.linalg.norm(a, axis=-1, keepdims=True)
    a = np.where(an > 1e-6, a / np.maximum(an, 1e-12), R[..., :, (col + 1) % 3])
    phi = np.where(np.abs(inc).sum(-1) > 0, phi, 0.0)[..., None, None]
    cols = np.swapaxes(R, -1, -2)
    a_ = a[..., None, :]
    out = cols * np.cos(phi) + np.cross(np.broadcast_to(a_, cols.shape), cols) * np.sin(phi)
    out = out + a_ * (cols * a_).sum(-1, keepdims=True) * (1 - np.cos(phi))
    return np.swapaxes(out, -1, -2)


def numpy_plan(
    grasp: RawMixture,
    reach: RawMixture,
    cfg: PlannerConfig,
    thr: tuple[float, float],
    problem: dict,
    steps: int,
) -> dict[str, np.ndarray | float | int | bool]:
    """The plain vectorized search: explicit J = K x L product per slice, ascent on all J components."""
    wk, mk, ck = (x.numpy() for x in grasp)
    wl, ml, cl = (x.numpy() for x in reach)
    t, p, R, v, hand = problem["t"], problem["p"], problem["R"], problem["v"], problem["hand"]
    T, K, L = len(t), len(wk), len(wl)
    W = np.zeros((T, 9, 9))
    for i in range(3):
        W[:, 3 * i : 3 * i + 3, 3 * i : 3 * i + 3] = R
    P = np.concatenate([p, np.zeros((T, 6))], -1)
    mg = np.einsum("tij,kj->tki", W, mk) + P[:, None]  # eq. 5
    cg = W[:, None] @ ck[None] @ np.swapaxes(W, -1, -2)[:, None]  # eq. 6
    # eq. 8-10 via S = Sigma_k + Sigma_l, for all (t, k, l)
    S = cg[:, :, None] + cl[None, None]
    chol = np.linalg.cholesky(S)
    delta = mg[:, :, None] - ml[None, None]
    x = np.linalg.solve(S, delta[..., None])
    y = np.linalg.solve(S, np.broadcast_to(cl[None, None], S.shape))
    cov = cg[:, :, None] @ y
    cov = 0.5 * (cov + np.swapaxes(cov, -1, -2))
    mean = ml[None, None] + (cl[None, None] @ x)[..., 0]
    log_det = 2 * np.log(np.diagonal(chol, axis1=-2, axis2=-1)).sum(-1)
    log_w = (
        np.log(wk)[:, None]
        + np.log(wl)[None]
        - 0.5 * (9 * _LOG_2PI + log_det + (delta[..., None] * x).sum((-2, -1)))
    )
    log_w, mean, cov = log_w.reshape(T, K * L), mean.reshape(T, K * L, 9), cov.reshape(T, K * L, 9, 9)
    lam = np.linalg.inv(cov)
    lam = 0.5 * (lam + np.swapaxes(lam, -1, -2))
    _, lam_logdet = np.linalg.slogdet(lam)
    h = (lam @ mean[..., None])[..., 0]
    top = np.argsort(-log_w, axis=-1)[:, : cfg.keep_top]  # pruning: the keep_top heaviest ...
    top_w = np.take_along_axis(log_w, top, -1)
    kept = top_w >= top_w[:, :1] + math.log(cfg.prune_ratio)  # ... unless much lighter than the heaviest
    diff = np.take_along_axis(mean, top[..., None], 1) - hand
    if cfg.init_distance == "position":
        diff = diff[..., :3]
    dist = np.where(kept, (diff**2).sum(-1), np.inf)
    eta = mean[np.arange(T), top[np.arange(T), dist.argmin(-1)]]
    speed = np.linalg.norm(v, axis=-1, keepdims=True)
    inc = np.where(speed > 1e-9, -v / np.maximum(speed, 1e-9), 0.0)

    col, sign = "xyz".index(cfg.palm_axis[1]), (-1.0 if cfg.palm_axis[0] == "-" else 1.0)
    moving = np.abs(inc).sum(-1) > 0

    def project(e: np.ndarray) -> np.ndarray:
        Rm = _project_palm(_gram_schmidt(e[:, 3:6], e[:, 6:9]), inc, cfg.palm_d, cfg.palm_axis)
        return np.concatenate([e[:, :3], Rm[..., :, 0], Rm[..., :, 1]], -1)

    eta = project(eta)
    for _ in range(steps):
        d = eta[:, None] - mean
        q = np.einsum("tji,tjik,tjk->tj", d, lam, d)
        comp = log_w + 0.5 * lam_logdet - 0.5 * q
        r = np.exp(comp - comp.max(-1, keepdims=True))
        r /= r.sum(-1, keepdims=True)
        A = np.einsum("tj,tjik->tik", r, lam)
        b = np.einsum("tj,tji->ti", r, h)
        # maximize the quadratic in the tangent space: eta + J d, r_i -> r_i + omega x r_i
        J = np.zeros((T, 9, 6))
        J[:, :3, :3] = np.eye(3)
        for i, r in enumerate((eta[:, 3:6], eta[:, 6:9])):
            J[:, 3 + 3 * i : 6 + 3 * i, 3:] = -_skew(r)
        g = b - (A @ eta[..., None])[..., 0]
        JT = np.swapaxes(J, -1, -2)
        M = JT @ A @ J
        d = np.linalg.solve(M, JT @ g[..., None])
        if cfg.cone_step == "kkt":  # a step leaving the palm cone held to its linearization in M's metric
            n = sign * _gram_schmidt(eta[:, 3:6], eta[:, 6:9])[..., :, col]
            a = np.concatenate([np.zeros((T, 3)), np.cross(n, inc)], -1)[..., None]
            y = np.linalg.solve(M, a)
            s, den = (a * d).sum((-2, -1)), (a * y).sum((-2, -1))
            room = min(cfg.palm_d + 1e-4, 1.0) - (n * inc).sum(-1)
            hold = moving & (s < room) & (den > 0)
            d = d + np.where(hold, (room - s) / np.where(hold, den, 1.0), 0.0)[:, None, None] * y
        eta = project(eta + cfg.step_size * (J @ d)[..., 0])
    eta_obj = np.einsum("tji,tj->ti", W, eta - P)
    log_g = _mixture_log_prob(wk, mk, ck, eta_obj)
    log_r = _mixture_log_prob(wl, ml, cl, eta)
    n = sign * _gram_schmidt(eta[:, 3:6], eta[:, 6:9])[..., :, col]
    palm = np.where(moving, (n * inc).sum(-1), 1.0)
    feasible = (log_g >= thr[0]) & (log_r >= thr[1]) & (palm >= cfg.palm_d)
    joint = log_g + log_r
    if feasible.any() and cfg.selection == "earliest_feasible":
        index = int(np.nonzero(feasible)[0][0])
    elif feasible.any():
        index = int(np.where(feasible, joint, -np.inf).argmax())
    else:
        index = int(joint.argmax())
    return {
        "eta": eta[index],
        "index": index,
        "feasible": bool(feasible.any()),
        "slice_eta": eta,
        "joint": joint,
    }


# ---------------------------------------------------------------------- comparison and run
def pose_error(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Position error (m) and rotation angle (deg) between two 9-D poses."""
    Ra, Rb = _gram_schmidt(a[3:6], a[6:9]), _gram_schmidt(b[3:6], b[6:9])
    cos = np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1)
    return float(np.linalg.norm(a[:3] - b[:3])), float(np.degrees(np.arccos(cos)))


def _load_gmm(path: Path):
    """The mixture of a model file: a graspable or reachable space (their ``gmm``) or a plain GaussianMixture."""
    from torchcatch.catching.graspable import GraspableSpace
    from torchcatch.catching.reachable import ReachableSpace
    from torchcatch.exceptions import ModelFileError
    from torchcatch.mixtures import GaussianMixture

    errors = []
    for load in (lambda: GraspableSpace.load(path).gmm, lambda: ReachableSpace.load(path).gmm):
        try:
            return load()
        except ModelFileError as err:
            errors.append(str(err))
    try:
        return GaussianMixture.load(path)
    except ModelFileError as err:
        raise ModelFileError("; ".join(errors + [str(err)])) from err


def _load_or_build(path: Path | None, build, rng) -> tuple[RawMixture, float]:
    if path is None:
        mix = build(rng)
        return mix, log_threshold(mix, rng)
    gmm = _load_gmm(path)
    mix = RawMixture(
        gmm.weights.detach().double(), gmm.means.detach().double(), gmm.covariances.detach().double()
    )
    thr = float(gmm.log_threshold)
    return mix, (thr if math.isfinite(thr) else log_threshold(mix, rng))


# ---------------------------------------------------------------------- a baseline revision
def load_baseline_planner(rev: str, cache_dir: Path) -> tuple[object, str]:
    """The module ``torchcatch/catching/planner.py`` at git revision ``rev``, and the commit it resolves to.

    Its source is written under ``cache_dir`` (one file per commit, so the compiled search is cached with
    it) and imported there; its imports of the rest of ``torchcatch`` are this tree's.

    Raises:
        ConfigError: not a git checkout, or ``rev`` unknown, or no planner module at it.
    """
    import importlib.util
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[1]

    def git(*args: str) -> str:
        try:
            done = subprocess.run(["git", *args], cwd=root, capture_output=True, text=True, check=True)
        except (OSError, subprocess.CalledProcessError) as err:
            detail = getattr(err, "stderr", "") or str(err)
            raise ConfigError(f"key 'baseline': git {' '.join(args)} failed: {detail.strip()}") from err
        return done.stdout

    commit = git("rev-parse", "--verify", "--quiet", f"{rev}^{{commit}}").strip()
    source = git("show", f"{commit}:torchcatch/catching/planner.py")
    name = f"_bench_baseline_planner_{commit[:12]}"
    path = Path(cache_dir) / f"{name}.py"
    source = source.replace("from . import", "from torchcatch.catching import").replace(
        "from .", "from torchcatch.catching."
    )
    if not path.is_file() or path.read_text() != source:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_text(path, source)
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses and numba look the module up by name
    spec.loader.exec_module(module)
    return module, commit


def _baseline_metrics(cfg: BenchPlannerConfig, planner: CatchPlanner, grasp, reach, pcfg, tensors) -> dict:
    """Interleaved timing of this tree's planner against the one at ``cfg.baseline`` on the same problems."""
    import time

    module, commit = load_baseline_planner(cfg.baseline, Path(cfg.out_dir) / "baseline")
    fields = {f.name for f in dataclasses.fields(module.PlannerConfig)}
    mine = dataclasses.asdict(pcfg)
    dropped = sorted(k for k in mine if k not in fields)
    old = module.CatchPlanner(
        grasp, reach, module.PlannerConfig(**{k: v for k, v in mine.items() if k in fields})
    )

    def call(pl, pr: dict):
        return pl.plan(pr["t"], pr["p"], pr["R"], pr["v"], pr["hand"])

    for pr in tensors[:5]:  # compile and warm both
        call(old, pr)
        call(planner, pr)
    best: dict[str, list[float]] = {"new": [], "old": []}
    pair = (("new", planner), ("old", old))
    for r in range(cfg.baseline_rounds):
        for i, pr in enumerate(tensors):
            for name, pl in pair if (r + i) % 2 == 0 else pair[::-1]:
                b = math.inf
                for _ in range(cfg.baseline_best_of):
                    t0 = time.perf_counter()
                    call(pl, pr)
                    b = min(b, time.perf_counter() - t0)
                best[name].append(b * 1e3)
    new, base = np.array(best["new"]), np.array(best["old"])
    same = 0
    for pr in tensors:
        a, b = call(planner, pr), call(old, pr)
        ea, eb = a.slice_eta.double().numpy(), b.slice_eta.double().numpy()
        # The chosen pose and every slice both searched: a tighter bound skips more slices, whose
        # reported pose is then the hand's.
        both = (a.slice_kept.numpy() > 0) & (b.slice_kept.numpy() > 0)
        same += (
            a.index == b.index
            and a.feasible == b.feasible
            and bool(np.allclose(ea[a.index], eb[b.index], rtol=0, atol=1e-6))
            and bool(np.allclose(ea[both], eb[both], rtol=0, atol=1e-6))
        )  # fmt: skip
    return {
        "baseline": commit,
        "baseline_config_dropped": dropped,  # options of this tree the baseline does not have
        "baseline_ms_median": float(np.median(base)),
        "planner_ms_median_interleaved": float(np.median(new)),
        "ratio_vs_baseline": float(np.median(new / base)),  # median over problems and rounds of the ratio
        "baseline_same_plan_rate": same / len(tensors),  # the same choice and pose, every slice both searched
    }


def run(cfg: BenchPlannerConfig) -> dict:
    """Run the benchmark; returns the metrics (also written to ``cfg.out_dir/metrics.json``)."""
    torch.set_num_threads(cfg.threads)
    # NumPy's BLAS gets the same thread budget (its own threads contend badly on a shared machine).
    threadpool_limits(cfg.threads)
    rng = np.random.default_rng(cfg.seed)
    grasp, g_thr = _load_or_build(cfg.grasp_model, lambda r: handle_mixture(cfg.n_grasp, r), rng)
    reach, r_thr = _load_or_build(cfg.reach_model, lambda r: reach_mixture(cfg.n_reach, r), rng)
    pcfg = dataclasses.replace(cfg.planner, grasp_log_threshold=g_thr, reach_log_threshold=r_thr)
    if pcfg.palm_lean_deg != 0.0:
        raise ConfigError(
            f"key 'planner.palm_lean_deg': the NumPy reference has eq. 12 on the palm normal only, got "
            f"{pcfg.palm_lean_deg!r}; use 0"
        )
    planner = CatchPlanner(grasp, reach, pcfg)
    problems = [throw(cfg.n_slices, rng) for _ in range(cfg.n_problems)]

    def call(pr: dict):
        return planner.plan(pr["t"], pr["p"], pr["R"], pr["v"], pr["hand"])

    tensors = [{k: torch.as_tensor(v, dtype=planner.dtype) for k, v in pr.items()} for pr in problems]
    for pr in tensors[:5]:
        call(pr)
    import time

    # Wall time (the metric) and this process's CPU time (less disturbed on a shared machine).
    times, cpu_times = [], []
    for i in range(cfg.repeats):
        pr = tensors[i % len(tensors)]
        t0, c0 = time.perf_counter(), time.process_time()
        call(pr)
        times.append((time.perf_counter() - t0) * 1e3)
        cpu_times.append((time.process_time() - c0) * 1e3)
    np_times, np_cpu_times = [], []
    for i in range(cfg.numpy_repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        numpy_plan(grasp, reach, pcfg, (g_thr, r_thr), problems[i % len(problems)], cfg.numpy_steps)
        np_times.append((time.perf_counter() - t0) * 1e3)
        np_cpu_times.append((time.process_time() - c0) * 1e3)

    agree, worst_cm, worst_deg, searched, is_feasible = 0, 0.0, 0.0, [], []
    for pr, prt in zip(problems, tensors, strict=True):
        ref = numpy_plan(grasp, reach, pcfg, (g_thr, r_thr), pr, cfg.numpy_steps)
        got = call(prt)
        cm, deg = pose_error(got.eta.double().numpy(), ref["eta"])
        same = got.index == ref["index"] and got.feasible == ref["feasible"]
        ok = same and cm * 100 <= cfg.agree_cm and deg <= cfg.agree_deg
        agree += ok
        is_feasible.append(bool(ref["feasible"]))
        searched.append(int((got.slice_kept > 0).sum()))  # the slices the search did not skip by its bounds
        if same:
            worst_cm, worst_deg = max(worst_cm, cm * 100), max(worst_deg, deg)
    planner_med = median(times)
    # With no feasible slice, only slices that cannot beat the best joint found are skipped: those
    # problems search most slices and make the tail of the latency.
    by_class = {True: [], False: []}
    for i, ms in enumerate(times):
        by_class[is_feasible[i % len(problems)]].append(ms)
    numpy_med = median(np_times)
    metrics = {
        "planner_ms_median": planner_med,
        "planner_ms_p99": float(np.percentile(times, 99)),
        "numpy_ms_median": numpy_med,
        "speedup": numpy_med / planner_med,
        "planner_cpu_ms_median": median(cpu_times),
        "numpy_cpu_ms_median": median(np_cpu_times),
        "agree_rate": agree / len(problems),
        "feasible_rate": sum(is_feasible) / len(problems),
        "planner_ms_median_feasible": median(by_class[True]) if by_class[True] else None,
        "planner_ms_median_infeasible": median(by_class[False]) if by_class[False] else None,
        "worst_agreeing_cm": worst_cm,
        "worst_agreeing_deg": worst_deg,
        "searched_slices_mean": float(np.mean(searched)),
        "n_slices": cfg.n_slices,
        "K": len(grasp.weights),
        "L": len(reach.weights),
        "steps": pcfg.steps,
        "numpy_steps": cfg.numpy_steps,
        "candidates": pcfg.candidates,
        "dtype": pcfg.dtype,
        "backend": planner.backend,
        "ascent": pcfg.ascent,
        "threads": cfg.threads,
    }
    if cfg.baseline is not None:
        metrics.update(_baseline_metrics(cfg, planner, grasp, reach, pcfg, tensors))
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "config.yaml", dump(cfg))
    emit_metrics(out, metrics)
    return metrics


def main(argv: list[str] | None = None) -> None:
    run(parse_cli(BenchPlannerConfig, argv))


if __name__ == "__main__":
    main()
