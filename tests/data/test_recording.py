"""Mocap-like recording: exact samples of the simulator, the stated noise, dropouts, visibility."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchcatch.data.recording import RecordingConfig, record, sim_timestep_for, simulate_recording
from torchcatch.exceptions import ConfigError, DataError
from torchcatch.geometry import quat_angle_between
from torchcatch.sim.throws import ThrowConfig, ThrowInit, simulate_throw

X0, V0, W0 = np.array([-2.5, 0.15, 0.8]), np.array([5.0, 0.0, 3.0]), np.array([3.0, -4.0, 6.0])
INIT = ThrowInit(x0=X0, q0=np.array([1.0, 0, 0, 0]), v0=V0, w0=W0, internal_qpos=np.zeros(0))


@pytest.mark.parametrize(("rate", "dt"), [(100.0, 0.002), (240.0, 1 / 720), (120.0, 1 / 600)])
def test_sim_timestep_divides_the_sampling_period(rate: float, dt: float) -> None:
    got = sim_timestep_for(rate, 0.002)
    assert got == pytest.approx(dt) and got <= 0.002
    assert (1 / rate) / got == pytest.approx(round((1 / rate) / got))


def _flight(rate: float = 240.0, x0: np.ndarray = X0):
    return simulate_throw("box", x0, V0, W0, timestep=sim_timestep_for(rate))


def test_noise_free_recording_is_the_simulator_state() -> None:
    f = _flight()
    rec = record(
        f,
        RecordingConfig(position_noise_m=0, orientation_noise_deg=0, dropout_prob=0),
        np.random.default_rng(0),
        INIT,
    )
    assert rec.observed.all() and np.array_equal(rec.t, rec.true_t)
    assert np.allclose(np.diff(rec.t), 1 / 240)
    assert np.allclose(rec.pos, f.pos[::3][: len(rec)]) and np.allclose(rec.quat, f.quat[::3][: len(rec)])
    assert np.allclose(rec.true_xi_dot[:, :3], f.vel[::3][: len(rec)])


def test_noise_has_the_configured_size() -> None:
    f = _flight()
    cfg = RecordingConfig(position_noise_m=0.002, orientation_noise_deg=1.5, dropout_prob=0)
    rec = record(f, cfg, np.random.default_rng(1), INIT)
    resid = rec.pos - rec.true_xi[:, :3]
    assert np.std(resid) == pytest.approx(0.002, rel=0.1)
    angle = quat_angle_between(torch.as_tensor(rec.quat), torch.as_tensor(rec.true_xi[:, 3:])).numpy()
    # A rotation vector with sigma per axis has E|theta|^2 = 3 sigma^2.
    assert np.sqrt(np.mean(angle**2)) == pytest.approx(math.sqrt(3) * math.radians(1.5), rel=0.1)


def test_dropouts_remove_frames_but_keep_both_ends() -> None:
    f = _flight()
    cfg = RecordingConfig(dropout_prob=0.05, dropout_max_frames=4)
    rec = record(f, cfg, np.random.default_rng(2), INIT)
    missing = 1 - rec.observed.mean()
    mean_len = 2.5
    expected = 0.05 * mean_len / (1 + 0.05 * mean_len)  # fraction of frames inside dropouts
    assert missing == pytest.approx(expected, abs=0.06)
    assert rec.observed[0] and rec.observed[-1]
    assert np.array_equal(rec.t, rec.true_t[rec.observed])
    runs = np.diff(np.flatnonzero(np.diff(np.concatenate([[1], rec.observed.astype(int), [1]])) != 0))[::2]
    assert runs.max() <= 4


def test_recording_starts_when_the_object_comes_within_range() -> None:
    far = np.array([-4.5, 0.0, 1.0])  # 4.6 m from the base: not visible at release
    f = _flight(x0=far)
    rec = record(f, RecordingConfig(dropout_prob=0), np.random.default_rng(3), INIT)
    dist = np.linalg.norm(rec.true_xi[:, :3], axis=-1)
    assert (dist <= 3.5).all()
    assert rec.true_t[0] > 0.1
    before = np.linalg.norm(f.pos[np.searchsorted(f.t, rec.true_t[0] - 1 / 240 - 1e-9)])
    assert before > 3.5


def test_never_visible_is_an_error() -> None:
    f = _flight()
    with pytest.raises(DataError, match="never within 0.5 m of the robot base"):
        record(f, RecordingConfig(visibility_range_m=0.5), np.random.default_rng(0), INIT)


def test_the_timestep_must_divide_the_sampling_period() -> None:
    f = simulate_throw("box", X0, V0, W0, timestep=0.002)
    with pytest.raises(ConfigError, match=r"does not divide the sampling period 1/240.0 s.*0.00138"):
        record(f, RecordingConfig(rate_hz=240.0), np.random.default_rng(0), INIT)


def test_simulate_recording_is_seeded() -> None:
    a, _ = simulate_recording("bottle", ThrowConfig(), RecordingConfig(), np.random.default_rng(5))
    b, _ = simulate_recording("bottle", ThrowConfig(), RecordingConfig(), np.random.default_rng(5))
    assert np.array_equal(a.pos, b.pos) and np.array_equal(a.observed, b.observed)


def test_bad_config() -> None:
    with pytest.raises(ConfigError, match=r"dropout_prob must be in \[0, 1\)"):
        RecordingConfig(dropout_prob=1.0)
    with pytest.raises(ConfigError, match="rate_hz must be positive"):
        RecordingConfig(rate_hz=0.0)
