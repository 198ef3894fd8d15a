"""The SMO iterations of :class:`~torchcatch.kernels.solver.SVRSolver` as one compiled numba kernel.

The TorchScript loop (:func:`torchcatch.kernels.solver._smo_steps`) does one step for all B problems with
~35 tensor ops; at one problem per row most of a step's time is the ops' dispatch, not the O(N) work, and a
fit of seven machines took ~8-12x libsvm's time. Here each problem runs its own loop of libsvm steps in
compiled code: the same second-order working-set selection (WSS 2 of Fan, Chen and Lin 2005), the same
clipped two-variable update with the variables snapped onto their bounds, the same gradient update on the
precomputed kernel matrix, so the iterates are the TorchScript path's up to the order of floating-point
ties (a test checks the solutions agree).

Arrays are float64 and C-contiguous (``cache=True``: compiled once, loaded from disk in a new process).
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["smo_steps"]

_TAU = 1e-12  # libsvm's TAU, as torchcatch.kernels.solver.TAU


@numba.njit(cache=True, nogil=True, error_model="numpy")
def smo_steps(K, QD, beta, g, up_s, low_s, U, eps, tol, n_iter, moved):
    """``n_iter`` SMO steps at most per row of the (R, N) working arrays, in place; ``moved (R,)`` gets
    the steps each row took (a row stops when its KKT gap is below ``tol`` or no pair improves)."""
    R, N = beta.shape
    for r in range(R):
        b, gr, up, low, Ur = beta[r], g[r], up_s[r], low_s[r], U[r]
        e = eps[r]
        steps = 0
        for _ in range(n_iter):
            # i: the I_up variable of largest v = -g (+- eps) (the first, on ties, as torch's max)
            Gmax, i = -np.inf, 0
            for k in range(N):
                v = up[k] - gr[k]
                if v > Gmax:
                    Gmax, i = v, k
            QDi = QD[i]
            Ki = K[i]
            hmax, score, j = -np.inf, 0.0, 0
            for k in range(N):
                h = gr[k] - low[k]
                if h > hmax:
                    hmax = h
                gd = h + Gmax
                if gd > 0.0:
                    quad = QD[k] + QDi - 2.0 * Ki[k]
                    if quad < _TAU:
                        quad = _TAU
                    s = gd * gd / quad
                    if s > score:
                        score, j = s, k
            if not (hmax + Gmax >= tol and score > 0.0):
                break
            b_i, b_j, U_i, U_j = b[i], b[j], Ur[i], Ur[j]
            s_i = -1.0 if b_i < 0.0 else 1.0  # alpha unless beta_i < 0
            s_j = 1.0 if b_j > 0.0 else -1.0  # alpha if beta_j > 0, else alpha*
            lo_i, hi_i = 0.5 * (s_i - 1.0) * U_i, 0.5 * (s_i + 1.0) * U_i
            lo_j, hi_j = 0.5 * (s_j - 1.0) * U_j, 0.5 * (s_j + 1.0) * U_j
            curv = QDi + QD[j] - 2.0 * Ki[j]
            if curv < _TAU:
                curv = _TAU
            t = ((gr[j] + s_j * e) - (gr[i] + s_i * e)) / curv
            t = min(max(t, max(lo_i - b_i, b_j - hi_j)), min(hi_i - b_i, b_j - lo_j))
            # a clipped variable lands exactly on its bound (alpha_status depends on it)
            new_i = hi_i if t == hi_i - b_i else (lo_i if t == lo_i - b_i else b_i + t)
            new_j = hi_j if -t == hi_j - b_j else (lo_j if -t == lo_j - b_j else b_j - t)
            b[i], b[j] = new_i, new_j
            Kj = K[j]
            for k in range(N):
                gr[k] += t * (Ki[k] - Kj[k])
            up[i] = e if new_i < 0.0 else (-e if new_i < U_i else -np.inf)
            low[i] = -e if new_i > 0.0 else (e if new_i > -U_i else np.inf)
            up[j] = e if new_j < 0.0 else (-e if new_j < U_j else -np.inf)
            low[j] = -e if new_j > 0.0 else (e if new_j > -U_j else np.inf)
            steps += 1
        moved[r] = steps
