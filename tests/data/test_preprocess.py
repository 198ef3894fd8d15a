"""Preprocessing: known derivatives of a smooth synthetic throw are recovered; bad input is named."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchcatch.data.preprocess import PreprocessConfig, Trajectory, preprocess
from torchcatch.exceptions import ConfigError, DataError, ShapeError

RATE = 240.0
AXIS = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])


def synthetic(duration: float = 0.8, rate: float = RATE) -> dict[str, np.ndarray]:
    """A throw with closed-form derivatives: parabola plus a 2 Hz wobble; a spin-up about a fixed axis."""
    t = np.arange(round(duration * rate)) / rate
    p0, v0, a0 = np.array([-2.5, 0.1, 0.8]), np.array([5.0, 0.2, 3.0]), np.array([-1.0, 0.3, -9.81])
    amp, w = np.array([0.03, 0.02, -0.04]), 2 * np.pi * 2.0
    pos = p0 + np.outer(t, v0) + 0.5 * np.outer(t**2, a0) + np.outer(np.sin(w * t), amp)
    vel = v0 + np.outer(t, a0) + np.outer(w * np.cos(w * t), amp)
    acc = a0 + np.outer(-(w**2) * np.sin(w * t), amp)
    th0, thd0, thdd = 0.3, 8.0, 6.0  # angle (rad), rate (rad/s), spin-up (rad/s^2)
    th, thd = th0 + thd0 * t + 0.5 * thdd * t**2, thd0 + thdd * t
    c, s = np.cos(th / 2), np.sin(th / 2)
    quat = np.column_stack([c, s[:, None] * AXIS])
    dq = 0.5 * np.column_stack([-s, c[:, None] * AXIS])  # dq/dth
    quat_dot = dq * thd[:, None]
    quat_ddot = -0.25 * quat * thd[:, None] ** 2 + dq * thdd
    return {"t": t, "pos": pos, "quat": quat, "vel": vel, "acc": acc, "quat_dot": quat_dot,
            "quat_ddot": quat_ddot, "omega": thd[:, None] * AXIS}  # fmt: skip


def _one(trajs: list[Trajectory]) -> Trajectory:
    assert len(trajs) == 1
    return trajs[0]


def test_recovers_known_derivatives_of_a_smooth_throw() -> None:
    s = synthetic()
    tr = _one(preprocess(s["t"], s["pos"], s["quat"]))
    inner = slice(15, -15)  # 60 ms from each end
    err = {
        "vel": (tr.vel.numpy() - s["vel"]),
        "acc": (tr.acc.numpy() - s["acc"]),
        "quat_dot": (tr.xi_dot[:, 3:].numpy() - s["quat_dot"]),
        "quat_ddot": (tr.xi_ddot[:, 3:].numpy() - s["quat_ddot"]),
    }
    assert np.abs(tr.xi.numpy()[:, :3] - s["pos"]).max() < 1e-4
    assert np.abs(err["vel"][inner]).max() < 1e-3
    assert np.abs(err["acc"][inner]).max() < 0.05
    assert np.abs(err["quat_dot"][inner]).max() < 1e-3
    assert np.abs(err["quat_ddot"][inner]).max() < 0.05
    # Near the ends the quadratic extension keeps the errors small too.
    assert np.sqrt(np.mean(err["vel"] ** 2)) < 5e-3
    assert np.sqrt(np.mean(err["acc"] ** 2)) < 0.5
    assert np.abs(tr.omega.numpy()[inner] - s["omega"][inner]).max() < 2e-3


def test_quadratic_edges_beat_odd_reflection_on_an_accelerating_throw() -> None:
    s = synthetic()
    errs = {}
    for edge in ("quadratic", "odd"):
        tr = _one(preprocess(s["t"], s["pos"], s["quat"], PreprocessConfig(edge=edge)))
        errs[edge] = np.sqrt(np.mean((tr.acc.numpy() - s["acc"]) ** 2))
    assert errs["quadratic"] < 0.5 * errs["odd"]


def test_quaternion_sign_flips_and_scale_do_not_change_the_result() -> None:
    s = synthetic()
    rng = np.random.default_rng(0)
    flips = np.where(rng.uniform(size=len(s["t"])) < 0.3, -1.0, 1.0)
    scale = 1.0 + 1e-3 * rng.standard_normal(len(s["t"]))
    ref = _one(preprocess(s["t"], s["pos"], s["quat"]))
    got = _one(preprocess(s["t"], s["pos"], s["quat"] * (flips * scale)[:, None]))
    assert torch.allclose(got.xi, ref.xi, atol=1e-3)
    assert torch.allclose(
        torch.linalg.norm(got.quat, dim=-1), torch.ones(len(got), dtype=torch.float64), atol=1e-12
    )


def test_learning_sample_is_zeta_14_to_xi_ddot_7() -> None:
    s = synthetic()
    tr = _one(preprocess(s["t"], s["pos"], s["quat"]))
    assert tr.zeta.shape == (len(s["t"]), 14) and tr.target.shape == (len(s["t"]), 7)
    assert torch.equal(tr.zeta[:, 7:], tr.xi_dot) and tr.zeta.dtype == torch.float64


def test_short_dropouts_are_interpolated_on_the_uniform_grid() -> None:
    s = synthetic()
    keep = np.ones(len(s["t"]), dtype=bool)
    keep[[40, 41, 42, 100, 150, 151]] = False  # gaps of 3, 1, 2 frames (12.5 ms at most)
    tr = _one(preprocess(s["t"][keep], s["pos"][keep], s["quat"][keep]))
    assert len(tr) == len(s["t"])
    assert np.allclose(tr.t.numpy(), s["t"])
    assert np.abs(tr.vel.numpy()[15:-15] - s["vel"][15:-15]).max() < 2e-3


def test_a_long_dropout_splits_the_throw() -> None:
    s = synthetic()
    keep = np.ones(len(s["t"]), dtype=bool)
    keep[80:100] = False  # 83 ms, longer than max_gap_s = 25 ms
    segs = preprocess(s["t"][keep], s["pos"][keep], s["quat"][keep], source="throw.csv")
    assert [len(g) for g in segs] == [80, len(s["t"]) - 100]
    assert [g.segment for g in segs] == [0, 1] and segs[0].source == "throw.csv"


def test_noise_is_filtered() -> None:
    s = synthetic()
    rng = np.random.default_rng(1)
    noisy = s["pos"] + rng.normal(scale=1e-3, size=s["pos"].shape)
    tr = _one(preprocess(s["t"], noisy, s["quat"]))
    raw = np.gradient(noisy, s["t"], axis=0)
    err_raw = np.sqrt(np.mean((raw - s["vel"]) ** 2))
    err = np.sqrt(np.mean((tr.vel.numpy() - s["vel"]) ** 2))
    assert err < 0.25 * err_raw


def test_quaternions_have_their_own_cutoff_and_the_positions_keep_theirs() -> None:
    """Mocap-like noise (0.2 mm, 0.3 deg): a lower quaternion cutoff lowers the angular acceleration's error
    against the closed form, leaves the positions' filtering as it was, and the same cutoff twice is the default."""
    s = synthetic()
    rng = np.random.default_rng(3)
    pos = s["pos"] + rng.normal(scale=2e-4, size=s["pos"].shape)
    quat = s["quat"] + rng.normal(scale=0.5 * np.radians(0.3), size=s["quat"].shape)
    base = _one(preprocess(s["t"], pos, quat, PreprocessConfig(cutoff_hz=10.0)))
    same = _one(preprocess(s["t"], pos, quat, PreprocessConfig(cutoff_hz=10.0, quat_cutoff_hz=10.0)))
    low = _one(preprocess(s["t"], pos, quat, PreprocessConfig(cutoff_hz=10.0, quat_cutoff_hz=5.0)))
    for a, b in ((base.xi, same.xi), (base.xi_dot, same.xi_dot), (base.xi_ddot, same.xi_ddot)):
        assert torch.equal(a, b)
    for a, b in ((base.xi, low.xi), (base.xi_dot, low.xi_dot), (base.xi_ddot, low.xi_ddot)):
        assert torch.equal(a[:, :3], b[:, :3])
    inner = slice(15, -15)

    def rms(tr: Trajectory) -> float:
        return float(np.sqrt(np.mean((tr.xi_ddot[inner, 3:].numpy() - s["quat_ddot"][inner]) ** 2)))

    assert rms(low) < 0.4 * rms(base)


def test_bad_input_is_named() -> None:
    s = synthetic()
    pos = s["pos"].copy()
    pos[3, 1] = np.nan
    with pytest.raises(DataError, match="throw7: row 3: pos is NaN or infinite"):
        preprocess(s["t"], pos, s["quat"], source="throw7")
    t = s["t"].copy()
    t[5] = t[4]
    with pytest.raises(DataError, match="row 5: time .* is not after the previous row's"):
        preprocess(t, s["pos"], s["quat"])
    with pytest.raises(DataError, match="5 samples, too short to differentiate"):
        preprocess(s["t"][:5], s["pos"][:5], s["quat"][:5])
    with pytest.raises(ShapeError, match=r"expected t \(N,\), pos \(N, 3\), quat \(N, 4\)"):
        preprocess(s["t"], s["pos"][:, :2], s["quat"])
    slow = synthetic(rate=40.0)
    with pytest.raises(DataError, match="cutoff_hz 25.0 Hz is not below the Nyquist frequency 20.0 Hz"):
        preprocess(slow["t"], slow["pos"], slow["quat"])
    with pytest.raises(DataError, match="quat_cutoff_hz 21.0 Hz is not below the Nyquist frequency 20.0 Hz"):
        preprocess(
            slow["t"], slow["pos"], slow["quat"], PreprocessConfig(cutoff_hz=10.0, quat_cutoff_hz=21.0)
        )
    keep = np.arange(len(s["t"])) % 15 < 5  # runs of 5 frames between 42 ms dropouts
    with pytest.raises(DataError, match="no segment of at least 12 samples"):
        preprocess(s["t"][keep], s["pos"][keep], s["quat"][keep])


def test_bad_config() -> None:
    with pytest.raises(ConfigError, match="min_samples must be >= 4"):
        PreprocessConfig(min_samples=3)
    with pytest.raises(ConfigError, match="cutoff_hz must be positive"):
        PreprocessConfig(cutoff_hz=0.0)
    with pytest.raises(ConfigError, match=r"quat_cutoff_hz must be positive or None \(cutoff_hz\), got -5.0"):
        PreprocessConfig(quat_cutoff_hz=-5.0)


def test_trim_drops_the_ends_of_each_segment_and_keeps_the_rest_unchanged() -> None:
    s = synthetic()
    full = _one(preprocess(s["t"], s["pos"], s["quat"]))
    cut = _one(preprocess(s["t"], s["pos"], s["quat"], PreprocessConfig(trim_s=7 / RATE)))
    assert len(cut) == len(full) - 14
    assert torch.equal(cut.t, full.t[7:-7])
    for name in ("xi", "xi_dot", "xi_ddot"):
        assert torch.equal(getattr(cut, name), getattr(full, name)[7:-7])
    # what is dropped is where the end effects are: the acceleration error there exceeds the interior's
    err = np.abs(full.acc.numpy() - s["acc"]).max(axis=1)
    assert err[np.r_[0:7, -7:0]].max() > 3 * err[7:-7].max()
    # each segment is trimmed: a 0.1 s dropout splits the throw in two
    keep = (s["t"] < 0.3) | (s["t"] > 0.4)
    parts = preprocess(s["t"][keep], s["pos"][keep], s["quat"][keep], PreprocessConfig(trim_s=7 / RATE))
    whole = preprocess(s["t"][keep], s["pos"][keep], s["quat"][keep])
    assert [len(p) for p in parts] == [len(p) - 14 for p in whole]


def test_trim_that_leaves_too_little_is_named() -> None:
    s = synthetic(duration=0.1)
    with pytest.raises(DataError, match="after trimming 0.04 s at each end"):
        preprocess(s["t"], s["pos"], s["quat"], PreprocessConfig(trim_s=0.04))
    with pytest.raises(ConfigError, match=r"trim_s must be >= 0 \(seconds dropped at each end\), got -0.01"):
        PreprocessConfig(trim_s=-0.01)
