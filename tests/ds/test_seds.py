"""SEDS: stability constraints, the augmented Lagrangian, GMR against a scipy reference, errors, files."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch
from scipy.stats import multivariate_normal

from torchcatch.ds import SEDS
from torchcatch.ds.seds import direction_error
from torchcatch.exceptions import ConvergenceError, DataError, NotFittedError, ShapeError, UnknownNameError

# Fits are tiny but the machine is shared: one thread avoids oversubscription (it slows small ops ~10x).
torch.set_num_threads(1)
# torch.optim imports torch._dynamo on the first optimizer it builds (seconds); pay that once here, at
# collection, so the test durations show the fits' own cost.
import torch._dynamo  # noqa: E402, F401

# A known stable nonlinear DS of the SEDS family: two linear systems through the origin, blended by
# Gaussian posteriors. Both symmetric parts are negative definite, so it is globally stable.
GAINS = torch.tensor([[[-1.0, -2.0], [2.0, -1.0]], [[-2.0, 0.5], [0.5, -0.5]]], dtype=torch.float64)
CENTERS = torch.tensor([[1.0, 1.5], [-1.0, -1.5]], dtype=torch.float64)


def true_field(x: torch.Tensor) -> torch.Tensor:
    """A spiral near (1, 1.5) blended into a skewed sink near (-1, -1.5)."""
    logits = -0.5 * (x[..., None, :] - CENTERS).pow(2).sum(-1) / 1.5
    h = torch.softmax(logits, dim=-1)
    return torch.einsum("...k,koi,...i->...o", h, GAINS, x)


def integrate(f, x0: torch.Tensor, dt: float, steps: int) -> torch.Tensor:
    xs = [x0]
    for _ in range(steps):
        xs.append(xs[-1] + dt * f(xs[-1]))
    return torch.stack(xs)


def demos_from(field, starts, dt=0.02, steps=300, every=10):
    xs, vs = [], []
    for s in starts:
        x = integrate(field, torch.tensor(s, dtype=torch.float64), dt, steps)[::every]
        xs.append(x)
        vs.append(field(x))
    return xs, vs


STARTS = [(2.0, 0.5), (-1.5, 1.8), (-1.0, -2.0), (1.5, -1.5)]
SMALL = {"max_outer": 5, "max_inner": 30}


@pytest.fixture(scope="module")
def demos():
    return demos_from(true_field, STARTS)


@pytest.fixture(scope="module")
def fitted(demos):
    torch.manual_seed(0)
    model = SEDS(3, objective="mse", **SMALL)
    info = model.fit(*demos, attractor=torch.zeros(2))
    return model, info


def test_fit_meets_constraints_checked_independently(fitted):
    model, info = fitted
    a = model.gains.detach().numpy()  # physical units
    for k in range(a.shape[0]):
        eig = np.linalg.eigvalsh(a[k] + a[k].T)
        assert eig.max() < 0, f"component {k}: eigenvalues {eig}"
    assert info.max_eigenvalue < 0 and info.violation <= model.feasibility_tol
    assert (model.check_constraints() < 0).all()


def test_fitted_velocity_approximates_the_true_field(fitted, demos):
    model, _ = fitted
    x_train = torch.cat(demos[0])
    with torch.no_grad():
        err = (model(x_train) - true_field(x_train)).norm(dim=-1).mean() / true_field(x_train).norm(
            dim=-1
        ).mean()
    assert err < 0.1
    # A trajectory not among the demonstrations, started between two of them.
    x = integrate(true_field, torch.tensor([0.3, 2.2], dtype=torch.float64), 0.02, 300)[::3]
    with torch.no_grad():
        err = (model(x) - true_field(x)).norm(dim=-1).mean() / true_field(x).norm(dim=-1).mean()
    assert err < 0.05


def test_rollouts_from_random_starts_reach_the_attractor(fitted, rng):
    model, _ = fitted
    starts = torch.as_tensor(rng.uniform(-6, 6, size=(64, 2)))  # well outside the data too
    with torch.no_grad():
        end = integrate(model, starts, 0.1, 300)[-1]
    assert end.norm(dim=-1).max() < 1e-3


def test_gmr_matches_a_scipy_reference(fitted, rng):
    model, _ = fitted
    pri, mu, cov = (t.detach().numpy() for t in (model.priors, model.means, model.covariances))
    x = rng.uniform(-2, 2, size=(20, 2))
    dens = np.stack(
        [pri[k] * multivariate_normal(mu[k, :2], cov[k, :2, :2]).pdf(x) for k in range(len(pri))], 1
    )
    h = dens / dens.sum(1, keepdims=True)
    ref = np.zeros_like(x)
    for k in range(len(pri)):
        gain = cov[k, 2:, :2] @ np.linalg.inv(cov[k, :2, :2])
        ref += h[:, k : k + 1] * (mu[k, 2:] + (x - mu[k, :2]) @ gain.T)
    with torch.no_grad():
        got = model(torch.as_tensor(x)).numpy()
    np.testing.assert_allclose(got, ref, rtol=1e-6, atol=1e-9)
    # b_k = mu_k^v - A_k mu_k^x = 0 (attractor at the origin)
    for k in range(len(pri)):
        gain = cov[k, 2:, :2] @ np.linalg.inv(cov[k, :2, :2])
        np.testing.assert_allclose(mu[k, 2:] - gain @ mu[k, :2], 0.0, atol=1e-9)


def test_likelihood_matches_scipy(fitted, demos):
    model, _ = fitted
    x, v = torch.cat(demos[0]), torch.cat(demos[1])
    pri, mu, cov = (t.detach().numpy() for t in (model.priors, model.means, model.covariances))
    data = np.concatenate([x.numpy(), v.numpy()], 1)
    ref = np.log(sum(pri[k] * multivariate_normal(mu[k], cov[k]).pdf(data) for k in range(len(pri)))).mean()
    z, w = (x - model.attractor) / model.in_scale, v / model.out_scale
    with torch.no_grad():
        normalized = float(model._mean_log_likelihood(z, w))
    # change of variables: log p(x, v) = log p(z, w) - d log s_x - d log s_v
    got = normalized - 2 * math.log(float(model.in_scale)) - 2 * math.log(float(model.out_scale))
    assert got == pytest.approx(ref, rel=1e-8)


def test_batched_equals_looped_and_float32(fitted, rng):
    model, _ = fitted
    x = torch.as_tensor(rng.normal(size=(3, 5, 2)))
    with torch.no_grad():
        batched = model(x)
        looped = torch.stack([torch.stack([model(x[i, j]) for j in range(5)]) for i in range(3)])
        single = model(x.float())
    assert batched.shape == (3, 5, 2)
    np.testing.assert_allclose(batched.numpy(), looped.numpy(), rtol=1e-12, atol=1e-12)
    assert single.dtype == torch.float32
    np.testing.assert_allclose(single.double().numpy(), batched.numpy(), rtol=1e-5, atol=1e-5)


def test_jacobian_matches_finite_differences(fitted):
    model, _ = fitted
    x0 = torch.tensor([0.7, -0.4], dtype=torch.float64)
    jac = torch.autograd.functional.jacobian(model, x0)
    eps = 1e-6
    fd = torch.stack(
        [(model(x0 + eps * e) - model(x0 - eps * e)) / (2 * eps) for e in torch.eye(2, dtype=torch.float64)],
        1,
    )
    np.testing.assert_allclose(jac.numpy(), fd.detach().numpy(), rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("objective", ["mse", "likelihood"])
def test_gradients_reach_every_parameter(demos, objective):
    model = SEDS(3, objective=objective)
    solver = model.make_solver(*demos)
    solver.lagrangian().backward()
    used = ["logits", "mu_in", "chol_raw"]
    for name, p in model.named_parameters():
        assert name in used and p.grad is not None and torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, name


@pytest.mark.parametrize("objective", ["mse", "likelihood"])
def test_solver_objective_and_gradient_match_the_model(demos, objective):
    # The solver computes the GMR in its own (K, N) layout for speed; value and gradient must be the model's.
    model = SEDS(3, objective=objective, direction_weight=0.5)
    solver = model.make_solver(*demos)
    fast = solver.objective()
    fast_grads = torch.autograd.grad(fast, solver._params)
    ref_pred = model._predict_normalized(solver.z)
    if objective == "mse":
        ref = (ref_pred - solver.w).pow(2).sum(-1).mean()
    else:
        ref = -model._mean_log_likelihood(solver.z, solver.w)
    ref = ref + 0.5 * direction_error(ref_pred, solver.w)
    ref_grads = torch.autograd.grad(ref, solver._params)
    assert fast.item() == pytest.approx(ref.item(), rel=1e-12)
    for got, want in zip(fast_grads, ref_grads, strict=True):
        np.testing.assert_allclose(got.numpy(), want.numpy(), rtol=1e-9, atol=1e-12)


def test_direction_error_ground_truth():
    target = torch.tensor([[1.0, 0.0], [0.0, 2.0], [3.0, 3.0], [-1.0, 0.5]], dtype=torch.float64)
    assert float(direction_error(7.0 * target, target)) == pytest.approx(0.0, abs=1e-12)  # scale-free
    assert float(direction_error(-target, target)) == pytest.approx(2.0, abs=1e-12)
    ortho = torch.stack([-target[:, 1], target[:, 0]], -1)
    assert float(direction_error(ortho, target)) == pytest.approx(1.0, abs=1e-12)
    assert float(direction_error(ortho.T, target.T, dim=0)) == pytest.approx(1.0, abs=1e-12)
    # One of four at 60 degrees: (1 - cos 60) / 4.
    rot = torch.tensor([[0.5, -(3**0.5) / 2], [(3**0.5) / 2, 0.5]], dtype=torch.float64)
    pred = target.clone()
    pred[1] = rot @ target[1]
    assert float(direction_error(pred, target)) == pytest.approx(0.5 / 4, rel=1e-9)
    zero = torch.zeros(1, 2, dtype=torch.float64, requires_grad=True)
    (grad,) = torch.autograd.grad(direction_error(zero, target[:1]), zero)
    assert torch.isfinite(grad).all()


def test_direction_weight_lowers_the_directional_error(demos):
    # One component cannot follow the two-part field: the fit trades speed error against direction error,
    # and weighting the direction term must move that trade towards the direction.
    errors = []
    for weight in (0.0, 5.0):
        model = SEDS(1, objective="mse", direction_weight=weight, **SMALL)
        model.fit(*demos, attractor=torch.zeros(2))
        x, v = torch.cat(demos[0]), torch.cat(demos[1])
        with torch.no_grad():
            errors.append(float(direction_error(model(x), v)))
        assert model.fit_info.max_eigenvalue < 0
    assert errors[1] < 0.8 * errors[0], errors


def test_augmented_lagrangian_reduces_the_violation(demos):
    model = SEDS(3, objective="mse", max_inner=20)
    solver = model.make_solver(*demos)
    with torch.no_grad():  # make component 0 clearly unstable: A_0 = +0.5 I in normalized units
        l11 = model.cholesky()[0, :2, :2]
        model.chol_raw[0, 2:, :2] = 0.5 * l11
    with torch.no_grad():
        start = float(solver.constraints().clamp_min(0).max())
    assert start > 0.4
    infos = [solver.step() for _ in range(5)]
    assert infos[0].violation < start
    assert infos[-1].violation < 1e-2 * start
    for info in infos:
        assert (info.multipliers >= 0).all()
        if info.violation > 0:  # a violated constraint carries a positive multiplier after the update
            assert info.multipliers.max() > 0


def test_save_load_round_trip(fitted, tmp_path, rng):
    model, _ = fitted
    path = model.save(tmp_path / "seds.safetensors")
    loaded = SEDS.load(path)
    x = torch.as_tensor(rng.normal(size=(10, 2)))
    with torch.no_grad():
        np.testing.assert_array_equal(loaded(x).numpy(), model(x).numpy())
    assert loaded.options() == model.options()


def test_unstable_model_is_not_saved(fitted, tmp_path):
    model = copy.deepcopy(fitted[0])
    with torch.no_grad():
        model.chol_raw[1, 2:, :2] = 0.3 * model.cholesky()[1, :2, :2]
    path = tmp_path / "bad.safetensors"
    with pytest.raises(ConvergenceError, match=r"component\(s\) \[1\].*must be < 0"):
        model.save(path)
    assert not path.exists()


@pytest.mark.parametrize("dim", [1, 3])
def test_other_dimensions(dim, rng):
    gains = -np.diag(np.linspace(1.0, 2.0, dim))
    starts = rng.uniform(0.3, 1.0, size=(3, dim)) * rng.choice([-1, 1], size=(3, dim))
    xs = [torch.as_tensor(s[None] * np.exp(np.outer(np.linspace(0, 5, 40), np.diag(gains)))) for s in starts]
    vs = [x @ torch.as_tensor(gains).T for x in xs]
    model = SEDS(2, max_outer=5, max_inner=30)
    info = model.fit(xs, vs)
    assert info.max_eigenvalue < 0
    x = torch.cat(xs)
    with torch.no_grad():
        err = (model(x) - x @ torch.as_tensor(gains).T).norm(dim=-1).mean() / torch.cat(vs).norm(
            dim=-1
        ).mean()
    assert err < 0.05
    assert model.attractor.shape == (dim,) and model.attractor.abs().max() < 1e-2


def test_step_info_is_a_dataclass_for_the_training_loop(demos):
    model = SEDS(2, max_inner=5)
    info = model.make_solver(*demos).step()
    assert info.iteration == 1 and info.inner_iterations <= 5
    assert info.multipliers.shape == (2,) and info.penalty > 0
    assert isinstance(info.converged, bool) and math.isfinite(info.objective)


# ----------------------------------------------------------------------------- bad input
def test_demonstration_not_ending_at_the_attractor(demos):
    xs, vs = demos
    with pytest.raises(DataError, match=r"demonstration 1 ends .* from the attractor"):
        SEDS(2).fit([xs[0], xs[1][:8]], [vs[0], vs[1][:8]], attractor=torch.zeros(2))


def test_nan_in_demonstrations(demos):
    xs, vs = demos
    bad = xs[2].clone()
    bad[3, 1] = float("nan")
    with pytest.raises(DataError, match=r"finite \(demonstration 2\)|finite.*demonstration 2"):
        SEDS(2).fit([xs[0], xs[1], bad], vs[:3])


def test_mismatched_shapes(demos):
    xs, vs = demos
    with pytest.raises(ShapeError, match="shapes differ"):
        SEDS(2).fit(xs[0], vs[0][:-1])
    with pytest.raises(ShapeError, match="2 position demonstrations but 3 velocity"):
        SEDS(2).fit(xs[:2], vs[:3])
    with pytest.raises(ShapeError, match=r"attractor: expected shape \(2,\)"):
        SEDS(2).fit(xs, vs, attractor=torch.zeros(3))


def test_unknown_objective_and_bad_options():
    with pytest.raises(UnknownNameError, match="unknown objective 'mle'; known: likelihood, mse"):
        SEDS(2, objective="mle")
    with pytest.raises(ValueError, match="feasibility_tol=0.01 must be below margin=0.001"):
        SEDS(2, feasibility_tol=1e-2)
    with pytest.raises(ValueError, match="direction_weight must be >= 0, got -1.0"):
        SEDS(2, direction_weight=-1.0)


def test_use_before_fit_and_wrong_input_dim(fitted):
    with pytest.raises(NotFittedError, match="before fit"):
        SEDS(2)(torch.zeros(1, 2))
    with pytest.raises(ShapeError, match=r"expected shape \(\.\.\., 2\), got \(4, 3\)"):
        fitted[0](torch.zeros(4, 3))
