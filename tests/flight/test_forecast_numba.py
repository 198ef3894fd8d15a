"""Compiled (numba) forecast, Jacobian, EKF prediction and correction: equal to the torch paths, fallbacks.

The first forecast of a process compiles the kernels (about 15 s with an empty numba cache, ~1 s from
the cache); the ``compiled`` fixture does it up front so that the cost shows as that fixture's setup.
"""

from __future__ import annotations

import importlib
from pathlib import Path

import numpy as np
import pytest
import torch

from torchcatch.exceptions import ConfigError, DataError
from torchcatch.flight import BallisticModel, EKFConfig, ObjectDynamics, PoseEKF, forecast
from torchcatch.flight import ekf as ekf_module
from torchcatch.flight.dynamics import autograd_jacobian
from torchcatch.flight.forecast import fast_jacobian, project_quaternion_

pytest.importorskip("numba")
from torchcatch.flight import _forecast_numba  # noqa: E402

forecast_module = importlib.import_module("torchcatch.flight.forecast")  # the package exports the function

MODELS = Path(__file__).resolve().parents[2] / "models" / "dynamics"
SHIPPED = sorted(p.stem for p in MODELS.glob("*.safetensors"))
ATOL = 1e-10  # the paths differ by the order of the RBF sums only: ~1e-13 over a 1-s forecast at C <= 30


def _rounding(model) -> float:
    """How much larger than at C = 30 the rounding of a model's RBF sums can be: the dual coefficients are bounded
    by C, and a sum of terms up to C that cancels to an acceleration of order one keeps eps * C of it (the shipped
    models' C is 10-1000; at C 1000 the paths differ by up to 3e-10 and float32 moves a forecast by up to 1.5 mm)."""
    return max(1.0, float(model.hparams.get("C", 30.0)) / 30.0)


@pytest.fixture(scope="module")
def shipped() -> dict[str, ObjectDynamics]:
    return {name: ObjectDynamics.load(MODELS / f"{name}.safetensors") for name in SHIPPED}


@pytest.fixture(scope="module")
def compiled(shipped) -> None:
    """Compile (or load from the cache) the kernel, and warm TorchScript up, once, outside the timed tests."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as the tests run (conftest): TorchScript re-optimizes when it changes
    for backend in ("numba", "torch", "torch"):  # TorchScript optimizes on its second call
        forecast(shipped["bottle"], _flight_states(1, 0), 0.02, backend=backend)
    fast_jacobian(shipped["bottle"], _flight_states(1, 0))
    ekf = PoseEKF(shipped["bottle"], EKFConfig())
    ekf.reset(0.0, _flight_states(1, 0)[0, :7])
    ekf.predict(0.01)
    ekf.update(0.02, _flight_states(1, 0)[0, :7])  # the correction kernel
    forecast(shipped["bottle"], _flight_states(1, 0), 0.04, step=0.02)  # the interpolation kernel
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def state_model() -> ObjectDynamics:
    """A small SVR model of the 14-D state (``inputs="state"``), fitted in ~0.2 s."""
    g = torch.Generator().manual_seed(3)
    zeta = _flight_states(150, 3)
    acc = torch.tanh(zeta[:, :7] @ torch.randn(7, 7, generator=g, dtype=torch.float64) * 0.3) * 2.0
    acc[:, 2] -= 9.81
    return ObjectDynamics.fit(zeta, acc, C=10.0, gamma=0.1, epsilon=0.05)


def _flight_states(n: int, seed: int) -> torch.Tensor:
    """``(n, 14)`` throw-like states (about 1 m up, 3 m/s forward and up, a few rad/s of spin)."""
    g = torch.Generator().manual_seed(seed)
    p = torch.randn(n, 3, generator=g, dtype=torch.float64) * 0.3 + torch.tensor([0.0, 0.0, 1.0])
    v = torch.randn(n, 3, generator=g, dtype=torch.float64) + torch.tensor([3.0, 0.0, 3.0])
    q = torch.randn(n, 4, generator=g, dtype=torch.float64)
    q = q / q.norm(dim=1, keepdim=True)
    omega = torch.randn(n, 3, generator=g, dtype=torch.float64) * 4.0
    w, u = q[:, :1], q[:, 1:]  # q_dot = (0, omega) (x) q / 2, world-frame omega
    q_dot = 0.5 * torch.cat([-(omega * u).sum(1, keepdim=True), w * omega + torch.linalg.cross(omega, u)], 1)
    return torch.cat([p, q, v, q_dot], 1)


def _assert_same(a, b, atol: float = ATOL) -> None:
    torch.testing.assert_close(a.zeta, b.zeta, rtol=0, atol=atol)
    torch.testing.assert_close(a.t, b.t, rtol=0, atol=0)


def test_exp_is_within_2_5_eps_of_the_reference_and_handles_the_ends(compiled):
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.uniform(-708, 709, 50_000), rng.uniform(-1, 0, 50_000), [0.0, -0.0, -708.0]])
    y = x.copy()
    _forecast_numba.exp_inplace(y, np.empty_like(y))
    ref = np.exp(x)
    assert float((np.abs(y - ref) / ref).max()) < 2.5 * np.finfo(np.float64).eps
    assert y[-3] == 1.0 and y[-2] == 1.0
    ends = np.array([-708.5, -1000.0, -np.inf, np.nan])
    _forecast_numba.exp_inplace(ends, np.empty(4))
    assert ends[:3].tolist() == [0.0, 0.0, 0.0] and np.isnan(ends[3])  # below -708: 0 (true value < 3e-308)


def test_float32_exp_is_within_a_few_float32_eps_and_handles_the_ends(compiled):
    rng = np.random.default_rng(1)
    x = np.concatenate([rng.uniform(-87, 88, 50_000), rng.uniform(-1, 0, 50_000), [0.0, -87.0]]).astype(
        np.float32
    )
    y = x.copy()
    _forecast_numba.exp_inplace32(y, np.empty_like(y))
    ref = np.exp(x.astype(np.float64))
    assert float((np.abs(y - ref) / ref).max()) < 4 * np.finfo(np.float32).eps
    assert y[-2] == 1.0
    ends = np.array([-87.5, -1000.0, -np.inf, np.nan], dtype=np.float32)
    _forecast_numba.exp_inplace32(ends, np.empty(4, np.float32))
    assert ends[:3].tolist() == [0.0, 0.0, 0.0] and np.isnan(ends[3])


@pytest.mark.parametrize("kernel_dtype", ["float64", "float32"])
@pytest.mark.parametrize(("horizon", "step"), [(0.6, 0.02), (0.237, 0.02), (0.237, None), (0.0, 0.02)])
def test_numpy_forecast_is_forecast(horizon, step, kernel_dtype, shipped, compiled):
    from torchcatch.flight.forecast import forecast_arrays

    model = shipped["racket"]
    z0 = _flight_states(1, 31)
    z0[0, 3:7] *= 1.3  # a non-unit start quaternion is projected first on both paths
    ref = forecast(model, z0, horizon, dt=0.01, t0=0.4, step=step, kernel_dtype=kernel_dtype)
    t, zeta = forecast_arrays(model, z0[0].numpy().copy(), horizon, 0.01, 0.4, step, kernel_dtype)
    np.testing.assert_array_equal(t, ref.t.numpy())
    np.testing.assert_allclose(zeta, ref.zeta[0].numpy(), rtol=0, atol=1e-12)
    assert forecast_arrays(BallisticModel(), z0[0].numpy(), 0.3, 0.01, 0.0) is None  # not an RBF expansion
    ekf = PoseEKF(model, EKFConfig())
    ekf.reset(0.4, torch.cat([z0[0, :3], z0[0, 3:7] / z0[0, 3:7].norm()]))
    t_e, zeta_e = ekf.forecast_numpy(horizon, 0.01, step, kernel_dtype)
    fc = ekf.forecast(horizon, 0.01, step, kernel_dtype)
    np.testing.assert_array_equal(t_e, fc.t.numpy())
    np.testing.assert_allclose(zeta_e, fc.zeta[0].numpy(), rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", SHIPPED)
def test_float32_kernels_move_a_forecast_by_micrometres(name, shipped, compiled):
    model = shipped[name]
    z0 = _flight_states(5, 21)
    ref = forecast(model, z0, 0.6, step=0.02)
    f32 = forecast(model, z0, 0.6, step=0.02, kernel_dtype="float32")
    assert f32.zeta.dtype == torch.float64 and f32.zeta.shape == ref.zeta.shape
    d = (f32.zeta - ref.zeta)[..., :7]
    # float32 did run, and moved it < 0.1 mm at C <= 30 (bound scaled with C; the forecast's own error 0.6 s
    # ahead is centimetres)
    assert 0 < float(d[..., :3].norm(dim=-1).max()) < 1e-4 * _rounding(model)
    assert float(d[..., 3:7].norm(dim=-1).max()) < 2e-4 * _rounding(model)  # 3e-3 (0.4 deg) at C 1000
    with pytest.raises(ConfigError, match="kernel_dtype must be 'float64' or 'float32', got 'float16'"):
        forecast(model, z0, 0.6, kernel_dtype="float16")


@pytest.mark.parametrize("name", SHIPPED)
@pytest.mark.parametrize("batch", [1, 5])
def test_shipped_body_model_numba_equals_torchscript(name, batch, shipped, compiled):
    model = shipped[name]
    assert model.inputs == "body"
    z0 = _flight_states(batch, batch)
    for horizon, n_slices in ((1.0, 101), (0.237, 25)):  # a multiple of dt, and a shortened last step
        fast = forecast(model, z0, horizon, backend="numba")
        assert fast.zeta.shape == (batch, n_slices, 14) and float(fast.t[-1]) == horizon
        _assert_same(fast, forecast(model, z0, horizon, backend="torch"), ATOL * _rounding(model))


def test_shipped_body_model_numba_equals_the_generic_integrator(shipped, compiled):
    model = shipped["bottle"]
    z0 = _flight_states(5, 7)
    z0[2, 3:7] *= 1.7  # a non-unit start quaternion (and its rate) is projected first on every path
    z0[2, 10:14] *= 1.7
    _assert_same(forecast(model, z0, 0.237, backend="numba"), forecast(model, z0, 0.237, fused=False))


@pytest.mark.parametrize("batch", [1, 5])
def test_state_model_numba_equals_torchscript_and_generic(batch, state_model, compiled):
    assert state_model.inputs == "state"
    z0 = _flight_states(batch, 10 + batch)
    for horizon in (0.5, 0.237):
        fast = forecast(state_model, z0, horizon, dt=0.02, t0=1.5, backend="numba")
        _assert_same(fast, forecast(state_model, z0, horizon, dt=0.02, t0=1.5, backend="torch"))
        _assert_same(fast, forecast(state_model, z0, horizon, dt=0.02, t0=1.5, fused=False))


def test_zero_horizon_is_the_projected_start(shipped, state_model, compiled):
    z0 = _flight_states(3, 4)
    z0[:, 3:7] *= 2.0
    for model in (shipped["bottle"], state_model):
        fc = forecast(model, z0, 0.0, t0=0.5, backend="numba")
        assert fc.zeta.shape == (3, 1, 14) and fc.t.tolist() == [0.5]
        torch.testing.assert_close(fc.zeta[:, 0], project_quaternion_(z0.clone()), rtol=0, atol=0)


def test_auto_runs_numba_for_float64_and_torchscript_otherwise(shipped, compiled, monkeypatch):
    model = shipped["hammer"]
    z0 = _flight_states(2, 5)
    calls = []
    kernel = _forecast_numba.rbf_rk4
    monkeypatch.setattr(_forecast_numba, "rbf_rk4", lambda *a: calls.append(1) or kernel(*a))
    fc = forecast(model, z0, 0.3)
    assert calls == [1]
    _assert_same(fc, forecast(model, z0, 0.3, backend="torch"), ATOL * _rounding(model))
    # float32: TorchScript in float32 (numba is float64 only)
    fc32 = forecast(model, z0.float(), 0.3)
    assert calls == [1] and fc32.zeta.dtype == torch.float32
    torch.testing.assert_close(fc32.zeta, fc.zeta.float(), rtol=0, atol=2e-4 * _rounding(model))
    # without numba, auto falls back to TorchScript and backend="numba" says what is missing
    monkeypatch.setattr(forecast_module, "_numba_kernels", lambda: None)
    _assert_same(forecast(model, z0, 0.3), fc)
    with pytest.raises(ConfigError, match=r"backend='numba' needs the numba package \(pip install numba\)"):
        forecast(model, z0, 0.3, backend="numba")


def test_pose_ekf_forecast_takes_the_numba_path(shipped, compiled, monkeypatch):
    model = shipped["bottle"]
    ekf = PoseEKF(model, EKFConfig())
    start = _flight_states(1, 6)[0]
    ekf.reset(torch.tensor([0.0, 0.01]), torch.stack([start[:7], start[:7] + 0.01 * start[7:]]))
    calls = []
    kernel = _forecast_numba.rbf_rk4
    monkeypatch.setattr(_forecast_numba, "rbf_rk4", lambda *a: calls.append(1) or kernel(*a))
    fc = ekf.forecast(0.5)
    assert calls == [1]
    _assert_same(fc, forecast(model, ekf.state, 0.5, t0=ekf.t, backend="torch"))


@pytest.mark.parametrize(
    ("model", "kwargs", "match"),
    [
        ("bottle", {"backend": "cuda"}, r"backend must be one of 'auto', 'numba', 'torch', got 'cuda'"),
        ("bottle", {"backend": None}, r"backend must be one of 'auto', 'numba', 'torch', got None"),
        (
            "bottle",
            {"backend": "numba", "fused": False},
            "backend='numba' runs the fused path, but fused=False",
        ),
        ("ballistic", {"backend": "numba"}, "needs an SVR-based ObjectDynamics .*, got a BallisticModel"),
        (
            "bottle",
            {"backend": "numba", "dtype": torch.float32},
            "needs float64 CPU states, got torch.float32",
        ),
    ],
)
def test_bad_backend(model, kwargs, match, shipped):
    m = BallisticModel() if model == "ballistic" else shipped[model]
    z0 = _flight_states(1, 0).to(kwargs.pop("dtype", torch.float64))
    with pytest.raises(ConfigError, match=match):
        forecast(m, z0, 0.5, **kwargs)
    with pytest.raises(ConfigError, match=match):  # also when there is no step to take
        forecast(m, z0, 0.0, **kwargs)


def test_fast_rk4_step_is_rk4_step(shipped, state_model, compiled):
    from torchcatch.flight.forecast import fast_rk4_step, rk4_step

    for model in (shipped["bottle"], state_model, BallisticModel()):  # the last one: the generic fallback
        z0 = _flight_states(3, 11)
        z0[:, 3:7] *= 1.01  # as the EKF leaves it: not projected before the step
        before = z0.clone()
        fast = fast_rk4_step(model, z0, 1.0 / 240.0)
        torch.testing.assert_close(fast, rk4_step(model, z0, 1.0 / 240.0), rtol=0, atol=1e-12)
        assert torch.equal(z0, before)


def _count_calls(monkeypatch, name: str) -> list[int]:
    """Record the calls of the kernel ``_forecast_numba.<name>`` (which still runs)."""
    calls: list[int] = []
    kernel = getattr(_forecast_numba, name)
    monkeypatch.setattr(_forecast_numba, name, lambda *a: calls.append(1) or kernel(*a))
    return calls


@pytest.mark.parametrize("name", SHIPPED)
def test_fast_jacobian_of_shipped_body_models_equals_autograd(name, shipped, compiled, monkeypatch):
    model = shipped[name]
    z = _flight_states(3, 20)
    z[1, 3:7] *= 1.3  # off the unit sphere: the body maps are homogeneous in q, so is their Jacobian
    z[1, 10:14] *= 0.7
    calls = _count_calls(monkeypatch, "rbf_jacobian")
    J = fast_jacobian(model, z)
    assert calls == [1] and J.shape == (3, 7, 14) and J.dtype == torch.float64
    # Analytic against autograd through forward: rounding only (measured ~2e-12 on entries up to ~30 at C 30,
    # 1.5e-10 on entries up to ~180 at C 1000).
    torch.testing.assert_close(J, autograd_jacobian(model, z), rtol=0, atol=1e-10 * _rounding(model))
    # ObjectDynamics.jacobian of a body model is central differences, ~1e-6 of the largest entry off.
    torch.testing.assert_close(J, model.jacobian(z), rtol=0, atol=2e-6 * float(J.abs().max()))


def test_fast_jacobian_of_a_state_model_equals_the_closed_form_and_autograd(state_model, compiled):
    z = _flight_states(4, 21)
    J = fast_jacobian(state_model, z)
    torch.testing.assert_close(J, state_model.jacobian(z), rtol=0, atol=1e-11)  # KernelSVR.jacobian
    torch.testing.assert_close(J, autograd_jacobian(state_model, z), rtol=0, atol=1e-11)


def test_fast_jacobian_falls_back_to_model_jacobian(shipped, compiled, monkeypatch):
    calls = _count_calls(monkeypatch, "rbf_jacobian")
    z = _flight_states(2, 22)
    ballistic = BallisticModel()
    assert torch.equal(fast_jacobian(ballistic, z), ballistic.jacobian(z))
    z32 = z.float()  # numba runs float64 only
    assert torch.equal(fast_jacobian(shipped["box"], z32), shipped["box"].jacobian(z32))
    assert calls == []


def _ekf_run(model, start: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """States and covariances of a filter run: 240 Hz updates, a dropped one, a 3-sub-step gap."""
    truth = forecast(model, start, 0.2, dt=1.0 / 240.0).zeta[0]
    gen = torch.Generator().manual_seed(4)
    meas = truth[:, :7] + 0.002 * torch.randn(truth.shape[0], 7, generator=gen, dtype=torch.float64)
    ekf = PoseEKF(model, EKFConfig())
    ekf.reset(torch.arange(3, dtype=torch.float64) / 240.0, meas[:3])
    states, covs = [], []
    for k in range(3, 24):
        t = k / 240.0 + (0.02 if k >= 12 else 0.0)  # k = 12: 0.0242 s after the last, 3 sub-steps
        ekf.update(t, None if k == 6 else meas[k])
        states.append(ekf.state)
        covs.append(ekf.covariance)
    return torch.stack(states), torch.stack(covs)


@pytest.mark.parametrize("which", ["bottle", "state"])
def test_pose_ekf_predict_kernel_equals_the_torch_loop(which, shipped, state_model, compiled, monkeypatch):
    model = shipped["bottle"] if which == "bottle" else state_model
    start = _flight_states(1, 23)[0]
    calls = _count_calls(monkeypatch, "ekf_predict")
    x_fast, P_fast = _ekf_run(model, start)
    assert len(calls) == 21  # one kernel call per prediction, sub-steps included
    with monkeypatch.context() as m:  # the torch loop (model.jacobian, F, fast_rk4_step, F P F^T + Q)
        m.setattr(ekf_module, "_predict_kernel", lambda *a: None)
        x_torch, P_torch = _ekf_run(model, start)
        # ... with an exact Jacobian: the same numbers to rounding
        m.setattr(model, "jacobian", lambda z: autograd_jacobian(model, z))
        x_exact, P_exact = _ekf_run(model, start)
    assert len(calls) == 21
    scale = P_exact.abs().amax((1, 2), keepdim=True)  # covariance entries span ~1e-6 .. 1e1
    torch.testing.assert_close(x_fast, x_exact, rtol=0, atol=1e-12)
    torch.testing.assert_close(P_fast / scale, P_exact / scale, rtol=0, atol=1e-12)
    # The body model's own Jacobian is central differences (~1e-6 relative): filtered states ~1e-8 apart.
    torch.testing.assert_close(x_fast, x_torch, rtol=0, atol=1e-6)
    torch.testing.assert_close(P_fast / scale, P_torch / scale, rtol=0, atol=1e-6)


def test_pose_ekf_of_a_baseline_predicts_in_torch(monkeypatch, compiled):
    from torchcatch.flight.forecast import rk4_step

    calls = _count_calls(monkeypatch, "ekf_predict")
    model = BallisticModel()
    ekf = PoseEKF(model, EKFConfig())
    start = _flight_states(1, 24)[0]
    times = torch.tensor([0.0, 0.01], dtype=torch.float64)
    ekf.reset(times, torch.stack([start[:7], start[:7] + 0.01 * start[7:]]))
    x0, P0 = ekf.state, ekf.covariance
    h = 1.0 / 240.0
    ekf.predict(0.01 + h)
    assert calls == []
    A = torch.zeros(14, 14, dtype=torch.float64)
    A[:7, 7:] = torch.eye(7, dtype=torch.float64)
    A[7:] = model.jacobian(x0[None])[0]
    F = torch.eye(14, dtype=torch.float64) + h * A + (0.5 * h * h) * (A @ A)
    P = F @ P0 @ F.T + ekf._process_noise(h)
    torch.testing.assert_close(ekf.state, rk4_step(model, x0[None], h)[0], rtol=0, atol=1e-15)
    torch.testing.assert_close(ekf.covariance, 0.5 * (P + P.T), rtol=0, atol=1e-15)


def test_pose_ekf_correction_kernel_equals_torch_on_a_shipped_model(shipped, compiled, monkeypatch):
    model = shipped["bottle"]
    start = _flight_states(1, 25)[0]
    calls = _count_calls(monkeypatch, "ekf_correct")
    x_fast, P_fast = _ekf_run(model, start)
    assert len(calls) == 20  # every measurement but the dropped one
    with monkeypatch.context() as m:  # the same compiled prediction, the torch correction
        m.setattr(ekf_module, "_correct_kernel", lambda: None)
        x_torch, P_torch = _ekf_run(model, start)
    assert len(calls) == 20
    scale = P_torch.abs().amax((1, 2), keepdim=True)
    torch.testing.assert_close(x_fast, x_torch, rtol=0, atol=1e-12)  # measured ~1e-14
    torch.testing.assert_close(P_fast / scale, P_torch / scale, rtol=0, atol=1e-13)  # measured ~3e-15


def test_pose_ekf_compiled_prediction_that_fails_leaves_the_filter_as_it_was(shipped, compiled):
    ekf = PoseEKF(shipped["bottle"], EKFConfig())
    start = _flight_states(1, 26)[0]
    ekf.reset(
        torch.tensor([0.0, 0.01], dtype=torch.float64), torch.stack([start[:7], start[:7] + 0.01 * start[7:]])
    )
    ekf._P[8, 8] = float("inf")  # a corrupt covariance: F P F^T + Q is not finite
    x0, P0 = ekf.state, ekf.covariance
    with pytest.raises(DataError, match=r"gave NaN or infinite values predicting from t=0.01 to t=0.02"):
        ekf.update(0.02, start[:7])
    assert ekf.t == 0.01 and ekf.n_updates == 2
    assert torch.equal(ekf.state, x0) and torch.equal(ekf.covariance, P0)


def test_pose_ekf_without_numba_runs_all_in_torch(shipped, compiled, monkeypatch):
    model = shipped["bottle"]
    start = _flight_states(1, 27)[0]
    x_fast, P_fast = _ekf_run(model, start)
    calls = _count_calls(monkeypatch, "ekf_predict") + _count_calls(monkeypatch, "ekf_correct")
    monkeypatch.setattr(forecast_module, "_numba_kernels", lambda: None)
    monkeypatch.setattr(ekf_module, "_numba_kernels", lambda: None)
    x_torch, P_torch = _ekf_run(model, start)
    assert calls == []
    # The torch loop takes the body model's own Jacobian (central differences, ~1e-6 relative).
    scale = P_torch.abs().amax((1, 2), keepdim=True)
    torch.testing.assert_close(x_fast, x_torch, rtol=0, atol=1e-6)
    torch.testing.assert_close(P_fast / scale, P_torch / scale, rtol=0, atol=1e-6)


# ---------------------------------------------------------------- forecast(step=...): interpolated slices
@pytest.mark.parametrize("horizon", [0.6, 0.63])  # a whole number of 20 ms steps, and one shorter last step
def test_interpolated_forecast_keeps_the_rk4_states_and_stays_close_to_fine_steps(horizon, shipped, compiled):
    model = shipped["bottle"]
    start = _flight_states(6, 31)
    fast = forecast(model, start, horizon, dt=0.01, step=0.02, t0=0.5)
    nodes = forecast(model, start, horizon, dt=0.02, t0=0.5)
    plain = forecast(model, start, horizon, dt=0.01, t0=0.5)
    assert fast.zeta.shape == plain.zeta.shape
    torch.testing.assert_close(fast.t, plain.t, rtol=0, atol=1e-12)
    at_steps = torch.isin(
        torch.arange(fast.t.shape[0]), torch.tensor([2 * k for k in range(nodes.t.shape[0])])
    )
    at_steps[-1] = True  # the end of the flight is a step time too
    torch.testing.assert_close(fast.zeta[:, at_steps], nodes.zeta, rtol=0, atol=1e-13)  # re-projected q
    # Between steps: Hermite error ~h^4, far below the model's own error (cm at 0.1 s)
    fine = forecast(model, start, horizon, dt=0.0025, t0=0.5).zeta[:, ::4]  # 10 ms apart, the end included
    err = fast.zeta - fine
    assert float(err[..., :3].norm(dim=-1).max()) < 2e-4  # m
    assert float(err[..., 3:7].norm(dim=-1).max()) < 1e-3
    assert float(err[..., 7:10].norm(dim=-1).max()) < 5e-3  # m/s
    torch.testing.assert_close(
        fast.quaternion.norm(dim=-1), torch.ones(fast.t.shape[0], dtype=torch.float64).expand(6, -1)
    )
    torch.testing.assert_close(
        (fast.quaternion * fast.quat_rate).sum(-1),
        torch.zeros(6, fast.t.shape[0], dtype=torch.float64),
        rtol=0,
        atol=1e-12,
    )


def test_interpolation_kernel_equals_the_torch_path(shipped, compiled, monkeypatch):
    model = shipped["bottle"]
    start = _flight_states(3, 32)
    calls = _count_calls(monkeypatch, "hermite_slices")
    fast = forecast(model, start, 0.45, dt=0.01, step=0.03)
    assert len(calls) == 1
    torch_path = forecast(model, start, 0.45, dt=0.01, step=0.03, backend="torch")
    assert len(calls) == 1
    _assert_same(fast, torch_path)
    assert forecast(model, start, 0.45, dt=0.01, step=0.01).zeta.equal(
        forecast(model, start, 0.45, dt=0.01).zeta
    )


@pytest.mark.parametrize("step", [0.015, 0.005, 0.0, -0.02, float("nan")])
def test_interpolated_forecast_needs_a_whole_multiple_of_dt(step, shipped):
    with pytest.raises(ConfigError, match="step"):
        forecast(shipped["bottle"], _flight_states(1, 0), 0.3, dt=0.01, step=step)


def _hammer_svrs(shipped, prior) -> ObjectDynamics:
    m = shipped["hammer"]
    return ObjectDynamics(
        m.regressor,
        m.zeta_mean,
        m.zeta_std,
        m.acc_mean,
        m.acc_std,
        hparams=m.hparams,
        inputs="body",
        prior=prior,
    )


@pytest.fixture(scope="module")
def prior_model(shipped) -> ObjectDynamics:
    """The shipped hammer's SVRs on top of the hammer's rigid-body prior (as ``train.dynamics --prior rigid_body``
    builds it): the prior changes the forecast by metres, so every path must add it."""
    from torchcatch.flight import RigidBodyModel
    from torchcatch.sim.objects import get_object

    spec = get_object("hammer")
    return _hammer_svrs(shipped, RigidBodyModel(spec.inertia, spec.com_in_measurement).body_prior())


def test_prior_model_numba_equals_torchscript_and_generic(prior_model, shipped, compiled):
    z0 = _flight_states(4, 40)
    fast = forecast(prior_model, z0, 0.5, backend="numba")
    tol = ATOL * _rounding(prior_model)
    _assert_same(fast, forecast(prior_model, z0, 0.5, backend="torch"), tol)
    _assert_same(fast, forecast(prior_model, z0, 0.5, fused=False), tol)
    assert float((fast.zeta - forecast(_hammer_svrs(shipped, None), z0, 0.5).zeta).abs().max()) > 0.1


def test_fast_jacobian_of_a_prior_model_equals_autograd(prior_model, compiled):
    z = _flight_states(3, 41)
    z[1, 3:7] *= 1.3
    J = fast_jacobian(prior_model, z)
    torch.testing.assert_close(
        J, autograd_jacobian(prior_model, z), rtol=0, atol=1e-10 * _rounding(prior_model)
    )


def test_pose_ekf_predict_kernel_of_a_prior_model_equals_the_torch_loop(prior_model, compiled, monkeypatch):
    start = _flight_states(1, 42)[0]
    calls = _count_calls(monkeypatch, "ekf_predict")
    x_fast, P_fast = _ekf_run(prior_model, start)
    assert len(calls) == 21  # the compiled prediction ran
    with monkeypatch.context() as m:
        m.setattr(ekf_module, "_predict_kernel", lambda *a: None)
        m.setattr(prior_model, "jacobian", lambda z: autograd_jacobian(prior_model, z))
        x_exact, P_exact = _ekf_run(prior_model, start)
    scale = P_exact.abs().amax((1, 2), keepdim=True)
    torch.testing.assert_close(x_fast, x_exact, rtol=0, atol=1e-12 * _rounding(prior_model))
    torch.testing.assert_close(P_fast / scale, P_exact / scale, rtol=0, atol=1e-12 * _rounding(prior_model))
