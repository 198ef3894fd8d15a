"""The online loop's palm kinematics and DLS step (:class:`~torchcatch.catching.online.ArmKinematics`) as
compiled numba kernels.

The loop calls the DLS update once per 2 ms tick, and the joint-reach check up to 8 candidates x 40 times
per plan (:func:`first_in_time`, all the candidates of a plan in one call). Through MuJoCo's Python bindings and NumPy one update took ~0.1 ms (a kinematics pass, a site
Jacobian and ~40 small array ops), so the check alone took 4-30 ms of a plan that has 4 ms. Here an update
is a few microseconds.

Kinematics as a product of exponentials: a serial chain of hinge joints i = 1..n with world axes ``w_i``
through points ``a_i`` at the reference configuration ``q0`` (read from MuJoCo once) and the palm pose
``(p0, R0)`` there. Joint i turns everything after it by ``q_i - q0_i`` about its axis, so
``R(q) = R_1 ... R_n R0`` and ``p(q) = G_1(... G_n(p0))`` with ``G_i(x) = a_i + R_i (x - a_i)``; the
axis and the point of joint i at ``q`` are those of ``G_1 ... G_{i-1}``, which gives the geometric
Jacobian ``[w_i x (p - a_i); w_i]``. :class:`~torchcatch.catching.online.ArmKinematics` checks these
against MuJoCo's ``mj_kinematics`` / ``mj_jac`` when it is built and uses them only if they agree.

Arrays are float64 and C-contiguous (``cache=True``: compiled once, loaded from disk in a new process).
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["fk_jacobian", "log_rotation", "dls_step", "first_in_time"]

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


@_jit
def _rodrigues(w, angle, out):
    """``out (3, 3) <- exp(angle [w]x)`` for a unit axis ``w (3,)``."""
    s, c = math.sin(angle), math.cos(angle)
    v = 1.0 - c
    x, y, z = w[0], w[1], w[2]
    out[0, 0] = c + x * x * v
    out[0, 1] = x * y * v - z * s
    out[0, 2] = x * z * v + y * s
    out[1, 0] = y * x * v + z * s
    out[1, 1] = c + y * y * v
    out[1, 2] = y * z * v - x * s
    out[2, 0] = z * x * v - y * s
    out[2, 1] = z * y * v + x * s
    out[2, 2] = c + z * z * v


@_jit
def fk_jacobian(q, q0, axes, anchors, p0, R0, p, R, J):
    """Palm pose ``p (3,), R (3, 3)`` and geometric Jacobian ``J (6, n)`` ([linear; angular]) at ``q (n,)``."""
    n = q.shape[0]
    Rc = np.eye(3)  # rotation of G_1 ... G_{i-1}
    tc = np.zeros(3)  # its translation: G(x) = Rc x + tc
    Ri = np.empty((3, 3))
    tmp = np.empty((3, 3))
    shift = np.empty(3)
    wq = np.empty((n, 3))
    aq = np.empty((n, 3))
    for i in range(n):
        for r in range(3):
            wq[i, r] = Rc[r, 0] * axes[i, 0] + Rc[r, 1] * axes[i, 1] + Rc[r, 2] * axes[i, 2]
            aq[i, r] = Rc[r, 0] * anchors[i, 0] + Rc[r, 1] * anchors[i, 1] + Rc[r, 2] * anchors[i, 2] + tc[r]
        # G_i (x) = a_i + R_i (x - a_i): Rc <- Rc R_i, tc <- tc + Rc (a_i - R_i a_i)
        _rodrigues(axes[i], q[i] - q0[i], Ri)
        for r in range(3):
            shift[r] = anchors[i, r] - (
                Ri[r, 0] * anchors[i, 0] + Ri[r, 1] * anchors[i, 1] + Ri[r, 2] * anchors[i, 2]
            )
        for r in range(3):
            tc[r] += Rc[r, 0] * shift[0] + Rc[r, 1] * shift[1] + Rc[r, 2] * shift[2]
        for r in range(3):
            for c in range(3):
                tmp[r, c] = Rc[r, 0] * Ri[0, c] + Rc[r, 1] * Ri[1, c] + Rc[r, 2] * Ri[2, c]
        Rc[:, :] = tmp
    for r in range(3):
        p[r] = Rc[r, 0] * p0[0] + Rc[r, 1] * p0[1] + Rc[r, 2] * p0[2] + tc[r]
        for c in range(3):
            R[r, c] = Rc[r, 0] * R0[0, c] + Rc[r, 1] * R0[1, c] + Rc[r, 2] * R0[2, c]
    for i in range(n):
        dx, dy, dz = p[0] - aq[i, 0], p[1] - aq[i, 1], p[2] - aq[i, 2]
        J[0, i] = wq[i, 1] * dz - wq[i, 2] * dy
        J[1, i] = wq[i, 2] * dx - wq[i, 0] * dz
        J[2, i] = wq[i, 0] * dy - wq[i, 1] * dx
        J[3, i] = wq[i, 0]
        J[4, i] = wq[i, 1]
        J[5, i] = wq[i, 2]


@_jit
def log_rotation(M, out):
    """``out (3,) <- log(M)``, the scaled axis-angle of a rotation ``M (3, 3)``, angle in [0, pi].

    The quaternion of ``M`` (the largest of its four candidates' square roots, as ``mju_mat2Quat``) with
    ``w >= 0``, then ``2 atan2(|v|, w) v / |v|``: accurate near 0 and pi.
    """
    tr = M[0, 0] + M[1, 1] + M[2, 2]
    if tr > 0.0:
        s = 0.5 / math.sqrt(tr + 1.0)
        w = 0.25 / s
        x = (M[2, 1] - M[1, 2]) * s
        y = (M[0, 2] - M[2, 0]) * s
        z = (M[1, 0] - M[0, 1]) * s
    elif M[0, 0] > M[1, 1] and M[0, 0] > M[2, 2]:
        s = 2.0 * math.sqrt(1.0 + M[0, 0] - M[1, 1] - M[2, 2])
        w = (M[2, 1] - M[1, 2]) / s
        x = 0.25 * s
        y = (M[0, 1] + M[1, 0]) / s
        z = (M[0, 2] + M[2, 0]) / s
    elif M[1, 1] > M[2, 2]:
        s = 2.0 * math.sqrt(1.0 + M[1, 1] - M[0, 0] - M[2, 2])
        w = (M[0, 2] - M[2, 0]) / s
        x = (M[0, 1] + M[1, 0]) / s
        y = 0.25 * s
        z = (M[1, 2] + M[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + M[2, 2] - M[0, 0] - M[1, 1])
        w = (M[1, 0] - M[0, 1]) / s
        x = (M[0, 2] + M[2, 0]) / s
        y = (M[1, 2] + M[2, 1]) / s
        z = 0.25 * s
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0.0:
        norm = -norm
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
    sin_half = math.sqrt(x * x + y * y + z * z)
    if sin_half < 1e-12:
        out[0], out[1], out[2] = 2.0 * x, 2.0 * y, 2.0 * z
        return
    k = 2.0 * math.atan2(sin_half, w) / sin_half
    out[0], out[1], out[2] = k * x, k * y, k * z


# The 6 x 6 Cholesky factor and solve are written here again (the planner and the EKF kernels have their own):
# numba's on-disk cache keys a kernel on its own file only, so calling a jitted helper of another module would
# keep a stale compiled copy after that module changed.
@_jit
def _cholesky_inplace(A):
    """Lower Cholesky factor of a small SPD ``A`` in place (upper triangle left as is)."""
    n = A.shape[0]
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= A[j, k] * A[j, k]
        A[j, j] = math.sqrt(s)
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= A[i, k] * A[j, k]
            A[i, j] = s / A[j, j]


@_jit
def _cho_solve_col(L, b, n):
    """``b <- A^-1 b`` in place with the Cholesky factor ``L`` of ``A`` (n, n)."""
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * b[k]
        b[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = b[i]
        for k in range(i + 1, n):
            s -= L[k, i] * b[k]
        b[i] = s / L[i, i]


@_jit
def dls_step(
    q, target_p, target_R, iters, q0, axes, anchors, p0, R0,
    lower, upper, rest, w, damping, limit_damping, null_gain, max_step,
):  # fmt: skip
    """``iters`` DLS updates of ``q (n,)`` (a copy is returned) toward the palm pose ``(target_p, target_R)``.

    The steps of :meth:`torchcatch.catching.online.ArmKinematics.dls_step`: the weighted error
    ``w * [target_p - p; log(target_R R^T)]``, ``dq = Jf^T (Jf Jf^T + damping^2 I)^-1 e`` plus the
    null-space pull ``(I - Jf^T (Jf Jf^T + damping^2 I)^-1 Jf) null_gain (rest - q)``, a second pass
    (damped by ``limit_damping``) without the joints the first pushed past a limit, the step cap
    ``max_step`` and the limits.
    """
    n = q.shape[0]
    q = np.minimum(np.maximum(q.copy(), lower), upper)
    lam2_first = damping * damping
    lam2_second = limit_damping * limit_damping
    p = np.empty(3)
    R = np.empty((3, 3))
    J = np.empty((6, n))
    Jf = np.empty((6, n))
    A = np.empty((6, 6))
    E = np.empty((3, 3))
    r = np.empty(3)
    e = np.empty(6)
    sol = np.empty(6)
    col = np.empty(6)
    dq = np.empty(n)
    free = np.empty(n)
    pull = np.empty(n)
    for _ in range(iters):
        fk_jacobian(q, q0, axes, anchors, p0, R0, p, R, J)
        for a in range(3):
            for b in range(3):
                E[a, b] = target_R[a, 0] * R[b, 0] + target_R[a, 1] * R[b, 1] + target_R[a, 2] * R[b, 2]
        log_rotation(E, r)
        for a in range(3):
            e[a] = w[a] * (target_p[a] - p[a])
            e[3 + a] = w[3 + a] * r[a]
        for j in range(n):
            free[j] = 1.0
        for _pass in range(2):
            lam2 = lam2_first if _pass == 0 else lam2_second
            for a in range(6):
                for j in range(n):
                    Jf[a, j] = w[a] * J[a, j] * free[j]
            for a in range(6):
                for b in range(a + 1):
                    s = 0.0
                    for j in range(n):
                        s += Jf[a, j] * Jf[b, j]
                    A[a, b] = s
                    A[b, a] = s
                A[a, a] += lam2
            _cholesky_inplace(A)
            for a in range(6):
                sol[a] = e[a]
            _cho_solve_col(A, sol, 6)
            for j in range(n):
                s = 0.0
                for a in range(6):
                    s += Jf[a, j] * sol[a]
                dq[j] = s
            if null_gain > 0.0:
                # P pull = pull - Jf^T A^-1 Jf pull
                for j in range(n):
                    pull[j] = null_gain * (rest[j] - q[j]) * free[j]
                for a in range(6):
                    s = 0.0
                    for j in range(n):
                        s += Jf[a, j] * pull[j]
                    col[a] = s
                _cho_solve_col(A, col, 6)
                for j in range(n):
                    s = 0.0
                    for a in range(6):
                        s += Jf[a, j] * col[a]
                    dq[j] += pull[j] - s
            blocked = False
            for j in range(n):
                if (q[j] <= lower[j] and dq[j] < 0.0) or (q[j] >= upper[j] and dq[j] > 0.0):
                    blocked = True
                    free[j] = 0.0
            if not blocked:
                break
        big = 1e-12
        for j in range(n):
            big = max(big, abs(dq[j]))
        scale = min(max_step / big, 1.0)
        for j in range(n):
            q[j] = min(max(q[j] + scale * dq[j], lower[j]), upper[j])
    return q


@_jit
def _gram_schmidt(x, y, R):
    """``R (3, 3) <- [e1, e2, e1 x e2]`` from the two columns ``x, y (3,)`` (the online loop's ``_gram_schmidt``)."""
    nx = max(math.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2]), 1e-12)
    e1 = np.empty(3)
    for a in range(3):
        e1[a] = x[a] / nx
    d = e1[0] * y[0] + e1[1] * y[1] + e1[2] * y[2]
    u2 = np.empty(3)
    for a in range(3):
        u2[a] = y[a] - d * e1[a]
    nu = max(math.sqrt(u2[0] * u2[0] + u2[1] * u2[1] + u2[2] * u2[2]), 1e-12)
    for a in range(3):
        R[a, 0] = e1[a]
        R[a, 1] = u2[a] / nu
    R[0, 2] = R[1, 0] * R[2, 1] - R[2, 0] * R[1, 1]
    R[1, 2] = R[2, 0] * R[0, 1] - R[0, 0] * R[2, 1]
    R[2, 2] = R[0, 0] * R[1, 1] - R[1, 0] * R[0, 1]


@_jit
def _pose_errors(q, tp, tR, q0, axes, anchors, p0, R0, p, R, J, E, r):
    """``(|p(q) - tp|, angle of tR R(q)^T)`` of the palm at ``q`` (``p, R, J, E, r``: work buffers)."""
    fk_jacobian(q, q0, axes, anchors, p0, R0, p, R, J)
    dx, dy, dz = p[0] - tp[0], p[1] - tp[1], p[2] - tp[2]
    for a in range(3):
        for b in range(3):
            E[a, b] = tR[a, 0] * R[b, 0] + tR[a, 1] * R[b, 1] + tR[a, 2] * R[b, 2]
    log_rotation(E, r)
    return math.sqrt(dx * dx + dy * dy + dz * dz), math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])


@_jit
def first_in_time(
    q, etas, budgets, iters, q0, axes, anchors, p0, R0,
    lower, upper, rest, w, damping, limit_damping, null_gain, max_step, vel, pos_tol, rot_tol, needs,
):  # fmt: skip
    """The first ``k`` whose palm pose ``etas[k] = [p; R e1; R e2] (9,)`` the arm gets to from ``q (n,)`` in
    ``budgets[k]`` seconds, or -1 (the online loop's joint-reach check, its candidates in one call).

    For each: ``iters`` :func:`dls_step` updates from ``q``; the pose is reached if they end within
    ``pos_tol`` (m) and ``rot_tol`` (rad, the angle of ``R_target R^T``) of it, and in time if no joint
    moved more than its velocity limit ``vel (n,)`` allows in the budget: ``max_j |q'_j - q_j| / vel_j <=
    budgets[k]``. ``needs (K,)`` gets each tried pose's time ``max_j |q'_j - q_j| / vel_j`` (inf if not
    reached; the ones after the returned ``k`` are left as they were).
    """
    n = q.shape[0]
    tp = np.empty(3)
    tR = np.empty((3, 3))
    p = np.empty(3)
    R = np.empty((3, 3))
    J = np.empty((6, n))
    E = np.empty((3, 3))
    r = np.empty(3)
    for k in range(etas.shape[0]):
        for a in range(3):
            tp[a] = etas[k, a]
        _gram_schmidt(etas[k, 3:6], etas[k, 6:9], tR)
        qk = dls_step(
            q, tp, tR, iters, q0, axes, anchors, p0, R0, lower, upper, rest, w, damping, limit_damping, null_gain,
            max_step,
        )  # fmt: skip
        e_p, e_r = _pose_errors(qk, tp, tR, q0, axes, anchors, p0, R0, p, R, J, E, r)
        if e_p > pos_tol or e_r > rot_tol:
            needs[k] = np.inf
            continue
        need = 0.0
        for j in range(n):
            need = max(need, abs(qk[j] - q[j]) / vel[j])
        needs[k] = need
        if need <= budgets[k]:
            return k
    return -1
