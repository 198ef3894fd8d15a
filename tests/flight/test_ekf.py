"""PoseEKF: consistency (NEES), accuracy against raw measurements, dropouts, NaN, quaternion sign."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.stats import chi2

from torchcatch.config import from_dict
from torchcatch.exceptions import ConfigError, DataError, NotFittedError, ShapeError
from torchcatch.flight import BallisticModel, EKFConfig, PoseEKF, forecast, init_from_measurements
from torchcatch.flight import ekf as ekf_module
from torchcatch.flight.forecast import rk4_step
from torchcatch.geometry import quat_angle_between

DT = 0.01
CFG = EKFConfig(meas_pos_std=0.003, meas_quat_std=0.01, accel_noise_std=1e-3, quat_accel_noise_std=1e-3)


def _truth(model, zeta0: torch.Tensor, n: int) -> torch.Tensor:
    """``(n, 14)`` true states every DT, integrated with 1 ms RK4 steps (far finer than the filter's)."""
    fine = forecast(model, zeta0, horizon=(n - 1) * DT, dt=DT / 10)
    return fine.zeta[0, ::10]


def _measure(truth: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    noise = torch.randn(truth.shape[0], 7, generator=gen, dtype=torch.float64)
    std = torch.tensor([CFG.meas_pos_std] * 3 + [CFG.meas_quat_std] * 4, dtype=torch.float64)
    z = truth[:, :7] + noise * std
    z[:, 3:7] = z[:, 3:7] / z[:, 3:7].norm(dim=1, keepdim=True)
    return z


def _run(model, truth, meas, n_init=3):
    ekf = PoseEKF(model, CFG)
    ekf.reset(torch.arange(n_init, dtype=torch.float64) * DT, meas[:n_init])
    states, covs = [ekf.state], [ekf.covariance]
    for k in range(n_init, len(truth)):
        states.append(ekf.update(k * DT, meas[k]))
        covs.append(ekf.covariance)
    return torch.stack(states), torch.stack(covs)


@pytest.fixture
def flight(make_state_fn):
    return make_state_fn([0.0, 0.0, 1.0], [3.0, 0.3, 4.0], [0.9, 0.2, -0.3, 0.1], [3.0, -5.0, 8.0])[None]


def test_nees_of_position_and_velocity_is_in_the_chi_square_band(drag_model, flight):
    n_runs, n_steps, n_init = 12, 30, 3
    truth = _truth(drag_model, flight, n_steps)
    gen = torch.Generator().manual_seed(0)
    nees = []
    idx = torch.tensor([0, 1, 2, 7, 8, 9])
    for _ in range(n_runs):
        states, covs = _run(drag_model, truth, _measure(truth, gen), n_init)
        err = (states - truth[n_init - 1 :])[:, idx]
        P = covs[:, idx][:, :, idx]
        nees.append((err[:, None, :] @ torch.linalg.solve(P, err[:, :, None]))[:, 0, 0])
    mean_over_runs = torch.stack(nees).mean(0)  # (steps,), n_runs * this ~ chi2(6 n_runs)
    low, high = chi2.ppf([0.005, 0.995], 6 * n_runs) / n_runs
    inside = ((mean_over_runs > low) & (mean_over_runs < high)).double().mean()
    assert float(inside) >= 0.9, mean_over_runs
    total_low, total_high = chi2.ppf([0.001, 0.999], 6 * n_runs * len(mean_over_runs)) / (
        n_runs * len(mean_over_runs)
    )
    assert total_low < float(mean_over_runs.mean()) < total_high


def test_filter_beats_raw_measurements(drag_model, flight):
    truth = _truth(drag_model, flight, 50)
    meas = _measure(truth, torch.Generator().manual_seed(1))
    states, _ = _run(drag_model, truth, meas)
    tail = slice(15, None)
    est, true, raw = states[tail], truth[2:][tail], meas[2:][tail]
    pos_filt = (est[:, :3] - true[:, :3]).norm(dim=1).pow(2).mean().sqrt()
    pos_raw = (raw[:, :3] - true[:, :3]).norm(dim=1).pow(2).mean().sqrt()
    assert float(pos_filt) < 0.6 * float(pos_raw)
    ang_filt = quat_angle_between(est[:, 3:7], true[:, 3:7]).mean()
    ang_raw = quat_angle_between(raw[:, 3:7], true[:, 3:7]).mean()
    assert float(ang_filt) < 0.6 * float(ang_raw)
    torch.testing.assert_close(est[:, 3:7].norm(dim=1), torch.ones(len(est), dtype=torch.float64))


def _started(model, flight, meas: torch.Tensor | None = None) -> tuple[PoseEKF, torch.Tensor]:
    if meas is None:
        meas = _measure(_truth(model, flight, 8), torch.Generator().manual_seed(2))
    ekf = PoseEKF(model, CFG)
    ekf.reset(torch.arange(3, dtype=torch.float64) * DT, meas[:3])
    ekf.update(3 * DT, meas[3])
    return ekf, meas


def test_dropped_measurement_is_a_pure_prediction(drag_model, flight):
    ekf, _ = _started(drag_model, flight)
    before, P_before = ekf.state, ekf.covariance
    state = ekf.update(4 * DT, None)
    torch.testing.assert_close(state, rk4_step(drag_model, before[None], 4 * DT - 3 * DT)[0], rtol=0, atol=0)
    assert ekf.n_dropped == 1 and ekf.t == 4 * DT
    assert float(torch.trace(ekf.covariance)) > float(torch.trace(P_before))


def test_nan_measurement_is_rejected_never_propagated(drag_model, flight):
    a, meas = _started(drag_model, flight)
    b, _ = _started(drag_model, flight)
    bad = meas[4].clone()
    bad[5] = float("nan")
    a.update(4 * DT, bad)
    b.update(4 * DT, None)
    assert a.n_rejected == 1 and a.n_updates == b.n_updates
    # Not bit-exact: TorchScript's profiling executor may fuse a function differently on later calls.
    torch.testing.assert_close(a.state, b.state, rtol=0, atol=1e-12)
    torch.testing.assert_close(a.covariance, b.covariance, rtol=0, atol=1e-12)
    a.update(5 * DT, meas[5])  # and the filter carries on
    assert bool(torch.isfinite(a.state).all()) and bool(torch.isfinite(a.covariance).all())
    zero_q = meas[5].clone()
    zero_q[3:7] = 0.0
    a.update(6 * DT, zero_q)
    assert a.n_rejected == 2


def test_measured_quaternion_sign_changes_nothing(drag_model, flight):
    a, meas = _started(drag_model, flight)
    b, _ = _started(drag_model, flight)
    flipped = meas[4].clone()
    flipped[3:7] = -flipped[3:7]
    torch.testing.assert_close(
        a.update(4 * DT, meas[4]), b.update(4 * DT, flipped), rtol=0, atol=1e-12
    )  # flipping q then back rounds at ~1e-15
    torch.testing.assert_close(a.covariance, b.covariance, rtol=0, atol=1e-12)


def test_variable_time_steps_and_long_gaps(drag_model, flight):
    truth = _truth(drag_model, flight, 30)
    meas = _measure(truth, torch.Generator().manual_seed(3))
    ekf = PoseEKF(drag_model, CFG)
    ekf.reset(torch.tensor([0.0, DT, 2 * DT]), meas[:3])
    for k in (3, 4, 6, 7, 11, 12, 13, 25, 26, 27, 28, 29):  # irregular spacing, one 0.12 s gap
        ekf.update(k * DT, meas[k])
    assert float((ekf.state[:3] - truth[-1, :3]).norm()) < 0.01
    with pytest.raises(DataError, match="time went backwards"):
        ekf.update(0.1, meas[0])


def test_initializer_recovers_velocity_exactly_without_noise(flight):
    model = BallisticModel()
    truth = _truth(model, flight, 4)
    t, x, P = init_from_measurements(torch.arange(4, dtype=torch.float64) * DT, truth[:, :7], CFG)
    assert t == pytest.approx(3 * DT)
    torch.testing.assert_close(x[7:10], truth[-1, 7:10], rtol=0, atol=1e-9)  # a parabola, fitted exactly
    # The quaternion is not a parabola in time: the fit is off by about (omega h)^2 of |q_dot| ~ 5 /s.
    torch.testing.assert_close(x[10:], truth[-1, 10:], rtol=0, atol=0.01)
    assert bool((torch.linalg.eigvalsh(P) > 0).all())
    # Invalid rows are skipped; a single measurement starts at rest with the configured prior.
    meas = truth[:2, :7].clone()
    meas[1, 0] = float("nan")
    t, x, P = init_from_measurements(torch.tensor([0.0, DT]), meas, CFG)
    assert t == 0.0 and bool((x[7:] == 0).all()) and float(P[7, 7]) == CFG.init_vel_std**2


def test_ballistic_start_recovers_a_free_flight_and_has_the_lines_noise(flight):
    """init_fit "ballistic": exact on a drag-free flight (gravity taken out, then a line); from three noisy
    measurements its velocity scatters as its covariance says, 3.6 times less (in std) than the parabola's."""
    model = BallisticModel()
    truth = _truth(model, flight, 3)
    cfg = EKFConfig(**{**CFG.__dict__, "init_fit": "ballistic"})
    t, x, P = init_from_measurements(torch.arange(3, dtype=torch.float64) * DT, truth[:, :7], cfg)
    torch.testing.assert_close(x[:3], truth[-1, :3], rtol=0, atol=1e-9)
    torch.testing.assert_close(x[7:10], truth[-1, 7:10], rtol=0, atol=1e-9)
    # The quaternion's line leaves out its curvature (|q_ddot| ~ |omega|^2 / 4 ~ 25 /s^2): its rate is off by
    # about q_ddot h, its value by q_ddot h^2 / 6.
    torch.testing.assert_close(x[3:7], truth[-1, 3:7], rtol=0, atol=1e-3)
    torch.testing.assert_close(x[10:], truth[-1, 10:], rtol=0, atol=0.3)
    assert bool((torch.linalg.eigvalsh(P) > 0).all())
    gen = torch.Generator().manual_seed(0)
    times = torch.arange(3, dtype=torch.float64) * DT
    spread = {}
    for fit in ("parabola", "ballistic"):
        c = EKFConfig(**{**CFG.__dict__, "init_fit": fit})
        v = torch.stack([init_from_measurements(times, _measure(truth, gen), c)[1][7:10] for _ in range(400)])
        std = (v - truth[-1, 7:10]).std(dim=0)
        P = init_from_measurements(times, truth[:, :7], c)[2]
        torch.testing.assert_close(std, P.diagonal()[7:10].sqrt(), rtol=0.15, atol=0)
        spread[fit] = float(std.mean())
    assert spread["parabola"] / spread["ballistic"] == pytest.approx(2.55 / 0.71, rel=0.15)
    with pytest.raises(ConfigError, match=r"unknown init_fit 'line'; known: ballistic, parabola"):
        EKFConfig(init_fit="line")
    with pytest.raises(
        ConfigError, match=r"key 'init_fit': unknown choice 'line'; valid choices: 'parabola', 'ballistic'"
    ):
        from_dict(EKFConfig, {"init_fit": "line"})


@pytest.mark.parametrize("path", ["compiled", "torch"])
def test_errors(path, monkeypatch):
    if path == "torch":
        _torch_correction(monkeypatch)
    ekf = PoseEKF(BallisticModel(), CFG)
    with pytest.raises(NotFittedError, match=r"call reset\(t0, meas\) before"):
        ekf.update(0.0, torch.tensor([0, 0, 1, 1, 0, 0, 0.0]))
    with pytest.raises(ShapeError, match=r"must have shape \(7,\)"):
        ekf.reset(0.0, torch.zeros(6))
    ekf.reset(0.0, torch.tensor([0, 0, 1, 1, 0, 0, 0.0]))
    with pytest.raises(ShapeError, match=r"must have shape \(7,\)"):
        ekf.update(0.01, torch.zeros(3))
    with pytest.raises(DataError, match="no valid measurement"):
        init_from_measurements(torch.tensor([0.0]), torch.full((1, 7), float("nan")), CFG)
    with pytest.raises(DataError, match="strictly increasing"):
        init_from_measurements(torch.tensor([0.0, 0.0]), torch.tensor([[0, 0, 1, 1, 0, 0, 0.0]] * 2), CFG)
    with pytest.raises(ConfigError, match="meas_pos_std must be a positive number, got 0"):
        EKFConfig(meas_pos_std=0)
    with pytest.raises(ConfigError, match="accel_noise_std must be a number >= 0"):
        from_dict(EKFConfig, {"accel_noise_std": -1.0})
    with pytest.raises(ConfigError, match="unknown key 'meas_std'"):
        from_dict(EKFConfig, {"meas_std": 0.1})
    with pytest.raises(ConfigError, match="needs a jacobian"):
        PoseEKF(lambda z: z[:, :7], CFG)


def _torch_correction(monkeypatch) -> None:
    """Filters reset from now on correct in torch ops (the path without numba), not in the compiled kernel."""
    monkeypatch.setattr(ekf_module, "_correct_kernel", lambda: None)


def _sequence(model, flight) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, tuple[int, int, int]]:
    """States, covariances and NIS after each update of a run with every kind of measurement, and the counts.

    Updates at 100 Hz with a dropped (None), a NaN and a zero-quaternion measurement, two sign-flipped
    quaternions, a 30 ms gap and a second measurement at the same time (no prediction before it).
    """
    truth = _truth(model, flight, 20)
    meas = _measure(truth, torch.Generator().manual_seed(5))
    meas[9, 4] = float("nan")
    meas[12, 3:7] = 0.0
    meas[[10, 14], 3:7] *= -1.0
    ekf = PoseEKF(model, CFG)
    ekf.reset(torch.arange(3, dtype=torch.float64) * DT, meas[:3])
    steps = [(k, meas[k]) for k in range(3, 16)] + [(14, meas[14] + 0.001), (18, meas[18]), (19, meas[19])]
    steps[3] = (6, None)
    steps.sort(key=lambda step: step[0])  # the second measurement at 14 DT right after the first
    states, covs, nis = [], [], []
    for k, z in steps:
        states.append(ekf.update(k * DT, z))
        covs.append(ekf.covariance)
        nis.append(ekf.last_nis)
    return (
        torch.stack(states),
        torch.stack(covs),
        torch.tensor(nis),
        (ekf.n_updates, ekf.n_dropped, ekf.n_rejected),
    )


def test_compiled_correction_equals_the_torch_one(drag_model, flight, monkeypatch):
    kernels = pytest.importorskip("torchcatch.flight._forecast_numba")
    calls = []
    kernel = kernels.ekf_correct
    monkeypatch.setattr(kernels, "ekf_correct", lambda *a: calls.append(1) or kernel(*a))
    x_fast, P_fast, nis_fast, counts_fast = _sequence(drag_model, flight)
    assert len(calls) == 15  # every measurement but the dropped one, the rejected ones too
    _torch_correction(monkeypatch)
    x_ref, P_ref, nis_ref, counts_ref = _sequence(drag_model, flight)
    assert len(calls) == 15
    assert counts_fast == counts_ref == (3 + 13, 1, 2)
    # The two differ in the order of a few sums only (measured: states 1e-14, covariances 3e-15 of their
    # largest entry, NIS to the last bit).
    torch.testing.assert_close(x_fast, x_ref, rtol=0, atol=1e-12)
    scale = P_ref.abs().amax((1, 2), keepdim=True)
    torch.testing.assert_close(P_fast / scale, P_ref / scale, rtol=0, atol=1e-13)
    torch.testing.assert_close(nis_fast, nis_ref, rtol=1e-12, atol=0)
    # A rejected measurement leaves the NIS of the last update; the flipped quaternions were used as such
    # (a NIS of ~7, not ~1e4 from an innovation of ~2 in q).
    assert nis_fast[6] == nis_fast[5] and nis_fast[9] == nis_fast[8]
    assert float(nis_fast[[7, 11, 12]].max()) < 100.0
    torch.testing.assert_close(x_fast[:, 3:7].norm(dim=1), torch.ones(len(x_fast), dtype=torch.float64))


@pytest.mark.parametrize("path", ["compiled", "torch"])
def test_covariance_that_is_not_positive_definite_raises_and_leaves_the_prediction(
    path, drag_model, flight, monkeypatch
):
    if path == "torch":
        _torch_correction(monkeypatch)
    else:
        pytest.importorskip("numba")
    ekf, meas = _started(drag_model, flight)
    ekf._P[2, 2] = -1.0  # corrupt the covariance (S[2, 2] < 0)
    ekf.update(4 * DT, None)
    x, P, nis = ekf.state, ekf.covariance, ekf.last_nis
    with pytest.raises(
        torch.linalg.LinAlgError,
        match=r"PoseEKF.update at t=0.04: the innovation covariance S = P\[:7, :7\] \+ R is not positive "
        r"definite \(its leading minor of order 3 is not positive definite\)",
    ):
        ekf.update(4 * DT, meas[4])
    assert torch.equal(ekf.state, x) and torch.equal(ekf.covariance, P)
    assert ekf.last_nis == nis and ekf.n_updates == 4


@pytest.mark.parametrize("path", ["compiled", "torch"])
def test_measurement_types_and_shape_errors(path, drag_model, flight, monkeypatch):
    if path == "torch":
        _torch_correction(monkeypatch)
    a, meas = _started(drag_model, flight)
    z = meas[4]
    a.update(4 * DT, z)
    as_rows = torch.stack([z, z], 1)  # z as the non-contiguous column of a (7, 2) tensor
    z32 = z.float()
    for same, value in (
        (z.tolist(), z),
        (z.numpy(), z),
        (z.clone().requires_grad_(True), z),
        (as_rows[:, 1], z),
        (z32, z32.double()),
    ):
        b, _ = _started(drag_model, flight, meas)
        a_ref, _ = _started(drag_model, flight, meas)
        # Not bit-exact: TorchScript may fuse differently on later calls (see the NaN test).
        torch.testing.assert_close(b.update(4 * DT, same), a_ref.update(4 * DT, value), rtol=0, atol=1e-12)
    for bad in (torch.zeros(3), np.zeros((1, 7)), [0.0] * 8):
        with pytest.raises(ShapeError, match=r"PoseEKF.update: a pose measurement must have shape \(7,\)"):
            a.update(5 * DT, bad)
    assert a.n_updates == 5 and a.t == 5 * DT  # predicted to t before the measurement was read, as ever


def test_state_and_covariance_are_copies(drag_model, flight):
    ekf, meas = _started(drag_model, flight)
    x, P = ekf.state, ekf.covariance
    x_kept, P_kept = x.clone(), P.clone()
    returned = ekf.update(4 * DT, meas[4])
    # The filter writes its own buffers in place, never a tensor it handed out.
    assert torch.equal(x, x_kept) and torch.equal(P, P_kept)
    assert not torch.equal(ekf.state, x) and not torch.equal(ekf.covariance, P)  # it did move on
    torch.testing.assert_close(returned, ekf.state, rtol=0, atol=0)
    returned.zero_()
    ekf.state.zero_()
    ekf.covariance.zero_()
    assert float(ekf.state[3:7].norm()) == pytest.approx(1.0) and float(ekf.covariance[0, 0]) > 0


def test_observe_is_update_without_the_returned_state(drag_model, flight):
    a, meas = _started(drag_model, flight)
    b, _ = _started(drag_model, flight)
    bad = meas[5].clone()
    bad[0] = float("nan")
    for k, z in ((4, meas[4]), (5, bad), (6, None), (7, meas[7].numpy())):  # kept, rejected, dropped, NumPy
        assert a.observe(k * DT, z) is None
        b.update(k * DT, z)
        assert torch.equal(a.state, b.state) and torch.equal(a.covariance, b.covariance)
    assert (a.n_updates, a.n_rejected, a.n_dropped) == (b.n_updates, b.n_rejected, b.n_dropped) == (6, 1, 1)
    x = a.zeta_numpy()
    np.testing.assert_array_equal(x, a.zeta.numpy())
    x[:] = 0.0  # a copy: the filter's state is not written
    assert float(a.state[3:7].norm()) == pytest.approx(1.0)


def test_initial_state_does_not_depend_on_memory_layout():
    # torch's LAPACK (MKL) solved this fit with last-bit differences that followed the arrays' alignment
    # (3 distinct results in 3000 calls), so one throw could start from different states from run to run.
    rng = np.random.default_rng(0)
    times = np.array([0.0, 1.0, 2.0]) / 240.0
    meas = rng.normal(size=(3, 7))
    results, held = set(), []
    for i in range(2000):
        held.append(torch.empty(1 + (i * 7919) % 37, dtype=torch.float64))  # moves the next allocations
        if len(held) > 40:
            held.pop((i * 104729) % len(held))
        _, x, P = init_from_measurements(torch.as_tensor(times), torch.as_tensor(meas), CFG)
        results.add(x.numpy().tobytes() + P.numpy().tobytes())
    assert len(results) == 1
