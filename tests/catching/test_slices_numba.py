"""The online loop's compiled slice bookkeeping against its NumPy reference."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchcatch.catching import _slices_numba as nb
from torchcatch.catching.online import CatcherConfig, _plannable, _quat_matrices
from torchcatch.flight.dynamics import GRAVITY
from torchcatch.geometry import quat_to_matrix


def _flights(rng: np.random.Generator, n: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """(times (T,), states (T, 14)) of ballistic throws toward the robot, some passing beside or below it."""
    out = []
    for _ in range(n):
        T = int(rng.integers(5, 80))
        x0 = np.array([rng.uniform(-3.0, -2.0), rng.uniform(-1.0, 1.0), rng.uniform(0.2, 1.5)])
        v0 = np.array([rng.uniform(3.0, 7.0), rng.uniform(-1.5, 1.5), rng.uniform(-1.0, 4.0)])
        t = 0.3 + 0.01 * np.arange(T)
        p = x0 + v0 * t[:, None] + 0.5 * np.array([0.0, 0.0, GRAVITY]) * t[:, None] ** 2
        q = rng.standard_normal((T, 4)) * rng.uniform(0.5, 2.0)  # not unit: the matrices of q / |q|
        zeta = np.concatenate([p, q, np.tile(v0, (T, 1)), rng.standard_normal((T, 4))], axis=1)
        out.append((t, zeta))
    return out


def _near_reference(pos: np.ndarray, cfg: CatcherConfig) -> np.ndarray:
    """The NumPy steps the near-slice kernel replaced: before the first slice below the floor, in range, high enough."""
    below = np.flatnonzero(pos[:, 2] < cfg.floor_z)
    ok = np.einsum("ij,ij->i", pos, pos) <= cfg.max_slice_distance**2
    if cfg.min_catch_height is not None:
        ok &= pos[:, 2] >= cfg.min_catch_height
    if below.size:
        ok[below[0] :] = False
    return ok


@pytest.mark.parametrize("min_height", [0.25, None])
@pytest.mark.parametrize("palm_speed", [1.5, None])
def test_plan_slices_are_the_numpy_selection(min_height, palm_speed) -> None:
    rng = np.random.default_rng(0)
    cfg = CatcherConfig(min_catch_height=min_height, palm_speed=palm_speed)
    n_timely = n_near_only = 0
    for t_arr, zeta in _flights(rng, 200):
        pos = np.ascontiguousarray(zeta[:, :3])
        t = float(rng.uniform(t_arr[0] - 0.6, t_arr[-1]))  # early, or with the last slices too close
        p_arm = rng.uniform(-0.6, 0.6, 3) + np.array([0.0, 0.0, 0.7])
        for has_target in (False, True):
            # the reference: on_measurement's NumPy steps
            near = _near_reference(pos, cfg)
            np.testing.assert_array_equal(
                _plannable(pos, cfg), near
            )  # plannable_slices' path is the same kernel
            lead = cfg.replan.stop_before_contact
            if palm_speed is not None:
                d = pos - p_arm
                lead = lead + np.sqrt(np.einsum("ij,ij->i", d, d)) / palm_speed
            timely = near & (t_arr - t >= lead)
            ref = np.flatnonzero(timely if has_target or timely.any() else near)
            idx = np.empty(len(t_arr), dtype=np.int64)
            n = nb.plan_slices(
                t_arr, pos, t, p_arm, cfg.floor_z, cfg.max_slice_distance**2,
                -np.inf if min_height is None else min_height, cfg.replan.stop_before_contact,
                0.0 if palm_speed is None else palm_speed, has_target, idx,
            )  # fmt: skip
            np.testing.assert_array_equal(idx[:n], ref)
            n_timely += timely.any()
            n_near_only += not timely.any() and near.any()
    assert n_timely >= 20 and n_near_only >= 20  # both branches were taken


def test_quat_matrices_are_the_rotations_of_the_normalized_quaternions() -> None:
    rng = np.random.default_rng(1)
    q = rng.standard_normal((60, 4)) * rng.uniform(0.2, 3.0, (60, 1))
    zeta = np.concatenate([rng.standard_normal((60, 3)), q, rng.standard_normal((60, 7))], axis=1)
    idx = np.sort(rng.choice(60, 25, replace=False)).astype(np.int64)
    out = np.empty((25, 3, 3))
    nb.quat_matrices(zeta[:, 3:7], idx, 25, out)  # a strided view, as the loop passes it
    ref = quat_to_matrix(torch.from_numpy(q[idx] / np.linalg.norm(q[idx], axis=1, keepdims=True))).numpy()
    np.testing.assert_allclose(out, ref, rtol=0, atol=1e-14)
    np.testing.assert_array_equal(_quat_matrices(q[idx]), out)  # the loop's helper is this kernel
    np.testing.assert_allclose(
        out @ np.swapaxes(out, 1, 2), np.broadcast_to(np.eye(3), (25, 3, 3)), atol=1e-14
    )


def test_window_end_is_where_the_ballistic_estimate_leaves_the_slices() -> None:
    rng = np.random.default_rng(2)
    t = np.arange(0.0, 1.0 + 1e-9, 0.02)
    fall = 0.5 * GRAVITY * t**2
    r2, floor_z = 1.5**2, 0.05
    kinds = set()
    for _ in range(300):
        x = np.concatenate([
            [rng.uniform(-3.0, 0.5), rng.uniform(-1.5, 1.5), rng.uniform(0.1, 2.0)], [1.0, 0.0, 0.0, 0.0],
            [rng.uniform(2.0, 8.0), rng.uniform(-2.0, 2.0), rng.uniform(-2.0, 5.0)], np.zeros(4),
        ])  # fmt: skip
        # the reference: the NumPy grid the loop used
        p = x[:3] + t[:, None] * x[7:10]
        p[:, 2] += fall
        inside = np.einsum("ij,ij->i", p, p) <= r2
        gone = p[:, 2] < floor_z
        if inside.any():
            first = int(inside.argmax())
            gone[first:] |= ~inside[first:]
        ref = int(gone.argmax()) if gone.any() else -1
        assert nb.window_end(x, t, fall, r2, floor_z) == ref
        kinds.add("never" if ref < 0 else "floor" if p[ref, 2] < floor_z else "left")
    assert kinds == {"never", "floor", "left"}


@pytest.mark.parametrize("max_reach, min_height", [(0.97, 0.25), (None, 0.25), (0.97, None), (None, None)])
def test_within_reach_is_the_distance_and_height_cut(
    max_reach, min_height, parts_free_center=(0.0, 0.0, 0.34)
):
    rng = np.random.default_rng(3)
    etas = rng.uniform(-1.2, 1.2, (500, 9))
    etas[::50, 2] = np.nan  # a NaN position is never within reach
    center = np.asarray(parts_free_center)
    out = np.empty(500, dtype=np.bool_)
    nb.within_reach(
        etas,
        center,
        np.inf if max_reach is None else max_reach,
        -np.inf if min_height is None else min_height,
        out,
    )
    ref = np.ones(500, dtype=bool)
    if min_height is not None:
        ref &= etas[:, 2] >= min_height
    if max_reach is not None:
        ref &= np.linalg.norm(etas[:, :3] - center, axis=1) <= max_reach
    else:
        ref &= np.isfinite(etas[:, 2])
    np.testing.assert_array_equal(out, ref)
    if max_reach is not None or min_height is not None:
        assert 50 <= out.sum() <= 450  # both sides of the cut occur


def _candidates_reference(feasible, log_lik, first, times, soonest, n_max):
    """The NumPy and list steps the candidate kernel replaced (``Catcher._reachable_slice``)."""
    ranked = np.flatnonzero(feasible)
    ranked = ranked[np.argsort(-log_lik[ranked], kind="stable")].tolist()
    order = [first] + [k for k in ranked if k != first]
    return [k for k in order if times[k] > soonest][:n_max]


def test_candidate_slices_are_the_numpy_ranking():
    """The planner's choice first, then the feasible slices by likelihood (ties by index, NaN last), only
    those after ``soonest``, at most ``n_max``: as the stable argsort did, on float32 likelihoods with ties."""
    rng = np.random.default_rng(4)
    longest = 0
    for trial in range(300):
        T = int(rng.integers(1, 60))
        feasible = rng.random(T) < rng.uniform(0.1, 1.0)
        log_lik = rng.choice(np.array([-3.0, -1.0, 0.5, 2.0, np.nan, -np.inf]), T).astype(np.float32)
        log_lik += rng.normal(size=T).astype(np.float32) * (trial % 2)  # half of them all ties
        times = np.sort(rng.uniform(0.2, 0.9, T))
        first = int(rng.integers(T))
        soonest = float(rng.uniform(0.1, 0.8))
        n_max = int(rng.integers(1, 10))
        out = np.full(T, -1, dtype=np.int64)
        n = nb.candidate_slices(feasible, log_lik, first, times, soonest, n_max, out)
        assert out[:n].tolist() == _candidates_reference(feasible, log_lik, first, times, soonest, n_max)
        longest = max(longest, n)
    assert longest == 9  # n_max was reached
