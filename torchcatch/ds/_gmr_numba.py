"""A fitted zero-bias GMR DS (:class:`~torchcatch.ds.gmr.ZeroBiasGMR`) and the timing controller's reach-time
integration as compiled numba kernels, for the 500 Hz loop.

:meth:`~torchcatch.ds.TimingController.predict_reach_time` integrates ``e_dot = nu f(e)`` with the midpoint
rule for up to ``horizon x time_left``: ~100 steps of two DS evaluations each. In torch (or NumPy, ~20 us per
evaluation of a few components) one prediction took 5-25 ms, far over the 2 ms tick it runs in. Here a DS
evaluation of K ~ 5 components in 3-D is well under a microsecond, so the whole prediction is ~0.1 ms.

The arithmetic is :meth:`torchcatch.catching.online.FrozenGMR.numpy`'s (the model's ``forward`` with its
derived parameters precomputed): ``z = (x - origin) / in_scale``, responsibilities from the input Cholesky
factors, ``y = out_scale sum_k h_k A_k z``. Arrays are float64 and C-contiguous (``cache=True``: compiled
once, loaded from disk in a new process).
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["gmr_eval", "reach_time"]

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


@_jit
def gmr_eval(x, origin, in_scale, out_scale, mu, inv_l11, log_const, gains, z, logw, out):
    """``out (d_out,) <- f(x (d,))`` of one state; ``z (d,)`` and ``logw (K,)`` are scratch."""
    K, d = mu.shape
    d_out = gains.shape[1]
    for i in range(d):
        z[i] = (x[i] - origin[i]) / in_scale
    top = -np.inf
    for k in range(K):
        s = 0.0
        for i in range(d):
            acc = 0.0
            for j in range(d):
                acc += inv_l11[k, i, j] * (z[j] - mu[k, j])
            s += acc * acc
        logw[k] = log_const[k] - 0.5 * s
        top = max(top, logw[k])
    total = 0.0
    for k in range(K):
        logw[k] = math.exp(logw[k] - top)
        total += logw[k]
    for o in range(d_out):
        out[o] = 0.0
    for k in range(K):
        h = logw[k] / total
        for o in range(d_out):
            acc = 0.0
            for j in range(d):
                acc += gains[k, o, j] * z[j]
            out[o] += h * acc
    for o in range(d_out):
        out[o] *= out_scale


@_jit
def reach_time(e0, boost, h, t_end, radius, origin, in_scale, out_scale, mu, inv_l11, log_const, gains):
    """Time for ``e_dot = boost f(e)`` from ``e0`` to come within ``radius`` of 0 (midpoint steps of ``h``,
    the crossing interpolated in the last step); 0 if already inside, inf if not by ``t_end``."""
    d = e0.shape[0]
    e = e0.copy()
    mid = np.empty(d)
    f = np.empty(d)
    z = np.empty(d)
    logw = np.empty(mu.shape[0])
    dist = math.sqrt(np.sum(e * e))
    if dist < radius:
        return 0.0
    t = 0.0
    while t < t_end:
        gmr_eval(e, origin, in_scale, out_scale, mu, inv_l11, log_const, gains, z, logw, f)
        for i in range(d):
            mid[i] = e[i] + 0.5 * h * boost * f[i]
        gmr_eval(mid, origin, in_scale, out_scale, mu, inv_l11, log_const, gains, z, logw, f)
        d_next = 0.0
        for i in range(d):
            e[i] = e[i] + h * boost * f[i]
            d_next += e[i] * e[i]
        d_next = math.sqrt(d_next)
        if d_next < radius:
            return t + h * (dist - radius) / max(dist - d_next, 1e-12)
        dist = d_next
        t += h
    return math.inf
