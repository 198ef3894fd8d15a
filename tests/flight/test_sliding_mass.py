"""The water bottle's sliding-mass model and its 20-D EKF: MJCF parameters, physics invariants, MuJoCo, the filter."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from torchcatch.data.recording import RecordingConfig, simulate_recording
from torchcatch.exceptions import ConfigError, DataError, NotFittedError, ShapeError
from torchcatch.flight import ObjectDynamics, SlidingMassEKF, SlidingMassModel, SlidingMassNoise
from torchcatch.flight.sliding_mass import check_sliding_state, shell_geoms
from torchcatch.geometry import quat_angle_between, quat_to_matrix
from torchcatch.sim.objects import get_object
from torchcatch.sim.throws import ThrowConfig

WATER = get_object("water_bottle")


@pytest.fixture(scope="module")
def model() -> SlidingMassModel:
    return SlidingMassModel(WATER)


@pytest.fixture(scope="module")
def airless_throw():
    """A water-bottle throw simulated by MuJoCo without air (density and viscosity 0), recorded with noise."""
    throw = ThrowConfig(preset="table1", density=0.0, viscosity=0.0, max_time=1.0)
    rec, _ = simulate_recording("water_bottle", throw, RecordingConfig(), np.random.default_rng(3))
    return rec


def com_and_momentum(
    model: SlidingMassModel, x: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Whole-object centre of mass (base frame), its velocity and the angular momentum about it, from states ``(B, 20)``."""
    from torchcatch.flight.dynamics import body_features

    zeta = torch.cat([x[:, :7], x[:, 10:17]], 1)
    omega_b = body_features(zeta)[:, :3]
    R = quat_to_matrix(x[:, 3:7])
    M = model.m_b + model.m_w
    r_w = model.r0 + x[:, 7:10]
    c = (model.m_b * model.c_b + model.m_w * r_w) / M  # object axes
    com = x[:, :3] + torch.einsum("bij,bj->bi", R, c)
    cross = torch.linalg.cross
    v_point = lambda r, rdot: x[:, 10:13] + torch.einsum("bij,bj->bi", R, cross(omega_b, r) + rdot)  # noqa: E731
    v_b = v_point(model.c_b.expand_as(r_w), torch.zeros_like(r_w))
    v_w = v_point(r_w, x[:, 17:20])
    v_com = (model.m_b * v_b + model.m_w * v_w) / M
    L = (
        torch.einsum("bij,bj->bi", R, omega_b @ model.I_b.T)
        + model.m_b
        * cross(torch.einsum("bij,bj->bi", R, model.c_b.expand_as(r_w)) + x[:, :3] - com, v_b - v_com)
        + model.m_w * cross(torch.einsum("bij,bj->bi", R, r_w) + x[:, :3] - com, v_w - v_com)
    )
    return com, v_com, L


def state(s=(0.01, -0.02, 0.06), s_dot=(0.2, -0.1, -0.5), omega_b=(6.0, -8.0, 11.0)) -> torch.Tensor:
    from torchcatch.geometry import angular_velocity_to_quat_rate

    q = torch.tensor([0.9, 0.2, -0.3, 0.25], dtype=torch.float64)
    q = q / q.norm()
    q_dot = angular_velocity_to_quat_rate(q, torch.tensor(omega_b, dtype=torch.float64), frame="body")
    p, v = torch.tensor([-2.0, 0.1, 1.5]), torch.tensor([4.0, -0.2, 3.0])
    return torch.cat(
        [p.double(), q, torch.tensor(s).double(), v.double(), q_dot, torch.tensor(s_dot).double()]
    )


def test_parameters_add_up_to_the_mjcf_object(model):
    """Shell + sliding mass at rest: the MJCF's total mass, centre of mass and inertia."""
    assert model.m_b == pytest.approx(0.033) and model.m_w == pytest.approx(0.1)
    M = model.m_b + model.m_w
    assert M == pytest.approx(WATER.mass, rel=1e-12)
    com = (model.m_b * model.c_b + model.m_w * model.r0) / M
    torch.testing.assert_close(com, WATER.com_in_measurement, atol=1e-12, rtol=0)
    inertia = model.I_b.clone()
    for m, c in ((model.m_b, model.c_b), (model.m_w, model.r0)):
        d = c - com
        inertia += m * (d @ d * torch.eye(3, dtype=torch.float64) - torch.outer(d, d))
    torch.testing.assert_close(inertia, WATER.inertia, atol=1e-12, rtol=0)
    torch.testing.assert_close(model.hi, torch.tensor([0.025, 0.025, 0.085], dtype=torch.float64))
    torch.testing.assert_close(model.lo, -model.hi)


def test_without_air_momentum_is_conserved_inside_the_limits(model):
    """No air: the centre of mass falls with g, the angular momentum about it is constant (inside the limits)."""
    x0 = state(s=(0.0, 0.0, 0.0), s_dot=(0.05, -0.05, 0.2))
    t, X = model.forecast(x0, 0.1, dt=0.002)
    com, v_com, L = com_and_momentum(model, X[0])
    assert bool((X[0, :, 7:10].abs() < model.hi).all()), "the test needs the mass inside its range"
    g = torch.tensor([0.0, 0.0, -9.81], dtype=torch.float64)
    parabola = com[0] + v_com[0] * t[:, None] + 0.5 * g * t[:, None] ** 2
    torch.testing.assert_close(com, parabola, atol=1e-9, rtol=0)
    torch.testing.assert_close(L, L[:1].expand_as(L), atol=1e-9, rtol=0)


def test_the_limits_stop_the_mass_and_damping_takes_energy(model):
    """Thrown against its axial limit, the mass comes back inside (a little past it at most: soft limits)."""
    x0 = state(s=(0.0, 0.0, 0.08), s_dot=(0.0, 0.0, 1.0), omega_b=(0.0, 0.0, 0.0))
    _, X = model.forecast(x0, 0.3, dt=0.002)
    s = X[0, :, 9]
    assert float(s.max()) < 0.085 + 0.02
    assert float(s[-1]) < 0.085 + 1e-3


def test_forecast_follows_mujoco_without_air(model, airless_throw):
    """From MuJoCo's true state (the water's from the true centre of mass), 0.1 s ahead without air."""
    rec = airless_throw
    X = model.true_state(rec.true_xi, rec.true_xi_dot, rec.true_com, rec.true_t)
    starts = np.arange(5, len(rec.true_t) - 24, 12)
    _, F = model.forecast(X[starts], 0.1, dt=0.01)
    true = torch.as_tensor(rec.true_xi[starts + 24])
    pos = (F[:, -1, :3] - true[:, :3]).norm(dim=1)
    ori = torch.rad2deg(quat_angle_between(F[:, -1, 3:7], true[:, 3:7]))
    assert float(pos.mean()) < 0.007, pos  # measured 0.45 cm, 1.5 deg
    assert float(ori.mean()) < 2.5, ori


@pytest.mark.slow
def test_the_filter_finds_the_water_and_forecasts_better_than_a_rigid_body(model, airless_throw):
    """On noisy poses alone the EKF's water estimate ends within 2 cm, and its 0.1-s forecasts beat the MJCF's
    rigid body (the water frozen at rest)."""
    from torchcatch.flight import EKFConfig, PoseEKF, RigidBodyModel, forecast

    rec = airless_throw
    cfg = EKFConfig(meas_pos_std=0.0002, meas_quat_std=0.0026)
    ekf, rigid = (
        SlidingMassEKF(model, cfg),
        PoseEKF(RigidBodyModel(WATER.inertia, WATER.com_in_measurement), cfg),
    )
    meas = np.concatenate([rec.pos, rec.quat], 1)
    for f in (ekf, rigid):
        f.reset(rec.t[:3], meas[:3])
    truth = model.true_state(rec.true_xi, rec.true_xi_dot, rec.true_com, rec.true_t)
    rows = {int(k): i for i, k in enumerate(np.nonzero(rec.observed)[0])}
    errs = {"sliding": [], "rigid": []}
    k0 = int(np.nonzero(rec.observed)[0][2])
    for k in range(k0 + 1, len(rec.true_t) - 24):
        z = meas[rows[k]] if k in rows else None
        for f in (ekf, rigid):
            f.update(float(rec.true_t[k]), z)
        if (k - k0) % 12 == 0 and rec.true_t[k] - rec.true_t[k0] > 0.15:
            true = torch.as_tensor(rec.true_xi[k + 24, :3])
            end = model.forecast(ekf.state, 0.1)[1][0, -1, :3]
            errs["sliding"].append(float((end - true).norm()))
            end = forecast(rigid.model, rigid.state[None], 0.1).zeta[0, -1, :3]
            errs["rigid"].append(float((end - true).norm()))
    water_err = float((ekf.state[7:10] - truth[len(rec.true_t) - 25, 7:10]).norm())
    print(f"water {100 * water_err:.2f} cm; 0.1 s: sliding {100 * np.mean(errs['sliding']):.2f} cm, rigid "
          f"{100 * np.mean(errs['rigid']):.2f} cm")  # fmt: skip
    assert water_err < 0.02
    assert np.mean(errs["sliding"]) < 0.6 * np.mean(errs["rigid"]), errs


def test_filter_handles_dropped_and_bad_measurements(model):
    ekf = SlidingMassEKF(model)
    with pytest.raises(NotFittedError):
        _ = ekf.state
    x0 = state()
    ekf.reset(0.0, x0[:7].numpy())
    ekf.update(1 / 240, None)
    assert ekf.n_dropped == 1
    before = ekf.state
    bad = x0[:7].clone()
    bad[0] = float("nan")
    after = ekf.update(2 / 240, bad)
    assert ekf.n_rejected == 1 and bool(torch.isfinite(after).all())
    assert not torch.equal(before, after)  # predicted, not corrected
    flipped = x0[:7].clone()
    flipped[3:7] *= -1  # the same orientation: no jump
    ekf.update(3 / 240, flipped)
    assert float((ekf.state[3:7] - x0[3:7]).abs().max()) < 0.05
    with pytest.raises(ShapeError):
        ekf.update(4 / 240, np.zeros(6))
    with pytest.raises(DataError, match="backwards"):
        ekf.update(0.0, x0[:7])


def test_bad_input_is_named(model):
    with pytest.raises(ConfigError, match="three internal slide joints"):
        SlidingMassModel(get_object("bottle"))
    air = ObjectDynamics.load("models/dynamics/bottle.safetensors", object_name="bottle")
    with pytest.raises(ConfigError, match="both air and air_spec"):
        SlidingMassModel(WATER, air)
    with pytest.raises(ShapeError, match=r"\(B, 20\)"):
        check_sliding_state(torch.zeros(3, 14))
    with pytest.raises(DataError, match="NaN"):
        model.forecast(torch.full((20,), float("nan")), 0.1)
    with pytest.raises(ConfigError, match="positive"):
        SlidingMassNoise(mass_accel_noise_std=0.0)
    assert dataclasses.asdict(SlidingMassNoise())["init_offset_std"] == 0.05


def test_water_bottle_has_the_bottle_shell():
    """The shipped config takes the water bottle's air from the bottle's model: their shells must be equal."""
    assert shell_geoms(WATER) == shell_geoms(get_object("bottle"))
    assert shell_geoms(WATER) != shell_geoms(get_object("box"))


@pytest.fixture(scope="module")
def air_model() -> SlidingMassModel:
    air = ObjectDynamics.load("models/dynamics/bottle.safetensors", object_name="bottle")
    return SlidingMassModel(WATER, air, get_object("bottle"))


def random_states(n: int, seed: int = 0) -> torch.Tensor:
    """States with the mass inside and past its limits (both ends, every axis)."""
    g = torch.Generator().manual_seed(seed)
    rows = [state(s=tuple((torch.rand(3, generator=g) * 0.24 - 0.12).tolist()),
                  s_dot=tuple((torch.randn(3, generator=g) * 0.5).tolist()),
                  omega_b=tuple((torch.randn(3, generator=g) * 8).tolist())) for _ in range(n)]  # fmt: skip
    return torch.stack(rows)


@pytest.mark.parametrize("with_air", [False, True])
def test_compiled_model_equals_torch(model, air_model, with_air):
    from torchcatch.flight import _sliding_numba as nb

    m = air_model if with_air else model
    X = random_states(12)
    expected = m(X)
    args = m.kernel_args()
    feat, u, y = np.empty(9), np.empty(9), np.empty(6)
    M = args[0].shape[1]
    arg, scratch, out = np.empty(M), np.empty(M), np.empty(10)
    for i in range(len(X)):
        nb.sm_accel(X[i].numpy().copy(), *args, feat, u, arg, scratch, y, out)
        np.testing.assert_allclose(out, expected[i].numpy(), rtol=1e-10, atol=1e-9)
    # a forecast: the same RK4 steps (from inside the limits: 30-ms steps past them are not stable)
    x0 = state()
    t_ref, ref = m.forecast(x0, 0.2, dt=0.01)
    t, traj, zeta = m.forecast_numpy(x0.numpy().copy(), 0.2, 0.01, 0.0)
    np.testing.assert_allclose(t, t_ref.numpy(), atol=1e-12)
    np.testing.assert_allclose(traj, ref[0].numpy(), rtol=1e-9, atol=1e-9)
    # coarser steps with Hermite slices in between: on the step times, the steps' states
    t3, traj3, zeta3 = m.forecast_numpy(x0.numpy().copy(), 0.21, 0.01, 1.0, step=0.03)
    assert t3.shape == (22,) and zeta3.shape == (22, 14) and t3[0] == 1.0
    np.testing.assert_allclose(zeta3[::3], traj3[:, np.r_[0:7, 10:17]], atol=1e-12)


def test_compiled_filter_equals_torch(air_model, airless_throw):
    rec = airless_throw
    meas = np.concatenate([rec.pos, rec.quat], 1)
    filters = [SlidingMassEKF(air_model, backend=b) for b in ("numba", "torch")]
    for f in filters:
        f.reset(rec.t[:3], meas[:3])
    for i in range(3, 40):
        z = None if i % 7 == 0 else meas[i]
        for f in filters:
            f.update(float(rec.t[i]), z)
    np.testing.assert_allclose(filters[0].state.numpy(), filters[1].state.numpy(), rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(
        filters[0].covariance.numpy(), filters[1].covariance.numpy(), rtol=1e-6, atol=1e-12
    )
    assert filters[0].n_dropped == filters[1].n_dropped > 0
    t, zeta = filters[0].forecast_numpy(0.3, dt=0.01, step=0.01)
    assert zeta.shape == (31, 14) and t[0] == pytest.approx(filters[0].t)
    torch.testing.assert_close(torch.from_numpy(zeta[0]), filters[0].zeta)
    # observe: update without the returned state, the same filter after it (the online loop's path)
    same = SlidingMassEKF(air_model)
    same.reset(rec.t[:3], meas[:3])
    for i in range(3, 40):
        z = None if i % 7 == 0 else meas[i]
        assert same.observe(float(rec.t[i]), z) is None
    assert torch.equal(same.state, filters[0].state) and torch.equal(same.covariance, filters[0].covariance)
    assert same.n_dropped == filters[0].n_dropped and same.n_updates == filters[0].n_updates
    x = same.zeta_numpy()
    np.testing.assert_array_equal(x, same.zeta.numpy())
    x[:] = 0.0  # a copy
    assert float(same.zeta[3:7].norm()) == pytest.approx(1.0)
