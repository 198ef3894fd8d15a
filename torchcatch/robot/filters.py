"""Critically damped joint filter between the IK and the joint-position commands.

The paper filters the IK's joint angles with a critically damped filter to avoid high torques
before sending them to the robot at 500 Hz (Sec. III-B). :class:`CriticallyDampedFilter` is that
filter, with the robot's joint velocity (and optionally acceleration) limits enforced on its output.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from torchcatch.exceptions import ConfigError, ShapeError

__all__ = ["CriticallyDampedFilter"]


def _as_limit(name: str, values: torch.Tensor | Sequence[float] | None) -> torch.Tensor | None:
    if values is None:
        return None
    t = torch.as_tensor(values, dtype=torch.float64).flatten()
    if t.numel() == 0 or not torch.isfinite(t).all() or not (t > 0).all():
        raise ConfigError(f"{name} must be positive and finite, got {t.tolist()}")
    return t


def _stopping_step(dist: torch.Tensor, du: torch.Tensor) -> torch.Tensor:
    """Largest step ``s`` from which steps shrinking by at most ``du`` stop exactly after ``dist``.

    Braking as hard as allowed from ``s`` covers ``D(s) = sum_{i=0..n} (s - i du)`` with
    ``n = floor(s / du)``; ``D`` is continuous and increasing, so on the piece ``n`` the answer is
    ``s = (dist + du n (n + 1) / 2) / (n + 1)``, and the right piece is next to the continuous estimate
    ``du (sqrt(1/4 + 2 dist / du) - 1/2)``.
    """
    du = du.expand_as(dist)
    n0 = torch.floor(du * (torch.sqrt(0.25 + 2.0 * dist / du) - 0.5) / du)
    best = torch.zeros_like(dist)
    for shift in (-1.0, 0.0, 1.0):
        n = (n0 + shift).clamp_min(0.0)
        s = (dist + du * n * (n + 1.0) / 2.0) / (n + 1.0)
        valid = (s >= n * du * (1 - 1e-12)) & (s <= (n + 1.0) * du * (1 + 1e-12))
        best = torch.where(valid, torch.maximum(best, s), best)
    return best


class CriticallyDampedFilter:
    """Second-order filter ``q_ddot = omega^2 (q_target - q) - 2 omega q_dot`` with limits (paper Sec. III-B).

    Both poles sit at ``-omega`` (critical damping), so from rest a step of the target is reached in
    about ``5 / omega`` s without overshoot. The filter runs in discrete time with both poles at
    ``exp(-omega dt)`` (the exact image of the continuous double pole), so it stays critically damped
    for any ``omega dt``. Its state is the last command and the last commanded velocity
    ``(q_cmd[k] - q_cmd[k-1]) / dt``, and each step enforces, per joint, on that commanded velocity:

    * ``|q_dot| <= v_max``, and when ``a_max`` is given
    * ``|q_ddot| <= a_max`` and a braking bound toward the target (the largest speed from which
      decelerating at ``a_max`` stops exactly on the target), so a step from rest never overshoots.

    The limits thus hold on what the robot is asked to do. Velocity and acceleration bounds always
    hold; when the target jumps so close that stopping at it would need more than ``a_max``, the
    acceleration bound wins and the joint overshoots rather than jerks.

    Args:
        omega: natural frequency, rad/s (one value or one per joint).
        vel_limits: maximum joint speeds, rad/s, ``(n,)``.
        dt: control period, s (0.002 for the paper's 500 Hz).
        acc_limits: maximum joint accelerations, rad/s^2, ``(n,)``; ``None`` means unlimited.
    """

    def __init__(
        self,
        omega: float | Sequence[float],
        vel_limits: torch.Tensor | Sequence[float],
        dt: float = 0.002,
        acc_limits: torch.Tensor | Sequence[float] | None = None,
    ) -> None:
        if not dt > 0:
            raise ConfigError(f"dt must be positive, got {dt}")
        self.omega = _as_limit("omega", omega)
        self.vel_limits = _as_limit("vel_limits", vel_limits)
        self.acc_limits = _as_limit("acc_limits", acc_limits)
        self.dt = float(dt)
        self.n = self.vel_limits.numel()
        for name in ("omega", "acc_limits"):
            t = getattr(self, name)
            if t is not None and t.numel() not in (1, self.n):
                raise ConfigError(f"{name} needs 1 or {self.n} values (one per joint), got {t.numel()}")
        self.q: torch.Tensor | None = None
        self.qd: torch.Tensor | None = None

    def reset(self, q: torch.Tensor, qd: torch.Tensor | None = None) -> None:
        """Start from joint angles ``q (B, n)`` (and velocities ``qd (B, n)``, default zero)."""
        if q.ndim != 2 or q.shape[1] != self.n:
            raise ShapeError(f"q must have shape (B, {self.n}), got {tuple(q.shape)}")
        if qd is not None and qd.shape != q.shape:
            raise ShapeError(f"qd must have the shape of q {tuple(q.shape)}, got {tuple(qd.shape)}")
        self.q = q.detach().clone()
        self.qd = torch.zeros_like(self.q) if qd is None else qd.detach().to(q).clone()

    @torch.no_grad()
    def step(self, q_target: torch.Tensor) -> torch.Tensor:
        """Advance one period toward ``q_target`` and return the joint command.

        Args:
            q_target: ``(B, n)`` target joint angles, rad (e.g. the IK output). The first call
                without :meth:`reset` starts the filter at rest at this target.

        Returns:
            ``q_cmd (B, n)``: the filtered joint angles to command.
        """
        if q_target.ndim != 2 or q_target.shape[1] != self.n:
            raise ShapeError(f"q_target must have shape (B, {self.n}), got {tuple(q_target.shape)}")
        if self.q is None or self.qd is None:
            self.reset(q_target)
            return self.q.clone()
        if self.q.shape != q_target.shape:
            raise ShapeError(
                f"q_target must have shape {tuple(self.q.shape)} like the filter state, got "
                f"{tuple(q_target.shape)}"
            )
        dt = self.dt
        kw = {"dtype": self.q.dtype, "device": self.q.device}
        q, u = self.q, self.qd * dt  # u: the last commanded step
        target = q_target.to(**kw)
        e = q - target
        # Discrete double pole at d = exp(-omega dt): e[k+1] = 2 d e[k] - d^2 e[k-1], i.e. the step
        # u[k+1] = d^2 u[k] - (1 - d)^2 e[k]. From rest its step response (1 + k (1 - d)) d^k e[0] is
        # monotonic, so the unconstrained filter never overshoots, at any omega dt.
        d = torch.exp(-self.omega.to(**kw) * dt)
        u_new = d * d * u - (1.0 - d) ** 2 * e
        if self.acc_limits is not None:
            du = self.acc_limits.to(**kw) * dt * dt
            dist = e.abs()
            s_stop = _stopping_step(dist, du)
            toward = -torch.sign(e)
            u_new = torch.where(toward * u_new > s_stop, toward * s_stop, u_new)
            u_new = torch.where(e == 0, torch.zeros_like(u_new), u_new)  # on the target any move overshoots
            u_new = torch.minimum(torch.maximum(u_new, u - du), u + du)
        u_max = self.vel_limits.to(**kw) * dt
        u_new = torch.minimum(torch.maximum(u_new, -u_max), u_max)
        q_new = q + u_new
        if self.acc_limits is not None:
            # A braking step that ends on the target lands exactly on it, so rounding cannot put the
            # joint a hair past the target, where the braking bound would no longer hold it.
            lands = (e + u_new).abs() <= 1e-6 * du  # within a millionth of one step's speed change
            q_new = torch.where(lands, target, q_new)
        self.q = q_new
        self.qd = (q_new - q) / dt
        return self.q.clone()

    def step_numpy(self, q_target: np.ndarray) -> np.ndarray:
        """:meth:`step` for one arm in numpy: ``q_target (n,) -> q_cmd (n,)``, the same state and result.

        The 500 Hz loop calls the filter once per tick on a 7-vector, where torch's per-call overhead
        is most of the cost; without acceleration limits this path does the same arithmetic in numpy
        (a test checks both agree), with them it goes through :meth:`step`.
        """
        q_target = np.asarray(q_target, dtype=np.float64)
        if q_target.shape != (self.n,):
            raise ShapeError(f"q_target must have shape ({self.n},), got {q_target.shape}")
        if self.acc_limits is not None or self.q is None or self.q.shape[0] != 1:
            return self.step(torch.from_numpy(q_target.copy())[None])[0].numpy()
        dt = self.dt
        q = self.q[0].numpy()
        u = self.qd[0].numpy() * dt
        d = np.exp(-self.omega.numpy() * dt)
        u_new = d * d * u - (1.0 - d) ** 2 * (q - q_target)
        u_max = self.vel_limits.numpy() * dt
        u_new = np.minimum(np.maximum(u_new, -u_max), u_max)
        q_new = q + u_new
        self.q = torch.from_numpy(q_new[None].copy())
        self.qd = torch.from_numpy(((q_new - q) / dt)[None])
        return q_new
