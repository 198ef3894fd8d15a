"""Known systems and small regressors shared by the flight tests (exposed as fixtures)."""

from __future__ import annotations

from collections.abc import Callable

import pytest
import torch
from torch import Tensor, nn

from torchcatch.flight import FunctionModel, ObjectDynamics, register_regressor
from torchcatch.geometry import angular_velocity_to_quat_rate, axis_angle_to_quat, quat_mul

G = 9.81
DRAG = 0.05  # 1/m: quadratic drag coefficient k in p_ddot = g - k |v| v


def make_state(p, v, q, omega) -> Tensor:
    """``(14,)`` state from position, velocity, quaternion and world angular velocity."""
    p, v, q, omega = (torch.as_tensor(a, dtype=torch.float64) for a in (p, v, q, omega))
    q = q / q.norm()
    return torch.cat([p, q, v, angular_velocity_to_quat_rate(q, omega, frame="world")])


def geodesic_q_ddot(q: Tensor, q_dot: Tensor) -> Tensor:
    return -((q_dot * q_dot).sum(1, keepdim=True) / (q * q).sum(1, keepdim=True)) * q


def drag_fn(zeta: Tensor) -> Tensor:
    """Gravity + quadratic drag on the position, constant angular velocity on the quaternion."""
    v = zeta[:, 7:10]
    speed = torch.sqrt((v * v).sum(1, keepdim=True))
    p_ddot = -DRAG * speed * v
    p_ddot = p_ddot - torch.tensor([0.0, 0.0, G], dtype=zeta.dtype)
    return torch.cat([p_ddot, geodesic_q_ddot(zeta[:, 3:7], zeta[:, 10:14])], dim=1)


def drag_jac(zeta: Tensor) -> Tensor:
    """Closed-form Jacobian of :func:`drag_fn`, ``(B, 7, 14)``."""
    v, q, q_dot = zeta[:, 7:10], zeta[:, 3:7], zeta[:, 10:14]
    speed = v.norm(dim=1)[:, None, None]
    eye3 = torch.eye(3, dtype=zeta.dtype)
    jac = torch.zeros(zeta.shape[0], 7, 14, dtype=zeta.dtype)
    jac[:, :3, 7:10] = -DRAG * (speed * eye3 + v[:, :, None] * v[:, None, :] / speed)
    nq = (q * q).sum(1)[:, None, None]
    nqd = (q_dot * q_dot).sum(1)[:, None, None]
    jac[:, 3:, 3:7] = (
        -(nqd / nq) * torch.eye(4, dtype=zeta.dtype) + 2 * nqd / nq**2 * q[:, :, None] * q[:, None, :]
    )
    jac[:, 3:, 10:14] = -(2.0 / nq) * q[:, :, None] * q_dot[:, None, :]
    return jac


def ballistic_truth(zeta0: Tensor, t: Tensor) -> Tensor:
    """Closed-form ballistic flight ``(T, 14)`` from ``zeta0: (14,)`` at times ``t: (T,)``."""
    p0, q0, v0 = zeta0[0:3], zeta0[3:7], zeta0[7:10]
    omega = 2.0 * quat_mul(zeta0[10:14], q0 * torch.tensor([1.0, -1, -1, -1], dtype=q0.dtype))[1:]
    g = torch.tensor([0.0, 0.0, -G], dtype=torch.float64)
    p = p0 + v0 * t[:, None] + 0.5 * g * t[:, None] ** 2
    v = v0 + g * t[:, None]
    q = quat_mul(axis_angle_to_quat(omega * t[:, None]), q0.expand(len(t), 4))
    q_dot = angular_velocity_to_quat_rate(q, omega.expand(len(t), 3), frame="world")
    return torch.cat([p, q, v, q_dot], dim=1)


@register_regressor
class KernelRidge(nn.Module):
    """Small multi-output RBF kernel ridge regressor with the Regressor interface (stands in for KernelSVR).

    ``C`` is the inverse ridge penalty, as SVR's C; ``epsilon`` is accepted and unused.
    """

    def __init__(self, C: float = 1.0, gamma: float = 1.0, epsilon: float = 0.0):
        super().__init__()
        self.C, self.gamma, self.epsilon = C, gamma, epsilon
        self.register_buffer("support", torch.zeros(0, 14, dtype=torch.float64))
        self.register_buffer("coef", torch.zeros(0, 7, dtype=torch.float64))
        self.register_buffer("intercept", torch.zeros(7, dtype=torch.float64))

    def _k(self, X: Tensor) -> Tensor:
        return torch.exp(-self.gamma * torch.cdist(X, self.support) ** 2)

    def fit(self, X: Tensor, Y: Tensor) -> KernelRidge:
        X, Y = torch.as_tensor(X, dtype=torch.float64), torch.as_tensor(Y, dtype=torch.float64)
        self.support = X.clone()
        self.intercept = Y.mean(0)
        K = self._k(X)
        self.coef = torch.linalg.solve(K + torch.eye(len(X), dtype=X.dtype) / self.C, Y - self.intercept)
        return self

    def predict(self, X: Tensor) -> Tensor:
        return self._k(X) @ self.coef + self.intercept

    def jacobian(self, X: Tensor) -> Tensor:
        K = self._k(X)  # (B, M)
        diff = X[:, None, :] - self.support[None, :, :]  # (B, M, d)
        return -2.0 * self.gamma * torch.einsum("bm,md,bmk->bdk", K, self.coef, diff)


@pytest.fixture
def make_state_fn() -> Callable[..., Tensor]:
    return make_state


@pytest.fixture
def drag_model() -> ObjectDynamics:
    """Exact drag + rotation dynamics behind the ObjectDynamics wrapper (identity scaling)."""
    return ObjectDynamics(FunctionModel(drag_fn, drag_jac))


@pytest.fixture
def drag_functions() -> tuple[Callable[[Tensor], Tensor], Callable[[Tensor], Tensor]]:
    return drag_fn, drag_jac


@pytest.fixture
def ballistic_truth_fn() -> Callable[[Tensor, Tensor], Tensor]:
    return ballistic_truth


@pytest.fixture
def kernel_ridge_cls() -> type:
    return KernelRidge


@pytest.fixture
def random_states() -> Callable[[int, int], Tensor]:
    """``(n, 14)`` random consistent flight states from a seed."""

    def states(n: int, seed: int) -> Tensor:
        g = torch.Generator().manual_seed(seed)
        p = torch.randn(n, 3, generator=g, dtype=torch.float64) * 0.5 + torch.tensor([0.0, 0.0, 1.0])
        v = torch.randn(n, 3, generator=g, dtype=torch.float64) * 2.0 + torch.tensor([3.0, 0.0, 3.0])
        q = torch.randn(n, 4, generator=g, dtype=torch.float64)
        q = q / q.norm(dim=1, keepdim=True)
        omega = torch.randn(n, 3, generator=g, dtype=torch.float64) * 4.0
        q_dot = angular_velocity_to_quat_rate(q, omega, frame="world")
        return torch.cat([p, q, v, q_dot], dim=1)

    return states


@pytest.fixture(autouse=True)
def _one_thread():
    """Tiny LAPACK calls (7x7 Cholesky) are ~50x slower with 2 OpenMP threads on the shared cores."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
