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

The EKF's prediction step is here too: :func:`rbf_jacobian`, the analytic ``d xi_ddot / d zeta`` of the same
models (the RBF expansion's gradient, then the input scaling and the body maps by the chain rule, written
out), and :func:`ekf_predict`, whole prediction sub-steps (Jacobian, transition matrix, RK4 step, covariance)
in one call, so that :meth:`~torchcatch.flight.PoseEKF.predict` runs no torch op per sub-step; and
:func:`ekf_correct`, the measurement correction of :meth:`~torchcatch.flight.PoseEKF.update` (any model: it
is linear algebra on the 14-D state only).

Importing this module imports numba (~0.3 s); :mod:`torchcatch.flight.forecast` does it on first use.
All arrays are float64 and C-contiguous (one compiled specialization, cached on disk by ``cache=True``:
~15 s to compile once, ~1 s to load in a new process).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba.extending import overload

__all__ = [
    "rbf_rk4",
    "rbf_jacobian",
    "ekf_predict",
    "ekf_correct",
    "exp_inplace",
    "exp_inplace32",
    "hermite_slices",
]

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


# exp in float32 for the float32 kernels (forecast(kernel_dtype="float32")): the same range reduction with
# 2^k = (k + 127) << 23, exp(r) by its Taylor polynomial of degree 7 (truncation < 3e-9 on |r| <= ln2 / 2);
# relative error ~1e-7 (a few float32 eps), 0 below -87.
_SHIFTER32 = 12582912.0  # 1.5 * 2^23
_SHIFTER32_BITS = 0x4B400000
_LN2_HI32 = 0.693145751953125  # 9 trailing zero bits: k * _LN2_HI32 is exact for |k| < 2^9
_LN2_LO32 = 1.428606765330187e-06


@_jit_contract
def exp_inplace32(x, scratch):
    """In place: ``x <- exp(x)`` for ``x, scratch: (M,)`` float32 (``scratch`` is overwritten)."""
    M = x.shape[0]
    lo, hi = np.float32(-87.0), np.float32(88.0)
    log2e, shifter = np.float32(_LOG2E), np.float32(_SHIFTER32)
    ln2_hi, ln2_lo = np.float32(_LN2_HI32), np.float32(_LN2_LO32)
    one, c2, c3, c4 = np.float32(1.0), np.float32(0.5), np.float32(1.0 / 6.0), np.float32(1.0 / 24.0)
    c5, c6, c7 = np.float32(1.0 / 120.0), np.float32(1.0 / 720.0), np.float32(1.0 / 5040.0)
    for m in range(M):
        xm = x[m]
        tiny = xm < lo
        xm = lo if tiny else (hi if xm > hi else xm)
        t = xm * log2e + shifter
        kf = t - shifter
        r = (xm - kf * ln2_hi) - kf * ln2_lo
        r2 = r * r
        p = (one + r) + r2 * ((c2 + r * c3) + r2 * ((c4 + r * c5) + r2 * (c6 + r * c7)))
        x[m] = np.float32(0.0) if tiny else p
        scratch[m] = t
    bits = scratch.view(np.int32)
    for m in range(M):
        bits[m] = (bits[m] - np.int32(_SHIFTER32_BITS) + np.int32(127)) << np.int32(23)
    for m in range(M):
        x[m] *= scratch[m]


def _exp_any(x, scratch):  # pragma: no cover - replaced by its numba overload
    raise NotImplementedError


@overload(_exp_any, jit_options={"cache": True})
def _exp_any_overload(x, scratch):
    """:func:`exp_inplace` for float64 arrays, :func:`exp_inplace32` for float32 ones (chosen when compiled)."""
    if x.dtype == numba.types.float32:
        return lambda x, scratch: exp_inplace32(x, scratch)
    return lambda x, scratch: exp_inplace(x, scratch)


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
        s = e[0] - e[0]  # a zero of the kernel's dtype (float32 sums vectorize twice as wide)
        for m in range(M):
            s += e[m] * A_t[j, m]
        y[j] = b[j] + s


@_jit
def _rbf(feat, S_t, s_term, A_t, b, scale, shift, gamma, u, arg, scratch, y):
    """``y (n_out,) = b + exp(s_term + u S_t - gamma |u|^2) A`` with ``u = feat * scale + shift``.

    ``feat, scale, shift, u: (n_in,)``; ``S_t: (n_in, M)``; ``s_term, arg, scratch: (M,)``; ``A_t = A^T:
    (n_out, M)``. ``u``, ``arg``, ``scratch`` are work buffers and ``y`` the output, written in place.
    ``S_t, s_term, A_t, u, arg, scratch`` float32 make the expansion's three loops float32 (the features,
    scaling and outputs stay float64).
    """
    uu = 0.0
    for i in range(u.shape[0]):
        ui = feat[i] * scale[i] + shift[i]
        u[i] = ui
        uu += ui * ui
    arg[0] = gamma * uu  # gamma |u|^2 in the kernel's dtype (arg is overwritten next)
    _rbf_args(u, S_t, s_term, arg[0], arg)
    _exp_any(arg, scratch)
    _rbf_sums(arg, A_t, b, y)


@_jit
def _state_accel(z, S_t, s_term, A_t, b, scale, shift, gamma, u, arg, scratch, y, out):
    """``inputs="state"``: ``out (7,) = f(z)``, the regressors read ``z (14,)`` itself."""
    _rbf(z, S_t, s_term, A_t, b, scale, shift, gamma, u, arg, scratch, y)
    for j in range(7):
        out[j] = y[j]


@_jit
def omega_and_rotation(q0, q1, q2, q3, d0, d1, d2, d3):
    """``(wx, wy, wz, R)``: the body angular velocity of ``q, q_dot`` and ``R(q / |q|)`` as a row-major 9-tuple.

    Homogeneous in ``q`` (no square root): ``R = R(q / |q|)`` is ``|q|^2 R`` (quadratic in ``q``) over
    ``|q|^2``, and ``omega_b = 2 vec(conj(q) (x) q_dot) / |q|^2``.
    """
    inv_n2 = 1.0 / (q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
    # omega_b: vec(conj(q) (x) q_dot) = q0 d_vec - d0 q_vec - q_vec x d_vec
    c = 2.0 * inv_n2
    wx = c * (q0 * d1 - d0 * q1 - (q2 * d3 - q3 * d2))
    wy = c * (q0 * d2 - d0 * q2 - (q3 * d1 - q1 * d3))
    wz = c * (q0 * d3 - d0 * q3 - (q1 * d2 - q2 * d1))
    ww, xx, yy, zz = q0 * q0, q1 * q1, q2 * q2, q3 * q3
    xy, xz, yz = q1 * q2, q1 * q3, q2 * q3
    wx_, wy_, wz_ = q0 * q1, q0 * q2, q0 * q3
    R = (
        (ww + xx - yy - zz) * inv_n2, 2.0 * (xy - wz_) * inv_n2, 2.0 * (xz + wy_) * inv_n2,
        2.0 * (xy + wz_) * inv_n2, (ww - xx + yy - zz) * inv_n2, 2.0 * (yz - wx_) * inv_n2,
        2.0 * (xz - wy_) * inv_n2, 2.0 * (yz + wx_) * inv_n2, (ww - xx - yy + zz) * inv_n2,
    )  # fmt: skip
    return wx, wy, wz, R


@_jit
def _body_accel(z, S_t, s_term, A_t, b, scale, shift, gamma, prior, feat, u, arg, scratch, y, out):
    """``inputs="body"``: ``out (7,) = body_acceleration(z, rbf(f) + prior(omega_b))``, ``f = body_features(z)``.

    ``prior (6, 9)`` (or ``(0, 9)``: none) is the quadratic form of :func:`rbf_rk4`'s ``prior``. ``omega_b``
    and ``R`` from :func:`omega_and_rotation`.
    """
    q0, q1, q2, q3 = z[3], z[4], z[5], z[6]
    d0, d1, d2, d3 = z[10], z[11], z[12], z[13]
    wx, wy, wz, R = omega_and_rotation(q0, q1, q2, q3, d0, d1, d2, d3)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
    vx, vy, vz = z[7], z[8], z[9]
    feat[0], feat[1], feat[2] = wx, wy, wz
    feat[3], feat[4], feat[5] = r20, r21, r22  # up_b = R^T e_z
    feat[6] = r00 * vx + r10 * vy + r20 * vz  # v_b = R^T p_dot
    feat[7] = r01 * vx + r11 * vy + r21 * vz
    feat[8] = r02 * vx + r12 * vy + r22 * vz
    _rbf(feat, S_t, s_term, A_t, b, scale, shift, gamma, u, arg, scratch, y)
    for j in range(prior.shape[0]):  # the physics prior, quadratic in omega_b (none: 0 rows)
        s = 0.0
        for a in range(3):
            for c_ in range(3):
                s += prior[j, 3 * a + c_] * (feat[a] * feat[c_])
        y[j] += s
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
def _accel(z, S_t, s_term, A_t, b, scale, shift, gamma, body, prior, feat, u, arg, scratch, y, out):
    if body:
        _body_accel(z, S_t, s_term, A_t, b, scale, shift, gamma, prior, feat, u, arg, scratch, y, out)
    else:
        _state_accel(z, S_t, s_term, A_t, b, scale, shift, gamma, u, arg, scratch, y, out)


@_jit_sum
def _rbf_grad(u, e, S_t, A_t, gamma, d, G):
    """``G (n_out, n_in) = dy / du`` of :func:`_rbf` at ``u (n_in,)``, given its ``e = exp(arg) (M,)``.

    ``G[j, i] = sum_m A_t[j, m] e_m (S_t[i, m] - 2 gamma u_i)`` (``S_t = 2 gamma S^T``: the derivative of
    ``-gamma |u - s_m|^2``); ``d (M,)`` is work space. The difference is taken per support vector, not as
    ``(A_t e S_t^T)[j, i] - 2 gamma u_i (y_j - b_j)``, which would cancel.
    """
    n_in, M = S_t.shape
    for i in range(n_in):
        c = 2.0 * gamma * u[i]
        for m in range(M):
            d[m] = e[m] * (S_t[i, m] - c)
        for j in range(A_t.shape[0]):
            s = 0.0
            for m in range(M):
                s += d[m] * A_t[j, m]
            G[j, i] = s


@_jit
def _rot_form(a0, a1, a2, a3, b0, b1, b2, b3, out):
    """``out (3, 3)``: the symmetric bilinear form of ``M(q) = |q|^2 R(q / |q|)``, ``M(q) = B(q, q)``.

    So ``dM / dq_k = 2 B(q, e_k)``. Row-major, as ``r00 .. r22`` of :func:`_body_accel`.
    """
    p00, p11, p22, p33 = a0 * b0, a1 * b1, a2 * b2, a3 * b3
    s01, s02, s03 = a0 * b1 + a1 * b0, a0 * b2 + a2 * b0, a0 * b3 + a3 * b0
    s12, s13, s23 = a1 * b2 + a2 * b1, a1 * b3 + a3 * b1, a2 * b3 + a3 * b2
    out[0, 0] = p00 + p11 - p22 - p33
    out[0, 1] = s12 - s03
    out[0, 2] = s13 + s02
    out[1, 0] = s12 + s03
    out[1, 1] = p00 - p11 + p22 - p33
    out[1, 2] = s23 - s01
    out[2, 0] = s13 - s02
    out[2, 1] = s23 + s01
    out[2, 2] = p00 - p11 - p22 + p33


@_jit
def _conj_mul_vec(a0, a1, a2, a3, b0, b1, b2, b3):
    """``vec(conj(a) (x) b) = a0 b_vec - b0 a_vec - a_vec x b_vec``, bilinear (``omega_b`` is 2 of it / |q|^2)."""
    return (
        a0 * b1 - b0 * a1 - (a2 * b3 - a3 * b2),
        a0 * b2 - b0 * a2 - (a3 * b1 - a1 * b3),
        a0 * b3 - b0 * a3 - (a1 * b2 - a2 * b1),
    )


@_jit
def _mul_pure(p0, p1, p2, p3, x0, x1, x2):
    """``p (x) (0, x) = (-p_vec . x, p0 x + p_vec x x)``, bilinear."""
    return (
        -(p1 * x0 + p2 * x1 + p3 * x2),
        p0 * x0 + (p2 * x2 - p3 * x1),
        p0 * x1 + (p3 * x0 - p1 * x2),
        p0 * x2 + (p1 * x1 - p2 * x0),
    )


@_jit
def _unit4(k):
    """The ``k``-th unit 4-vector as a tuple."""
    return (
        (1.0 if k == 0 else 0.0),
        (1.0 if k == 1 else 0.0),
        (1.0 if k == 2 else 0.0),
        (1.0 if k == 3 else 0.0),
    )


@_jit
def _body_jacobian(z, G, scale, y, R, dR, Jf, Gz, J):
    """``J (7, 14) = d xi_ddot / d z`` of :func:`_body_accel` at ``z (14,)`` (chain rule, by hand).

    Given ``G = dy / du (6, 9)`` and ``y (6,)`` of the RBF at ``z``'s features. ``R (3, 3)``,
    ``dR (4, 3, 3)`` (``dR[k] = dR / dq_k``), ``Jf (9, 14)`` (``d features / d z``) and ``Gz (6, 14)``
    (``dy / dz``) are work space. Writing ``M = B(q, q)`` (:func:`_rot_form`) and ``R = M / |q|^2``:
    ``dR / dq_k = (2 B(q, e_k) - 2 q_k R) / |q|^2``; ``omega_b = 2 V(q, q_dot) / |q|^2``
    (:func:`_conj_mul_vec`, bilinear); ``up_b = R^T e_z``, ``v_b = R^T p_dot``; then
    ``p_ddot = R a_b + g`` and ``q_ddot = (q_dot (x) (0, omega_b) + q (x) (0, alpha_b)) / 2``.
    """
    q0, q1, q2, q3 = z[3], z[4], z[5], z[6]
    d0, d1, d2, d3 = z[10], z[11], z[12], z[13]
    vx, vy, vz = z[7], z[8], z[9]
    inv_n2 = 1.0 / (q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
    c = 2.0 * inv_n2
    _rot_form(q0, q1, q2, q3, q0, q1, q2, q3, R)
    for a in range(3):
        for bb in range(3):
            R[a, bb] *= inv_n2
    wx, wy, wz = _conj_mul_vec(q0, q1, q2, q3, d0, d1, d2, d3)
    wx, wy, wz = c * wx, c * wy, c * wz
    Jf[:, :] = 0.0
    for k in range(4):
        qk = z[3 + k]
        e0, e1, e2, e3 = _unit4(k)
        dRk = dR[k]
        _rot_form(q0, q1, q2, q3, e0, e1, e2, e3, dRk)
        for a in range(3):
            for bb in range(3):
                dRk[a, bb] = (2.0 * dRk[a, bb] - (2.0 * qk) * R[a, bb]) * inv_n2
        # omega_b: d / dq_k = c V(e_k, q_dot) - 2 q_k omega_b / |q|^2;  d / dq_dot_k = c V(q, e_k)
        f = 2.0 * qk * inv_n2
        ox, oy, oz = _conj_mul_vec(e0, e1, e2, e3, d0, d1, d2, d3)
        Jf[0, 3 + k], Jf[1, 3 + k], Jf[2, 3 + k] = c * ox - f * wx, c * oy - f * wy, c * oz - f * wz
        ox, oy, oz = _conj_mul_vec(q0, q1, q2, q3, e0, e1, e2, e3)
        Jf[0, 10 + k], Jf[1, 10 + k], Jf[2, 10 + k] = c * ox, c * oy, c * oz
        for i in range(3):
            Jf[3 + i, 3 + k] = dRk[2, i]  # up_b = R^T e_z
            Jf[6 + i, 3 + k] = dRk[0, i] * vx + dRk[1, i] * vy + dRk[2, i] * vz  # v_b = R^T p_dot
    for i in range(3):
        for a in range(3):
            Jf[6 + i, 7 + a] = R[a, i]
    # dy / dz = G diag(scale) Jf
    for j in range(6):
        for col in range(14):
            s = 0.0
            for i in range(9):
                s += (G[j, i] * scale[i]) * Jf[i, col]
            Gz[j, col] = s
    ax, ay, az, alx, aly, alz = y[0], y[1], y[2], y[3], y[4], y[5]
    for col in range(14):
        # p_ddot = R a_b + g
        for a in range(3):
            J[a, col] = R[a, 0] * Gz[0, col] + R[a, 1] * Gz[1, col] + R[a, 2] * Gz[2, col]
        # q_ddot through omega_b (features 0..2) and alpha_b (outputs 3..5)
        m0, m1, m2, m3 = _mul_pure(d0, d1, d2, d3, Jf[0, col], Jf[1, col], Jf[2, col])
        n0, n1, n2, n3 = _mul_pure(q0, q1, q2, q3, Gz[3, col], Gz[4, col], Gz[5, col])
        J[3, col] = 0.5 * (m0 + n0)
        J[4, col] = 0.5 * (m1 + n1)
        J[5, col] = 0.5 * (m2 + n2)
        J[6, col] = 0.5 * (m3 + n3)
    for k in range(4):  # the explicit dependences: R on q in p_ddot, q_dot and q in q_ddot
        dRk = dR[k]
        for a in range(3):
            J[a, 3 + k] += dRk[a, 0] * ax + dRk[a, 1] * ay + dRk[a, 2] * az
        e0, e1, e2, e3 = _unit4(k)
        m0, m1, m2, m3 = _mul_pure(e0, e1, e2, e3, alx, aly, alz)
        J[3, 3 + k] += 0.5 * m0
        J[4, 3 + k] += 0.5 * m1
        J[5, 3 + k] += 0.5 * m2
        J[6, 3 + k] += 0.5 * m3
        m0, m1, m2, m3 = _mul_pure(e0, e1, e2, e3, wx, wy, wz)
        J[3, 10 + k] += 0.5 * m0
        J[4, 10 + k] += 0.5 * m1
        J[5, 10 + k] += 0.5 * m2
        J[6, 10 + k] += 0.5 * m3


@_jit
def _accel_jacobian(
    z, S_t, s_term, A_t, b, scale, shift, gamma, body, prior, feat, u, arg, scratch, y, G, R, dR, Jf, Gz, a, J
):
    """``a (7,) = f(z)`` (as :func:`_accel`, the same numbers) and ``J (7, 14) = df / dz`` at ``z (14,)``.

    ``G (n_out, n_in)``, ``R (3, 3)``, ``dR (4, 3, 3)``, ``Jf (9, 14)``, ``Gz (6, 14)`` are work space
    (the last four for ``body`` only), besides the RBF's buffers; ``scratch`` doubles as the gradient's.
    """
    _accel(z, S_t, s_term, A_t, b, scale, shift, gamma, body, prior, feat, u, arg, scratch, y, a)
    _rbf_grad(u, arg, S_t, A_t, gamma, scratch, G)  # arg holds exp(arg) now, u the scaled features
    if body:
        # the prior's d y_j / d omega_a = sum_c (P[j, 3a + c] + P[j, 3c + a]) omega_c, in G's units (d / du)
        for j in range(prior.shape[0]):
            for a in range(3):
                s = 0.0
                for c_ in range(3):
                    s += (prior[j, 3 * a + c_] + prior[j, 3 * c_ + a]) * feat[c_]
                G[j, a] += s / scale[a]
        _body_jacobian(z, G, scale, y, R, dR, Jf, Gz, J)
    else:
        for j in range(7):
            for k in range(14):
                J[j, k] = G[j, k] * scale[k]


@_jit
def rbf_jacobian(zeta, out, S_t, s_term, A_t, b, scale, shift, gamma, body, prior):
    """In place: ``out (B, 7, 14) = d xi_ddot / d zeta`` at ``zeta (B, 14)``, analytic.

    The arguments after ``out`` are :func:`rbf_rk4`'s. One RBF evaluation and its gradient per row
    (``~n_in n_out M`` multiply-adds).
    """
    n_in, M = S_t.shape
    n_out = A_t.shape[0]
    u = np.empty(n_in)
    feat = np.empty(n_in)
    arg = np.empty(M)
    scratch = np.empty(M)
    y = np.empty(n_out)
    G = np.empty((n_out, n_in))
    R = np.empty((3, 3))
    dR = np.empty((4, 3, 3))
    Jf = np.empty((9, 14))
    Gz = np.empty((6, 14))
    a = np.empty(7)
    for r in range(zeta.shape[0]):
        _accel_jacobian(
            zeta[r],
            S_t,
            s_term,
            A_t,
            b,
            scale,
            shift,
            gamma,
            body,
            prior,
            feat,
            u,
            arg,
            scratch,
            y,
            G,
            R,
            dR,
            Jf,
            Gz,
            a,
            out[r],
        )
    return out


@_jit
def project_quaternion(z):
    """:func:`_project_quaternion` of one state ``z (14,)`` in place (callable from Python)."""
    _project_quaternion(z)


@_jit
def _project_quaternion(z):
    """In place on one state ``z (14,)``: :func:`~torchcatch.flight.forecast.project_quaternion_`,
    ``q <- q / |q|``, ``q_dot <- (q_dot - q (q . q_dot)) / |q|`` (with the normalized ``q``)."""
    norm = math.sqrt(z[3] * z[3] + z[4] * z[4] + z[5] * z[5] + z[6] * z[6])
    dot = 0.0
    for i in range(3, 7):
        z[i] /= norm
        dot += z[i] * z[7 + i]
    for i in range(3, 7):
        z[7 + i] = (z[7 + i] - z[i] * dot) / norm


@_jit
def _rk4_step(
    z, h, a1, S_t, s_term, A_t, b, scale, shift, gamma, body, prior, feat, u, arg, scratch, y, stage, a2, a3, a4,
    out,
):  # fmt: skip
    """``out (14,)``: one RK4 step (RKN form) of ``z (14,)`` over ``h`` (s) given ``a1 = f(z) (7,)``, projected.

    ``stage (14,)``, ``a2, a3, a4 (7,)`` and the RBF's buffers are work space. The four stage accelerations,
    the RKN update, then ``q <- q / |q|`` and ``q_dot <- (q_dot - q (q . q_dot)) / |q|``.
    """
    for i in range(7):
        stage[i] = z[i] + (0.5 * h) * z[7 + i]
        stage[7 + i] = z[7 + i] + (0.5 * h) * a1[i]
    _accel(stage, S_t, s_term, A_t, b, scale, shift, gamma, body, prior, feat, u, arg, scratch, y, a2)
    for i in range(7):
        stage[i] = z[i] + (0.5 * h) * z[7 + i] + (0.25 * h * h) * a1[i]
        stage[7 + i] = z[7 + i] + (0.5 * h) * a2[i]
    _accel(stage, S_t, s_term, A_t, b, scale, shift, gamma, body, prior, feat, u, arg, scratch, y, a3)
    for i in range(7):
        stage[i] = z[i] + h * z[7 + i] + (0.5 * h * h) * a2[i]
        stage[7 + i] = z[7 + i] + h * a3[i]
    _accel(stage, S_t, s_term, A_t, b, scale, shift, gamma, body, prior, feat, u, arg, scratch, y, a4)
    for i in range(7):
        a23 = a2[i] + a3[i]
        out[i] = z[i] + h * z[7 + i] + (h * h / 6.0) * (a1[i] + a23)
        out[7 + i] = z[7 + i] + (h / 6.0) * (a1[i] + a4[i]) + (h / 3.0) * a23
    _project_quaternion(out)


@_jit
def rbf_rk4(traj, hs, S_t, s_term, A_t, b, scale, shift, gamma, body, prior):
    """In place: integrate ``traj[0]`` over the steps ``hs`` with RK4 (RKN form), filling ``traj[1:]``.

    Args:
        traj: ``(len(hs) + 1, B, 14)`` time-major states; ``traj[0]`` holds the (projected) start states.
        hs: ``(n,)`` step sizes (s).
        S_t, s_term, A_t, b, scale, shift, gamma: the RBF expansion of
            :func:`~torchcatch.flight.forecast.rbf_expansion` (``S_t: (n_in, M)``), with
            ``A_t = A^T: (n_out, M)``; ``S_t, s_term, A_t`` all float64, or all float32 (the expansion's
            loops in float32, everything else float64).
        body: the expansion's inputs are the 9 body features and outputs the 6 body accelerations
            (``n_in, n_out = 9, 6``); else the 14-D state and the 7-D ``xi_ddot``.
        prior: ``(6, 9)`` float64, a body model's physics prior added to the expansion's outputs,
            ``y_j += sum_ab prior[j, 3a + b] omega_a omega_b`` with ``omega = omega_b`` (the first three
            features; :attr:`~torchcatch.flight.ObjectDynamics.prior`); ``(0, 9)``: none.

    Each row is integrated on its own (rows are independent), step by step exactly as ``_rbf_rk4``
    (:func:`_rk4_step`).
    """
    n_in, M = S_t.shape
    u = np.empty(n_in, S_t.dtype)  # the expansion's dtype: float64, or float32 (kernel_dtype)
    feat = np.empty(n_in)
    arg = np.empty(M, S_t.dtype)
    scratch = np.empty(M, S_t.dtype)
    y = np.empty(A_t.shape[0])
    stage = np.empty(14)
    a1 = np.empty(7)
    a2 = np.empty(7)
    a3 = np.empty(7)
    a4 = np.empty(7)
    for r in range(traj.shape[1]):
        for k in range(hs.shape[0]):
            z = traj[k, r]
            _accel(z, S_t, s_term, A_t, b, scale, shift, gamma, body, prior, feat, u, arg, scratch, y, a1)
            _rk4_step(
                z,
                hs[k],
                a1,
                S_t,
                s_term,
                A_t,
                b,
                scale,
                shift,
                gamma,
                body,
                prior,
                feat,
                u,
                arg,
                scratch,
                y,
                stage,
                a2,
                a3,
                a4,
                traj[k + 1, r],
            )
    return traj


@_jit
def _matmul(X, Y, out, transpose_y):
    """``out (n, n) = X Y`` (or ``X Y^T``) for ``(n, n)`` matrices, the products of one EKF sub-step."""
    n = X.shape[0]
    for i in range(n):
        for j in range(n):
            s = 0.0
            for k in range(n):
                s += X[i, k] * (Y[j, k] if transpose_y else Y[k, j])
            out[i, j] = s


@_jit
def ekf_predict(x, P, h, n, Q, S_t, s_term, A_t, b, scale, shift, gamma, body, prior):
    """In place: ``n`` EKF prediction sub-steps of ``h`` (s) of the state ``x (14,)`` and covariance ``P (14, 14)``.

    Per sub-step, as the torch path of :meth:`~torchcatch.flight.PoseEKF.predict`: ``J = df / dx (7, 14)``
    at ``x`` (:func:`_accel_jacobian`), ``A = [[0, I], [J]]``, ``F = I + h A + h^2 A^2 / 2``, ``x <-`` one
    RK4 step (:func:`_rk4_step`, whose first stage is the ``f(x)`` evaluated with ``J``),
    ``P <- F P F^T + Q`` with ``Q (14, 14)``; then ``P <- (P + P^T) / 2``. The arguments after ``Q`` are
    :func:`rbf_rk4`'s. Returns whether ``x`` and ``P`` are all finite; if not, they are restored to their
    values on entry.
    """
    x_in = x.copy()
    P_in = P.copy()
    n_in, M = S_t.shape
    n_out = A_t.shape[0]
    u = np.empty(n_in)
    feat = np.empty(n_in)
    arg = np.empty(M)
    scratch = np.empty(M)
    y = np.empty(n_out)
    G = np.empty((n_out, n_in))
    R = np.empty((3, 3))
    dR = np.empty((4, 3, 3))
    Jf = np.empty((9, 14))
    Gz = np.empty((6, 14))
    J = np.empty((7, 14))
    stage = np.empty(14)
    x_next = np.empty(14)
    a1 = np.empty(7)
    a2 = np.empty(7)
    a3 = np.empty(7)
    a4 = np.empty(7)
    A = np.zeros((14, 14))
    for i in range(7):
        A[i, 7 + i] = 1.0
    AA = np.empty((14, 14))
    F = np.empty((14, 14))
    FP = np.empty((14, 14))
    half_h2 = 0.5 * h * h
    for _ in range(n):
        _accel_jacobian(
            x,
            S_t,
            s_term,
            A_t,
            b,
            scale,
            shift,
            gamma,
            body,
            prior,
            feat,
            u,
            arg,
            scratch,
            y,
            G,
            R,
            dR,
            Jf,
            Gz,
            a1,
            J,
        )
        for i in range(7):
            for k in range(14):
                A[7 + i, k] = J[i, k]
        _matmul(A, A, AA, False)
        for i in range(14):
            for k in range(14):
                F[i, k] = ((1.0 if i == k else 0.0) + h * A[i, k]) + half_h2 * AA[i, k]
        _rk4_step(
            x,
            h,
            a1,
            S_t,
            s_term,
            A_t,
            b,
            scale,
            shift,
            gamma,
            body,
            prior,
            feat,
            u,
            arg,
            scratch,
            y,
            stage,
            a2,
            a3,
            a4,
            x_next,
        )
        x[:] = x_next
        _matmul(F, P, FP, False)
        _matmul(FP, F, P, True)
        for i in range(14):
            for k in range(14):
                P[i, k] += Q[i, k]
    finite = True
    for i in range(14):
        finite = finite and math.isfinite(x[i])
        for k in range(i + 1):
            sym = 0.5 * (P[i, k] + P[k, i])  # as 0.5 * (P + P^T), bit for bit
            P[i, k] = sym
            P[k, i] = sym
            finite = finite and math.isfinite(sym)
    if not finite:
        x[:] = x_in
        P[:, :] = P_in
    return finite


@_jit
def _cholesky_solve(L, b, out):
    """``out (m,) = S^-1 b`` for ``b (m,)``, given the lower Cholesky factor ``L (m, m)`` of ``S``.

    Forward substitution ``L u = b``, then back substitution ``L^T out = u`` (``out`` may be ``b``).
    """
    m = L.shape[0]
    for i in range(m):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * out[k]
        out[i] = s / L[i, i]
    for i in range(m - 1, -1, -1):
        s = out[i]
        for k in range(i + 1, m):
            s -= L[k, i] * out[k]
        out[i] = s / L[i, i]


@_jit
def ekf_correct(x, P, z, r):
    """In place: the EKF pose correction of ``x (14,)`` and ``P (14, 14)`` with the measurement ``z (7,)``.

    As the torch path of :meth:`~torchcatch.flight.PoseEKF.update` (``H = [I_7, 0]``, ``R = diag(r)``,
    ``r (7,)`` the measurement variances): ``z``'s quaternion normalized and flipped to the hemisphere of
    ``x``'s (``z`` itself is not modified), the innovation ``nu = z - x[:7]``,
    ``S = P[:7, :7] + R`` (symmetrized) and its Cholesky factor ``L``, the gain ``K = P H^T S^-1 (14, 7)``,
    ``NIS = nu^T S^-1 nu``, ``x <- x + K nu``, the Joseph form ``P <- (I - K H) P (I - K H)^T + K R K^T``
    (its products written out for ``I - K H = I - [K, 0]``: ``(I - K H) P = P - K P[:7, :]``), then
    :func:`~torchcatch.flight.forecast.project_quaternion_` of ``x`` and ``P <- (P + P^T) / 2``.

    Returns:
        ``(status, nis)``: ``status = 0`` and the NIS when corrected; ``-1`` when ``z`` is not a usable pose
        (NaN or infinite values, or ``|q| <= 1e-6``); ``k >= 1`` when ``S`` is not positive definite (its
        leading minor of order ``k`` is not). In the last two cases ``x`` and ``P`` are not modified and
        ``nis`` is NaN.
    """
    for i in range(7):
        if not math.isfinite(z[i]):
            return -1, math.nan
    norm = math.sqrt(z[3] * z[3] + z[4] * z[4] + z[5] * z[5] + z[6] * z[6])
    if not norm > 1e-6:
        return -1, math.nan
    nu = np.empty(7)
    dot = 0.0
    for i in range(3, 7):
        nu[i] = z[i] / norm
        dot += nu[i] * x[i]
    sign = -1.0 if dot < 0.0 else 1.0  # q and -q are the same orientation: compare like with like
    for i in range(7):
        nu[i] = (z[i] if i < 3 else sign * nu[i]) - x[i]
    # S = P[:7, :7] + R, symmetrized, and its Cholesky factor (Cholesky-Banachiewicz, row by row)
    L = np.zeros((7, 7))
    for i in range(7):
        for j in range(i + 1):
            s = P[i, i] + r[i] if i == j else 0.5 * (P[i, j] + P[j, i])  # (S + S^T) / 2, exactly
            for k in range(j):
                s -= L[i, k] * L[j, k]
            if i == j:
                if not s > 0.0:  # NaN too
                    return i + 1, math.nan
                L[i, i] = math.sqrt(s)
            else:
                L[i, j] = s / L[j, j]
    w = np.empty(7)
    _cholesky_solve(L, nu, w)
    nis = 0.0
    for i in range(7):
        nis += nu[i] * w[i]
    # K^T = S^-1 P[:7, :], column by column; then x += K nu
    K = np.empty((14, 7))
    col = np.empty(7)
    for c in range(14):
        for i in range(7):
            col[i] = P[i, c]
        _cholesky_solve(L, col, col)
        for i in range(7):
            K[c, i] = col[i]
    for i in range(14):
        s = 0.0
        for j in range(7):
            s += K[i, j] * nu[j]
        x[i] += s
    # Joseph form with H = [I_7, 0], so I - K H = I - [K, 0]: T = (I - K H) P, then T (I - K H)^T + K R K^T
    T = np.empty((14, 14))
    for i in range(14):
        for k in range(14):
            s = 0.0
            for j in range(7):
                s += K[i, j] * P[j, k]
            T[i, k] = P[i, k] - s
    KR = np.empty((14, 7))
    for i in range(14):
        for j in range(7):
            KR[i, j] = K[i, j] * r[j]
    for i in range(14):
        for k in range(14):
            s = 0.0
            c = 0.0
            for j in range(7):
                s += T[i, j] * K[k, j]
                c += KR[i, j] * K[k, j]
            P[i, k] = (T[i, k] - s) + c
    _project_quaternion(x)
    for i in range(14):
        for k in range(i):
            sym = 0.5 * (P[i, k] + P[k, i])
            P[i, k] = sym
            P[k, i] = sym
    return 0, nis


@_jit
def hermite_slices(nodes, node_t, out_t, out):
    """Slices between RK4 steps by cubic Hermite interpolation, as the torch path of ``forecast(step=...)``.

    ``nodes (B, N, 14)`` the states at the step times ``node_t (N,)``, ``N >= 2``, increasing; ``out_t (T,)``
    the slice times, within them; ``out (B, T, 14)``: ``[x, x_dot]`` at ``out_t``, ``x = [p, q]`` from
    ``x`` and its rate at both ends of the step interval (the basis ``h00, h10, h01, h11`` and its time
    derivative), then the quaternion projected as :func:`~torchcatch.flight.forecast.project_quaternion_`.
    """
    B = nodes.shape[0]
    N = node_t.shape[0]
    T = out_t.shape[0]
    k = 0
    for t in range(T):
        while k < N - 2 and node_t[k + 1] <= out_t[t]:
            k += 1
        h = node_t[k + 1] - node_t[k]
        s = min(max((out_t[t] - node_t[k]) / h, 0.0), 1.0)
        s2 = s * s
        s3 = s2 * s
        w0, w1, w2, w3 = 2 * s3 - 3 * s2 + 1, (s3 - 2 * s2 + s) * h, -2 * s3 + 3 * s2, (s3 - s2) * h
        d0, d1, d2, d3 = (6 * s2 - 6 * s) / h, 3 * s2 - 4 * s + 1, (6 * s - 6 * s2) / h, 3 * s2 - 2 * s
        for bi in range(B):
            for c in range(7):
                a, ad = nodes[bi, k, c], nodes[bi, k, 7 + c]
                b, bd = nodes[bi, k + 1, c], nodes[bi, k + 1, 7 + c]
                out[bi, t, c] = ((w0 * a + w1 * ad) + w2 * b) + w3 * bd
                out[bi, t, 7 + c] = ((d0 * a + d1 * ad) + d2 * b) + d3 * bd
            _project_quaternion(out[bi, t])
