"""Batched per-problem bounds and the grouped cross-validated grid search, against separate fits and sklearn."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from sklearn.svm import SVR

from torchcatch.exceptions import ConfigError, DataError, ShapeError
from torchcatch.kernels import KernelSVR, SVRSolver, rbf_kernel
from torchcatch.kernels.grid import GridSearch, grid_search_cv, group_folds

torch.set_num_threads(1)


def make_data(seed: int, n: int = 120, d: int = 3, D: int = 2, per_group: int = 10):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-2, 2, (n, d))
    Y = 3.0 * np.sin(X @ rng.normal(size=(d, D))) + 0.1 * rng.normal(size=(n, D))
    groups = np.arange(n) // per_group
    return X, Y, groups


def support_indices(model: KernelSVR, X: np.ndarray) -> list[set[int]]:
    idx = torch.cdist(model.support_vectors, torch.as_tensor(X)).argmin(1)
    return [set(idx[model.dual_coef[k] != 0].tolist()) for k in range(model.n_outputs)]


@pytest.mark.parametrize("seed", [0, 1])
def test_group_folds_never_split_a_group_and_balance(seed):
    groups = np.repeat(np.random.default_rng(seed).permutation(23), np.arange(23) % 4 + 5)
    folds = group_folds(groups, 5, seed)
    for gid in np.unique(groups):
        assert len(torch.unique(folds[torch.as_tensor(groups == gid)])) == 1
    sizes = torch.bincount(folds, minlength=5)
    assert int(sizes.max() - sizes.min()) <= 8  # the largest group has 8 samples
    assert torch.equal(folds, group_folds(groups, 5, seed))
    assert not torch.equal(folds, group_folds(groups, 5, seed + 10))


def test_per_sample_bounds_equal_separate_fits():
    """Each row of one batched solve (own C, epsilon, held-out samples) is the fit on its training samples."""
    X, Y, _ = make_data(2)
    K = rbf_kernel(torch.as_tensor(X), torch.as_tensor(X), 0.5)
    rng = np.random.default_rng(3)
    keep = [rng.random(len(X)) < 0.7 for _ in range(3)]
    Cs, eps = [1.0, 4.0, 2.0], [0.2, 0.1, 0.3]
    upper = torch.as_tensor(np.stack(keep), dtype=torch.float64) * 1e9  # only C binds inside
    targets = torch.as_tensor(np.stack([Y[:, 0], Y[:, 1], Y[:, 0]]))
    C64, eps64 = (
        torch.tensor(Cs, dtype=torch.float64),
        torch.tensor(eps, dtype=torch.float64),
    )  # 0.1, not float32 0.1
    # Solved to 1e-8 (both here and in the separate fits): at 1e-3 each solve stops at its own approximate
    # point, and a near-tie in the pair selection (the compiled solver's rounding depends on the CPU)
    # moved the predictions by ~1e-3.
    solver = SVRSolver(K, targets, C64, eps64, 1e-8, 10**6, upper=upper)
    info = solver.step(10**6)
    assert info.converged and info.n_running == 0
    pred = solver.predictions()
    for b, (tr, C, e, d) in enumerate(zip(keep, Cs, eps, [0, 1, 0], strict=True)):
        model = KernelSVR(C=C, gamma=0.5, epsilon=e, tol=1e-8).fit(X[tr], Y[tr, d])
        assert bool((solver.beta[b, ~torch.as_tensor(tr)] == 0).all())  # held out: never moved
        sv_rows = set(np.flatnonzero(tr)[sorted(support_indices(model, X[tr])[0])].tolist())
        assert set(torch.nonzero(solver.beta[b]).squeeze(1).tolist()) == sv_rows
        # the gradient accumulates roundoff over the steps: 1e-6 of outputs of size ~3
        torch.testing.assert_close(pred[b], model.predict(X), rtol=0, atol=1e-6)
        ref = SVR(kernel="rbf", C=C, gamma=0.5, epsilon=e, tol=1e-3).fit(X[tr], Y[tr, d])
        va = ~tr
        err = np.abs(pred[b].numpy()[va] - ref.predict(X[va])).max()
        assert err <= 1e-3 * Y[:, d].std(), f"row {b}: held-out error vs sklearn {err:.2e}"


@pytest.fixture(scope="module")
def grid_case():
    X, Y, groups = make_data(4)
    grid = {"Cs": [1.0, 5.0], "gammas": [0.3, 1.0], "epsilons": [0.1, 0.3]}
    return X, Y, groups, grid, grid_search_cv(X, Y, groups, n_folds=3, seed=0, **grid)


def test_grid_matches_separate_fits_per_fold(grid_case):
    X, Y, groups, _, res = grid_case
    folds = res.folds.numpy()
    assert len(res.candidates) == 8 and res.val_mse.shape == (8, 2) and res.converged
    for k in (0, 3, 5, 6):  # every gamma, C and epsilon appears among these
        cand = res.candidates[k]
        sse = np.zeros(2)
        for f in range(3):
            tr, va = folds != f, folds == f
            sse += ((KernelSVR(**cand).fit(X[tr], Y[tr]).predict(X[va]).numpy() - Y[va]) ** 2).sum(0)
        # Both solves stop at the KKT tolerance, on different iterates (batched vs one problem at a
        # time); their validation errors agree to well below the spread across candidates.
        np.testing.assert_allclose(res.val_mse[k].numpy(), sse / len(X), rtol=1e-3)
    assert res.best_index == int(res.val_mse_mean.argmin())
    assert res.best == res.candidates[res.best_index]
    assert len(res.iterations) == 2 and len(res.seconds_per_gamma) == 2


def test_grid_folds_keep_throws_whole(grid_case):
    _, _, groups, _, res = grid_case
    for gid in np.unique(groups):
        assert len(torch.unique(res.folds[torch.as_tensor(groups == gid)])) == 1
    assert torch.equal(res.folds, group_folds(groups, 3, 0))


def test_grid_is_stepable_and_reports_progress(grid_case):
    X, Y, groups, grid, res = grid_case
    search = GridSearch(X, Y, groups, n_folds=3, seed=0, **grid)
    first = search.step(10)
    assert first.gamma_index == 0 and first.iterations == 10 and first.n_problems == 2 * 2 * 3 * 2
    assert 0 < first.n_running <= first.n_problems and first.kkt_violation >= 1e-3
    with pytest.raises(ConfigError, match="grid search not finished"):
        search.result()
    while not search.step(500).done:
        pass
    torch.testing.assert_close(search.result().val_mse, res.val_mse, rtol=0, atol=0)


def test_grid_bad_input():
    X, Y, groups = make_data(5, n=40)
    ok = {"Cs": [1.0], "gammas": [0.5], "epsilons": [0.1]}
    with pytest.raises(ConfigError, match="gammas must hold positive finite numbers, got -1.0"):
        grid_search_cv(X, Y, groups, **{**ok, "gammas": [0.5, -1.0]})
    with pytest.raises(ConfigError, match="Cs must be a non-empty list"):
        grid_search_cv(X, Y, groups, **{**ok, "Cs": []})
    with pytest.raises(ConfigError, match=r"n_folds must be an int in \[2, 4\]"):
        grid_search_cv(X, Y, groups, n_folds=5, **ok)
    with pytest.raises(ShapeError, match=r"groups must be \(40,\)"):
        grid_search_cv(X, Y, groups[:-1], **ok)
    Xn = X.copy()
    Xn[0, 0] = np.nan
    with pytest.raises(DataError, match="X holds 1 NaN"):
        grid_search_cv(Xn, Y, groups, **ok)
    with pytest.raises(ShapeError, match=r"upper must be \(2, 40\)"):
        K = rbf_kernel(torch.as_tensor(X), torch.as_tensor(X), 0.5)
        SVRSolver(K, torch.as_tensor(Y.T), 1.0, 0.1, 1e-3, 10, upper=torch.ones(2, 39))
