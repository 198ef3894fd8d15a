"""Rotations as unit quaternions (w, x, y, z), rotation matrices and scaled axis-angle vectors.

Every function is batched over leading dimensions, works in float32 and float64 and is
differentiable. Near zero angle the closed forms divide 0 by 0, so they switch to Taylor
series there; the unused branch of each ``torch.where`` is fed a harmless value so that its
gradient is finite too (a NaN in the unused branch would still poison the backward pass).

Conventions:
    * Quaternions are Hamilton quaternions (w, x, y, z); ``q`` and ``-q`` are the same rotation.
    * A scaled axis-angle vector ``v`` is ``angle * axis``; ``axis_angle_to_quat(v) == quat_exp(v / 2)``.
    * Angular velocity ``omega`` in the world frame satisfies ``q_dot = 0.5 * [0, omega] (x) q``;
      in the body frame ``q_dot = 0.5 * q (x) [0, omega]``.
"""

from __future__ import annotations

import torch

from torchcatch.exceptions import ShapeError, unknown
from torchcatch.geometry._checks import check_broadcast, check_last, check_matrix

__all__ = [
    "quat_mul",
    "quat_conj",
    "quat_normalize",
    "quat_to_matrix",
    "matrix_to_quat",
    "axis_angle_to_quat",
    "quat_to_axis_angle",
    "axis_angle_to_matrix",
    "matrix_to_axis_angle",
    "quat_exp",
    "quat_log",
    "quat_slerp",
    "quat_continuity",
    "quat_rate_to_angular_velocity",
    "angular_velocity_to_quat_rate",
    "quat_angle_between",
    "rotation_angle_between",
]

# Below this angle (rad) the Taylor series are used; their first dropped term is ~angle^6 / 720,
# far below float64 resolution, while the closed forms are still accurate just above it.
_SMALL_ANGLE = 1e-3

_FRAMES = ("body", "world")


# ----------------------------------------------------------------------------- private kernels


def _mul(q1: torch.Tensor, q2: torch.Tensor) -> torch.Tensor:
    w1, x1, y1, z1 = q1.unbind(-1)
    w2, x2, y2, z2 = q2.unbind(-1)
    return torch.stack(
        (
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ),
        dim=-1,
    )


def _conj(q: torch.Tensor) -> torch.Tensor:
    return torch.cat((q[..., :1], -q[..., 1:]), dim=-1)


def _pure(v: torch.Tensor) -> torch.Tensor:
    return torch.cat((torch.zeros_like(v[..., :1]), v), dim=-1)


def _safe_norm(v: torch.Tensor) -> torch.Tensor:
    """Euclidean norm over the last dimension whose gradient at the zero vector is 0, not NaN."""
    n2 = (v * v).sum(-1)
    positive = n2 > 0
    return torch.where(
        positive, torch.sqrt(torch.where(positive, n2, torch.ones_like(n2))), torch.zeros_like(n2)
    )


def _canonical(q: torch.Tensor) -> torch.Tensor:
    """Pick the representative with w > 0; for w == 0 the first non-zero of x, y, z is positive.

    The tie-break makes ``q`` and ``-q`` map to the same tensor even for half-turns.
    """
    one = torch.ones_like(q[..., 0])
    sign = one
    for i in (3, 2, 1, 0):  # the last assignment wins, so w has priority over x over y over z
        c = q[..., i]
        sign = torch.where(c > 0, one, torch.where(c < 0, -one, sign))
    return q * sign.unsqueeze(-1)


def _exp(v: torch.Tensor) -> torch.Tensor:
    theta2 = (v * v).sum(-1)
    small = theta2 < _SMALL_ANGLE**2
    theta = torch.sqrt(torch.where(small, torch.ones_like(theta2), theta2))
    w = torch.where(small, 1.0 - theta2 / 2.0 + theta2 * theta2 / 24.0, torch.cos(theta))
    sinc = torch.where(small, 1.0 - theta2 / 6.0 + theta2 * theta2 / 120.0, torch.sin(theta) / theta)
    return torch.cat((w.unsqueeze(-1), v * sinc.unsqueeze(-1)), dim=-1)


def _log(q: torch.Tensor) -> torch.Tensor:
    w = q[..., 0]
    xyz = q[..., 1:]
    n2 = (xyz * xyz).sum(-1)
    # Small means a small half-angle, i.e. |xyz| / w small with w > 0; w <= 0 with xyz -> 0 is
    # the full turn, where the axis is undefined (the singular set of the logarithm).
    small = (n2 < (_SMALL_ANGLE**2) * w * w) & (w > 0)
    one = torch.ones_like(n2)
    n = torch.sqrt(torch.where(small, one, n2).clamp_min(torch.finfo(q.dtype).tiny))
    w_safe = torch.where(small, w, one)
    r2 = n2 / (w_safe * w_safe)
    # atan(r) / r = 1 - r^2/3 + r^4/5 - ..., with r = |xyz| / w.
    taylor = (1.0 - r2 / 3.0 + r2 * r2 / 5.0) / w_safe
    ratio = torch.where(small, taylor, torch.atan2(n, w) / n)
    return xyz * ratio.unsqueeze(-1)


def _to_matrix(q: torch.Tensor) -> torch.Tensor:
    w, x, y, z = q.unbind(-1)
    # 2 / |q|^2 instead of 2 makes a slightly non-unit q give the rotation of q / |q|.
    s = 2.0 / (q * q).sum(-1)
    return torch.stack(
        (
            1.0 - s * (y * y + z * z),
            s * (x * y - z * w),
            s * (x * z + y * w),
            s * (x * y + z * w),
            1.0 - s * (x * x + z * z),
            s * (y * z - x * w),
            s * (x * z - y * w),
            s * (y * z + x * w),
            1.0 - s * (x * x + y * y),
        ),
        dim=-1,
    ).reshape(q.shape[:-1] + (3, 3))


def _from_matrix(R: torch.Tensor) -> torch.Tensor:
    m00, m01, m02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    m10, m11, m12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    m20, m21, m22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    # Shepperd: the four diagonals are 4w^2, 4x^2, 4y^2, 4z^2; the largest (>= 1) is divided by,
    # so no candidate that is used ever divides by a small number.
    diag = torch.stack(
        (1.0 + m00 + m11 + m22, 1.0 + m00 - m11 - m22, 1.0 - m00 + m11 - m22, 1.0 - m00 - m11 + m22), dim=-1
    )
    positive = diag > 0
    root = torch.where(positive, torch.sqrt(torch.where(positive, diag, torch.ones_like(diag))), 0.0)
    candidates = torch.stack(
        (
            torch.stack((diag[..., 0], m21 - m12, m02 - m20, m10 - m01), dim=-1),
            torch.stack((m21 - m12, diag[..., 1], m10 + m01, m02 + m20), dim=-1),
            torch.stack((m02 - m20, m10 + m01, diag[..., 2], m12 + m21), dim=-1),
            torch.stack((m10 - m01, m20 + m02, m21 + m12, diag[..., 3]), dim=-1),
        ),
        dim=-2,
    )
    # Unused rows may have a tiny root; the floor keeps their (discarded) values and gradients finite.
    candidates = candidates / (2.0 * root.clamp_min(0.1)).unsqueeze(-1)
    best = diag.argmax(dim=-1, keepdim=True).unsqueeze(-1).expand(diag.shape[:-1] + (1, 4))
    q = torch.gather(candidates, -2, best).squeeze(-2)
    q = q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    return _canonical(q)


# ----------------------------------------------------------------------------- quaternion algebra


def quat_mul(q1: torch.Tensor, q2: torch.Tensor) -> torch.Tensor:
    """Hamilton product ``q1 (x) q2``: the rotation q2 followed by q1.

    Args:
        q1: (..., 4) quaternions (w, x, y, z).
        q2: (..., 4) quaternions; batch shape broadcastable with q1's.

    Returns:
        (..., 4) product, with the broadcast batch shape.
    """
    check_last(q1, 4, "q1", "quaternion (w, x, y, z)")
    check_last(q2, 4, "q2", "quaternion (w, x, y, z)")
    check_broadcast(q1.shape[:-1], q2.shape[:-1], "q1 and q2")
    return _mul(q1, q2)


def quat_conj(q: torch.Tensor) -> torch.Tensor:
    """Conjugate (w, -x, -y, -z); the inverse rotation for a unit quaternion.

    Args:
        q: (..., 4) quaternions (w, x, y, z).

    Returns:
        (..., 4) conjugates.
    """
    check_last(q, 4, "q", "quaternion (w, x, y, z)")
    return _conj(q)


def quat_normalize(q: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    """Scale quaternions to unit norm.

    Args:
        q: (..., 4) quaternions (w, x, y, z).
        eps: floor on the norm, so a zero quaternion gives zeros instead of NaN.

    Returns:
        (..., 4) unit quaternions.
    """
    check_last(q, 4, "q", "quaternion (w, x, y, z)")
    return q / torch.linalg.vector_norm(q, dim=-1, keepdim=True).clamp_min(eps)


def quat_exp(v: torch.Tensor) -> torch.Tensor:
    """Quaternion exponential of a pure quaternion: ``[cos|v|, sin|v| v / |v|]``.

    Uses the half-angle convention: the rotation by angle ``2 |v|`` about ``v / |v|``.

    Args:
        v: (..., 3) vectors.

    Returns:
        (..., 4) unit quaternions (w, x, y, z).
    """
    check_last(v, 3, "v", "vector part of a pure quaternion")
    return _exp(v)


def quat_log(q: torch.Tensor) -> torch.Tensor:
    """Quaternion logarithm of a unit quaternion, the inverse of :func:`quat_exp`.

    ``quat_exp(quat_log(q)) == q`` including the sign; ``|quat_log(q)|`` lies in [0, pi]. The
    logarithm is singular at ``q = (-1, 0, 0, 0)`` (a full turn, axis undefined), where it returns 0.

    Args:
        q: (..., 4) unit quaternions (w, x, y, z).

    Returns:
        (..., 3) vectors ``v`` with ``q = [cos|v|, sin|v| v / |v|]``.
    """
    check_last(q, 4, "q", "quaternion (w, x, y, z)")
    return _log(q)


def quat_slerp(q0: torch.Tensor, q1: torch.Tensor, t: torch.Tensor | float) -> torch.Tensor:
    """Spherical linear interpolation along the shortest path: ``q0 (x) exp(t log(q0* (x) q1))``.

    The sign of q1 is flipped where ``q0 . q1 < 0``, so the path never takes the long way round;
    the rotation angle from q0 grows linearly in t at a constant rate.

    Args:
        q0: (..., 4) unit quaternions at t = 0.
        q1: (..., 4) unit quaternions at t = 1.
        t: interpolation parameter, a float or a tensor broadcastable with the batch shape (...).

    Returns:
        (..., 4) unit quaternions; batch shape broadcast over q0, q1 and t.
    """
    check_last(q0, 4, "q0", "quaternion (w, x, y, z)")
    check_last(q1, 4, "q1", "quaternion (w, x, y, z)")
    batch = check_broadcast(q0.shape[:-1], q1.shape[:-1], "q0 and q1")
    t = torch.as_tensor(t, dtype=q0.dtype, device=q0.device)
    check_broadcast(batch, t.shape, "q0/q1 and t")
    d = _mul(_conj(q0), q1)
    d = torch.where(d[..., :1] < 0, -d, d)
    return _mul(q0, _exp(t.unsqueeze(-1) * _log(d)))


def quat_continuity(q: torch.Tensor, dim: int = -2) -> torch.Tensor:
    """Flip signs so consecutive quaternions along ``dim`` have a non-negative dot product.

    The first quaternion keeps its sign; each later one is flipped where needed, so a recorded
    trajectory becomes sign-continuous without changing the rotations it describes.

    Args:
        q: (..., T, ..., 4) quaternions (w, x, y, z); ``dim`` indexes the time axis T.
        dim: the time dimension; must not be the last (quaternion) dimension.

    Returns:
        Tensor of the same shape as q.
    """
    check_last(q, 4, "q", "quaternion (w, x, y, z)")
    if q.dim() < 2:
        raise ShapeError(f"q must have shape (..., T, 4) with a time dimension; got {tuple(q.shape)}")
    if not -q.dim() <= dim < q.dim():
        raise ShapeError(f"dim={dim} is out of range for q of shape {tuple(q.shape)}")
    dim = dim % q.dim()
    if dim == q.dim() - 1:
        raise ShapeError(f"dim must index a time dimension, not the quaternion dimension {dim}")
    T = q.shape[dim]
    if T < 2:
        return q
    dots = (q.narrow(dim, 1, T - 1) * q.narrow(dim, 0, T - 1)).sum(-1, keepdim=True)
    flips = torch.where(dots < 0, -torch.ones_like(dots), torch.ones_like(dots))
    first = torch.ones_like(flips.narrow(dim, 0, 1))
    # The sign of step t is the product of all flips up to t.
    signs = torch.cumprod(torch.cat((first, flips), dim=dim), dim=dim)
    return q * signs


# ----------------------------------------------------------------------------- conversions


def quat_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Rotation matrix of a quaternion; a non-unit q gives the matrix of ``q / |q|``.

    Args:
        q: (..., 4) quaternions (w, x, y, z).

    Returns:
        (..., 3, 3) rotation matrices ``R`` with ``R @ v`` rotating column vectors v.
    """
    check_last(q, 4, "q", "quaternion (w, x, y, z)")
    return _to_matrix(q)


def matrix_to_quat(R: torch.Tensor) -> torch.Tensor:
    """Unit quaternion of a rotation matrix (Shepperd's method), with w >= 0.

    The branch is chosen by the largest of 4w^2, 4x^2, 4y^2, 4z^2, so the result is accurate for
    every rotation, including half-turns. For w == 0 the first non-zero of x, y, z is positive.

    Args:
        R: (..., 3, 3) rotation matrices.

    Returns:
        (..., 4) unit quaternions (w, x, y, z).
    """
    check_matrix(R, "R")
    return _from_matrix(R)


def axis_angle_to_quat(v: torch.Tensor) -> torch.Tensor:
    """Unit quaternion of a scaled axis-angle vector: ``quat_exp(v / 2)``.

    Args:
        v: (..., 3) rotation vectors ``angle * axis``.

    Returns:
        (..., 4) unit quaternions (w, x, y, z).
    """
    check_last(v, 3, "v", "scaled axis-angle")
    return _exp(v / 2.0)


def quat_to_axis_angle(q: torch.Tensor) -> torch.Tensor:
    """Scaled axis-angle vector of a quaternion, with angle in [0, pi].

    ``q`` and ``-q`` give the same vector. At a half-turn (angle pi) the axis sign follows
    :func:`matrix_to_quat`'s tie-break.

    Args:
        q: (..., 4) unit quaternions (w, x, y, z).

    Returns:
        (..., 3) rotation vectors ``angle * axis``.
    """
    check_last(q, 4, "q", "quaternion (w, x, y, z)")
    return 2.0 * _log(_canonical(q))


def axis_angle_to_matrix(v: torch.Tensor) -> torch.Tensor:
    """Rotation matrix of a scaled axis-angle vector (Rodrigues' formula).

    ``R = cos(a) I + (sin(a) / a) [v]x + ((1 - cos(a)) / a^2) v v^T`` with ``a = |v|``.

    Args:
        v: (..., 3) rotation vectors ``angle * axis``.

    Returns:
        (..., 3, 3) rotation matrices.
    """
    check_last(v, 3, "v", "scaled axis-angle")
    theta2 = (v * v).sum(-1)
    small = theta2 < _SMALL_ANGLE**2
    theta = torch.sqrt(torch.where(small, torch.ones_like(theta2), theta2))
    a = torch.where(small, 1.0 - theta2 / 6.0 + theta2 * theta2 / 120.0, torch.sin(theta) / theta)
    # (1 - cos a) / a^2 written as 2 sin^2(a/2) / a^2 to avoid cancellation.
    b = torch.where(
        small,
        0.5 - theta2 / 24.0 + theta2 * theta2 / 720.0,
        2.0 * torch.sin(theta / 2.0) ** 2 / (theta * theta),
    )
    c = 1.0 - b * theta2
    x, y, z = v.unbind(-1)
    zero = torch.zeros_like(x)
    skew = torch.stack((zero, -z, y, z, zero, -x, -y, x, zero), dim=-1).reshape(v.shape[:-1] + (3, 3))
    eye = torch.eye(3, dtype=v.dtype, device=v.device)
    outer = v.unsqueeze(-1) * v.unsqueeze(-2)
    return c[..., None, None] * eye + a[..., None, None] * skew + b[..., None, None] * outer


def matrix_to_axis_angle(R: torch.Tensor) -> torch.Tensor:
    """Scaled axis-angle vector of a rotation matrix, with angle in [0, pi].

    Goes through :func:`matrix_to_quat` and an ``atan2`` of the half-angle, both of which stay
    accurate near 0 and near pi (unlike ``acos((tr R - 1) / 2)``).

    Args:
        R: (..., 3, 3) rotation matrices.

    Returns:
        (..., 3) rotation vectors ``angle * axis``.
    """
    check_matrix(R, "R")
    return 2.0 * _log(_from_matrix(R))


# ----------------------------------------------------------------------------- rates and distances


def _check_frame(frame: str) -> None:
    if frame not in _FRAMES:
        raise unknown("frame", frame, _FRAMES)


def quat_rate_to_angular_velocity(q: torch.Tensor, q_dot: torch.Tensor, frame: str = "world") -> torch.Tensor:
    """Angular velocity from a quaternion and its time derivative.

    World frame: ``omega = 2 q_dot (x) q*``; body frame: ``omega = 2 q* (x) q_dot`` (vector parts).

    Args:
        q: (..., 4) unit quaternions (w, x, y, z).
        q_dot: (..., 4) their time derivatives (1/s).
        frame: "world" (spatial) or "body" angular velocity.

    Returns:
        (..., 3) angular velocity (rad/s) in the chosen frame.
    """
    check_last(q, 4, "q", "quaternion (w, x, y, z)")
    check_last(q_dot, 4, "q_dot", "quaternion rate")
    check_broadcast(q.shape[:-1], q_dot.shape[:-1], "q and q_dot")
    _check_frame(frame)
    if frame == "world":
        return 2.0 * _mul(q_dot, _conj(q))[..., 1:]
    return 2.0 * _mul(_conj(q), q_dot)[..., 1:]


def angular_velocity_to_quat_rate(q: torch.Tensor, omega: torch.Tensor, frame: str = "world") -> torch.Tensor:
    """Quaternion time derivative from an angular velocity.

    World frame: ``q_dot = 0.5 [0, omega] (x) q``; body frame: ``q_dot = 0.5 q (x) [0, omega]``.

    Args:
        q: (..., 4) unit quaternions (w, x, y, z).
        omega: (..., 3) angular velocity (rad/s) in the chosen frame.
        frame: "world" (spatial) or "body" angular velocity.

    Returns:
        (..., 4) quaternion rates, orthogonal to q.
    """
    check_last(q, 4, "q", "quaternion (w, x, y, z)")
    check_last(omega, 3, "omega", "angular velocity")
    check_broadcast(q.shape[:-1], omega.shape[:-1], "q and omega")
    _check_frame(frame)
    if frame == "world":
        return 0.5 * _mul(_pure(omega), q)
    return 0.5 * _mul(q, _pure(omega))


def quat_angle_between(q1: torch.Tensor, q2: torch.Tensor) -> torch.Tensor:
    """Angle of the rotation taking q1 to q2, in [0, pi]; invariant to the sign of either.

    Computed as ``2 atan2(|vec(d)|, |w(d)|)`` with ``d = q1* (x) q2``, accurate at both ends. At
    zero angle (a kink, like |x|) the gradient is taken as 0.

    Args:
        q1: (..., 4) unit quaternions (w, x, y, z).
        q2: (..., 4) unit quaternions; batch shape broadcastable with q1's.

    Returns:
        (...,) angles in radians.
    """
    check_last(q1, 4, "q1", "quaternion (w, x, y, z)")
    check_last(q2, 4, "q2", "quaternion (w, x, y, z)")
    check_broadcast(q1.shape[:-1], q2.shape[:-1], "q1 and q2")
    d = _mul(_conj(q1), q2)
    return 2.0 * torch.atan2(_safe_norm(d[..., 1:]), d[..., 0].abs())


def rotation_angle_between(R1: torch.Tensor, R2: torch.Tensor) -> torch.Tensor:
    """Angle of the rotation ``R1^T R2`` in [0, pi] (the geodesic distance on SO(3)).

    ``atan2(sin, cos)`` from the skew and trace parts of ``M = R1^T R2`` stays accurate near 0
    and near pi, where ``acos`` loses half the digits. At zero angle the gradient is taken as 0.

    Args:
        R1: (..., 3, 3) rotation matrices.
        R2: (..., 3, 3) rotation matrices; batch shape broadcastable with R1's.

    Returns:
        (...,) angles in radians.
    """
    check_matrix(R1, "R1")
    check_matrix(R2, "R2")
    check_broadcast(R1.shape[:-2], R2.shape[:-2], "R1 and R2")
    M = R1.transpose(-1, -2) @ R2
    skew = torch.stack(
        (M[..., 2, 1] - M[..., 1, 2], M[..., 0, 2] - M[..., 2, 0], M[..., 1, 0] - M[..., 0, 1]), -1
    )
    sin = 0.5 * _safe_norm(skew)
    cos = 0.5 * (M[..., 0, 0] + M[..., 1, 1] + M[..., 2, 2] - 1.0)
    return torch.atan2(sin, cos)
