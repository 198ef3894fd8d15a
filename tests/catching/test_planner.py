"""Tests of the catch planner (issue 7): eq. 5-12, against references, invariants and the NumPy search."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from scipy.stats import multivariate_normal
from threadpoolctl import threadpool_limits

from eval.bench_planner import handle_mixture, log_threshold, numpy_plan, pose_error, reach_mixture, throw
from torchcatch.catching import (
    CatchPlanner,
    PlannerConfig,
    RawMixture,
    joint_gradient,
    joint_log_prob,
    product_mixture,
    project_palm,
    transform_pose_mixture,
)
from torchcatch.catching.planner import (
    _PALM_MARGIN,
    _frame_map,
    _incoming,
    _jacobian_map,
    _palm_spec,
    _retract,
)
from torchcatch.exceptions import ConfigError, DataError, ShapeError
from torchcatch.geometry import axis_angle_to_matrix, gram_schmidt
from torchcatch.mixtures import GaussianMixture, MixtureParams


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread():
    # NumPy's BLAS threads contend badly on the shared 2-core machines (40x slower batched linalg).
    with threadpool_limits(1):
        yield


def _problem(seed: int, K: int = 4, L: int = 5, T: int = 12):
    rng = np.random.default_rng(seed)
    grasp, reach = handle_mixture(K, rng), reach_mixture(L, rng)
    thr = (log_threshold(grasp, rng, 1000), log_threshold(reach, rng, 1000))
    return grasp, reach, thr, throw(T, rng)


def _planner(grasp, reach, thr, **kw) -> CatchPlanner:
    cfg = PlannerConfig(grasp_log_threshold=thr[0], reach_log_threshold=thr[1], threshold_samples=500, **kw)
    return CatchPlanner(grasp, reach, cfg)


def _plan(planner: CatchPlanner, pr: dict):
    return planner.plan(pr["t"], pr["p"], pr["R"], pr["v"], pr["hand"])


def _omega(R: np.ndarray) -> np.ndarray:
    W = np.zeros((9, 9))
    for i in range(3):
        W[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] = R
    return W


# ---------------------------------------------------------------------- eq. 5-11 building blocks
def test_transform_and_product_agree_with_mixtures_module() -> None:
    grasp, reach, _, pr = _problem(0, K=3, L=4, T=3)
    R, p = torch.as_tensor(pr["R"]), torch.as_tensor(pr["p"])
    moved = transform_pose_mixture(grasp, R, p)
    ref = MixtureParams.from_covariances(*grasp).transformed(R, p)
    torch.testing.assert_close(moved.means, ref.means)
    torch.testing.assert_close(moved.covariances, ref.covariances)
    prod, log_z = product_mixture(moved, reach)
    ref_prod = ref.product(MixtureParams.from_covariances(*reach))
    torch.testing.assert_close(prod.weights, ref_prod.mixture.weights)
    torch.testing.assert_close(prod.means, ref_prod.mixture.means)
    torch.testing.assert_close(prod.covariances, ref_prod.mixture.covariances, rtol=1e-6, atol=1e-10)
    torch.testing.assert_close(log_z, ref_prod.log_normalizer)


def test_product_density_is_the_product_of_densities(rng: np.random.Generator) -> None:
    grasp, reach, _, pr = _problem(1, K=3, L=4, T=2)
    moved = transform_pose_mixture(grasp, torch.as_tensor(pr["R"]), torch.as_tensor(pr["p"]))
    prod, log_z = product_mixture(moved, reach)
    x = prod.means[:, :5] + 0.01 * torch.as_tensor(rng.standard_normal((2, 5, 9)))
    lhs = joint_log_prob(moved, x.transpose(0, 1)) + joint_log_prob(reach, x.transpose(0, 1))
    rhs = log_z + joint_log_prob(prod, x.transpose(0, 1))
    torch.testing.assert_close(lhs, rhs, rtol=1e-9, atol=1e-8)


def test_eq11_gradient_matches_finite_differences_and_autograd(rng: np.random.Generator) -> None:
    grasp, reach, _, pr = _problem(2, K=2, L=3, T=1)
    moved = transform_pose_mixture(grasp, torch.as_tensor(pr["R"]), torch.as_tensor(pr["p"]))
    prod, _ = product_mixture(moved, reach)
    prod = RawMixture(prod.weights[0], prod.means[0], prod.covariances[0])
    eta = prod.means[0] + 0.002 * torch.as_tensor(rng.standard_normal(9))
    grad = joint_gradient(prod, eta)
    dens = lambda e: joint_log_prob(prod, e).exp()  # noqa: E731
    h = 1e-7
    fd = torch.stack(
        [(dens(eta + h * e) - dens(eta - h * e)) / (2 * h) for e in torch.eye(9, dtype=eta.dtype)]
    )
    x = eta.clone().requires_grad_(True)
    (auto,) = torch.autograd.grad(dens(x), x)
    # not at a stationary point (a 1 cm step changes the density by > 1%), so the comparison means something
    assert 0.01 * float(grad.abs().max()) > 0.01 * float(dens(eta))
    torch.testing.assert_close(grad, auto, rtol=1e-7, atol=1e-9)
    torch.testing.assert_close(grad, fd, rtol=1e-4, atol=1e-6 * float(grad.abs().max()))


def test_planner_accepts_gaussian_mixture_and_reads_its_threshold() -> None:
    grasp, reach, thr, pr = _problem(3, K=3, L=4, T=6)
    g = GaussianMixture.from_parameters(*grasp)
    r = GaussianMixture.from_parameters(*reach)
    g.log_threshold.fill_(thr[0])
    r.log_threshold.fill_(thr[1])
    a = _plan(CatchPlanner(g, r, PlannerConfig(dtype="float64", threshold_samples=500)), pr)
    b = _plan(_planner(grasp, reach, thr, dtype="float64"), pr)
    assert a.index == b.index and a.feasible == b.feasible
    torch.testing.assert_close(a.eta, b.eta)
    with pytest.raises(ConfigError, match="no reach likelihood threshold"):
        CatchPlanner(g, GaussianMixture.from_parameters(*reach), PlannerConfig(threshold_samples=500))


# ---------------------------------------------------------------------- the search
@pytest.mark.parametrize("cone_step", ["project", "kkt"])
@pytest.mark.parametrize("backend", ["torch", "numba"])
def test_factored_ascent_equals_explicit_product_reference(backend: str, cone_step: str) -> None:
    # With every product component short-listed the start is the same as the NumPy search's, so the
    # factored fixed point (K + L Gaussians) must retrace the explicit J = K x L one step by step
    # (mean-shift steps, every slice searched), on the palm cone too (+y: most slices end on it).
    for seed in range(3):
        grasp, reach, thr, pr = _problem(10 + seed, K=3, L=4, T=10)
        cfg = PlannerConfig(
            palm_axis="+y" if cone_step == "kkt" else "-x",
            cone_step=cone_step,
            grasp_log_threshold=thr[0],
            reach_log_threshold=thr[1],
            candidates=12,
            keep_top=12,
            dtype="float64",
            steps=8,
            backend=backend,
            ascent="mean_shift",
            prune_slices=False,
        )
        got = _plan(CatchPlanner(grasp, reach, dataclasses.replace(cfg, threshold_samples=500)), pr)
        ref = numpy_plan(grasp, reach, cfg, thr, pr, steps=8)
        np.testing.assert_allclose(got.slice_eta.numpy(), ref["slice_eta"], atol=1e-6)
        assert got.index == ref["index"] and got.feasible == ref["feasible"]


def test_optimum_matches_dense_search(rng: np.random.Generator) -> None:
    grasp, reach, thr, pr = _problem(4, K=2, L=2, T=12)
    pr = {k: (v if k == "hand" else v[-3:-2]) for k, v in pr.items()}  # one slice near the robot
    pr["v"] = np.zeros((1, 3))  # no velocity: the palm constraint is void
    R, p = torch.as_tensor(pr["R"]), torch.as_tensor(pr["p"])
    moved = transform_pose_mixture(grasp, R, p)
    prod, _ = product_mixture(moved, reach)
    prod = RawMixture(prod.weights[0], prod.means[0], prod.covariances[0])
    # Dense search: 50k valid poses drawn around the product components, then a local dense refinement.
    n = 50_000
    comp = torch.multinomial(prod.weights, n, replacement=True)
    L = torch.linalg.cholesky(prod.covariances[comp])
    x = prod.means[comp] + (L @ torch.as_tensor(rng.standard_normal((n, 9, 1)))).squeeze(-1)
    x = torch.cat([x[:, :3], gram_schmidt(x[:, 3:6], x[:, 6:9])[..., :2].mT.reshape(n, 6)], dim=-1)
    ll = joint_log_prob(RawMixture(moved.weights[0], moved.means[0], moved.covariances[0]), x)
    ll = ll + joint_log_prob(reach, x)
    best = x[ll.argmax()]
    hand = best.clone()
    planner = _planner(grasp, reach, thr, dtype="float64", steps=6)
    got = planner.plan(pr["t"], pr["p"], pr["R"], pr["v"], hand)
    assert got.log_likelihood >= float(ll.max()) - 1e-6
    cm, deg = pose_error(got.eta.numpy(), best.numpy())
    assert cm * 100 < 1.0 and deg < 5.0
    # ... and no pose in a small neighbourhood of the result is better.
    m = 5_000
    dR = axis_angle_to_matrix(torch.as_tensor(rng.normal(0, 0.03, (m, 3))))
    Rg = gram_schmidt(got.eta[3:6], got.eta[6:9])
    Rn = Rg @ dR
    pn = got.eta[:3] + torch.as_tensor(rng.normal(0, 0.003, (m, 3)))
    xn = torch.cat([pn, Rn[..., :, 0], Rn[..., :, 1]], dim=-1)
    lln = joint_log_prob(RawMixture(moved.weights[0], moved.means[0], moved.covariances[0]), xn)
    lln = lln + joint_log_prob(reach, xn)
    assert float(lln.max()) <= got.log_likelihood + 1e-4


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rigid_motion_of_object_and_robot_moves_the_plan(seed: int) -> None:
    grasp, reach, thr, pr = _problem(20 + seed, T=15)
    rng = np.random.default_rng(seed)
    Rg = axis_angle_to_matrix(torch.as_tensor(rng.normal(size=3))).numpy()
    tg = rng.normal(size=3)
    W = _omega(Rg)
    moved_reach = transform_pose_mixture(reach, torch.as_tensor(Rg)[None], torch.as_tensor(tg)[None])
    moved_reach = RawMixture(moved_reach.weights[0], moved_reach.means[0], moved_reach.covariances[0])
    P = np.concatenate([tg, np.zeros(6)])
    moved_pr = {
        "t": pr["t"],
        "p": pr["p"] @ Rg.T + tg,
        "R": Rg @ pr["R"],
        "v": pr["v"] @ Rg.T,
        "hand": W @ pr["hand"] + P,
    }
    a = _plan(_planner(grasp, reach, thr, dtype="float64"), pr)
    b = _plan(_planner(grasp, moved_reach, thr, dtype="float64"), moved_pr)
    assert a.index == b.index and a.feasible == b.feasible
    np.testing.assert_allclose(b.slice_eta.numpy(), a.slice_eta.numpy() @ W.T + P, atol=1e-6)
    np.testing.assert_allclose(b.slice_log_likelihood.numpy(), a.slice_log_likelihood.numpy(), atol=1e-6)


@pytest.mark.parametrize("axis", ["-x", "+y", "-z"])
def test_palm_constraint_holds_in_every_slice(axis: str) -> None:
    grasp, reach, thr, _ = _problem(5, T=20)
    rng = np.random.default_rng(7)
    planner = _planner(grasp, reach, thr, palm_axis=axis)
    col, sign = "xyz".index(axis[1]), (-1.0 if axis[0] == "-" else 1.0)
    n_feasible = 0
    for _ in range(4):
        pr = throw(20, rng)
        res = _plan(planner, pr)
        R = gram_schmidt(res.slice_eta[:, 3:6].double(), res.slice_eta[:, 6:9].double()).numpy()
        inc = -pr["v"] / np.linalg.norm(pr["v"], axis=-1, keepdims=True)
        cos = (sign * R[:, :, col] * inc).sum(-1)
        assert (cos >= planner.cfg.palm_d - 1e-5).all()  # every slice is projected, feasible or not
        np.testing.assert_allclose(res.slice_palm_cos.numpy(), cos, atol=1e-5)
        n_feasible += int(res.slice_feasible.sum())
        if res.feasible:
            assert float(res.slice_palm_cos[res.index]) >= planner.cfg.palm_d
    if axis == "-x":  # the handle grasps are made with the -x palm; other axes only test the projection
        assert n_feasible > 0


def test_project_palm_is_the_smallest_rotation() -> None:
    g = torch.Generator().manual_seed(0)
    R = axis_angle_to_matrix(torch.randn(500, 3, generator=g, dtype=torch.float64))
    u = torch.nn.functional.normalize(torch.randn(500, 3, generator=g, dtype=torch.float64), dim=-1)
    out = project_palm(R, u, 0.5, "-x")
    n_in, n_out = -R[..., :, 0], -out[..., :, 0]
    cos_in, cos_out = (n_in * u).sum(-1), (n_out * u).sum(-1)
    torch.testing.assert_close(out.mT @ out, torch.eye(3, dtype=R.dtype).expand_as(R), atol=1e-12, rtol=0)
    assert (torch.linalg.det(out) > 0).all() and (cos_out >= 0.5).all()
    untouched = cos_in >= 0.5 + 1e-4
    torch.testing.assert_close(out[untouched], R[untouched])
    moved = ~untouched
    angle = torch.acos(((R.mT @ out).diagonal(dim1=-2, dim2=-1).sum(-1).clamp(-1, 3) - 1) / 2)
    need = torch.acos(cos_in.clamp(-1, 1)) - math.acos(0.5 + 1e-4)
    torch.testing.assert_close(angle[moved], need[moved], atol=1e-6, rtol=0)


def test_nothing_feasible_gives_infeasible_result_without_nan() -> None:
    grasp, reach, thr, pr = _problem(6)
    res = _plan(_planner(grasp, reach, (thr[0] + 1e3, thr[1])), pr)
    assert not res.feasible and not res.slice_feasible.any()
    assert torch.isfinite(res.eta).all() and math.isfinite(res.log_likelihood)
    assert res.index == int(res.slice_log_likelihood.argmax())
    far = dict(pr, p=pr["p"] + np.array([100.0, 0.0, 0.0]))  # the object never comes near the robot
    res = _plan(_planner(grasp, reach, thr), far)
    assert not res.feasible
    for x in (res.slice_eta, res.slice_log_likelihood, res.slice_palm_cos):
        assert torch.isfinite(x).all()


@pytest.mark.parametrize("backend", ["torch", "numba"])
def test_batched_slices_equal_per_slice_loop(backend: str) -> None:
    grasp, reach, thr, pr = _problem(7, T=8)
    planner = _planner(grasp, reach, thr, dtype="float64", backend=backend)
    res = _plan(planner, pr)
    searched = res.slice_kept > 0  # numba skips slices that provably cannot be chosen (kept = 0)
    assert searched.sum() >= 2
    for t in range(8):
        one = {k: (v[t : t + 1] if k != "hand" else v) for k, v in pr.items()}
        r1 = _plan(planner, one)
        assert r1.slice_kept[0] > 0  # a lone slice is always searched
        if searched[t]:
            torch.testing.assert_close(r1.slice_eta[0], res.slice_eta[t], atol=1e-9, rtol=0)
            torch.testing.assert_close(r1.slice_log_likelihood[0], res.slice_log_likelihood[t])
        else:
            assert not res.slice_feasible[t] and r1.slice_log_likelihood[0] <= res.log_likelihood


def test_numba_search_equals_torch_search() -> None:
    # Two implementations of the same search (mean-shift steps, no slice skipped): the same poses.
    for seed, axis, init in ((40, "-x", "pose9"), (41, "+y", "position"), (42, "-z", "pose9")):
        grasp, reach, thr, pr = _problem(seed, K=5, L=7, T=20)
        # torch forms all 35 pairs; numba short-lists 6 by their weight bounds and must still find
        # the exact keep_top heaviest (the rest of the pairs are scanned against the bounds)
        kw = {"dtype": "float64", "palm_axis": axis, "init_distance": init, "ascent": "mean_shift"}
        a = _plan(_planner(grasp, reach, thr, backend="numba", prune_slices=False, candidates=6, **kw), pr)
        b = _plan(_planner(grasp, reach, thr, backend="torch", candidates=35, **kw), pr)
        assert a.index == b.index and a.feasible == b.feasible
        torch.testing.assert_close(a.slice_start, b.slice_start, atol=1e-12, rtol=0)
        torch.testing.assert_close(a.slice_eta, b.slice_eta, atol=1e-7, rtol=0)
        torch.testing.assert_close(a.slice_log_likelihood, b.slice_log_likelihood, atol=1e-6, rtol=0)
        assert (a.slice_kept == b.slice_kept).all() and (a.slice_feasible == b.slice_feasible).all()


def _cone_residuals(grasp, reach, pr, etas, lean_deg: float = 0.0):
    """For the poses ``etas (T, 9)`` of the slices of ``pr`` whose palm (+x, leaned) is on the cone: the
    tangent gradient of the joint log-density (eq. 11) off the cone's normal (its position part, and its
    rotation part orthogonal to d(n.u)/d omega), and the multiplier along that normal."""
    lean = math.radians(lean_deg)
    off, mult = [], []
    for t in range(len(pr["t"])):
        e = etas[t].double()
        R = gram_schmidt(e[3:6].unsqueeze(0), e[6:9].unsqueeze(0))[0].numpy()
        n = math.cos(lean) * R[:, 0] + math.sin(lean) * R[:, 2]
        inc = -np.asarray(pr["v"][t]) / np.linalg.norm(pr["v"][t])
        if abs(float(n @ inc) - (0.5 + _PALM_MARGIN)) > 1e-7:
            continue  # inside the cone: an unconstrained maximum
        with torch.no_grad():  # (the models' tensors are parameters)
            moved = transform_pose_mixture(grasp, pr["R"][t : t + 1], pr["p"][t : t + 1])
            joint, _ = product_mixture(moved, reach)
            g = joint_gradient(joint, e.unsqueeze(0))[0].numpy()
            g = g / float(torch.exp(joint_log_prob(joint, e.unsqueeze(0)))[0])  # of the log-density
        rot = np.cross(R[:, 0], g[3:6]) + np.cross(R[:, 1], g[6:9])  # d/d omega, r_i -> r_i + omega x r_i
        a = np.cross(n, inc)
        a = a / np.linalg.norm(a)
        off.append(max(np.abs(g[:3]).max(), np.abs(rot - (rot @ a) * a).max()))
        mult.append(float(rot @ a))
    return np.array(off), np.array(mult)


@pytest.mark.parametrize("lean_deg", [0.0, 30.0])
def test_kkt_cone_step_ends_at_the_density_maximum_on_the_cone(lean_deg: float) -> None:
    # cone_step kkt (the shipped bottle and IIWA models): where the palm cone is active, the ascent stops
    # where the gradient of the joint log-density is normal to the cone and points out of it (a KKT point).
    # The compiled and torch searches agree, Newton steps off the cone reach the same points, and the
    # projected ascent stops elsewhere, lower.
    from torchcatch.catching.graspable import GraspableSpace
    from torchcatch.catching.reachable import ReachableSpace

    reach = ReachableSpace.load("models/reach/iiwa.safetensors").gmm
    grasp = GraspableSpace.load("models/grasp/bottle.safetensors").gmm
    hand = torch.tensor([-0.55, 0.0, 0.79, -1.0, 0.0, 0.0, 0.0, 1.0, 0.0], dtype=torch.float64)
    kw = {"palm_axis": "+x", "palm_lean_deg": lean_deg, "dtype": "float64", "tol": 0.0, "prune_slices": False}

    def plan(pr, steps=300, **more):
        cfg = PlannerConfig(
            **{**kw, "candidates": 8, "ascent": "mean_shift", "cone_step": "kkt", **more, "steps": steps}
        )
        return CatchPlanner(grasp, reach, cfg).plan(pr["t"], pr["p"], pr["R"], pr["v"], hand)

    n_kkt = 0
    for t, p, R, v in _throws_at_the_iiwa(2, 0):
        pr = {"t": t, "p": p, "R": R, "v": v, "hand": hand}
        a = plan(pr)
        b = plan(pr, backend="torch", candidates=96)  # torch forms all 2 x 48 pairs
        c = plan(pr, ascent="newton")
        proj = plan(pr, cone_step="project")
        torch.testing.assert_close(a.slice_eta, b.slice_eta, atol=1e-9, rtol=0)
        assert a.index == b.index and a.feasible == b.feasible
        # some slices' mean-shift iteration ends in a 2-cycle (both ways): compare where it has converged
        done = (a.slice_eta - plan(pr, steps=301).slice_eta).abs().amax(-1) < 1e-9
        done &= (proj.slice_eta - plan(pr, steps=301, cone_step="project").slice_eta).abs().amax(-1) < 1e-9
        torch.testing.assert_close(a.slice_eta[done], c.slice_eta[done], atol=1e-7, rtol=0)
        keep = {k: (x[done] if k != "hand" else x) for k, x in pr.items()}
        off, mult = _cone_residuals(grasp, reach, keep, a.slice_eta[done], lean_deg)
        assert (off < 1e-6 * np.abs(mult)).all() and (mult < 0).all()  # the gradient pushes out of the cone
        n_kkt += len(off)
        off_p, _ = _cone_residuals(grasp, reach, keep, proj.slice_eta[done], lean_deg)
        assert np.median(off_p) > 0.1  # the projected ascent's fixed point is no KKT point
        gain = (a.slice_log_likelihood - proj.slice_log_likelihood)[done]
        assert float(gain.min()) > -1e-6 and float(gain.max()) > 0.01
    assert n_kkt >= 6


def test_cone_step_is_checked() -> None:
    with pytest.raises(ConfigError, match="cone_step"):
        PlannerConfig(cone_step="project_back")


@pytest.mark.parametrize("lean_deg", [30.0, -20.0])
def test_a_leaned_palm_cone_holds_in_every_slice_and_both_searches_agree(lean_deg: float) -> None:
    # eq. 12 on the palm normal turned toward +z: every slice's pose meets it, the reported cosine is the
    # leaned axis's, and the compiled search (its retraction and rules) equals the torch one.
    grasp, reach, thr, pr = _problem(43, K=5, L=7, T=20)
    kw = {"dtype": "float64", "palm_axis": "-x", "ascent": "mean_shift", "palm_lean_deg": lean_deg}
    a = _plan(_planner(grasp, reach, thr, backend="numba", prune_slices=False, candidates=6, **kw), pr)
    b = _plan(_planner(grasp, reach, thr, backend="torch", candidates=35, **kw), pr)
    plain = _plan(
        _planner(
            grasp,
            reach,
            thr,
            backend="numba",
            prune_slices=False,
            candidates=6,
            **dict(kw, palm_lean_deg=0.0),
        ),
        pr,
    )
    R = gram_schmidt(a.slice_eta[:, 3:6], a.slice_eta[:, 6:9]).numpy()
    lean = math.radians(lean_deg)
    axis = -(math.cos(lean) * R[:, :, 0] + math.sin(lean) * R[:, :, 2])
    inc = -pr["v"] / np.linalg.norm(pr["v"], axis=-1, keepdims=True)
    cos = (axis * inc).sum(-1)
    assert (cos >= 0.5 - 1e-6).all()
    np.testing.assert_allclose(a.slice_palm_cos.numpy(), cos, atol=1e-9)
    assert not torch.allclose(a.slice_eta, plain.slice_eta, atol=1e-3)  # the lean moves the poses
    assert a.index == b.index and a.feasible == b.feasible
    torch.testing.assert_close(a.slice_eta, b.slice_eta, atol=1e-7, rtol=0)
    torch.testing.assert_close(a.slice_palm_cos, b.slice_palm_cos, atol=1e-7, rtol=0)
    assert (a.slice_feasible == b.slice_feasible).all()
    planner = _planner(grasp, reach, thr, backend="numba", **kw)
    for t in range(0, 20, 5):  # the one-pose rules agree with the search's
        fig = planner.pose_figures(a.slice_eta[t], pr["p"][t], pr["R"][t], pr["v"][t])
        assert fig.palm_cos == pytest.approx(float(a.slice_palm_cos[t]), abs=1e-9)


def test_a_leaned_retraction_equals_project_palm_with_the_lean() -> None:
    from torchcatch.catching.planner import _nb_retract

    g = torch.Generator().manual_seed(2)
    T = 300
    eta = torch.randn(T, 10, generator=g, dtype=torch.float64)
    eta[:, 9] = 1.0
    u = _incoming(torch.randn(T, 3, generator=g, dtype=torch.float64))
    d, lean = 0.5, math.radians(25.0)
    cos_t = d + _PALM_MARGIN
    lc, ls = math.cos(lean), math.sin(lean)
    got = _retract(eta, u, torch.full((T, 1), cos_t), 0, 1.0, cos_t, math.sqrt(1 - cos_t**2), (lc, ls))
    R = project_palm(gram_schmidt(eta[:, 3:6], eta[:, 6:9]), u, d, "+x", lean_deg=25.0)
    torch.testing.assert_close(got[:, 3:6], R[..., :, 0], atol=1e-10, rtol=0)
    torch.testing.assert_close(got[:, 6:9], R[..., :, 1], atol=1e-10, rtol=0)
    axis = lc * R[..., :, 0] + ls * R[..., :, 2]
    assert ((axis * u).sum(-1) >= d).all()
    for i in range(0, T, 10):  # the compiled retraction is the same map
        e = eta[i, :9].numpy().copy()
        _nb_retract(e, u[i].numpy(), True, 0, 1.0, cos_t, math.sqrt(1 - cos_t**2), lc, ls)
        np.testing.assert_allclose(e[3:], got[i, 3:9].numpy(), atol=1e-10)


def test_palm_lean_is_checked() -> None:
    with pytest.raises(ConfigError, match=r"key 'palm_lean_deg': expected an angle in \(-90, 90\) degrees"):
        PlannerConfig(palm_lean_deg=95.0)
    with pytest.raises(
        ConfigError, match="key 'palm_lean_deg': .*needs palm_axis '\\+x' or '-x', got '\\+y'"
    ):
        PlannerConfig(palm_axis="+y", palm_lean_deg=10.0)
    with pytest.raises(ConfigError, match="lean_deg leans the palm normal toward \\+z, so it needs axis"):
        project_palm(
            torch.eye(3, dtype=torch.float64)[None], torch.tensor([[1.0, 0.0, 0.0]]), 0.5, "+y", 10.0
        )


def test_compiled_tangent_system_equals_the_dense_products() -> None:
    # The ascent step's H = J^T (Omega Ag Omega^T + Ar) J by cross products equals the dense 9 x 6 products.
    from torchcatch.catching.planner import _nb_rotate_add, _nb_tangent_sandwich

    rng = np.random.default_rng(7)
    for _ in range(5):
        Rt = axis_angle_to_matrix(torch.as_tensor(rng.normal(size=3))).numpy()
        F = axis_angle_to_matrix(torch.as_tensor(rng.normal(size=3))).numpy()
        e = np.concatenate([rng.normal(size=3), F[:, 0], F[:, 1]])
        Ag, Ar = (M @ M.T for M in (rng.normal(size=(9, 9)), rng.normal(size=(9, 9))))
        J = np.zeros((9, 6))
        J[:3, :3] = np.eye(3)
        for b in (1, 2):  # d r_b = omega x r_b = -[r_b]x omega
            r = e[3 * b : 3 * b + 3]
            J[3 * b : 3 * b + 3, 3:] = -np.array([[0, -r[2], r[1]], [r[2], 0, -r[0]], [-r[1], r[0], 0]])
        Om = np.kron(np.eye(3), Rt)
        A = Ar.copy()
        _nb_rotate_add(Ag, Rt, A)
        np.testing.assert_allclose(A, Om @ Ag @ Om.T + Ar, atol=1e-12, rtol=0)
        H = np.zeros((6, 6))
        _nb_tangent_sandwich(A, e, np.empty((9, 6)), H)
        np.testing.assert_allclose(np.tril(H), np.tril(J.T @ A @ J), atol=1e-11, rtol=0)


def test_compiled_log_densities_from_any_lead_are_the_mixtures() -> None:
    # Orientation-first factors with the orientation bound: every component within the skip gap of the
    # best has its exact log pi N(x), the others are below it (or -inf), whichever component goes first.
    from torchcatch.catching.planner import _SKIP_GAP, _nb_log_dens_lead, _numba_terms

    grasp, reach, _, _ = _problem(8, K=3, L=9)
    mu, P, cst = (_numba_terms(grasp, reach)[i] for i in (6, 7, 8))
    rng = np.random.default_rng(8)
    for _ in range(10):
        x = mu[rng.integers(len(mu))] + rng.normal(scale=0.2, size=9)
        exact = np.log(reach.weights.numpy()) + np.array(
            [
                multivariate_normal(m, c).logpdf(x)
                for m, c in zip(reach.means.numpy(), reach.covariances.numpy(), strict=True)
            ]
        )
        for lead in range(len(mu)):
            out = np.empty(len(mu))
            best, arg = _nb_log_dens_lead(x, mu, P, cst, out, np.empty(9), lead)
            assert best == pytest.approx(exact.max(), abs=1e-9) and arg == exact.argmax()
            near = exact > exact.max() - _SKIP_GAP
            np.testing.assert_allclose(out[near], exact[near], atol=1e-9, rtol=0)
            assert (out[~near] < exact.max() - _SKIP_GAP).all()


def test_compiled_plan_result_makes_its_slice_tensors_once_and_pickles() -> None:
    import pickle

    grasp, reach, thr, pr = _problem(9, T=15)
    plan = _plan(_planner(grasp, reach, thr, dtype="float64", backend="numba"), pr)
    assert plan.slice_eta is plan.slice_eta  # made on first use, then kept
    assert plan.slice_eta.shape == (15, 9) and plan.slice_kept.dtype == torch.int64
    assert plan.slice_feasible.dtype == torch.bool and bool(plan.slice_feasible[plan.index]) == plan.feasible
    torch.testing.assert_close(plan.slice_eta[plan.index], plan.eta, atol=0, rtol=0)
    assert float(plan.slice_log_likelihood[plan.index]) == plan.log_likelihood
    copy = pickle.loads(pickle.dumps(plan))
    assert copy.index == plan.index and copy.t == plan.t
    torch.testing.assert_close(copy.slice_start, plan.slice_start, atol=0, rtol=0)


def test_skipped_slices_densities_are_evaluated_when_first_read() -> None:
    # The compiled search leaves the hand pose's densities at the slices it skipped by their bounds for later;
    # read, they are what the planner's own pose checks give there, and a pickled plan carries them.
    import pickle

    rng = np.random.default_rng(3)
    grasp, reach = handle_mixture(6, rng), reach_mixture(8, rng)
    thr = (log_threshold(grasp, rng, 1000), log_threshold(reach, rng, 1000))
    planner = _planner(grasp, reach, thr, dtype="float64", backend="numba")
    n_skipped = 0
    for _ in range(10):
        pr = throw(40, rng)
        plan = _plan(planner, pr)
        skipped = plan.slice_kept.numpy() == 0
        assert np.isnan(plan._out[skipped, 18]).all() and not np.isnan(plan._out[~skipped, 18]).any()
        sent = pickle.loads(pickle.dumps(plan))  # pickling evaluates them first
        lg, lr = plan.slice_grasp_log_prob.numpy(), plan.slice_reach_log_prob.numpy()
        assert np.isfinite(lg).all() and np.isfinite(lr).all()
        for k in np.flatnonzero(skipped):
            eta = plan.slice_eta[k].numpy()
            R, p = torch.as_tensor(pr["R"][k : k + 1]), torch.as_tensor(pr["p"][k : k + 1])
            g, r = planner._log_probs(torch.as_tensor(eta)[None], R, p)  # the torch densities
            assert lg[k] == pytest.approx(float(g[0]), abs=1e-9) and lr[k] == pytest.approx(
                float(r[0]), abs=1e-9
            )
            assert bool(plan.slice_feasible[k]) == planner.pose_feasible(
                eta, pr["p"][k], pr["R"][k], pr["v"][k]
            )
        torch.testing.assert_close(sent.slice_log_likelihood, plan.slice_log_likelihood, atol=0, rtol=0)
        n_skipped += int(skipped.sum())
    assert n_skipped > 50


def test_skipped_slices_change_no_choice() -> None:
    # The slice bound is an upper bound: skipping slices never changes the chosen slice or pose,
    # feasible problems or not, and skipped slices are infeasible and below the chosen likelihood.
    rng = np.random.default_rng(3)
    grasp, reach = handle_mixture(6, rng), reach_mixture(8, rng)
    thr = (log_threshold(grasp, rng, 1000), log_threshold(reach, rng, 1000))
    n_skipped, n_infeasible = 0, 0
    for selection in ("max_likelihood", "earliest_feasible"):
        on = _planner(grasp, reach, thr, dtype="float64", selection=selection)
        off = _planner(grasp, reach, thr, dtype="float64", selection=selection, prune_slices=False)
        for _ in range(15):
            pr = throw(40, rng)
            a, b = _plan(on, pr), _plan(off, pr)
            assert a.index == b.index and a.feasible == b.feasible
            torch.testing.assert_close(a.eta, b.eta, atol=1e-12, rtol=0)
            skipped = a.slice_kept == 0
            n_skipped += int(skipped.sum())
            n_infeasible += not a.feasible
            assert not a.slice_feasible[skipped].any()
            assert (b.slice_log_likelihood[skipped] <= a.log_likelihood).all() or not a.feasible
    assert n_skipped > 100 and n_infeasible > 0


def test_pair_bound_on_the_palm_cone_is_the_half_space_minimum() -> None:
    # The refined bound of a product component (k, l): the minimum of Q_k + Q_l over the poses whose
    # palm column n satisfies a . n >= c is eq. 10's quadratic q plus the half-space term of the
    # product Gaussian, against a constrained minimization; q itself when the product's mean is inside.
    from scipy.optimize import minimize

    from torchcatch.catching.planner import _nb_cholesky, _nb_cone_quad, _nb_forward

    def two_quadratics(x, mu_k, lk, mu_l, ll):
        return (x - mu_k) @ lk @ (x - mu_k) + (x - mu_l) @ ll @ (x - mu_l)

    def palm_side(x, a, o, c):
        return a @ x[o : o + 3] - c

    rng = np.random.default_rng(5)
    active = 0
    for trial in range(12):
        A, B = rng.normal(size=(9, 9)), rng.normal(size=(9, 9))
        cov_k, cov_l = A @ A.T / 9 + 0.05 * np.eye(9), B @ B.T / 9 + 0.05 * np.eye(9)
        mu_k, mu_l = rng.normal(size=9), rng.normal(size=9)
        a = rng.normal(size=3)
        a /= np.linalg.norm(a)
        o, c = (3, 6)[trial % 2], float(rng.uniform(-0.5, 2.0))
        S = cov_k + cov_l
        _nb_cholesky(S, 9)
        y = np.empty(9)
        q = _nb_forward(S, mu_k - mu_l, y, 9)
        got = _nb_cone_quad(S, y, mu_l[None], cov_l[None], 0, a, o, c, np.empty(9), np.empty(9))
        lk, ll = np.linalg.inv(cov_k), np.linalg.inv(cov_l)
        x0 = np.linalg.solve(lk + ll, lk @ mu_k + ll @ mu_l)  # the product's mean
        cons = {"type": "ineq", "fun": palm_side, "args": (a, o, c)}
        best = minimize(
            two_quadratics, x0, args=(mu_k, lk, mu_l, ll), constraints=[cons], method="SLSQP",
            options={"ftol": 1e-12, "maxiter": 500},
        )  # fmt: skip
        inside = a @ x0[o : o + 3] >= c
        want = two_quadratics(x0, mu_k, lk, mu_l, ll) if inside else best.fun
        active += not inside
        assert got == pytest.approx(want, rel=1e-6, abs=1e-8)
        assert got >= q - 1e-9
    assert 3 <= active <= 10


def test_with_search_options_is_a_planner_built_with_them() -> None:
    grasp, reach, thr, pr = _problem(5, T=30)
    base = _planner(grasp, reach, thr, dtype="float64")
    built = _planner(grasp, reach, thr, dtype="float64", prune_slices=False, steps=4, palm_d=0.7)
    copy = base.with_search_options(prune_slices=False, steps=4, palm_d=0.7)
    a, b = _plan(copy, pr), _plan(built, pr)
    assert a.index == b.index and a.feasible == b.feasible
    torch.testing.assert_close(a.slice_eta, b.slice_eta, atol=0, rtol=0)
    assert (
        base.cfg.prune_slices and base.cfg.steps == 12 and base.cfg.palm_d == 0.5
    )  # the original is unchanged
    torch.testing.assert_close(
        _plan(base, pr).slice_eta, _plan(_planner(grasp, reach, thr, dtype="float64"), pr).slice_eta
    )
    with pytest.raises(
        ConfigError, match="'candidates' cannot be changed on a built planner; allowed: steps"
    ):
        base.with_search_options(candidates=3)
    with pytest.raises(ConfigError, match="key 'steps'"):
        base.with_search_options(steps=0)


def test_newton_steps_converge_faster_to_the_same_maximum() -> None:
    grasp, reach, thr, pr = _problem(43, K=6, L=8, T=30)
    kw = {"dtype": "float64", "prune_slices": False, "tol": 0.0}
    ref = _plan(_planner(grasp, reach, thr, steps=300, ascent="mean_shift", **kw), pr)
    newton = _plan(_planner(grasp, reach, thr, steps=10, **kw), pr)
    shift = _plan(_planner(grasp, reach, thr, steps=10, ascent="mean_shift", **kw), pr)
    good = ref.slice_log_likelihood > ref.slice_log_likelihood.max() - 30.0
    assert good.sum() >= 5
    err_n = (newton.slice_eta - ref.slice_eta).abs().amax(-1)[good]
    err_s = (shift.slice_eta - ref.slice_eta).abs().amax(-1)[good]
    assert float(err_n.median()) < 1e-3 * float(err_s.median())
    assert float(err_n.max()) < 1e-3  # the same maximum (mm, mrad), not another one


def test_float32_agrees_with_float64() -> None:
    for seed in range(4):
        grasp, reach, thr, pr = _problem(30 + seed, K=6, L=8, T=25)
        a = _plan(_planner(grasp, reach, thr, dtype="float32"), pr)
        b = _plan(_planner(grasp, reach, thr, dtype="float64"), pr)
        assert a.index == b.index and a.feasible == b.feasible
        cm, deg = pose_error(a.eta.double().numpy(), b.eta.numpy())
        assert cm < 0.1 and deg < 0.5
        assert abs(a.log_likelihood - b.log_likelihood) < 1e-2


def test_selection_earliest_feasible() -> None:
    for seed in range(8, 30):
        grasp, reach, thr, pr = _problem(seed, T=30)
        best = _plan(_planner(grasp, reach, thr), pr)
        if best.feasible and int(best.slice_feasible.sum()) > 1:
            break
    early = _plan(_planner(grasp, reach, thr, selection="earliest_feasible"), pr)
    assert best.feasible and early.feasible
    assert early.index == int(torch.nonzero(early.slice_feasible)[0, 0])
    assert early.index <= best.index
    assert best.log_likelihood == float(best.slice_log_likelihood[best.slice_feasible].max())


def test_input_validation_messages() -> None:
    grasp, reach, thr, pr = _problem(9, T=5)
    planner = _planner(grasp, reach, thr)
    with pytest.raises(ShapeError, match=r"obj_R must be \(5, 3, 3\)"):
        planner.plan(pr["t"], pr["p"], pr["R"][:4], pr["v"], pr["hand"])
    with pytest.raises(DataError, match="obj_v contains NaN"):
        planner.plan(pr["t"], pr["p"], pr["R"], pr["v"] * np.nan, pr["hand"])
    with pytest.raises(DataError, match="obj_R must be rotation matrices"):
        planner.plan(pr["t"], pr["p"], 2 * pr["R"], pr["v"], pr["hand"])
    with pytest.raises(ConfigError, match="unknown palm axis 'x'; known"):
        PlannerConfig(palm_axis="x")
    with pytest.raises(ConfigError, match="key 'steps'"):
        PlannerConfig(steps=0)
    with pytest.raises(ConfigError, match="unknown backend 'jax'; known"):
        PlannerConfig(backend="jax")
    with pytest.raises(ConfigError, match="unknown ascent 'adam'; known"):
        PlannerConfig(ascent="adam")
    with pytest.raises(ShapeError, match=r"hand_eta must be \(9,\)"):
        planner.plan(pr["t"], pr["p"], pr["R"], pr["v"], pr["hand"][:6])
    with pytest.raises(ShapeError, match=r"grasp mixture must have weights \(K,\), means \(K, 9\)"):
        CatchPlanner((grasp.weights, grasp.means[:, :3], grasp.covariances), reach, planner.cfg)


# ---------------------------------------------------------------------- conditional queries
def test_position_reachability_is_the_position_marginal(rng: np.random.Generator) -> None:
    grasp, reach, thr, _ = _problem(11)
    planner = _planner(grasp, reach, thr)
    x = rng.uniform(-0.8, 0.8, (50, 3)) + np.array([0.4, 0.0, 0.5])
    ref = np.log(
        sum(
            w * multivariate_normal(m[:3], c[:3, :3]).pdf(x)
            for w, m, c in zip(
                reach.weights.numpy(), reach.means.numpy(), reach.covariances.numpy(), strict=True
            )
        )
    )
    out = planner.position_reachability(torch.as_tensor(x))
    np.testing.assert_allclose(out.log_density.numpy(), ref, rtol=1e-9)
    assert (out.reachable.numpy() == (ref >= planner.position_log_threshold)).all()
    assert out.reachable.any() and not out.reachable.all()


@pytest.mark.parametrize("with_object", [False, True])
def test_best_orientation_beats_dense_orientation_search(with_object: bool, rng: np.random.Generator) -> None:
    grasp, reach, thr, pr = _problem(12, K=3, L=4, T=20)
    planner = _planner(grasp, reach, thr, dtype="float64", steps=30)
    t = 15
    pos = torch.as_tensor(pr["p"][t] + np.array([0.03, 0.0, 0.0])) if with_object else reach.means[0, :3]
    kw = {"obj_p": pr["p"][t], "obj_R": pr["R"][t]} if with_object else {}
    res = planner.best_orientation(pos, **kw)
    torch.testing.assert_close(res.eta[:3], pos.double())
    Rr = axis_angle_to_matrix(torch.as_tensor(rng.normal(size=(50_000, 3)) * 2.0))
    x = torch.cat([pos.double().expand(50_000, 3), Rr[..., :, 0], Rr[..., :, 1]], dim=-1)
    ll = joint_log_prob(reach, x)
    if with_object:
        moved = transform_pose_mixture(
            grasp, torch.as_tensor(pr["R"][t : t + 1]), torch.as_tensor(pr["p"][t : t + 1])
        )
        ll = ll + joint_log_prob(RawMixture(moved.weights[0], moved.means[0], moved.covariances[0]), x)
    assert float(res.log_likelihood) >= float(ll.max()) - 1e-6


# ---------------------------------------------------------------------- the fast search's pieces
@pytest.mark.parametrize("axis", ["-x", "+y", "-z"])
def test_fast_retraction_equals_gram_schmidt_then_project_palm(axis: str) -> None:
    # The search retracts with plain arithmetic (no trigonometry); it must be the same map as the
    # public building blocks, on random non-orthonormal columns and incoming directions (some zero).
    g = torch.Generator().manual_seed(1)
    T = 400
    eta = torch.randn(T, 10, generator=g, dtype=torch.float64)
    eta[:, 9] = 1.0
    v = torch.randn(T, 3, generator=g, dtype=torch.float64)
    v[::7] = 0.0
    u = _incoming(v)
    moving = u.abs().sum(-1, keepdim=True) > 0
    d = 0.5
    cos_t = d + _PALM_MARGIN
    thr = torch.where(moving, cos_t, -2.0)
    col, sign = _palm_spec(axis)
    got = _retract(eta, u, thr, col, sign, cos_t, math.sqrt(1 - cos_t**2))
    R = project_palm(gram_schmidt(eta[:, 3:6], eta[:, 6:9]), u, d, axis)
    torch.testing.assert_close(got[:, 3:6], R[..., :, 0], atol=1e-12, rtol=0)
    torch.testing.assert_close(got[:, 6:9], R[..., :, 1], atol=1e-12, rtol=0)
    torch.testing.assert_close(got[:, :3], eta[:, :3])
    assert (got[:, 9] == 1).all()
    palm = sign * gram_schmidt(got[:, 3:6], got[:, 6:9])[..., :, col]
    assert ((palm * u).sum(-1)[moving[:, 0]] >= d).all()


def test_fast_jacobian_map_is_the_tangent_basis(rng: np.random.Generator) -> None:
    # [J | eta~] = (eta~ @ E).view(10, 7): J d moves the position by dp and r_i by omega x r_i.
    eta = torch.as_tensor(np.concatenate([rng.standard_normal((5, 9)), np.ones((5, 1))], -1))
    JX = (eta @ _jacobian_map()).view(5, 10, 7)
    dp, w = torch.as_tensor(rng.standard_normal((5, 3))), torch.as_tensor(rng.standard_normal((5, 3)))
    moved = (JX[:, :, :6] @ torch.cat([dp, w], -1).unsqueeze(-1)).squeeze(-1)
    expect = torch.cat(
        [dp, torch.linalg.cross(w, eta[:, 3:6]), torch.linalg.cross(w, eta[:, 6:9]), torch.zeros(5, 1)], -1
    )
    torch.testing.assert_close(moved, expect)
    torch.testing.assert_close(JX[:, :, 6], eta)


def test_fast_frame_map_moves_poses_to_the_object_frame(rng: np.random.Generator) -> None:
    R = axis_angle_to_matrix(torch.as_tensor(rng.normal(size=(6, 3))))
    p = torch.as_tensor(rng.normal(size=(6, 3)))
    F, f0 = _frame_map()
    Rtp = (R.mT @ p.unsqueeze(-1)).squeeze(-1)
    M = (torch.cat([R.reshape(6, 9), Rtp], -1) @ F + f0).view(6, 10, 10)
    eta = torch.as_tensor(rng.normal(size=(6, 9)))
    got = (M @ torch.cat([eta, torch.ones(6, 1, dtype=eta.dtype)], -1).unsqueeze(-1)).squeeze(-1)
    expect = ((eta - torch.cat([p, torch.zeros(6, 6, dtype=p.dtype)], -1)).view(6, 3, 3) @ R).view(6, 9)
    torch.testing.assert_close(got[:, :9], expect)
    torch.testing.assert_close(got[:, 9], torch.ones(6, dtype=eta.dtype))


def test_early_stop_changes_nothing_beyond_tolerance() -> None:
    grasp, reach, thr, pr = _problem(13, T=10)
    a = _plan(_planner(grasp, reach, thr, dtype="float64", steps=60, tol=1e-10), pr)
    b = _plan(_planner(grasp, reach, thr, dtype="float64", steps=60, tol=0.0), pr)
    torch.testing.assert_close(a.slice_eta, b.slice_eta, atol=1e-8, rtol=0)
    assert a.index == b.index
    with pytest.raises(ConfigError, match="key 'tol'"):
        PlannerConfig(tol=-1.0)


def _throws_at_the_iiwa(n: int, seed: int):
    """Ballistic forecasts from the thrower's side (x < 0) into the IIWA's workspace, 30 slices each."""
    from eval.bench_planner import _rotvec_to_matrix

    rng = np.random.default_rng(seed)
    g = np.array([0.0, 0.0, -9.81])
    for _ in range(n):
        target = np.array([rng.uniform(-0.8, -0.3), rng.uniform(-0.5, 0.5), rng.uniform(0.3, 1.0)])
        t_f = rng.uniform(0.5, 0.8)
        start = np.array([rng.uniform(-3.3, -2.7), rng.uniform(-0.5, 0.5), rng.uniform(0.8, 1.4)])
        v0 = (target - start - 0.5 * g * t_f**2) / t_f
        t = np.linspace(t_f - 0.3, t_f + 0.1, 30)
        R = np.stack([_rotvec_to_matrix(rng.standard_normal(3) * 0.3) for _ in t])
        yield (torch.as_tensor(t), torch.as_tensor(start + v0 * t[:, None] + 0.5 * g * t[:, None] ** 2),
               torch.as_tensor(R), torch.as_tensor(v0 + g * t[:, None]))  # fmt: skip


@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_feasible_plans_keep_the_wrist_in_the_shipped_reach_models_shell(backend):
    from torchcatch.catching.graspable import GraspableSpace
    from torchcatch.catching.reachable import ReachableSpace

    reach = ReachableSpace.load("models/reach/iiwa.safetensors")
    grasp = GraspableSpace.load("models/grasp/bottle.safetensors").gmm
    assert reach.shell is not None
    cfg = dict(palm_axis="+x", steps=6, candidates=8, backend=backend)
    with_shell = CatchPlanner(grasp, reach, PlannerConfig(**cfg))
    without = CatchPlanner(grasp, reach, PlannerConfig(use_shell=False, **cfg))
    hand = torch.tensor([-0.55, 0.0, 0.79, -1.0, 0.0, 0.0, 0.0, 1.0, 0.0], dtype=torch.float64)
    n_feasible = n_outside_without = 0
    for t, p, R, v in _throws_at_the_iiwa(12, 0):
        a, b = with_shell.plan(t, p, R, v, hand), without.plan(t, p, R, v, hand)
        sf = a.slice_feasible.numpy()
        assert not (sf & ~reach.shell.contains(a.slice_eta.double()).numpy()).any()
        n_feasible += a.feasible
        if a.feasible:
            assert bool(reach.feasible(a.eta.double()))
        n_outside_without += bool(b.feasible and not reach.shell.contains(b.eta.double()))
    assert n_feasible >= 3  # the shell leaves plans to make
    assert n_outside_without >= 1  # and without it some chosen plans are unreachable
    # pose_feasible, one pose at a time, gives the search's verdict on every slice, the shell included
    exact = CatchPlanner(grasp, reach, PlannerConfig(dtype="float64", prune_slices=False, **cfg))
    n_shell = 0
    for t, p, R, v in _throws_at_the_iiwa(4, 1):
        a = exact.plan(t, p, R, v, hand)
        for k in range(len(t)):
            verdict = exact.pose_feasible(a.slice_eta[k], p[k], R[k], v[k])
            assert verdict == bool(a.slice_feasible[k])
            inside = bool(reach.shell.contains(a.slice_eta[k]))
            fig = exact.pose_figures(a.slice_eta[k], p[k], R[k], v[k])
            assert (
                fig.in_shell == inside and ("shell" in fig.failed) == (not inside) and fig.feasible == verdict
            )
            n_shell += not inside
    assert n_shell >= 1  # some verdicts were the shell's


def test_slice_stride_searches_coarse_slices_then_the_choice_neighbours() -> None:
    # stride 2: the even slices and the last are searched exactly as with stride 1, then the two
    # neighbours of their choice; the choice is the best of those, and every other slice is skipped.
    rng = np.random.default_rng(11)
    grasp, reach = handle_mixture(6, rng), reach_mixture(8, rng)
    thr = (log_threshold(grasp, rng, 1000), log_threshold(reach, rng, 1000))
    full = _planner(grasp, reach, thr, dtype="float64", prune_slices=False)
    coarse = full.with_search_options(slice_stride=2)
    n_same = n_feasible = 0
    for _ in range(20):
        pr = throw(41, rng)
        a, b = _plan(coarse, pr), _plan(full, pr)
        T = a.slice_kept.shape[0]
        first = [t for t in range(T) if t % 2 == 0 or t == T - 1]
        searched = (a.slice_kept > 0).nonzero()[:, 0].tolist()
        ll = b.slice_log_likelihood
        fb = b.slice_feasible
        # the coarse choice, from the stride-1 figures on the coarse slices
        pool = [t for t in first if fb[t]] or first
        centre = max(pool, key=lambda t: float(ll[t]))
        expected = sorted(set(first) | {t for t in (centre - 1, centre + 1) if 0 <= t < T})
        assert [t for t in searched if b.slice_kept[t] > 0] == [t for t in expected if b.slice_kept[t] > 0]
        torch.testing.assert_close(a.slice_eta[expected], b.slice_eta[expected], atol=1e-12, rtol=0)
        assert a.index in expected
        n_feasible += a.feasible
        n_same += a.index == b.index
        if a.feasible:
            assert a.log_likelihood >= float(ll[[t for t in first if fb[t]]].max()) - 1e-9
    assert n_feasible >= 10
    assert n_same >= 15, n_same  # the likelihood along the flight is mostly unimodal at the optimum


def test_slice_stride_needs_the_numba_backend() -> None:
    grasp, reach, thr, _ = _problem(5, T=10)
    with pytest.raises(ConfigError, match="key 'slice_stride': 2 needs the numba backend"):
        _planner(grasp, reach, thr, backend="torch", slice_stride=2)
    with pytest.raises(ConfigError, match="key 'slice_stride'"):
        _planner(grasp, reach, thr, slice_stride=0)
    with pytest.raises(ConfigError, match="needs the numba backend"):
        _planner(grasp, reach, thr, backend="torch").with_search_options(slice_stride=3)


def _pose_test_planners(rng: np.random.Generator) -> tuple[CatchPlanner, CatchPlanner]:
    """The compiled planner (every slice searched) and the torch one, on the same small random mixtures."""
    grasp, reach = handle_mixture(6, rng), reach_mixture(8, rng)
    thr = (log_threshold(grasp, rng, 1000), log_threshold(reach, rng, 1000))
    fast = _planner(grasp, reach, thr, dtype="float64", prune_slices=False)
    return fast, _planner(grasp, reach, thr, dtype="float64", backend="torch")


def test_pose_feasible_is_the_search_feasibility_of_a_slice() -> None:
    # The search's per-slice verdict on its own poses, recomputed for one pose at a time, on both backends.
    rng = np.random.default_rng(12)
    fast, ref = _pose_test_planners(rng)
    verdicts = []
    for _ in range(6):
        pr = throw(20, rng)
        plan = _plan(fast, pr)
        for t in range(plan.slice_eta.shape[0]):
            eta = plan.slice_eta[t]
            p, R, v = (torch.as_tensor(pr[k][t]) for k in ("p", "R", "v"))
            verdict = fast.pose_feasible(eta, p, R, v)
            assert verdict == ref.pose_feasible(eta, p, R, v) == bool(plan.slice_feasible[t])
            verdicts.append(verdict)
            # pose_figures: the same verdict, the search's figures for the slice, and the rules it breaks
            for planner in (fast, ref):
                fig = planner.pose_figures(eta, p, R, v)
                assert fig.feasible == verdict and (fig.failed == ()) == verdict
                assert fig.log_grasp == pytest.approx(float(plan.slice_grasp_log_prob[t]), abs=1e-6)
                assert fig.log_reach == pytest.approx(float(plan.slice_reach_log_prob[t]), abs=1e-6)
                assert fig.palm_cos == pytest.approx(float(plan.slice_palm_cos[t]), abs=1e-9)
                assert ("grasp" in fig.failed) == (fig.log_grasp < planner.grasp_log_threshold)
                assert ("reach" in fig.failed) == (fig.log_reach < planner.reach_log_threshold)
                assert ("palm" in fig.failed) == (fig.palm_cos < planner.cfg.palm_d)
            if verdict:  # the object moving along the palm normal (away from the palm): outside the cone
                c1, c2 = eta[3:6], eta[6:9]
                n = (c1, c2, torch.linalg.cross(c1, c2))[fast._palm_col] * fast._palm_sign
                assert not fast.pose_feasible(eta, p, R, n * v.norm())
                assert fast.pose_figures(eta, p, R, n * v.norm()).failed == ("palm",)
                away = eta.clone()
                away[:3] += 5.0  # 5 m off in each axis: out of the grasp and the reach
                assert {"grasp", "reach"} <= set(fast.pose_figures(away, p, R, v).failed)
    assert sum(verdicts) >= 5 and len(verdicts) - sum(verdicts) >= 5


def test_rule_figures_are_the_pose_figures_of_many_poses_and_differentiable() -> None:
    rng = np.random.default_rng(13)
    fast, _ = _pose_test_planners(rng)
    pr = throw(5, rng)
    p, R, v = (torch.as_tensor(pr[k]) for k in ("p", "R", "v"))
    plan = _plan(fast, pr)
    # at each slice: the search's pose and two others, 2 cm and 0.1 rad off it
    eta = torch.stack([plan.slice_eta, plan.slice_eta + 0.02, plan.slice_eta - 0.02], dim=1).to(torch.float64)
    eta = torch.cat(
        [eta[..., :3], gram_schmidt(eta[..., 3:6], eta[..., 6:9]).mT[..., :2, :].flatten(-2)], dim=-1
    )
    eta.requires_grad_(True)
    log_g, log_r, cos = fast.rule_figures(eta, p, R, v)
    assert log_g.shape == log_r.shape == cos.shape == (5, 3)
    for t in range(5):
        for n in range(3):
            fig = fast.pose_figures(eta[t, n].detach(), p[t], R[t], v[t])
            assert float(log_g[t, n]) == pytest.approx(fig.log_grasp, abs=1e-9)
            assert float(log_r[t, n]) == pytest.approx(fig.log_reach, abs=1e-9)
            assert float(cos[t, n]) == pytest.approx(fig.palm_cos, abs=1e-12)
    (log_g.sum() + log_r.sum() + cos.sum()).backward()
    assert eta.grad is not None and torch.isfinite(eta.grad).all() and eta.grad.abs().sum() > 0


def test_pose_feasible_tests_another_palm_cone_when_told() -> None:
    # A feasible pose met at 72.5 deg off its palm normal (cosine 0.3): outside the planner's cone (0.5), inside
    # one of cosine 0.2, on both backends; the other rules stay.
    rng = np.random.default_rng(12)
    fast, ref = _pose_test_planners(rng)
    checked = 0
    for _ in range(4):
        pr = throw(20, rng)
        plan = _plan(fast, pr)
        for t in np.flatnonzero(plan.slice_feasible.numpy()):
            eta = plan.slice_eta[t]
            p, R, v = (torch.as_tensor(pr[k][t]) for k in ("p", "R", "v"))
            c1, c2 = eta[3:6], eta[6:9]
            n = (c1, c2, torch.linalg.cross(c1, c2))[fast._palm_col] * fast._palm_sign
            w = torch.linalg.cross(n, torch.tensor([0.0, 0.0, 1.0], dtype=n.dtype))
            w = w / w.norm()
            v_side = -(0.3 * n + math.sqrt(1.0 - 0.09) * w) * v.norm()  # incoming at cosine 0.3 to the palm
            for planner in (fast, ref):
                assert planner.pose_figures(eta, p, R, v_side).palm_cos == pytest.approx(0.3, abs=1e-9)
                assert not planner.pose_feasible(eta, p, R, v_side)
                assert planner.pose_figures(eta, p, R, v_side).failed == ("palm",)
                assert planner.pose_feasible(eta, p, R, v_side, palm_d=0.2)
                assert planner.pose_figures(eta, p, R, v_side, palm_d=0.2).failed == ()
                assert not planner.pose_feasible(eta, p, R, v_side, palm_d=0.4)
                away = eta.clone()
                away[:3] += 5.0  # the thresholds still hold with the wider cone
                assert set(planner.pose_figures(away, p, R, v_side, palm_d=-1.0).failed) >= {"grasp", "reach"}
            checked += 1
    assert checked >= 5
    for bad in (1.5, -2.0, float("nan")):
        with pytest.raises(DataError, match="palm_d must be a cosine in \\[-1, 1\\]"):
            fast.pose_feasible(eta, p, R, v, palm_d=bad)


def test_grasp_samples_are_orthonormal_graspable_and_seeded() -> None:
    rng = np.random.default_rng(21)
    grasp, reach = handle_mixture(5, rng), reach_mixture(6, rng)
    thr = (log_threshold(grasp, rng, 1000), log_threshold(reach, rng, 1000))
    planner = _planner(grasp, reach, thr)
    x = planner.grasp_samples(400, seed=3)
    assert x.dtype == np.float64 and x.ndim == 2 and x.shape[1] == 9
    assert 0.5 * 400 < x.shape[0] <= 400  # the threshold is a low quantile: most draws are kept
    R = gram_schmidt(torch.from_numpy(x[:, 3:6]), torch.from_numpy(x[:, 6:9]))
    torch.testing.assert_close(torch.from_numpy(x[:, 3:6]), R[..., 0], atol=1e-12, rtol=0)
    torch.testing.assert_close(torch.from_numpy(x[:, 6:9]), R[..., 1], atol=1e-12, rtol=0)
    # graspable wherever the object is: at an identity pose the moved sample is the sample itself
    eye, zero = torch.eye(3, dtype=torch.float64), torch.zeros(3, dtype=torch.float64)
    log_g, _ = planner._log_probs(
        torch.from_numpy(x).to(planner.dtype), eye[None].to(planner.dtype), zero[None].to(planner.dtype)
    )
    assert bool((log_g >= planner.grasp_log_threshold - 1e-3).all())
    np.testing.assert_array_equal(x, planner.grasp_samples(400, seed=3))
    assert not np.array_equal(x, planner.grasp_samples(400, seed=4))
    for bad in (0, -1, 2.5, True):
        with pytest.raises(ConfigError, match="grasp_samples: expected n an int >= 1"):
            planner.grasp_samples(bad)


def test_moved_samples_and_their_feasibility_are_the_searchs() -> None:
    # Samples moved to random slices (eq. 5) and judged in NumPy, against the torch backend's pose_feasible
    # pose by pose (the compiled backend's pose_feasible shares samples_feasible's palm and shell rules).
    from eval.bench_planner import _rotvec_to_matrix

    rng = np.random.default_rng(22)
    grasp, reach = handle_mixture(6, rng), reach_mixture(8, rng)
    thr = (log_threshold(grasp, rng, 1000), log_threshold(reach, rng, 1000))
    planner = _planner(grasp, reach, thr, dtype="float64")
    x = planner.grasp_samples(100, seed=0)
    pr = throw(12, rng)
    P, R, V = (np.asarray(pr[k], dtype=np.float64) for k in ("p", "R", "v"))
    moved = planner.moved_samples(x, P, R)
    assert moved.shape == (12, x.shape[0], 9)
    for t in range(12):
        np.testing.assert_allclose(moved[t, :, :3], x[:, :3] @ R[t].T + P[t], atol=1e-12)
        np.testing.assert_allclose(moved[t, :, 3:6], x[:, 3:6] @ R[t].T, atol=1e-12)
        np.testing.assert_allclose(moved[t, :, 6:9], x[:, 6:9] @ R[t].T, atol=1e-12)
    etas = moved.reshape(-1, 9)
    v = np.repeat(V, x.shape[0], axis=0)
    # rotate some velocities so that both sides of the palm cone occur
    v[::2] = np.stack(
        [
            _rotvec_to_matrix(r) @ u
            for r, u in zip(rng.standard_normal((len(v[::2]), 3)) * 2.0, v[::2], strict=True)
        ]
    )
    log_r = planner.reach_log_prob(etas)
    ours = planner.samples_feasible(etas, v, log_r)
    S = x.shape[0]
    torch_planner = _planner(grasp, reach, thr, dtype="float64", backend="torch")
    ref = np.array([
        torch_planner.pose_feasible(*(torch.from_numpy(a) for a in (e, P[i // S], R[i // S], u)))
        for i, (e, u) in enumerate(zip(etas, v, strict=True))
    ])  # fmt: skip
    np.testing.assert_array_equal(ours, ref)
    assert ours.sum() >= 5 and (~ours).sum() >= 5
    # the reach density is the mixture's, as scipy evaluates it
    w, mu, cov = (np.asarray(a, dtype=np.float64) for a in reach)
    dens = sum(wk * multivariate_normal(m, c).pdf(etas[:10]) for wk, m, c in zip(w, mu, cov, strict=True))
    np.testing.assert_allclose(log_r[:10], np.log(dens), rtol=1e-9)
