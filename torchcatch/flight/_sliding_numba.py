""":class:`~torchcatch.flight.SlidingMassModel` and its EKF as compiled numba kernels, for the online loop.

The same arithmetic as the torch module, state by state:

- :func:`sm_air` is ``SlidingMassModel.air_wrench`` of one 20-D state (the air's SVRs through
  :func:`torchcatch.flight._forecast_numba._rbf`), :func:`sm_physics` its ``forward`` with a given air,
  :func:`sm_accel` the two;
- :func:`sm_rk4` is the classic RK4 of ``SlidingMassModel.step`` over a list of steps (the air once a step);
- :func:`sm_ekf_predict` does whole prediction sub-steps of ``SlidingMassEKF.predict``, with the Jacobian by
  the same central differences (the air held);
- :func:`sm_ekf_correct` is its pose correction.

``tests/flight/test_sliding_mass.py`` checks each against the torch path. The physical parameters travel
in one float64 vector (:func:`pack`). All arrays are C-contiguous (``cache=True``: compiled once).
"""

from __future__ import annotations

import math

import numpy as np

from torchcatch.flight._forecast_numba import _jit, _rbf, omega_and_rotation

__all__ = ["pack", "sm_air", "sm_physics", "sm_accel", "sm_rk4", "sm_ekf_predict", "sm_ekf_correct", "N_PAR"]

_GRAVITY = -9.81
N_PAR = 56
_N, _C = 20, 10  # state and configuration sizes
# A forecast is cut where the mass has broken through its soft limits (it gets in ~1 cm): what follows is the
# divergence of a state the model cannot hold, not a flight.
_ESCAPE, _ESCAPE_RATE = 0.05, 10.0


def pack(model) -> np.ndarray:
    """The ``(56,)`` parameter vector of a :class:`~torchcatch.flight.SlidingMassModel` for these kernels."""
    par = np.zeros(N_PAR)
    par[0], par[1], par[2] = model.m_b, model.m_w, model.m_red
    has_air = model.air is not None
    par[3], par[4] = (model.air_mass, 1.0) if has_air else (0.0, 0.0)
    for start, name in (
        (5, "c_b"),
        (8, "r0"),
        (11, "lo"),
        (14, "hi"),
        (17, "damping"),
        (20, "kp"),
        (23, "kd"),
    ):
        par[start : start + 3] = getattr(model, name).numpy()
    par[26:35] = model.I_b.numpy().reshape(-1)
    par[35:44] = model.I_b_inv.numpy().reshape(-1)
    if has_air:
        par[44:47] = model.air_com.numpy()
        par[47:56] = model.air_inertia.numpy().reshape(-1)
    return par


@_jit
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@_jit
def _mat3(M, o, x0, x1, x2):
    """``M[o:o+9]`` (a row-major 3 x 3) times ``x``."""
    return (
        M[o] * x0 + M[o + 1] * x1 + M[o + 2] * x2,
        M[o + 3] * x0 + M[o + 4] * x1 + M[o + 5] * x2,
        M[o + 6] * x0 + M[o + 7] * x1 + M[o + 8] * x2,
    )


@_jit
def _frame(x):
    """Body angular velocity and ``R(q / |q|)`` (row-major) of the state ``x (20,)``."""
    return omega_and_rotation(x[3], x[4], x[5], x[6], x[13], x[14], x[15], x[16])


@_jit
def sm_air(x, S_t, s_term, A_t, b, scale, shift, gamma, par, feat, u, arg, scratch, y, wrench):
    """``wrench (6,) = [F_a, tau_a]`` of the state ``x (20,)`` (``SlidingMassModel.air_wrench``; zero without air)."""
    for i in range(6):
        wrench[i] = 0.0
    if par[4] < 0.5:
        return
    wx, wy, wz, R = _frame(x)
    vx, vy, vz = x[10], x[11], x[12]
    feat[0], feat[1], feat[2] = wx, wy, wz
    feat[3], feat[4], feat[5] = R[6], R[7], R[8]  # up_b = R^T e_z
    feat[6] = R[0] * vx + R[3] * vy + R[6] * vz  # v_b = R^T p_dot
    feat[7] = R[1] * vx + R[4] * vy + R[7] * vz
    feat[8] = R[2] * vx + R[5] * vy + R[8] * vz
    _rbf(feat, S_t, s_term, A_t, b, scale, shift, gamma, u, arg, scratch, y)
    cx, cy, cz = _cross(y[3], y[4], y[5], par[44], par[45], par[46])
    wrench[0], wrench[1], wrench[2] = par[3] * (y[0] + cx), par[3] * (y[1] + cy), par[3] * (y[2] + cz)
    wrench[3], wrench[4], wrench[5] = _mat3(par, 47, y[3], y[4], y[5])


@_jit
def sm_physics(x, par, wrench, out):
    """``out (10,) = [p_ddot, q_ddot, s_ddot]`` of ``x (20,)`` with the air ``wrench (6,)`` (``forward(x, air)``)."""
    wx, wy, wz, R = _frame(x)
    q0, q1, q2, q3 = x[3], x[4], x[5], x[6]
    d0, d1, d2, d3 = x[13], x[14], x[15], x[16]
    m_b, m_w, m_red = par[0], par[1], par[2]
    fax, fay, faz, tax, tay, taz = wrench[0], wrench[1], wrench[2], wrench[3], wrench[4], wrench[5]
    # the joint force on the mass: damping, and past a limit a spring-damper on the reduced mass
    f = np.empty(3)
    for i in range(3):
        s, sd = x[7 + i], x[17 + i]
        over = max(s - par[14 + i], 0.0) + min(s - par[11 + i], 0.0)
        f[i] = -par[17 + i] * sd
        if over != 0.0:
            f[i] += m_red * (-par[20 + i] * over - par[23 + i] * sd)
    f0, f1, f2 = f[0], f[1], f[2]
    rx, ry, rz = par[8] + x[7] - par[5], par[9] + x[8] - par[6], par[10] + x[9] - par[7]
    iw = _mat3(par, 26, wx, wy, wz)
    a0, a1, a2 = _cross(wx, wy, wz, iw[0], iw[1], iw[2])
    b0, b1, b2 = _cross(rx, ry, rz, f0, f1, f2)
    alx, aly, alz = _mat3(par, 35, -a0 - b0 + tax, -a1 - b1 + tay, -a2 - b2 + taz)
    cbx, cby, cbz = par[5], par[6], par[7]
    e0, e1, e2 = _cross(alx, aly, alz, cbx, cby, cbz)
    g0, g1, g2 = _cross(wx, wy, wz, cbx, cby, cbz)
    h0, h1, h2 = _cross(wx, wy, wz, g0, g1, g2)
    ax = (fax - f0) / m_b - e0 - h0
    ay = (fay - f1) / m_b - e1 - h1
    az = (faz - f2) / m_b - e2 - h2
    e0, e1, e2 = _cross(alx, aly, alz, rx, ry, rz)
    g0, g1, g2 = _cross(wx, wy, wz, rx, ry, rz)
    h0, h1, h2 = _cross(wx, wy, wz, g0, g1, g2)
    k0, k1, k2 = _cross(wx, wy, wz, x[17], x[18], x[19])
    out[7] = f0 / m_w - (fax - f0) / m_b - e0 - h0 - 2.0 * k0
    out[8] = f1 / m_w - (fay - f1) / m_b - e1 - h1 - 2.0 * k1
    out[9] = f2 / m_w - (faz - f2) / m_b - e2 - h2 - 2.0 * k2
    out[0] = R[0] * ax + R[1] * ay + R[2] * az
    out[1] = R[3] * ax + R[4] * ay + R[5] * az
    out[2] = R[6] * ax + R[7] * ay + R[8] * az + _GRAVITY
    out[3] = 0.5 * (-(d1 * wx + d2 * wy + d3 * wz) - (q1 * alx + q2 * aly + q3 * alz))
    out[4] = 0.5 * ((d0 * wx + d2 * wz - d3 * wy) + (q0 * alx + q2 * alz - q3 * aly))
    out[5] = 0.5 * ((d0 * wy + d3 * wx - d1 * wz) + (q0 * aly + q3 * alx - q1 * alz))
    out[6] = 0.5 * ((d0 * wz + d1 * wy - d2 * wx) + (q0 * alz + q1 * aly - q2 * alx))


@_jit
def sm_accel(x, S_t, s_term, A_t, b, scale, shift, gamma, par, feat, u, arg, scratch, y, out):
    """``out (10,)``: :func:`sm_physics` with the air of ``x`` itself (``SlidingMassModel.forward(x)``)."""
    wrench = np.empty(6)
    sm_air(x, S_t, s_term, A_t, b, scale, shift, gamma, par, feat, u, arg, scratch, y, wrench)
    sm_physics(x, par, wrench, out)


@_jit
def _project(z):
    """``q <- q / |q|``, ``q_dot <- (q_dot - q (q . q_dot)) / |q|`` in the 20-D state ``z`` (in place)."""
    norm = math.sqrt(z[3] * z[3] + z[4] * z[4] + z[5] * z[5] + z[6] * z[6])
    dot = 0.0
    for i in range(3, 7):
        dot += z[i] * z[10 + i] / norm
    for i in range(3, 7):
        z[i] /= norm
        z[10 + i] = (z[10 + i] - z[i] * dot) / norm


@_jit
def _step(z, h, par, wrench, k, stage, out):
    """``out (20,)``: one classic RK4 step of ``z`` over ``h`` with the air ``wrench`` held, then :func:`_project`.
    ``k (4, 10)``, ``stage (20,)`` are work space."""
    sm_physics(z, par, wrench, k[0])
    for j in range(1, 4):
        f = 0.5 * h if j < 3 else h
        for i in range(_C):  # stage = z + f * rate(previous stage)
            prev_v = z[_C + i] if j == 1 else stage[_C + i]
            stage[i] = z[i] + f * prev_v
        for i in range(_C):
            stage[_C + i] = z[_C + i] + f * k[j - 1, i]
        sm_physics(stage, par, wrench, k[j])
    # the rates of the four stages: velocities v1 = z_v, v2 = z_v + h/2 k1, v3 = z_v + h/2 k2, v4 = z_v + h k3
    for i in range(_C):
        v = z[_C + i]
        v2 = v + 0.5 * h * k[0, i]
        v3 = v + 0.5 * h * k[1, i]
        v4 = v + h * k[2, i]
        out[i] = z[i] + (h / 6.0) * (v + 2.0 * v2 + 2.0 * v3 + v4)
        out[_C + i] = v + (h / 6.0) * (k[0, i] + 2.0 * k[1, i] + 2.0 * k[2, i] + k[3, i])
    _project(out)


@_jit
def sm_rk4(traj, hs, S_t, s_term, A_t, b, scale, shift, gamma, par):
    """In place: ``traj[i + 1]`` = one RK4 step of ``traj[i]`` over ``hs[i]`` (``traj (N + 1, 20)``).
    Returns the number of steps done: it stops before the first state that is not finite or has the mass
    more than ``_ESCAPE`` m outside its joint range or faster than ``_ESCAPE_RATE`` m/s (``N``: all)."""
    M = S_t.shape[1]
    feat, u, y = np.empty(9), np.empty(9), np.empty(6)
    arg, scratch = np.empty(M, dtype=S_t.dtype), np.empty(M, dtype=S_t.dtype)
    k, stage = np.empty((4, _C)), np.empty(_N)
    wrench = np.empty(6)
    for i in range(hs.shape[0]):
        sm_air(traj[i], S_t, s_term, A_t, b, scale, shift, gamma, par, feat, u, arg, scratch, y, wrench)
        _step(traj[i], hs[i], par, wrench, k, stage, traj[i + 1])
        for j in range(_N):
            if not math.isfinite(traj[i + 1, j]):
                return i
        for j in range(3):
            s, sd = traj[i + 1, 7 + j], traj[i + 1, 17 + j]
            if s < par[11 + j] - _ESCAPE or s > par[14 + j] + _ESCAPE or abs(sd) > _ESCAPE_RATE:
                return i
    return hs.shape[0]


@_jit
def sm_ekf_predict(x, P, h, n, Q, S_t, s_term, A_t, b, scale, shift, gamma, par, rel_step):
    """In place: ``n`` prediction sub-steps of ``h`` of ``x (20,)`` and ``P (20, 20)``: per sub-step the
    Jacobian ``J (10, 20)`` by central differences (probe ``rel_step (1 + |x_i|)``), ``A = [[0, I], [J]]``,
    ``F = I + h A + h^2 A^2 / 2``, the RK4 step and ``P <- F P F^T + Q``. False (x, P unchanged) if not finite."""
    M = S_t.shape[1]
    feat, u, y = np.empty(9), np.empty(9), np.empty(6)
    arg, scratch = np.empty(M, dtype=S_t.dtype), np.empty(M, dtype=S_t.dtype)
    k, stage = np.empty((4, _C)), np.empty(_N)
    xs, xp = x.copy(), np.empty(_N)
    Ps = P.copy()
    ap, am = np.empty(_C), np.empty(_C)
    A = np.zeros((_N, _N))
    F = np.empty((_N, _N))
    T = np.empty((_N, _N))
    wrench = np.empty(6)
    for _ in range(n):
        sm_air(xs, S_t, s_term, A_t, b, scale, shift, gamma, par, feat, u, arg, scratch, y, wrench)
        for j in range(_N):  # the Jacobian with the air held at xs (SlidingMassModel.jacobian)
            d = rel_step * (1.0 + abs(xs[j]))
            for i in range(_N):
                xp[i] = xs[i]
            xp[j] = xs[j] + d
            sm_physics(xp, par, wrench, ap)
            xp[j] = xs[j] - d
            sm_physics(xp, par, wrench, am)
            for i in range(_C):
                A[_C + i, j] = (ap[i] - am[i]) / (2.0 * d)
        for i in range(_C):
            A[i, _C + i] = 1.0
        # F = I + h A + h^2/2 A A
        for i in range(_N):
            for j in range(_N):
                s = 0.0
                for m in range(_N):
                    s += A[i, m] * A[m, j]
                F[i, j] = (1.0 if i == j else 0.0) + h * A[i, j] + 0.5 * h * h * s
        _step(xs.copy(), h, par, wrench, k, stage, xs)
        for i in range(_N):  # T = F P
            for j in range(_N):
                s = 0.0
                for m in range(_N):
                    s += F[i, m] * Ps[m, j]
                T[i, j] = s
        for i in range(_N):  # P = T F^T + Q
            for j in range(_N):
                s = 0.0
                for m in range(_N):
                    s += T[i, m] * F[j, m]
                Ps[i, j] = s + Q[i, j]
    for i in range(_N):
        if not math.isfinite(xs[i]):
            return False
        for j in range(_N):
            if not math.isfinite(Ps[i, j]):
                return False
    for i in range(_N):
        x[i] = xs[i]
        for j in range(_N):
            P[i, j] = 0.5 * (Ps[i, j] + Ps[j, i])
    return True


@_jit
def sm_ekf_correct(x, P, z, r):
    """In place: the pose correction of ``x (n,)``, ``P (n, n)`` with ``z (7,)``, variances ``r (7,)``.

    Returns ``(status, nis)``: 0 done, -1 the measurement is unusable (not finite or a zero quaternion;
    nothing changed), ``k > 0`` the innovation covariance's leading minor of order ``k`` is not positive
    definite (nothing changed). The quaternion's sign is matched to the state's; Joseph form; then the
    quaternion and its rate projected (:func:`_project`)."""
    n = x.shape[0]
    zz = np.empty(7)
    qn = 0.0
    for i in range(7):
        if not math.isfinite(z[i]):
            return -1, 0.0
        zz[i] = z[i]
    for i in range(3, 7):
        qn += zz[i] * zz[i]
    if qn < 1e-12:
        return -1, 0.0
    qn = math.sqrt(qn)
    dot = 0.0
    for i in range(3, 7):
        zz[i] /= qn
        dot += zz[i] * x[i]
    if dot < 0.0:
        for i in range(3, 7):
            zz[i] = -zz[i]
    L = np.zeros((7, 7))
    for i in range(7):
        for j in range(i + 1):
            s = 0.5 * (P[i, j] + P[j, i]) + (r[i] if i == j else 0.0)
            for m in range(j):
                s -= L[i, m] * L[j, m]
            if i == j:
                if s <= 0.0:
                    return i + 1, 0.0
                L[i, i] = math.sqrt(s)
            else:
                L[i, j] = s / L[j, j]
    # K^T = S^-1 P[:7, :] (7, n), column by column through L
    Kt = np.empty((7, n))
    col = np.empty(7)
    for c in range(n):
        for i in range(7):
            s = P[i, c]
            for m in range(i):
                s -= L[i, m] * col[m]
            col[i] = s / L[i, i]
        for i in range(6, -1, -1):
            s = col[i]
            for m in range(i + 1, 7):
                s -= L[m, i] * Kt[m, c]
            Kt[i, c] = s / L[i, i]
    innov = np.empty(7)
    for i in range(7):
        innov[i] = zz[i] - x[i]
    # NIS = innov^T S^-1 innov
    w = np.empty(7)
    for i in range(7):
        s = innov[i]
        for m in range(i):
            s -= L[i, m] * w[m]
        w[i] = s / L[i, i]
    nis = 0.0
    for i in range(7):
        nis += w[i] * w[i]
    for i in range(n):
        s = 0.0
        for j in range(7):
            s += Kt[j, i] * innov[j]
        x[i] += s
    # Joseph: P = (I - K H) P (I - K H)^T + K R K^T, H = [I7, 0]
    IKH = np.zeros((n, n))
    for i in range(n):
        IKH[i, i] = 1.0
        for j in range(7):
            IKH[i, j] -= Kt[j, i]
    T = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            s = 0.0
            for m in range(n):
                s += IKH[i, m] * P[m, j]
            T[i, j] = s
    for i in range(n):
        for j in range(n):
            s = 0.0
            for m in range(n):
                s += T[i, m] * IKH[j, m]
            for m in range(7):
                s += Kt[m, i] * r[m] * Kt[m, j]
            P[i, j] = s
    for i in range(n):
        for j in range(i):
            v = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = v
            P[j, i] = v
    _project(x)
    return 0, nis
