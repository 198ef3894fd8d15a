"""Physics baselines for the learned dynamics (paper Fig. 13): ballistic and torque-free rigid body.

Both follow the :class:`~torchcatch.flight.dynamics.AccelerationModel` interface
(``model(zeta) -> xi_ddot``, ``model.jacobian(zeta)``), so forecasting and the EKF take them as they
take :class:`~torchcatch.flight.ObjectDynamics`. Neither models air drag.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import torch
from torch import Tensor, nn

from torchcatch.exceptions import ConfigError, ShapeError
from torchcatch.flight.dynamics import STATE_DIM, autograd_jacobian
from torchcatch.geometry import quat_to_matrix

__all__ = ["GRAVITY", "quat_accel", "angular_velocity", "BallisticModel", "RigidBodyModel"]

GRAVITY = 9.81


def _qmul(a: Tensor, b: Tensor) -> Tensor:
    """Hamilton product of same-shape quaternions, without the public checks.

    Same result as :func:`torchcatch.geometry.quat_mul` (tested); the models call it several times per
    RK4 stage, where the public function's broadcast check costs more than the product itself.
    """
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        dim=-1,
    )


def _conj(q: Tensor) -> Tensor:
    return q * q.new_tensor([1.0, -1.0, -1.0, -1.0])


def _pure(v: Tensor) -> Tensor:
    return torch.cat([torch.zeros_like(v[..., :1]), v], dim=-1)


def angular_velocity(q: Tensor, q_dot: Tensor) -> Tensor:
    """World-frame angular velocity ``omega = 2 vec(q_dot (x) q*) / |q|^2``.

    Dividing by ``|q|^2`` keeps it exact for the non-unit quaternions of intermediate RK4 stages.

    Args:
        q: ``(..., 4)`` quaternions (w, x, y, z).
        q_dot: ``(..., 4)`` their time derivatives.

    Returns:
        ``(..., 3)`` angular velocity (rad/s), base frame.
    """
    return 2.0 * _qmul(q_dot, _conj(q))[..., 1:] / (q * q).sum(-1, keepdim=True)


def quat_accel(q: Tensor, q_dot: Tensor, alpha: Tensor) -> Tensor:
    """Quaternion second derivative from the angular acceleration (base frame).

    From ``q_dot = 0.5 omega (x) q``: ``q_ddot = 0.5 (alpha (x) q + omega (x) q_dot)``, with
    ``omega`` from :func:`angular_velocity` and ``alpha, omega`` as pure quaternions.

    Args:
        q: ``(..., 4)`` quaternions.
        q_dot: ``(..., 4)`` quaternion rates.
        alpha: ``(..., 3)`` angular acceleration (rad/s^2), base frame.

    Returns:
        ``(..., 4)`` quaternion second derivative.
    """
    omega = angular_velocity(q, q_dot)
    return 0.5 * (_qmul(_pure(alpha), q) + _qmul(_pure(omega), q_dot))


def _check(zeta: Tensor, who: str) -> None:
    if zeta.ndim != 2 or zeta.shape[-1] != STATE_DIM:
        raise ShapeError(f"{who}: zeta must have shape (B, 14), got {tuple(zeta.shape)}")


class BallisticModel(nn.Module):
    r"""Gravity only, constant angular velocity.

    .. math::
        \ddot p = g, \qquad \ddot q = \tfrac12\,\omega \otimes \dot q = -\frac{|\dot q|^2}{|q|^2}\, q

    (``omega`` constant, ``alpha = 0``). The right-hand form equals the left one whenever
    ``q_dot ⊥ q`` (which forecasting keeps) and is the geodesic equation of the unit sphere in R^4;
    it has a short closed-form Jacobian.

    Args:
        gravity: gravitational acceleration (m/s^2) along -z of the base frame.
    """

    def __init__(self, gravity: float = GRAVITY):
        super().__init__()
        if not gravity >= 0:
            raise ConfigError(f"BallisticModel: gravity must be >= 0 m/s^2, got {gravity!r}")
        self.gravity = float(gravity)

    def forward(self, zeta: Tensor) -> Tensor:
        """``zeta: (B, 14) -> xi_ddot: (B, 7)``."""
        _check(zeta, "BallisticModel")
        q, q_dot = zeta[:, 3:7], zeta[:, 10:14]
        out = torch.zeros(zeta.shape[0], 7, dtype=zeta.dtype, device=zeta.device)
        out[:, 2] = -self.gravity
        out[:, 3:] = -((q_dot * q_dot).sum(1, keepdim=True) / (q * q).sum(1, keepdim=True)) * q
        return out

    def jacobian(self, zeta: Tensor) -> Tensor:
        """``(B, 7, 14)``: zero for the position rows; closed form for the quaternion rows."""
        _check(zeta, "BallisticModel")
        q, q_dot = zeta[:, 3:7], zeta[:, 10:14]
        nq = (q * q).sum(1)[:, None, None]
        nqd = (q_dot * q_dot).sum(1)[:, None, None]
        eye = torch.eye(4, dtype=zeta.dtype, device=zeta.device)
        jac = torch.zeros(zeta.shape[0], 7, STATE_DIM, dtype=zeta.dtype, device=zeta.device)
        jac[:, 3:, 3:7] = -(nqd / nq) * eye + (2.0 * nqd / nq**2) * (q[:, :, None] * q[:, None, :])
        jac[:, 3:, 10:14] = -(2.0 / nq) * (q[:, :, None] * q_dot[:, None, :])
        return jac


def _cross(a: Tensor, b: Tensor) -> Tensor:
    return torch.linalg.cross(a, b, dim=-1)


class RigidBodyModel(nn.Module):
    r"""Torque-free rigid body under gravity, no drag; the tracked frame may be off the COM.

    With ``R`` the orientation of the tracked (measurement) frame, ``I_w = R I R^T`` the inertia about
    the COM in base axes, ``r = R c`` the COM offset in base axes and ``omega`` from
    :func:`angular_velocity`:

    .. math::
        \alpha = -I_w^{-1} (\omega \times I_w \omega) \quad \text{(Euler's equations)}, \qquad
        \ddot p = g - \alpha \times r - \omega \times (\omega \times r), \qquad
        \ddot q = \tfrac12 (\alpha \otimes q + \omega \otimes \dot q).

    The COM follows the parabola exactly; the offset is handled exactly (the tracked point's
    acceleration is the COM's minus the rotating offset's). The paper instead places the frame at the
    approximated COM (``com_offset = 0``). Mass cancels out without drag: it only matters through the
    inertia helpers :meth:`cylinder` and :meth:`box`.

    Args:
        inertia: ``(3, 3)`` inertia tensor about the COM, in the tracked frame's axes (kg m^2).
        com_offset: ``(3,)`` COM position in the tracked frame (m).
        gravity: gravitational acceleration (m/s^2) along -z of the base frame.
        dtype: dtype of the buffers.
    """

    def __init__(
        self,
        inertia: Tensor | Sequence[Sequence[float]],
        com_offset: Tensor | Sequence[float] = (0.0, 0.0, 0.0),
        gravity: float = GRAVITY,
        dtype: torch.dtype = torch.float64,
    ):
        super().__init__()
        inertia = torch.as_tensor(inertia, dtype=dtype)
        com_offset = torch.as_tensor(com_offset, dtype=dtype)
        if inertia.shape != (3, 3):
            raise ShapeError(f"RigidBodyModel: inertia must have shape (3, 3), got {tuple(inertia.shape)}")
        if com_offset.shape != (3,):
            raise ShapeError(
                f"RigidBodyModel: com_offset must have shape (3,), got {tuple(com_offset.shape)}"
            )
        if not torch.allclose(inertia, inertia.T, atol=1e-12 * float(inertia.abs().max()) + 1e-15):
            raise ConfigError("RigidBodyModel: inertia must be symmetric")
        if not bool((torch.linalg.eigvalsh(inertia) > 0).all()):
            raise ConfigError(
                f"RigidBodyModel: inertia must be positive definite, eigenvalues {torch.linalg.eigvalsh(inertia)}"
            )
        if not gravity >= 0:
            raise ConfigError(f"RigidBodyModel: gravity must be >= 0 m/s^2, got {gravity!r}")
        self.register_buffer("inertia", inertia.clone())
        self.register_buffer("inertia_inv", torch.linalg.inv(inertia))
        self.register_buffer("com_offset", com_offset.clone())
        self.gravity = float(gravity)

    @classmethod
    def cylinder(
        cls,
        mass: float,
        radius: float,
        length: float,
        axis: Literal["x", "y", "z"] = "z",
        com_offset: Sequence[float] = (0.0, 0.0, 0.0),
        gravity: float = GRAVITY,
    ) -> RigidBodyModel:
        """Solid cylinder along ``axis`` of the tracked frame: ``I_axis = m r^2 / 2``, others ``m (3r^2 + L^2) / 12``."""
        if axis not in ("x", "y", "z"):
            raise ConfigError(f"RigidBodyModel.cylinder: unknown axis {axis!r}; valid choices: 'x', 'y', 'z'")
        for name, value in (("mass", mass), ("radius", radius), ("length", length)):
            if not value > 0:
                raise ConfigError(f"RigidBodyModel.cylinder: {name} must be positive, got {value!r}")
        side = mass * (3 * radius**2 + length**2) / 12.0
        diag = [side, side, side]
        diag["xyz".index(axis)] = mass * radius**2 / 2.0
        return cls(torch.diag(torch.tensor(diag, dtype=torch.float64)), com_offset, gravity)

    @classmethod
    def box(
        cls,
        mass: float,
        size: Sequence[float],
        com_offset: Sequence[float] = (0.0, 0.0, 0.0),
        gravity: float = GRAVITY,
    ) -> RigidBodyModel:
        """Solid box with full edge lengths ``size = (a, b, c)`` along the tracked frame's axes."""
        if len(size) != 3:
            raise ShapeError(f"RigidBodyModel.box: size must have 3 edge lengths, got {len(size)}")
        if not mass > 0 or not all(s > 0 for s in size):
            raise ConfigError(
                f"RigidBodyModel.box: mass and size must be positive, got {mass!r}, {list(size)}"
            )
        a, b, c = (float(s) for s in size)
        diag = [mass * (b * b + c * c) / 12.0, mass * (a * a + c * c) / 12.0, mass * (a * a + b * b) / 12.0]
        return cls(torch.diag(torch.tensor(diag, dtype=torch.float64)), com_offset, gravity)

    def _parts(self, zeta: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """World inertia, omega, alpha and the world COM offset for ``zeta: (B, 14)``."""
        q, q_dot = zeta[:, 3:7], zeta[:, 10:14]
        R = quat_to_matrix(q)
        inertia = self.inertia.to(zeta.dtype)
        I_w = R @ inertia @ R.transpose(1, 2)
        I_w_inv = R @ self.inertia_inv.to(zeta.dtype) @ R.transpose(1, 2)
        omega = angular_velocity(q, q_dot)
        momentum = (I_w @ omega[:, :, None])[:, :, 0]
        alpha = -(I_w_inv @ _cross(omega, momentum)[:, :, None])[:, :, 0]
        r = R @ self.com_offset.to(zeta.dtype)
        return I_w, omega, alpha, r

    def forward(self, zeta: Tensor) -> Tensor:
        """``zeta: (B, 14) -> xi_ddot: (B, 7)``."""
        _check(zeta, "RigidBodyModel")
        _, omega, alpha, r = self._parts(zeta)
        p_ddot = -_cross(alpha, r) - _cross(omega, _cross(omega, r))
        p_ddot[:, 2] -= self.gravity
        return torch.cat([p_ddot, quat_accel(zeta[:, 3:7], zeta[:, 10:14], alpha)], dim=1)

    def body_prior(self) -> Tensor:
        r"""This model as the quadratic form of a body-input model's prior (``ObjectDynamics(prior=...)``).

        In the tracked frame's axes everything here is a quadratic form in the body angular velocity
        ``omega_b`` alone: ``alpha_b = -I^{-1} (omega_b x I omega_b)`` (Euler), and the tracked point's
        specific force ``a_b = R^T (p_ddot - g) = -alpha_b x c - omega_b x (omega_b x c)`` (``c`` the COM
        offset). So ``body_acceleration(zeta, quadratic_prior(P, omega_b)) == self(zeta)``, exactly (a test
        checks it), with ``P = body_prior()``; a learned model on top of it fits only what it leaves out
        (air drag, lift, a liquid's motion).

        Returns:
            ``(6, 9)`` float64 ``P`` with ``y_j = sum_ab P[j, 3a + b] omega_a omega_b``, symmetric in ``(a, b)``,
            for ``y = [a_b, alpha_b]``.
        """
        inertia = self.inertia.to(torch.float64)
        inertia_inv = self.inertia_inv.to(torch.float64)
        c = self.com_offset.to(torch.float64)

        def outputs(w: Tensor) -> Tensor:
            alpha = -(inertia_inv @ torch.linalg.cross(w, inertia @ w))
            a = -torch.linalg.cross(alpha, c) - torch.linalg.cross(w, torch.linalg.cross(w, c))
            return torch.cat([a, alpha])

        eye = torch.eye(3, dtype=torch.float64)
        diag = [outputs(eye[a]) for a in range(3)]
        form = torch.empty(6, 3, 3, dtype=torch.float64)
        for a in range(3):  # polarization: exact for a quadratic map
            form[:, a, a] = diag[a]
            for b in range(a + 1, 3):
                form[:, a, b] = form[:, b, a] = 0.5 * (outputs(eye[a] + eye[b]) - diag[a] - diag[b])
        return form.reshape(6, 9)

    def jacobian(self, zeta: Tensor) -> Tensor:
        """``(B, 7, 14)`` by autograd through :meth:`forward` (one backward pass per output)."""
        _check(zeta, "RigidBodyModel")
        return autograd_jacobian(self.forward, zeta)

    def angular_momentum(self, zeta: Tensor) -> Tensor:
        """``(B, 3)`` angular momentum ``I_w omega`` about the COM (kg m^2/s), base frame."""
        I_w, omega, _, _ = self._parts(zeta)
        return (I_w @ omega[:, :, None])[:, :, 0]

    def rotational_energy(self, zeta: Tensor) -> Tensor:
        """``(B,)`` rotational kinetic energy ``0.5 omega^T I_w omega``."""
        I_w, omega, _, _ = self._parts(zeta)
        return 0.5 * (omega * (I_w @ omega[:, :, None])[:, :, 0]).sum(1)
