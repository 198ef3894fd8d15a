"""The fused RBF forecast (:func:`torchcatch.flight.forecast._rbf_rk4`) as one compiled numba kernel.

At batch 1 a TorchScript forecast of a shipped model is ~100 steps x 4 stages of ~25 dispatched tiny ops,
so its time is dispatch overhead, not arithmetic. This module does the same arithmetic in compiled loops:
the same Runge-Kutta-Nystrom form, the same quaternion projection after every step, the same step list,
and for ``inputs="body"`` models the body algebra of :func:`~torchcatch.flight.dynamics.body_features` and
:func:`~torchcatch.flight.dynamics.body_acceleration` written out (homogeneous in ``q``, as
:func:`~torchcatch.flight.forecast.body_maps`). What is left is the RBF expansion's M ~ 1000 support
vectors per acceleration: three vectorized loops over them, with a vectorizable ``exp``
(:func:`exp_inplace`). Results agree with the TorchScript path to rounding (~1e-13 over a 1-s forecast:
the RBF sums are accumulated in another order than BLAS does, and ``exp`` has a relative error < 2.5 eps).

Importing this module imports numba (~0.3 s); :mod:`torchcatch.flight.forecast` does it on first use.
All arrays are float64 and C-contiguous (one compiled specialization, cached on disk by ``cache=True``:
~6 s to compile once, ~1 s to load in a new process).
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["rbf_rk4", "exp_inplace"]

_GRAVITY = -9.81  # m/s^2 along the base z, as torchcatch.flight.dynamics.GRAVITY
_jit = numba.njit(cache=True, nogil=True, error_model="numpy")
# The RBF's three long loops over the M support vectors: FMA contraction (one rounding instead of two), and
# for the output sums reassociation, so that LLVM vectorizes the reduction (an ordinary reordering of a sum,
# as BLAS does). Nothing else is compiled with fast-math flags.
_jit_contract = numba.njit(cache=True, nogil=True, error_model="numpy", fastmath={"contract"})
_jit_sum = numba.njit(cache=True, nogil=True, error_model="numpy", fastmath={"reassoc", "nsz", "contract"})

# exp(x) = 2^k exp(r), k = round(x / ln 2), r = x - k ln 2 in [-ln2 / 2, ln2 / 2] (Cody-Waite: ln 2 split so
# that k * _LN2_HI is exact), exp(r) by its Taylor polynomial of degree 13 (truncation < 1e-17 relative),
# 2^k written into the exponent bits. Pure arithmetic, so it vectorizes (no SVML here: a math.exp per
# support vector was half the forecast's time); relative error < 2.5 eps (measured 1.95).
_LOG2E = 1.4426950408889634
_LN2_HI = 6.93147180369123816490e-01  # 0x3fe62e42fee00000: 21 trailing zero bits
_LN2_LO = 1.90821492927058770002e-10
_SHIFTER = 6755399441055744.0  # 1.5 * 2^52: x + _SHIFTER rounds x to an integer held in the low mantissa bits
_SHIFTER_BITS = 0x4338000000000000
_EXP_MIN = -708.0  # below this exp(x) < 3.3e-308 (subnormal) is returned as 0
_EXP_MAX = 709.0  # above this exp overflows; the RBF's arguments are <= 0 (up to rounding)
_C2, _C3, _C4, _C5, _C6, _C7, _C8, _C9, _C10, _C11, _C12, _C13 = (
    1.0 / math.factorial(n) for n in range(2, 14)
)


@_jit_contract
def exp_inplace(x, scratch):
    """In place: ``x <- exp(x)`` for ``x, scratch: (M,)`` float64 (``scratch`` is overwritten).

    Relative error < 2.5 eps (eps = 2.2e-16) against ``math.exp`` on ``[-708, 709]``; ``exp(x) = 0`` below
    ``-708``; NaN stays NaN.
    """
    M = x.shape[0]
    for m in range(M):
        xm = x[m]
        tiny = xm < _EXP_MIN
        xm = _EXP_MIN if tiny else (_EXP_MAX if xm > _EXP_MAX else xm)  # NaN passes through
        t = xm * _LOG2E + _SHIFTER
        kf = t - _SHIFTER
        r = (xm - kf * _LN2_HI) - kf * _LN2_LO
        r2 = r * r
        r4 = r2 * r2
        p03 = (1.0 + r) + (_C2 + _C3 * r) * r2  # Estrin's scheme: a short dependency chain
        p47 = (_C4 + _C5 * r) + (_C6 + _C7 * r) * r2
        p8b = (_C8 + _C9 * r) + (_C10 + _C11 * r) * r2
        p = (p03 + p47 * r4) + (p8b + (_C12 + _C13 * r) * r4) * (r4 * r4)
        x[m] = 0.0 if tiny else p
        scratch[m] = t
    bits = scratch.view(np.int64)
    for m in range(M):  # the integer k sits in the low bits of t: 2^k = (k + 1023) << 52
        bits[m] = (bits[m] - _SHIFTER_BITS + 1023) << 52
    for m in range(M):
        x[m] *= scratch[m]


@_jit_contract
def _rbf_args(u, S_t, s_term, guu, arg):
    """``arg (M,) = s_term + u S_t - guu`` for ``u: (n_in,)``, ``S_t: (n_in, M)``, row by row (vectorized)."""
    n_in, M = S_t.shape
    u0 = u[0]
    for m in range(M):
        arg[m] = (s_term[m] - guu) + u0 * S_t[0, m]
    for i in range(1, n_in):
        ui = u[i]
        for m in range(M):
            arg[m] += ui * S_t[i, m]


@_jit_sum
def _rbf_sums(e, A_t, b, y):
    """``y (n_out,) = b + A_t e`` for ``e: (M,)``, ``A_t: (n_out, M)``."""
    n_out, M = A_t.shape
    for j in range(n_out):
        s = 0.0
        for m in range(M):
            s += e[m] * A_t[j, m]
        y[j] = b[j] + s


@_jit
def _rbf(feat, S_t, s_term, A_t, b, scale, shift, gamma, u, arg, scratch, y):
    """``y (n_out,) = b + exp(s_term + u S_t - gamma |u|^2) A`` with ``u = feat * scale + shift``.

    ``feat, scale, shift, u: (n_in,)``; ``S_t: (n_in, M)``; ``s_term, arg, scratch: (M,)``; ``A_t = A^T:
    (n_out, M)``. ``u``, ``arg``, ``scratch`` are work buffers and ``y`` the output, written in place.
    """
    uu = 0.0
    for i in range(u.shape[0]):
        ui = feat[i] * scale[i] + shift[i]
        u[i] = ui
        uu += ui * ui
    _rbf_args(u, S_t, s_term, gamma * uu, arg)
    exp_inplace(arg, scratch)
    _rbf_sums(arg, A_t, b, y)


@_jit
def _state_accel(z, S_t, s_term, A_t, b, scale, shift, gamma, u, arg, scratch, y, out):
    """``inputs="state"``: ``out (7,) = f(z)``, the regressors read ``z (14,)`` itself."""
    _rbf(z, S_t, s_term, A_t, b, scale, shift, gamma, u, arg, scratch, y)
    for j in range(7):
        out[j] = y[j]


@_jit
def _body_accel(z, S_t, s_term, A_t, b, scale, shift, gamma, feat, u, arg, scratch, y, out):
    """``inputs="body"``: ``out (7,) = body_acceleration(z, rbf(body_features(z)))`` for ``z (14,)``.

    Homogeneous in ``q`` (no square root): ``R = R(q / |q|)`` is ``|q|^2 R`` (quadratic in ``q``) over
    ``|q|^2``, and ``omega_b = 2 vec(conj(q) (x) q_dot) / |q|^2``.
    """
    q0, q1, q2, q3 = z[3], z[4], z[5], z[6]
    d0, d1, d2, d3 = z[10], z[11], z[12], z[13]
    inv_n2 = 1.0 / (q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
    # omega_b: vec(conj(q) (x) q_dot) = q0 d_vec - d0 q_vec - q_vec x d_vec
    c = 2.0 * inv_n2
    wx = c * (q0 * d1 - d0 * q1 - (q2 * d3 - q3 * d2))
    wy = c * (q0 * d2 - d0 * q2 - (q3 * d1 - q1 * d3))
    wz = c * (q0 * d3 - d0 * q3 - (q1 * d2 - q2 * d1))
    # R(q / |q|), row-major
    ww, xx, yy, zz = q0 * q0, q1 * q1, q2 * q2, q3 * q3
    xy, xz, yz = q1 * q2, q1 * q3, q2 * q3
    wx_, wy_, wz_ = q0 * q1, q0 * q2, q0 * q3
    r00 = (ww + xx - yy - zz) * inv_n2
    r01 = 2.0 * (xy - wz_) * inv_n2
    r02 = 2.0 * (xz + wy_) * inv_n2
    r10 = 2.0 * (xy + wz_) * inv_n2
    r11 = (ww - xx + yy - zz) * inv_n2
    r12 = 2.0 * (yz - wx_) * inv_n2
    r20 = 2.0 * (xz - wy_) * inv_n2
    r21 = 2.0 * (yz + wx_) * inv_n2
    r22 = (ww - xx - yy + zz) * inv_n2
    vx, vy, vz = z[7], z[8], z[9]
    feat[0], feat[1], feat[2] = wx, wy, wz
    feat[3], feat[4], feat[5] = r20, r21, r22  # up_b = R^T e_z
    feat[6] = r00 * vx + r10 * vy + r20 * vz  # v_b = R^T p_dot
    feat[7] = r01 * vx + r11 * vy + r21 * vz
    feat[8] = r02 * vx + r12 * vy + r22 * vz
    _rbf(feat, S_t, s_term, A_t, b, scale, shift, gamma, u, arg, scratch, y)
    ax, ay, az, alx, aly, alz = y[0], y[1], y[2], y[3], y[4], y[5]
    out[0] = r00 * ax + r01 * ay + r02 * az  # p_ddot = g + R a_b
    out[1] = r10 * ax + r11 * ay + r12 * az
    out[2] = r20 * ax + r21 * ay + r22 * az + _GRAVITY
    # q_ddot = (q_dot (x) (0, omega_b) + q (x) (0, alpha_b)) / 2, with (w, u) (x) (0, x) = (-u.x, w x + u x x)
    out[3] = 0.5 * (-(d1 * wx + d2 * wy + d3 * wz) - (q1 * alx + q2 * aly + q3 * alz))
    out[4] = 0.5 * ((d0 * wx + d2 * wz - d3 * wy) + (q0 * alx + q2 * alz - q3 * aly))
    out[5] = 0.5 * ((d0 * wy + d3 * wx - d1 * wz) + (q0 * aly + q3 * alx - q1 * alz))
    out[6] = 0.5 * ((d0 * wz + d1 * wy - d2 * wx) + (q0 * alz + q1 * aly - q2 * alx))


@_jit
def _accel(z, S_t, s_term, A_t, b, scale, shift, gamma, body, feat, u, arg, scratch, y, out):
    if body:
        _body_accel(z, S_t, s_term, A_t, b, scale, shift, gamma, feat, u, arg, scratch, y, out)
    else:
        _state_accel(z, S_t, s_term, A_t, b, scale, shift, gamma, u, arg, scratch, y, out)


@_jit
def rbf_rk4(traj, hs, S_t, s_term, A_t, b, scale, shift, gamma, body):
    """In place: integrate ``traj[0]`` over the steps ``hs`` with RK4 (RKN form), filling ``traj[1:]``.

    Args:
        traj: ``(len(hs) + 1, B, 14)`` time-major states; ``traj[0]`` holds the (projected) start states.
        hs: ``(n,)`` step sizes (s).
        S_t, s_term, A_t, b, scale, shift, gamma: the RBF expansion of
            :func:`~torchcatch.flight.forecast.rbf_expansion` (``S_t: (n_in, M)``), with
            ``A_t = A^T: (n_out, M)``.
        body: the expansion's inputs are the 9 body features and outputs the 6 body accelerations
            (``n_in, n_out = 9, 6``); else the 14-D state and the 7-D ``xi_ddot``.

    Each row is integrated on its own (rows are independent), step by step exactly as ``_rbf_rk4``:
    four stage accelerations, the RKN update, then ``q <- q / |q|`` and
    ``q_dot <- (q_dot - q (q . q_dot)) / |q|``.
    """
    n_in, M = S_t.shape
    u = np.empty(n_in)
    feat = np.empty(n_in)
    arg = np.empty(M)
    scratch = np.empty(M)
    y = np.empty(A_t.shape[0])
    stage = np.empty(14)
    a1 = np.empty(7)
    a2 = np.empty(7)
    a3 = np.empty(7)
    a4 = np.empty(7)
    for r in range(traj.shape[1]):
        for k in range(hs.shape[0]):
            h = hs[k]
            z = traj[k, r]
            out = traj[k + 1, r]
            _accel(z, S_t, s_term, A_t, b, scale, shift, gamma, body, feat, u, arg, scratch, y, a1)
            for i in range(7):
                stage[i] = z[i] + (0.5 * h) * z[7 + i]
                stage[7 + i] = z[7 + i] + (0.5 * h) * a1[i]
            _accel(stage, S_t, s_term, A_t, b, scale, shift, gamma, body, feat, u, arg, scratch, y, a2)
            for i in range(7):
                stage[i] = z[i] + (0.5 * h) * z[7 + i] + (0.25 * h * h) * a1[i]
                stage[7 + i] = z[7 + i] + (0.5 * h) * a2[i]
            _accel(stage, S_t, s_term, A_t, b, scale, shift, gamma, body, feat, u, arg, scratch, y, a3)
            for i in range(7):
                stage[i] = z[i] + h * z[7 + i] + (0.5 * h * h) * a2[i]
                stage[7 + i] = z[7 + i] + h * a3[i]
            _accel(stage, S_t, s_term, A_t, b, scale, shift, gamma, body, feat, u, arg, scratch, y, a4)
            for i in range(7):
                a23 = a2[i] + a3[i]
                out[i] = z[i] + h * z[7 + i] + (h * h / 6.0) * (a1[i] + a23)
                out[7 + i] = z[7 + i] + (h / 6.0) * (a1[i] + a4[i]) + (h / 3.0) * a23
            norm = math.sqrt(out[3] * out[3] + out[4] * out[4] + out[5] * out[5] + out[6] * out[6])
            dot = 0.0
            for i in range(3, 7):
                out[i] /= norm
                dot += out[i] * out[7 + i]
            for i in range(3, 7):
                out[7 + i] = (out[7 + i] - out[i] * dot) / norm
    return traj
