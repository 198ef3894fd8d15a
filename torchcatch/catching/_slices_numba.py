"""The online loop's per-measurement slice bookkeeping (:meth:`~torchcatch.catching.online.Catcher.on_measurement`)
as compiled numba kernels: how far to forecast, which forecast slices to plan on, their rotation matrices and
which planned palms are within reach.

Each of these was a handful of NumPy calls on ~50 x 3 arrays, a few microseconds each: ~0.15 ms of a plan that
the loop must finish in 1 ms. ``tests/catching/test_slices_numba.py`` checks them against the NumPy steps they
replaced.

Arrays are float64 (``cache=True``: compiled once, loaded from disk in a new process).
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["window_end", "near_slices", "plan_slices", "quat_matrices", "within_reach", "candidate_slices"]

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


@_jit
def window_end(x, t, fall, r2, floor_z):
    """The first index ``i`` at which the ballistic flight of the state ``x (14,)``, ``p = x[:3] + t[i] x[7:10]``
    with ``fall[i]`` added to its height, is below ``floor_z`` or has left the sphere ``|p|^2 <= r2`` after
    entering it; -1 if it never does on the grid ``t``."""
    entered = False
    for i in range(t.shape[0]):
        px = x[0] + t[i] * x[7]
        py = x[1] + t[i] * x[8]
        pz = x[2] + t[i] * x[9] + fall[i]
        if pz < floor_z:
            return i
        if px * px + py * py + pz * pz <= r2:
            entered = True
        elif entered:
            return i
    return -1


@_jit
def near_slices(pos, floor_z, r2_max, min_height, idx):
    """The slices of a flight at ``pos (T, 3)`` that come before its first slice below ``floor_z`` (where it
    ends), lie within ``sqrt(r2_max)`` of the base and not below ``min_height`` (-inf: no cut), written to
    ``idx (T,)``; returns their count."""
    n = 0
    for k in range(pos.shape[0]):
        x, y, z = pos[k, 0], pos[k, 1], pos[k, 2]
        if z < floor_z:
            break
        if x * x + y * y + z * z <= r2_max and z >= min_height:
            idx[n] = k
            n += 1
    return n


@_jit
def plan_slices(times, pos, t, p_arm, floor_z, r2_max, min_height, lead0, palm_speed, has_target, idx):
    """The slices a measurement at ``t`` plans on, written to ``idx (T,)``; returns their count.

    Of the :func:`near_slices`, the *timely* ones: ``times[k] - t >= lead0 + |pos[k] - p_arm| / palm_speed``
    (``palm_speed`` <= 0: ``lead0`` alone). They are returned if there are any or the loop ``has_target``,
    else all the near ones.
    """
    n = near_slices(pos, floor_z, r2_max, min_height, idx)
    timely = np.empty(n, dtype=np.bool_)
    n_timely = 0
    for j in range(n):
        k = idx[j]
        lead = lead0
        if palm_speed > 0.0:
            dx, dy, dz = pos[k, 0] - p_arm[0], pos[k, 1] - p_arm[1], pos[k, 2] - p_arm[2]
            lead = lead0 + math.sqrt(dx * dx + dy * dy + dz * dz) / palm_speed
        timely[j] = times[k] - t >= lead
        n_timely += timely[j]
    if n_timely == 0 and not has_target:
        return n
    m = 0
    for j in range(n):  # in place: m <= j
        if timely[j]:
            idx[m] = idx[j]
            m += 1
    return m


@_jit
def quat_matrices(q, idx, n, out):
    """``out[:n] (n, 3, 3)``: the rotation matrices of the quaternions ``q[idx[:n]]`` (w, x, y, z; a non-unit
    quaternion gives the matrix of ``q / |q|``)."""
    for i in range(n):
        k = idx[i]
        w, a, b, c = q[k, 0], q[k, 1], q[k, 2], q[k, 3]
        s = 2.0 / (w * w + a * a + b * b + c * c)
        out[i, 0, 0] = 1.0 - s * (b * b + c * c)
        out[i, 0, 1] = s * (a * b - w * c)
        out[i, 0, 2] = s * (a * c + w * b)
        out[i, 1, 0] = s * (a * b + w * c)
        out[i, 1, 1] = 1.0 - s * (a * a + c * c)
        out[i, 1, 2] = s * (b * c - w * a)
        out[i, 2, 0] = s * (a * c - w * b)
        out[i, 2, 1] = s * (b * c + w * a)
        out[i, 2, 2] = 1.0 - s * (a * a + b * b)


@_jit
def within_reach(etas, center, max_reach, min_height, out):
    """``out (K,)``: whether each palm position ``etas[k, :3]`` lies within ``max_reach`` of ``center (3,)``
    (``max_reach`` = inf: no cut) and not below ``min_height`` (-inf: no cut)."""
    for k in range(etas.shape[0]):
        x, y, z = etas[k, 0], etas[k, 1], etas[k, 2]
        dx, dy, dz = x - center[0], y - center[1], z - center[2]
        out[k] = z >= min_height and math.sqrt(dx * dx + dy * dy + dz * dz) <= max_reach


@_jit
def candidate_slices(feasible, log_lik, first, times, soonest, n_max, out):
    """The slices the joint-reach check tries, written to ``out (T,)``; returns their count (at most ``n_max``).

    ``first`` (the planner's choice) leads, then the ``feasible (T,)`` slices by decreasing ``log_lik (T,)``
    (ties and NaNs as a stable sort of ``-log_lik`` puts them: by index, NaNs last); only slices after
    ``soonest`` (``times (T,)``) are kept.
    """
    T = times.shape[0]
    taken = np.zeros(T, dtype=np.bool_)
    taken[first] = True
    n = 0
    if times[first] > soonest:
        out[0] = first
        n = 1
    while n < n_max:
        best = -1
        for k in range(T):
            if feasible[k] and not taken[k]:
                if best < 0:
                    best = k
                else:
                    a, b = log_lik[k], log_lik[best]
                    if a > b or (b != b and a == a):
                        best = k
        if best < 0:
            break
        taken[best] = True
        if times[best] > soonest:
            out[n] = best
            n += 1
    return n
