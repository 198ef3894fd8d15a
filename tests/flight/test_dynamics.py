"""ObjectDynamics: scaling, Jacobians, fitting, model files."""

from __future__ import annotations

import pytest
import torch

from torchcatch.exceptions import ConfigError, DataError, ModelFileError, ShapeError
from torchcatch.flight import FunctionModel, ObjectDynamics


def _fd_jacobian(fn, x: torch.Tensor, h: float = 1e-6) -> torch.Tensor:
    cols = []
    for j in range(x.shape[1]):
        e = torch.zeros_like(x)
        e[:, j] = h
        cols.append((fn(x + e) - fn(x - e)) / (2 * h))
    return torch.stack(cols, dim=2)


def _scaled_model(seed: int) -> ObjectDynamics:
    g = torch.Generator().manual_seed(seed)
    W = torch.randn(7, 14, generator=g, dtype=torch.float64)

    def fn(z):
        return torch.tanh(z @ W.T) + 0.1 * (z**2) @ W.T

    return ObjectDynamics(
        FunctionModel(fn),
        zeta_mean=torch.randn(14, generator=g, dtype=torch.float64),
        zeta_std=torch.rand(14, generator=g, dtype=torch.float64) + 0.5,
        acc_mean=torch.randn(7, generator=g, dtype=torch.float64),
        acc_std=torch.rand(7, generator=g, dtype=torch.float64) + 0.5,
    )


def test_forward_applies_scaling(random_states):
    model = _scaled_model(0)
    zeta = random_states(5, 1)
    z = (zeta - model.zeta_mean) / model.zeta_std
    expected = model.regressor.predict(z) * model.acc_std + model.acc_mean
    torch.testing.assert_close(model(zeta), expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_jacobian_matches_finite_differences(seed, random_states):
    model = _scaled_model(seed)
    zeta = random_states(4, seed + 10)
    torch.testing.assert_close(model.jacobian(zeta), _fd_jacobian(model, zeta), rtol=1e-6, atol=1e-7)


def test_closed_form_jacobian_through_regressor_matches_autograd(kernel_ridge_cls, random_states):
    zeta = random_states(60, 3)
    acc = torch.sin(zeta[:, :7]) + zeta[:, 7:] ** 2
    model = ObjectDynamics.fit(
        zeta, acc, C=100.0, gamma=0.05, epsilon=0.0, regressor_factory=kernel_ridge_cls
    )
    x = random_states(3, 4)
    from torchcatch.flight.dynamics import autograd_jacobian

    torch.testing.assert_close(model.jacobian(x), autograd_jacobian(model, x), rtol=1e-9, atol=1e-10)


def test_fit_recovers_smooth_dynamics(kernel_ridge_cls, drag_functions, random_states):
    fn, _ = drag_functions

    def flights(n, seed):  # non-spinning objects: the drag acceleration depends on the velocity only
        zeta = random_states(n, seed)
        zeta[:, 3:7] = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=torch.float64)
        zeta[:, 10:14] = 0.0
        return zeta

    train, test = flights(300, 5), flights(50, 6)
    model = ObjectDynamics.fit(
        train, fn(train), C=1e4, gamma=0.05, epsilon=0.0, regressor_factory=kernel_ridge_cls
    )
    err = (model(test) - fn(test)).abs().mean(0)
    spread = fn(test).std(0)
    assert bool((err[:3] < 0.05 * spread[:3]).all()), (err, spread)
    assert float(err[3:].max()) < 1e-9  # no rotation in the data, none predicted
    assert model.hparams == {"C": 1e4, "gamma": 0.05, "epsilon": 0.0}
    torch.testing.assert_close(model.zeta_mean, train.mean(0))


def test_fit_keeps_unit_scale_for_constant_inputs(kernel_ridge_cls, random_states):
    zeta = random_states(40, 7)
    zeta[:, 3:7] = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=torch.float64)  # a non-spinning object
    zeta[:, 10:14] = 0.0
    model = ObjectDynamics.fit(
        zeta, zeta[:, 7:14] * 0.5, C=10.0, gamma=0.1, epsilon=0.0, regressor_factory=kernel_ridge_cls
    )
    assert torch.equal(model.zeta_std[3:7], torch.ones(4, dtype=torch.float64))
    assert bool(torch.isfinite(model(zeta)).all())


@pytest.mark.parametrize(
    ("zeta_shape", "acc_shape", "match"),
    [
        ((10, 13), (10, 7), r"zeta must have shape \(N, 14\)"),
        ((10, 14), (10, 6), r"xi_ddot must have shape"),
        ((10, 14), (9, 7), "10 rows but xi_ddot has 9"),
    ],
)
def test_fit_rejects_bad_shapes(zeta_shape, acc_shape, match, kernel_ridge_cls):
    with pytest.raises(ShapeError, match=match):
        ObjectDynamics.fit(
            torch.zeros(zeta_shape), torch.zeros(acc_shape), 1.0, 1.0, 0.1, regressor_factory=kernel_ridge_cls
        )


def test_fit_rejects_nan_and_bad_hyperparameters(kernel_ridge_cls, random_states):
    zeta = random_states(10, 8)
    acc = torch.zeros(10, 7, dtype=torch.float64)
    bad = zeta.clone()
    bad[3, 2] = float("nan")
    with pytest.raises(DataError, match="zeta contains NaN"):
        ObjectDynamics.fit(bad, acc, 1.0, 1.0, 0.1, regressor_factory=kernel_ridge_cls)
    acc_bad = acc.clone()
    acc_bad[0, 0] = float("inf")
    with pytest.raises(DataError, match="xi_ddot contains NaN or infinite"):
        ObjectDynamics.fit(zeta, acc_bad, 1.0, 1.0, 0.1, regressor_factory=kernel_ridge_cls)
    with pytest.raises(ConfigError, match="C must be positive, got 0"):
        ObjectDynamics.fit(zeta, acc, 0.0, 1.0, 0.1, regressor_factory=kernel_ridge_cls)
    with pytest.raises(ConfigError, match="gamma must be positive, got -1"):
        ObjectDynamics.fit(zeta, acc, 1.0, -1.0, 0.1, regressor_factory=kernel_ridge_cls)
    with pytest.raises(ConfigError, match="epsilon must be >= 0"):
        ObjectDynamics.fit(zeta, acc, 1.0, 1.0, -0.1, regressor_factory=kernel_ridge_cls)


def test_forward_rejects_wrong_shape():
    model = _scaled_model(0)
    with pytest.raises(ShapeError, match=r"zeta must have shape \(B, 14\), got \(3, 7\)"):
        model(torch.zeros(3, 7, dtype=torch.float64))


def test_constructor_rejects_bad_scaling():
    with pytest.raises(ShapeError, match=r"zeta_std must have shape \(14,\)"):
        ObjectDynamics(FunctionModel(lambda z: z[:, :7]), zeta_std=torch.ones(13))
    with pytest.raises(DataError, match="acc_std must be positive"):
        ObjectDynamics(FunctionModel(lambda z: z[:, :7]), acc_std=torch.zeros(7))
    with pytest.raises(ConfigError, match="regressor must have predict"):
        ObjectDynamics(object())


def _fitted(kernel_ridge_cls, random_states) -> ObjectDynamics:
    zeta = random_states(50, 9)
    return ObjectDynamics.fit(
        zeta, torch.cos(zeta[:, :7]), C=50.0, gamma=0.1, epsilon=0.01, regressor_factory=kernel_ridge_cls
    )


def test_save_load_round_trip(tmp_path, kernel_ridge_cls, random_states):
    model = _fitted(kernel_ridge_cls, random_states)
    path = model.save(tmp_path / "bottle.safetensors", "bottle", config={"seed": 3})
    loaded = ObjectDynamics.load(path, object_name="bottle")
    x = random_states(7, 10)
    for name, value in model.state_dict().items():  # the stored numbers are the same bits
        assert torch.equal(loaded.state_dict()[name], value), name
    # The outputs may differ in the last bit: the loaded tensors' memory layout can take another BLAS path.
    torch.testing.assert_close(loaded(x), model(x), rtol=1e-13, atol=1e-15)
    torch.testing.assert_close(loaded.jacobian(x), model.jacobian(x), rtol=1e-12, atol=1e-14)
    assert loaded.object_name == "bottle"
    assert loaded.hparams == model.hparams
    assert ObjectDynamics.load(path).object_name == "bottle"  # no check asked for


def test_load_for_another_object_fails(tmp_path, kernel_ridge_cls, random_states):
    path = _fitted(kernel_ridge_cls, random_states).save(tmp_path / "m.safetensors", "bottle")
    with pytest.raises(ModelFileError, match="made for object 'bottle', expected 'racket'"):
        ObjectDynamics.load(path, object_name="racket")


def test_load_rejects_other_kinds_and_missing_files(tmp_path):
    from torchcatch.io import save_model

    other = save_model(tmp_path / "gmm.safetensors", {"w": torch.zeros(2)}, kind="gaussian_mixture")
    with pytest.raises(ModelFileError, match="holds a 'gaussian_mixture' model, expected 'object_dynamics'"):
        ObjectDynamics.load(other)
    with pytest.raises(ModelFileError, match="model file not found"):
        ObjectDynamics.load(tmp_path / "nope.safetensors")


def test_function_model_cannot_be_saved(tmp_path):
    model = ObjectDynamics(FunctionModel(lambda z: z[:, :7]))
    with pytest.raises(ModelFileError, match="cannot save a model whose regressor is a FunctionModel"):
        model.save(tmp_path / "f.safetensors", "bottle")
    assert not (tmp_path / "f.safetensors").exists()


def test_state_dict_round_trip_refreshes_scaling(random_states):
    a, b = _scaled_model(0), _scaled_model(1)
    b.regressor = a.regressor
    b.load_state_dict(a.state_dict())
    x = random_states(3, 11)
    torch.testing.assert_close(b(x), a(x), rtol=1e-12, atol=1e-12)


def _spinning_hammer(random_states, n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """States spinning at up to ~20 rad/s, the hammer's torque-free rigid body plus quadratic air drag, and its
    body prior."""
    from torchcatch.flight import RigidBodyModel
    from torchcatch.sim.objects import get_object

    spec = get_object("hammer")
    rigid = RigidBodyModel(spec.inertia, spec.com_in_measurement)
    zeta = random_states(n, seed)
    zeta[:, 10:14] *= 3.0
    acc = rigid(zeta)
    acc[:, :3] -= 0.05 * zeta[:, 7:10].norm(dim=1, keepdim=True) * zeta[:, 7:10]
    return zeta, acc, rigid.body_prior()


def test_fit_with_a_prior_learns_only_the_residual(random_states):
    # Euler's equations are quadratic in omega: an RBF machine on 200 samples approximates them, the prior
    # has them exactly, and the SVRs are left with the drag.
    zeta, acc, prior = _spinning_hammer(random_states, 200, 30)
    test, truth, _ = _spinning_hammer(random_states, 100, 31)
    kw = {"C": 100.0, "gamma": 0.1, "epsilon": 0.01, "inputs": "body"}
    with_prior = ObjectDynamics.fit(zeta, acc, prior=prior, **kw)
    without = ObjectDynamics.fit(zeta, acc, **kw)
    torch.testing.assert_close(with_prior.prior, prior, rtol=0, atol=0)
    assert without.prior is None

    def err(model):
        return (model(test) - truth).norm(dim=1).mean() / truth.std(0).norm()

    e_with, e_without = float(err(with_prior)), float(err(without))
    assert e_with < 0.2 * e_without, (e_with, e_without)


def test_prior_round_trips_through_a_model_file(tmp_path, random_states):
    zeta, acc, prior = _spinning_hammer(random_states, 60, 32)
    model = ObjectDynamics.fit(zeta, acc, C=10.0, gamma=0.1, epsilon=0.05, inputs="body", prior=prior)
    loaded = ObjectDynamics.load(model.save(tmp_path / "hammer.safetensors", "hammer"), object_name="hammer")
    assert torch.equal(loaded.prior, prior)
    x = random_states(5, 33)
    torch.testing.assert_close(loaded(x), model(x), rtol=1e-13, atol=1e-13)
    plain = ObjectDynamics.fit(zeta, acc, C=10.0, gamma=0.1, epsilon=0.05, inputs="body")
    assert ObjectDynamics.load(plain.save(tmp_path / "plain.safetensors", "hammer")).prior is None


def test_bad_priors_are_named(random_states):
    zeta, acc, prior = _spinning_hammer(random_states, 20, 34)
    with pytest.raises(ConfigError, match="a prior needs inputs='body'"):
        ObjectDynamics.fit(zeta, acc, 1.0, 0.1, 0.1, inputs="state", prior=prior)
    with pytest.raises(ShapeError, match=r"prior must have shape \(6, 9\), got \(6, 3\)"):
        ObjectDynamics.fit(zeta, acc, 1.0, 0.1, 0.1, inputs="body", prior=prior[:, :3])
    bad = prior.clone()
    bad[0, 0] = float("nan")
    with pytest.raises(DataError, match="prior contains NaN"):
        ObjectDynamics(FunctionModel(lambda u: u[:, :6]), inputs="body", prior=bad)
