"""KernelSVR: parity with libsvm (sklearn), KKT conditions, Jacobians, round trips, bad input."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from sklearn.svm import SVR

from torchcatch.exceptions import ConfigError, DataError, ModelFileError, NotFittedError, ShapeError
from torchcatch.io import save_model
from torchcatch.kernels import KernelSVR

torch.set_num_threads(1)


def make_data(seed: int, n: int, d: int, D: int, scale: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """A smooth nonlinear map with noise; ``scale`` keeps std(Y) well above libsvm's tolerance."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(-2, 2, (n, d))
    W = rng.normal(size=(d, D))
    Y = scale * (np.sin(X @ W) + 0.3 * (X**2).sum(1, keepdims=True) / d) + 0.1 * rng.normal(size=(n, D))
    return X, Y


# (seed, n, d, D, C, gamma, epsilon): 1-D and multi-output problems, small enough for a fast test
CASES = [(0, 120, 3, 1, 3.0, 0.5, 0.2), (1, 150, 5, 3, 3.0, 0.2, 0.2), (2, 120, 14, 2, 10.0, 0.05, 0.1)]


@pytest.fixture(scope="module", params=CASES, ids=lambda c: f"seed{c[0]}-D{c[3]}")
def fitted(request):
    seed, n, d, D, C, gamma, eps = request.param
    X, Y = make_data(seed, n, d, D)
    Yfit = Y[:, 0] if D == 1 else Y
    model = KernelSVR(C=C, gamma=gamma, epsilon=eps).fit(X, Yfit)
    refs = [SVR(kernel="rbf", C=C, gamma=gamma, epsilon=eps, tol=1e-3).fit(X, Y[:, k]) for k in range(D)]
    return model, refs, X, Y


def test_predictions_match_sklearn(fitted):
    model, refs, X, Y = fitted
    rng = np.random.default_rng(7)
    Xq = np.concatenate([X, X + 0.1 * rng.normal(size=X.shape)])
    ours = model.predict(Xq).numpy().reshape(len(Xq), -1)
    for k, ref in enumerate(refs):
        err = np.abs(ours[:, k] - ref.predict(Xq)).max()
        assert err <= 1e-3 * Y[:, k].std(), f"output {k}: max error {err:.2e}, std {Y[:, k].std():.2f}"


def test_support_vector_counts_match_sklearn(fitted):
    model, refs, _, _ = fitted
    for k, ref in enumerate(refs):
        ours, theirs = int(model.n_support_[k]), int(ref.n_support_[0])
        assert abs(ours - theirs) <= 0.02 * theirs, f"output {k}: {ours} vs sklearn {theirs}"


def test_intercepts_match_sklearn(fitted):
    model, refs, _, Y = fitted
    for k, ref in enumerate(refs):
        assert abs(float(model.intercept[k]) - ref.intercept_[0]) <= 1e-3 * Y[:, k].std()


def test_kkt_conditions_hold_at_the_solution(fitted):
    """Each coefficient's residual r = y - f(x) obeys the epsilon-SVR KKT conditions up to tol."""
    model, _, X, Y = fitted
    C, eps, tol = float(model.C), float(model.epsilon), float(model.tol)
    r = torch.as_tensor(Y).reshape(len(X), -1) - model.predict(X).reshape(len(X), -1)
    beta = torch.zeros(model.n_outputs, len(X), dtype=torch.float64)
    # the support vectors are rows of X: map them back to their sample index
    idx = torch.cdist(model.support_vectors, torch.as_tensor(X)).argmin(1)
    beta[:, idx] = model.dual_coef
    assert torch.allclose(
        beta.sum(1), torch.zeros(model.n_outputs, dtype=torch.float64), atol=1e-9
    )  # equality constraint
    assert bool((beta.abs() <= C + 1e-12).all())
    r = r.T
    free_pos = (beta > 0) & (beta < C)
    free_neg = (beta < 0) & (beta > -C)
    assert bool(((r - eps).abs()[free_pos] <= tol).all())
    assert bool(((r + eps).abs()[free_neg] <= tol).all())
    assert bool((r.abs()[beta == 0] <= eps + tol).all())
    assert bool((r[beta == C] >= eps - tol).all())
    assert bool((r[beta == -C] <= -eps + tol).all())
    assert float(model.fit_info.kkt_violation.max()) < tol


def test_solver_steps_report_progress():
    X, Y = make_data(3, 100, 4, 2)
    model = KernelSVR(C=3.0, gamma=0.3, epsilon=0.2)
    solver = model.make_solver(X, Y)
    first = solver.step(20)
    assert first.iterations == 20 and not first.converged and first.status == "running"
    objs = [first.objective]
    while True:
        info = solver.step(200)
        objs.append(info.objective)
        if info.converged:
            break
    # the dual objective never increases; SMO decreases it strictly at every step
    assert all(bool((b <= a + 1e-12).all()) for a, b in zip(objs[:-1], objs[1:], strict=True))
    assert info.status == "converged" and bool((info.kkt_violation < 1e-3).all())
    final = model.finish(solver)
    assert torch.equal(final.n_support, model.n_support_)
    assert model.support_vectors.shape[0] == int((solver.beta != 0).any(0).sum())


def test_max_iter_is_reported():
    from torchcatch.exceptions import ConvergenceError

    X, Y = make_data(4, 80, 3, 1)
    with pytest.raises(ConvergenceError, match="did not reach tol"):
        KernelSVR(C=3.0, gamma=0.5, max_iter=5).fit(X, Y[:, 0])
    model = KernelSVR(C=3.0, gamma=0.5, max_iter=5).fit(X, Y[:, 0], check=False)
    assert model.fit_info.status == "max_iter" and model.fit_info.iterations == 5


@pytest.fixture(scope="module")
def model2():
    X, Y = make_data(5, 120, 4, 3)
    return KernelSVR(C=3.0, gamma=0.3, epsilon=0.2).fit(X, Y), X


def test_jacobian_matches_autograd_and_finite_differences(model2):
    model, X = model2
    x = torch.as_tensor(X[:6] + 0.05)
    J = model.jacobian(x)
    assert J.shape == (6, 3, 4)
    J_auto = torch.stack(
        [
            torch.autograd.grad(model(xr)[:, k].sum(), xr)[0]
            for xr in [x.clone().requires_grad_()]
            for k in range(3)
        ],
        1,
    )
    torch.testing.assert_close(J, J_auto, rtol=1e-10, atol=1e-10)
    h = 1e-6
    for a in range(4):
        dx = torch.zeros_like(x)
        dx[:, a] = h
        fd = (model(x + dx) - model(x - dx)) / (2 * h)
        torch.testing.assert_close(J[:, :, a], fd, rtol=1e-6, atol=1e-7)


def test_batched_equals_looped_and_shapes(model2):
    model, X = model2
    x = torch.as_tensor(X[:10] * 0.9)
    batched = model(x)
    looped = torch.stack([model(x[m]) for m in range(10)])
    torch.testing.assert_close(batched, looped, rtol=1e-12, atol=1e-12)
    assert model(x.reshape(2, 5, 4)).shape == (2, 5, 3)
    assert model(X[:3]).dtype == torch.float64  # numpy in, float64 out


def test_float32_agrees_with_float64(model2):
    model, X = model2
    x64 = torch.as_tensor(X[:50])
    y64, y32 = model(x64), model(x64.float())
    assert y32.dtype == torch.float32
    torch.testing.assert_close(y32.double(), y64, rtol=0, atol=1e-4 * float(y64.abs().max()))
    torch.testing.assert_close(model.jacobian(x64.float()).double(), model.jacobian(x64), rtol=0, atol=1e-3)


def test_one_dimensional_targets_give_vector_output():
    X, Y = make_data(6, 80, 3, 1)
    model = KernelSVR(C=3.0, gamma=0.5, epsilon=0.2).fit(X, Y[:, 0])
    assert model(X[:7]).shape == (7,)
    assert model.jacobian(X[:7]).shape == (7, 3)
    assert model(X[0]).shape == ()
    assert model.n_support_.shape == (1,)


def test_state_dict_and_file_round_trip(model2, tmp_path):
    model, X = model2
    x = torch.as_tensor(X[:5])
    fresh = KernelSVR()
    fresh.load_state_dict(model.state_dict())
    assert torch.equal(fresh(x), model(x))
    assert fresh.hyperparameters() == model.hyperparameters()
    assert torch.equal(KernelSVR.from_state_dict(model.state_dict())(x), model(x))
    path = model.save(tmp_path / "svr.safetensors", meta={"object": "bottle"})
    loaded = KernelSVR.load(path, expect={"object": "bottle"})
    assert torch.equal(loaded(x), model(x)) and torch.equal(loaded.n_support_, model.n_support_)
    with pytest.raises(ModelFileError, match="made for object 'bottle', expected 'box'"):
        KernelSVR.load(path, expect={"object": "box"})
    other = save_model(tmp_path / "gmm.safetensors", {"w": torch.ones(2)}, kind="gmm")
    with pytest.raises(ModelFileError, match="holds a 'gmm' model, expected 'kernel_svr'"):
        KernelSVR.load(other)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"C": 0.0}, "C must be a positive"),
        ({"gamma": -1.0}, "gamma must be a positive"),
        ({"gamma": float("nan")}, "gamma must be a positive"),
        ({"epsilon": -0.1}, "epsilon must be a non-negative"),
        ({"max_iter": 0}, "max_iter must be a positive int"),
    ],
)
def test_bad_hyperparameters(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        KernelSVR(**kwargs)


def test_bad_training_data():
    X, Y = make_data(8, 30, 3, 2)
    model = KernelSVR()
    with pytest.raises(ShapeError, match=r"X must be \(N, d\), got shape \(30,\)"):
        model.fit(X[:, 0], Y)
    with pytest.raises(ShapeError, match="Y has 29 rows but X has 30"):
        model.fit(X, Y[:29])
    with pytest.raises(ShapeError, match=r"Y must be \(N,\) or \(N, D\)"):
        model.fit(X, Y[:, :, None])
    Xn = X.copy()
    Xn[3, 1] = np.nan
    with pytest.raises(DataError, match="X holds 1 NaN or infinite"):
        model.fit(Xn, Y)
    Yi = Y.copy()
    Yi[0, 0] = np.inf
    with pytest.raises(DataError, match="Y holds 1 NaN or infinite"):
        model.fit(X, Yi)
    with pytest.raises(ConfigError, match="max_kernel_mb"):
        KernelSVR(max_kernel_mb=1e-6).fit(X, Y)
    assert not model.fitted  # nothing half-fitted after a refused call


def test_predict_before_fit_and_wrong_width():
    with pytest.raises(NotFittedError, match="not fitted"):
        KernelSVR().predict(np.zeros((2, 3)))
    X, Y = make_data(9, 40, 3, 1)
    model = KernelSVR(C=1.0, gamma=0.5, epsilon=0.2).fit(X, Y[:, 0])
    with pytest.raises(ShapeError, match=r"X must be \(\.\.\., 3\), got shape \(2, 4\)"):
        model.predict(np.zeros((2, 4)))


@pytest.mark.parametrize("with_upper", [False, True])
def test_compiled_solver_takes_the_torch_solvers_steps(with_upper):
    from torchcatch.kernels.solver import SVRSolver, rbf_kernel

    X, Y = make_data(5, 150, 4, 3)
    X, Y = torch.as_tensor(X, dtype=torch.float64), torch.as_tensor(Y, dtype=torch.float64)
    K = rbf_kernel(X, X, 0.3)
    upper = None
    if with_upper:  # a cross-validation fold: samples with bound 0 are out of the problem
        upper = torch.full((3, 150), 10.0, dtype=torch.float64)
        upper[:, ::4] = 0.0
    args = (
        K,
        Y.T.contiguous(),
        torch.tensor([1.0, 3.0, 10.0]),
        torch.tensor([0.05, 0.1, 0.2]),
        1e-3,
        100_000,
    )
    ref = SVRSolver(*args, upper=upper, backend="torch")
    fast = SVRSolver(*args, upper=upper, backend="numba")
    assert ref.backend == "torch" and fast.backend == "numba"
    partial = fast.step(25)  # the same iteration budget semantics: 25 steps per problem at most
    assert partial.iterations == 25 and partial.status == "running"
    a, b = ref.step(100_000), fast.step(100_000)
    assert a.converged and b.converged
    # The same steps up to rounding (TorchScript's fused ops round differently), which shifts the late
    # iterates a little: both end within the KKT tolerance of the optimum, at the same objective.
    assert bool(((fast.steps - ref.steps).abs() <= 0.05 * ref.steps).all())
    torch.testing.assert_close(b.objective, a.objective, atol=0, rtol=1e-6)
    torch.testing.assert_close(fast.predictions(), ref.predictions(), atol=2e-3, rtol=0)
    assert bool(((b.n_support - a.n_support).abs() <= 0.02 * a.n_support + 1).all())
    assert bool((b.kkt_violation < 1e-3).all())
    with pytest.raises(ValueError, match="unknown backend 'jax'; known: auto, numba, torch"):
        SVRSolver(*args, backend="jax")
