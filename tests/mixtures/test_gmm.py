"""Tests of torchcatch.mixtures: EM against ground truth and sklearn, densities against references,
the closed-form operations (marginal, GMR, eq. 5-7 transform, eq. 8-10 product) against their
defining identities, and the error paths of issue 6's "Bad input"."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation
from scipy.stats import multivariate_normal
from sklearn.mixture import GaussianMixture as SkGaussianMixture
from threadpoolctl import threadpool_limits
from torch.distributions import Categorical, MixtureSameFamily, MultivariateNormal

from torchcatch.exceptions import (
    ConfigError,
    ConvergenceError,
    DataError,
    ModelFileError,
    NotFittedError,
    ShapeError,
    UnknownNameError,
)
from torchcatch.io import save_model
from torchcatch.mixtures import GaussianMixture, MixtureParams

F64 = torch.float64


@pytest.fixture(autouse=True)
def one_thread():
    """One torch and one BLAS thread: the machine is shared, and sklearn's BLAS threads contend."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    with threadpool_limits(limits=1):
        yield
    torch.set_num_threads(before)


# ---------------------------------------------------------------------------------------- helpers
def random_mixture(K: int, D: int, seed: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    w = torch.rand(K, generator=g, dtype=F64) + 0.3
    w = w / w.sum()
    mu = 2.0 * torch.randn(K, D, generator=g, dtype=F64)
    A = torch.randn(K, D, D, generator=g, dtype=F64) * 0.5
    cov = A @ A.mT + 0.1 * torch.eye(D, dtype=F64)
    return w, mu, cov


def sample_mixture(w, mu, cov, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    labels = rng.choice(len(w), size=n, p=np.asarray(w))
    out = np.empty((n, mu.shape[1]))
    for k in range(len(w)):
        idx = labels == k
        out[idx] = rng.multivariate_normal(np.asarray(mu[k]), np.asarray(cov[k]), size=idx.sum())
    return out


def pose_samples(n: int, seed: int, n_clusters: int = 3) -> np.ndarray:
    """Clustered 9-D pose vectors [p; R[:,0]; R[:,1]]."""
    rng = np.random.default_rng(seed)
    label = rng.choice(n_clusters, size=n)
    centers = rng.normal(scale=0.3, size=(n_clusters, 3))
    base = Rotation.random(n_clusters, random_state=rng)
    pos = centers[label] + rng.normal(scale=0.05, size=(n, 3))
    R = (base[label] * Rotation.from_rotvec(rng.normal(scale=0.3, size=(n, 3)))).as_matrix()
    return np.concatenate([pos, R[:, :, 0], R[:, :, 1]], axis=1)


def omega(R: torch.Tensor) -> torch.Tensor:
    return torch.block_diag(R, R, R)


def rotation(seed: int) -> torch.Tensor:
    return torch.as_tensor(Rotation.random(random_state=seed).as_matrix(), dtype=F64)


@pytest.fixture
def fitted_2d() -> tuple[GaussianMixture, np.ndarray]:
    w = torch.tensor([0.2, 0.3, 0.5], dtype=F64)
    mu = torch.tensor([[0.0, 0.0], [4.0, 0.0], [0.0, 4.0]], dtype=F64)
    cov = torch.tensor(
        [[[0.5, 0.2], [0.2, 0.3]], [[0.3, -0.1], [-0.1, 0.6]], [[0.4, 0.0], [0.0, 0.4]]], dtype=F64
    )
    X = sample_mixture(w, mu, cov, 1500, seed=0)
    gmm = GaussianMixture(3, seed=0)
    gmm.fit(X)
    return gmm, X


# ---------------------------------------------------------------------------------------- EM
def test_fit_recovers_known_mixture():
    w = torch.tensor([0.2, 0.3, 0.5], dtype=F64)
    mu = torch.tensor([[0.0, 0.0, 0.0], [4.0, 0.0, 1.0], [0.0, 4.0, -1.0]], dtype=F64)
    _, _, cov = random_mixture(3, 3, seed=1)
    X = sample_mixture(w, mu, cov, 4000, seed=2)
    gmm = GaussianMixture(3, seed=0)
    info = gmm.fit(X)
    assert info.converged and info.status == "converged"
    order = torch.cdist(mu, gmm.means.detach()).argmin(1)
    assert sorted(order.tolist()) == [0, 1, 2]
    # Sampling error: mean std <= sqrt(max var / n_k) ~ 0.03; bounds are ~5 standard errors.
    assert (gmm.weights.detach()[order] - w).abs().max() < 0.03
    assert (gmm.means.detach()[order] - mu).abs().max() < 0.15
    assert (gmm.covariances.detach()[order] - cov).abs().max() < 0.15


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_em_matches_sklearn_from_same_initialization(seed):
    w, mu, cov = random_mixture(4, 3, seed)
    X = sample_mixture(w, mu, cov, 2000, seed)
    rng = np.random.default_rng(seed)
    w0 = np.full(4, 0.25)
    m0 = X[rng.choice(len(X), 4, replace=False)]
    c0 = np.stack([np.eye(3)] * 4)
    sk = SkGaussianMixture(
        4,
        covariance_type="full",
        tol=1e-3,
        max_iter=100,
        reg_covar=1e-6,
        weights_init=w0,
        means_init=m0,
        precisions_init=np.linalg.inv(c0),
    ).fit(X)
    gmm = GaussianMixture.from_parameters(w0, m0, c0, tol=1e-3, max_iter=100, reg_covar=1e-6)
    info = gmm.fit(X, init="current")
    ours, ref = gmm.score(X), sk.score(X)
    assert abs(ours - ref) <= 0.005 * abs(ref)  # the bound
    assert abs(ours - ref) < 1e-8  # in fact the same iterates
    assert info.n_iter == sk.n_iter_
    assert info.mean_log_likelihood == pytest.approx(sk.lower_bound_, abs=1e-9)
    np.testing.assert_allclose(gmm.means.detach().numpy(), sk.means_, atol=1e-7)
    np.testing.assert_allclose(gmm.covariances.detach().numpy(), sk.covariances_, atol=1e-7)


def test_kmeanspp_initialization_is_seeded_and_sklearn_agrees_from_it():
    w, mu, cov = random_mixture(5, 4, seed=3)
    X = sample_mixture(w, mu, cov, 3000, seed=3)
    a, b, c = GaussianMixture(5, seed=7), GaussianMixture(5, seed=7), GaussianMixture(5, seed=8)
    for g in (a, b, c):
        g.init_em(X)
    assert torch.equal(a.means, b.means)
    assert not torch.equal(a.means, c.means)
    w0, m0, c0 = (t.detach().numpy() for t in (a.weights, a.means, a.covariances))
    sk = SkGaussianMixture(
        5, tol=1e-3, weights_init=w0, means_init=m0, precisions_init=np.linalg.inv(c0)
    ).fit(X)
    info = a.fit(X, init="current")
    assert info.n_iter == sk.n_iter_
    assert a.score(X) == pytest.approx(sk.score(X), rel=1e-9)


def test_em_steps_increase_likelihood_and_fit_equals_manual_loop():
    w, mu, cov = random_mixture(3, 2, seed=4)
    X = torch.as_tensor(sample_mixture(w, mu, cov, 1000, seed=4))
    manual = GaussianMixture(3, seed=1, tol=1e-6)
    state = manual.init_em(X)
    assert state.iteration == 0 and state.mean_log_likelihood == -math.inf
    lls = []
    for _ in range(200):
        info = manual.em_step(X)
        lls.append(info.mean_log_likelihood)
        if info.converged:
            break
    assert info.converged and info.iteration == len(lls)
    assert all(
        b >= a - 1e-12 for a, b in zip(lls, lls[1:], strict=False)
    )  # EM never decreases the likelihood
    auto = GaussianMixture(3, seed=1, tol=1e-6)
    fit = auto.fit(X)
    assert fit.history == lls and fit.n_iter == len(lls)
    assert torch.equal(auto.means, manual.means)


def test_max_iter_reports_not_converged():
    w, mu, cov = random_mixture(3, 2, seed=5)
    X = sample_mixture(w, mu, cov, 800, seed=5)
    info = GaussianMixture(3, tol=0.0, max_iter=3).fit(X)
    assert not info.converged and info.status == "max_iter" and info.n_iter == 3 and len(info.history) == 3


def test_chunked_em_and_log_prob_equal_unchunked():
    w, mu, cov = random_mixture(3, 3, seed=6)
    X = sample_mixture(w, mu, cov, 1500, seed=6)
    big = GaussianMixture(3, seed=2)
    small = GaussianMixture(3, seed=2, chunk_size=211)
    big.fit(X)
    small.fit(X)
    torch.testing.assert_close(small.means, big.means, rtol=0, atol=1e-10)
    torch.testing.assert_close(small.log_prob(X), big.log_prob(X), rtol=0, atol=1e-9)


def test_bic_selects_true_number_of_components():
    w = torch.tensor([0.3, 0.3, 0.4], dtype=F64)
    mu = torch.tensor([[0.0, 0.0], [5.0, 0.0], [0.0, 5.0]], dtype=F64)
    cov = torch.eye(2, dtype=F64).expand(3, 2, 2) * 0.5
    X = sample_mixture(w, mu, cov, 900, seed=7)
    bics = []
    for k in range(1, 6):
        g = GaussianMixture(k, seed=0)
        g.fit(X)
        bics.append(g.bic(X))
    assert int(np.argmin(bics)) + 1 == 3
    sk = SkGaussianMixture(3, max_iter=1).fit(X)
    assert GaussianMixture(3, dim=2).n_free_parameters == sk._n_parameters()


# ---------------------------------------------------------------------------------------- densities
def test_log_prob_matches_torch_distributions_and_scipy():
    w, mu, cov = random_mixture(4, 3, seed=8)
    gmm = GaussianMixture.from_parameters(w, mu, cov)
    x = torch.randn(200, 3, dtype=F64) * 3
    ref = MixtureSameFamily(Categorical(probs=w), MultivariateNormal(mu, covariance_matrix=cov)).log_prob(x)
    torch.testing.assert_close(gmm.log_prob(x), ref, rtol=1e-10, atol=1e-10)
    dens = sum(
        float(w[k]) * multivariate_normal(mu[k].numpy(), cov[k].numpy()).pdf(x.numpy()) for k in range(4)
    )
    np.testing.assert_allclose(gmm.log_prob(x.numpy()).detach().numpy(), np.log(dens), rtol=1e-10)
    torch.testing.assert_close(gmm.to_distribution().log_prob(x), ref)
    assert gmm.log_prob(x.reshape(20, 10, 3)).shape == (20, 10)


def test_predict_proba_matches_sklearn(fitted_2d):
    gmm, X = fitted_2d
    sk = SkGaussianMixture(3, max_iter=1)
    sk.fit(X)  # only to build the object; its parameters are then replaced by ours
    sk.weights_, sk.means_ = gmm.weights.detach().numpy(), gmm.means.detach().numpy()
    sk.precisions_cholesky_ = gmm.precision_cholesky.detach().numpy()
    np.testing.assert_allclose(gmm.predict_proba(X).detach().numpy(), sk.predict_proba(X), atol=1e-10)
    np.testing.assert_allclose(gmm.score(X), sk.score(X), rtol=1e-12)
    torch.testing.assert_close(gmm.predict_proba(X).sum(-1), torch.ones(len(X), dtype=F64))


def test_sample_moments():
    w, mu, cov = random_mixture(3, 2, seed=9)
    gmm = GaussianMixture.from_parameters(w, mu, cov)
    n = 200_000
    s = gmm.sample(n, generator=torch.Generator().manual_seed(0))
    mean = (w[:, None] * mu).sum(0)
    total = (w[:, None, None] * (cov + mu[:, :, None] * mu[:, None, :])).sum(0) - torch.outer(mean, mean)
    se = torch.sqrt(torch.diagonal(total) / n)
    assert ((s.mean(0) - mean).abs() < 5 * se).all()
    assert (torch.cov(s.T) - total).abs().max() < 0.05 * total.abs().max()
    assert torch.equal(
        gmm.sample(5, torch.Generator().manual_seed(1)), gmm.sample(5, torch.Generator().manual_seed(1))
    )


def test_gradients_reach_every_parameter_and_match_finite_differences():
    w, mu, cov = random_mixture(3, 2, seed=10)
    gmm = GaussianMixture.from_parameters(w, mu, cov)
    x = torch.randn(30, 2, dtype=F64, requires_grad=True)
    gmm.log_prob(x).sum().backward()
    for name, p in gmm.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0, name
    assert torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0

    names = [n for n, _ in gmm.named_parameters()]
    values = tuple(p.detach().clone().requires_grad_(True) for _, p in gmm.named_parameters())
    x0 = torch.randn(5, 2, dtype=F64, requires_grad=True)

    def f(xx, *params):
        return torch.func.functional_call(gmm, dict(zip(names, params, strict=True)), (xx,))

    assert torch.autograd.gradcheck(f, (x0, *values))


def test_density_gradient_is_eq11():
    w, mu, cov = random_mixture(4, 3, seed=11)
    gmm = GaussianMixture.from_parameters(w, mu, cov)
    x = (mu[0] + 0.3).clone().requires_grad_(True)
    (dens_grad,) = torch.autograd.grad(gmm.log_prob(x).exp(), x)
    xn = x.detach().numpy()
    normals = torch.tensor(
        [multivariate_normal(mu[k].numpy(), cov[k].numpy()).pdf(xn) for k in range(4)], dtype=F64
    )
    eq11 = -(w[:, None] * torch.linalg.solve(cov, (x.detach() - mu)) * normals[:, None]).sum(0)
    torch.testing.assert_close(dens_grad, eq11, rtol=1e-9, atol=1e-14)


def test_float32_matches_float64(fitted_2d):
    gmm, X = fitted_2d
    g32 = GaussianMixture(3).to(torch.float32)
    g32.load_state_dict(gmm.state_dict())
    assert g32.dtype == torch.float32 and g32.log_prob(X).dtype == torch.float32
    torch.testing.assert_close(g32.log_prob(X).double(), gmm.log_prob(X), rtol=1e-5, atol=1e-5)
    fit32 = GaussianMixture(3, seed=0, dtype=torch.float32)
    fit32.fit(X)
    assert fit32.means.dtype == torch.float32
    assert fit32.score(X) == pytest.approx(gmm.score(X), rel=1e-5)


# ---------------------------------------------------------------------------------------- marginal, GMR
def two_component_2d() -> tuple[np.ndarray, np.ndarray, np.ndarray, GaussianMixture]:
    w = np.array([0.3, 0.7])
    mu = np.array([[0.0, 0.0], [2.0, 1.0]])
    cov = np.array([[[1.0, 0.5], [0.5, 2.0]], [[0.5, -0.2], [-0.2, 0.3]]])
    return w, mu, cov, GaussianMixture.from_parameters(w, mu, cov)


def test_marginal_closed_form():
    w, mu, cov, gmm = two_component_2d()
    y = np.linspace(-3, 4, 15)
    ref = np.log(sum(w[k] * multivariate_normal(mu[k, 1], cov[k, 1, 1]).pdf(y) for k in range(2)))
    marg = gmm.marginal([1])
    assert marg.dim == 1 and marg.n_components == 2
    np.testing.assert_allclose(marg.log_prob(y[:, None]).detach().numpy(), ref, rtol=1e-12)


def test_gmr_closed_form():
    w, mu, cov, gmm = two_component_2d()
    x = np.array([-1.0, 0.8, 2.5])
    h = np.stack([w[k] * multivariate_normal(mu[k, 0], cov[k, 0, 0]).pdf(x) for k in range(2)], axis=1)
    h /= h.sum(1, keepdims=True)
    cm = np.stack([mu[k, 1] + cov[k, 1, 0] / cov[k, 0, 0] * (x - mu[k, 0]) for k in range(2)], axis=1)
    cv = np.array([cov[k, 1, 1] - cov[k, 1, 0] ** 2 / cov[k, 0, 0] for k in range(2)])
    mean = (h * cm).sum(1)
    var = (h * (cv + cm**2)).sum(1) - mean**2
    reg = gmm.regress(x[:, None], dims_in=[0], dims_out=[1])
    np.testing.assert_allclose(reg.mean[:, 0].detach().numpy(), mean, rtol=1e-12)
    np.testing.assert_allclose(reg.covariance[:, 0, 0].detach().numpy(), var, rtol=1e-12)
    np.testing.assert_allclose(reg.mixture.weights.detach().numpy(), h, rtol=1e-12)
    np.testing.assert_allclose(
        reg.mixture.covariances[:, :, 0, 0].detach().numpy(), np.broadcast_to(cv, (3, 2))
    )


def test_condition_is_joint_over_marginal_in_9d():
    w, mu, cov = random_mixture(4, 9, seed=12)
    gmm = GaussianMixture.from_parameters(w, mu, cov)
    pts = gmm.sample(6, torch.Generator().manual_seed(2))
    cond = gmm.condition([0, 1, 2], pts[:, :3])  # orientation given position, batched over 6 positions
    assert cond.batch_shape == (6,) and cond.dim == 6
    lhs = cond.log_prob(pts[:, 3:])
    rhs = gmm.log_prob(pts) - gmm.marginal([0, 1, 2]).log_prob(pts[:, :3])
    torch.testing.assert_close(lhs, rhs, rtol=1e-10, atol=1e-10)
    # dims in any order, with some dimensions integrated out
    part = gmm.condition([4, 0], pts[:, [4, 0]], dims_out=[7, 2])
    joint = gmm.marginal([4, 0, 7, 2])
    rhs = joint.log_prob(pts[:, [4, 0, 7, 2]]) - joint.marginal([0, 1]).log_prob(pts[:, [4, 0]])
    torch.testing.assert_close(part.log_prob(pts[:, [7, 2]]), rhs, rtol=1e-10, atol=1e-10)


# ---------------------------------------------------------------------------------------- transform, product
def test_transformed_density_identity_and_batch():
    w, mu, cov = random_mixture(3, 9, seed=13)
    gmm = GaussianMixture.from_parameters(w, mu, cov)
    R, p = rotation(0), torch.tensor([0.3, -0.2, 1.0], dtype=F64)
    moved = gmm.transformed(R, p)
    x = gmm.sample(50, torch.Generator().manual_seed(3))
    P = torch.cat([p, torch.zeros(6, dtype=F64)])
    torch.testing.assert_close(moved.log_prob(x @ omega(R).T + P), gmm.log_prob(x), rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(moved.means, mu @ omega(R).T + P)
    torch.testing.assert_close(moved.covariances, omega(R) @ cov @ omega(R).T)
    # batched over T poses equals one pose at a time
    Rs = torch.stack([rotation(s) for s in range(4)])
    ps = torch.randn(4, 3, dtype=F64)
    batch = gmm.to_params().transformed(Rs, ps)
    assert batch.batch_shape == (4,)
    for t in range(4):
        one = gmm.transformed(Rs[t], ps[t])
        torch.testing.assert_close(batch[t].log_prob(x), one.log_prob(x), rtol=1e-10, atol=1e-10)
    assert batch.log_prob(x[:4]).shape == (4,)  # one point per pose
    assert batch.log_prob(x[:, None, :]).shape == (50, 4)  # every point against every pose


def test_transformed_equals_refit_on_transformed_samples():
    X = torch.as_tensor(pose_samples(900, seed=0))
    R, p = rotation(5), torch.tensor([0.5, 0.1, 0.8], dtype=F64)
    P = torch.cat([p, torch.zeros(6, dtype=F64)])
    gmm = GaussianMixture(3, seed=0)
    gmm.fit(X)
    refit = GaussianMixture(3, seed=0)
    refit.fit(X @ omega(R).T + P)  # k-means++ and EM are equivariant under a rigid motion
    moved = gmm.transformed(R, p)
    test = torch.as_tensor(pose_samples(200, seed=1)) @ omega(R).T + P
    torch.testing.assert_close(moved.log_prob(test), refit.log_prob(test), rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(moved.means, refit.means, rtol=0, atol=1e-8)


def test_transformed_keeps_threshold():
    X = pose_samples(600, seed=2)
    gmm = GaussianMixture(3, seed=0)
    gmm.fit(X)
    gmm.fit_threshold(X, 0.01)
    R, p = rotation(1), torch.tensor([1.0, 0.0, 0.5], dtype=F64)
    moved = gmm.transformed(R, p)
    Xm = torch.as_tensor(X) @ omega(R).T + torch.cat([p, torch.zeros(6, dtype=F64)])
    assert moved.log_threshold == gmm.log_threshold
    ll = gmm.log_prob(X)
    torch.testing.assert_close(moved.log_prob(Xm), ll, rtol=1e-10, atol=1e-10)
    clear = (ll - gmm.log_threshold).abs() > 1e-8  # the sample that defines the threshold is a tie
    assert torch.equal(moved.accepts(Xm)[clear], gmm.accepts(X)[clear])


def test_transformed_rejects_bad_rotations():
    w, mu, cov = random_mixture(2, 9, seed=14)
    gmm = GaussianMixture.from_parameters(w, mu, cov)
    p = torch.zeros(3, dtype=F64)
    skewed = rotation(0) + 1e-3
    with pytest.raises(DataError, match=r"R is not orthonormal: max \|R\^T R - I\| = .* > 0.0001"):
        gmm.transformed(skewed, p)
    with pytest.raises(DataError, match="reflection"):
        gmm.transformed(-rotation(0), p)
    with pytest.raises(DataError, match="not orthonormal"):
        gmm.to_params().transformed(torch.stack([rotation(0), skewed]), torch.zeros(2, 3, dtype=F64))
    with pytest.raises(ShapeError, match="for a batch use"):
        gmm.transformed(torch.stack([rotation(0)] * 2), torch.zeros(2, 3))
    w, mu, cov = random_mixture(2, 3, seed=14)
    with pytest.raises(ShapeError, match="9-D pose mixture"):
        GaussianMixture.from_parameters(w, mu, cov).transformed(rotation(0), p)
    # an orthonormal-within-tolerance rotation is accepted
    gmm.transformed(rotation(0) + 1e-6, p)


def test_product_is_pointwise_product_of_densities():
    a = GaussianMixture.from_parameters(*random_mixture(2, 3, seed=15))
    b = GaussianMixture.from_parameters(*random_mixture(3, 3, seed=16))
    prod, log_z = a.product(b)
    assert prod.n_components == 6
    x = torch.randn(100, 3, dtype=F64) * 2
    diff = prod.log_prob(x) - a.log_prob(x) - b.log_prob(x)
    assert diff.std() < 1e-10  # constant over x
    torch.testing.assert_close(diff, -log_z.expand(100), rtol=0, atol=1e-10)


def test_product_components_are_eq8_to_10():
    wa, ma, ca = random_mixture(2, 4, seed=17)
    wb, mb, cb = random_mixture(3, 4, seed=18)
    prod = (
        MixtureParams.from_covariances(wa, ma, ca).product(MixtureParams.from_covariances(wb, mb, cb)).mixture
    )
    raw = []
    for k in range(2):
        for l in range(3):
            S = torch.linalg.inv(torch.linalg.inv(ca[k]) + torch.linalg.inv(cb[l]))  # eq. 8
            m = S @ torch.linalg.solve(ca[k], ma[k]) + S @ torch.linalg.solve(cb[l], mb[l])  # eq. 9
            torch.testing.assert_close(prod.covariances[k * 3 + l], S, rtol=1e-10, atol=1e-12)
            torch.testing.assert_close(prod.means[k * 3 + l], m, rtol=1e-10, atol=1e-12)
            # eq. 10
            raw.append(wa[k] * wb[l] * MultivariateNormal(mb[l], ca[k] + cb[l]).log_prob(ma[k]).exp())
    raw = torch.stack(raw)
    torch.testing.assert_close(prod.weights, raw / raw.sum(), rtol=1e-10, atol=1e-14)


def test_batched_transform_then_product_equals_looped():
    grasp = GaussianMixture.from_parameters(*random_mixture(3, 9, seed=19))
    reach = GaussianMixture.from_parameters(*random_mixture(4, 9, seed=20))
    Rs = torch.stack([rotation(s) for s in range(5)])
    ps = torch.randn(5, 3, dtype=F64)
    joint = grasp.to_params().transformed(Rs, ps).product(reach.to_params())
    assert joint.mixture.batch_shape == (5,) and joint.mixture.n_components == 12
    x = torch.randn(5, 9, dtype=F64)
    for t in range(5):
        one, log_z = grasp.transformed(Rs[t], ps[t]).product(reach)
        torch.testing.assert_close(joint.mixture[t].log_prob(x[t]), one.log_prob(x[t]), rtol=1e-9, atol=1e-9)
        torch.testing.assert_close(joint.log_normalizer[t], log_z, rtol=1e-10, atol=1e-10)


# ---------------------------------------------------------------------------------------- threshold, files
def test_threshold_quantile(fitted_2d):
    gmm, X = fitted_2d
    value = gmm.fit_threshold(X, quantile=0.01)
    ll = gmm.log_prob(X).detach().numpy()
    assert value == pytest.approx(np.quantile(ll, 0.01, method="lower"), abs=0)
    accepted = gmm.accepts(X)
    assert accepted.dtype == torch.bool and accepted.float().mean() >= 0.99
    assert accepted.float().mean() < 0.995
    far = torch.tensor([[50.0, 50.0]], dtype=F64)
    assert not gmm.accepts(far).item()


def test_state_dict_and_file_round_trip(fitted_2d, tmp_path):
    gmm, X = fitted_2d
    gmm.fit_threshold(X)
    lazy = GaussianMixture(3)  # dim=None takes the dimension from the state it loads
    lazy.load_state_dict(gmm.state_dict())
    torch.testing.assert_close(lazy.log_prob(X), gmm.log_prob(X), rtol=0, atol=0)
    path = gmm.save(tmp_path / "grasp.safetensors", meta={"object": "bottle"})
    back = GaussianMixture.load(path, expect={"object": "bottle"})
    torch.testing.assert_close(back.log_prob(X), gmm.log_prob(X), rtol=0, atol=0)
    assert back.log_threshold == gmm.log_threshold and back.config_dict() == gmm.config_dict()
    assert torch.equal(back.accepts(X), gmm.accepts(X))
    with pytest.raises(ModelFileError, match="made for object 'bottle', expected 'hammer'"):
        GaussianMixture.load(path, expect={"object": "hammer"})
    other = save_model(tmp_path / "svr.safetensors", {"a": torch.zeros(1)}, kind="kernel_svr")
    with pytest.raises(ModelFileError, match="holds a 'kernel_svr' model, expected 'gmm'"):
        GaussianMixture.load(other)


# ---------------------------------------------------------------------------------------- bad input
def test_bad_input_messages():
    X = np.random.default_rng(0).normal(size=(40, 2))
    with pytest.raises(DataError, match="X has 5 samples, fewer than n_components=22"):
        GaussianMixture(22).fit(X[:5])
    bad = X.copy()
    bad[3, 1] = np.nan
    bad[7, 0] = np.inf
    with pytest.raises(DataError, match=r"X has 2 NaN or infinite values in 2 rows \(first rows \[3, 7\]\)"):
        GaussianMixture(2).fit(bad)
    gmm = GaussianMixture(2)
    with pytest.raises(NotFittedError, match="has no parameters yet"):
        gmm.log_prob(X)
    gmm.fit(X)
    with pytest.raises(DataError, match="NaN or infinite"):
        gmm.log_prob(bad)
    with pytest.raises(ShapeError, match=r"X must be \(\.\.\., 2\), got shape \(40, 3\)"):
        gmm.log_prob(np.zeros((40, 3)))
    with pytest.raises(NotFittedError, match="call fit_threshold"):
        gmm.accepts(X)
    with pytest.raises(NotFittedError, match=r"call init_em\(X\) before em_step"):
        GaussianMixture(2).em_step(X)
    with pytest.raises(UnknownNameError, match="unknown init 'kmeans'; known: current, kmeans\\+\\+"):
        GaussianMixture(2).fit(X, init="kmeans")
    with pytest.raises(NotFittedError):
        GaussianMixture(2).fit(X, init="current")
    with pytest.raises(ConfigError, match="n_components must be >= 1, got 0"):
        GaussianMixture(0)
    with pytest.raises(ConfigError, match="reg_covar must be a finite number >= 0"):
        GaussianMixture(2, reg_covar=-1.0)
    with pytest.raises(ConfigError, match="quantile must be in"):
        gmm.threshold(X, quantile=1.5)
    with pytest.raises(ShapeError, match="dims_in .* share dimensions \\[1\\]"):
        gmm.condition([1], X[:, :1], dims_out=[1])
    with pytest.raises(DataError, match="weights must sum to 1"):
        GaussianMixture.from_parameters([0.5, 0.6], X[:2], np.stack([np.eye(2)] * 2))
    with pytest.raises(DataError, match="not positive definite"):
        GaussianMixture.from_parameters([0.5, 0.5], X[:2], np.stack([np.eye(2), -np.eye(2)]))


def test_singular_data_is_regularized_never_nan():
    rng = np.random.default_rng(1)
    flat = np.concatenate([rng.normal(size=(300, 2)), np.zeros((300, 1))], axis=1)  # z is constant
    gmm = GaussianMixture(3, reg_covar=1e-6)
    gmm.fit(flat)
    eig = torch.linalg.eigvalsh(gmm.covariances.detach())
    assert eig.min() >= 1e-6 * (1 - 1e-6)
    assert torch.isfinite(gmm.log_prob(flat)).all()
    assert torch.isfinite(gmm.log_prob(flat + np.array([0, 0, 1.0]))).all()  # far off the plane: finite
    dup = np.ones((50, 2))  # fewer distinct points than components
    g = GaussianMixture(3)
    g.fit(dup)
    assert torch.isfinite(g.log_prob(dup)).all() and torch.isfinite(g.weights).all()
    with pytest.raises(ConvergenceError, match="increase reg_covar"):
        GaussianMixture(3, reg_covar=0.0).fit(flat)


def test_bench_mixtures_run_writes_metrics(tmp_path):
    from eval.bench_mixtures import BenchMixturesConfig, run

    cfg = BenchMixturesConfig(n_samples=3000, n_components=4, out_dir=str(tmp_path))
    metrics = run(cfg)
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved == pytest.approx(metrics)
    assert metrics["n_iter"] == metrics["n_iter_sklearn"]
    assert metrics["mean_log_likelihood_rel_diff"] < 1e-6
    assert metrics["em_fit_s"] > 0 and metrics["em_fit_s_sklearn"] > 0
