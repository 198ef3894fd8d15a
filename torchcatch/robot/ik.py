"""Batched damped-least-squares inverse kinematics of the palm frame, within joint limits.

The paper turns the DS output (hand position and orientation) into joint angles with damped least
squares IK under conservative joint limits (Sec. III-B). :class:`DLSIK` solves B targets at once
(:meth:`DLSIK.solve`) and also offers the single update the 500 Hz loop runs (:meth:`DLSIK.dls_step`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from torchcatch.exceptions import ConfigError, DataError, ShapeError
from torchcatch.geometry import matrix_to_axis_angle, rotation_angle_between
from torchcatch.robot.chain import RobotChain
from torchcatch.robot.limits import N_JOINTS, JointLimits

__all__ = ["IKConfig", "IKInfo", "DLSIK"]


@dataclass
class IKConfig:
    """Options of :class:`DLSIK`.

    Attributes:
        max_iters: iterations per attempt.
        pos_tol: converged when the palm position error is below this, m.
        rot_tol: ... and the palm orientation error is below this, rad.
        rot_weight: metres that one radian of orientation error counts as in the least-squares
            cost; 0.2 m/rad weighs a palm-sized lever arm, so neither error dominates the step.
        damping: initial damping lambda (in m), and the fixed one of :meth:`DLSIK.dls_step`.
        damping_min: smallest damping the adaptive schedule reaches.
        damping_max: largest damping the adaptive schedule reaches.
        max_step: largest change of any joint per iteration, rad (the step is scaled down to it).
        limit_damping: damping of an update's second pass, the one without the joints its first pass
            pushed past a limit (at least the first pass's; ``None``: the same). With a joint held at
            its limit the six others solve the 6-D task alone, close to a singularity: at the online
            IK's 0.01, joints 3 and 5 zig-zagged by up to 0.1 rad a tick against joint 6's limit.
        null_gain: gain of the null-space pull toward ``rest``; 0 switches it off.
        rest: rest configuration of the null-space pull, rad; ``None`` means the middle of the limits.
        restarts: extra attempts, each from a random configuration within the limits, for the
            targets that the attempt from ``q0`` did not solve.
        patience: an attempt gives up on a target after this many iterations in a row that lower
            its cost by less than 0.1% (stuck on a joint limit), so the restart comes sooner.
        seed: seed of the restart configurations.
    """

    max_iters: int = 100
    pos_tol: float = 1e-4
    rot_tol: float = 1e-3
    rot_weight: float = 0.2
    damping: float = 1e-2
    damping_min: float = 1e-4
    damping_max: float = 1.0
    max_step: float = 0.3
    limit_damping: float | None = None
    null_gain: float = 0.0
    rest: list[float] | None = None
    restarts: int = 8
    patience: int = 10
    seed: int = 0

    def __post_init__(self) -> None:
        for name, least in (("max_iters", 1), ("restarts", 0), ("patience", 1)):
            if getattr(self, name) < least:
                raise ConfigError(f"ik: '{name}' must be >= {least}, got {getattr(self, name)}")
        for name in ("pos_tol", "rot_tol", "rot_weight", "damping", "damping_min", "damping_max", "max_step"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"ik: '{name}' must be positive, got {getattr(self, name)}")
        if not self.damping_min <= self.damping <= self.damping_max:
            raise ConfigError(
                f"ik: need damping_min <= damping <= damping_max, got {self.damping_min}, {self.damping}, "
                f"{self.damping_max}"
            )
        if self.limit_damping is not None and not self.limit_damping > 0:
            raise ConfigError(f"ik: 'limit_damping' must be null or positive, got {self.limit_damping}")
        if self.null_gain < 0:
            raise ConfigError(f"ik: 'null_gain' must be >= 0, got {self.null_gain}")
        if self.rest is not None and len(self.rest) != N_JOINTS:
            raise ConfigError(f"ik: 'rest' needs {N_JOINTS} values, got {len(self.rest)}")


@dataclass
class IKInfo:
    """What :meth:`DLSIK.solve` reports per target.

    Attributes:
        converged: ``(B,)`` bool, both errors within tolerance.
        iterations: ``(B,)`` iterations used, summed over attempts.
        pos_err: ``(B,)`` final palm position error, m.
        rot_err: ``(B,)`` final palm orientation error (geodesic angle), rad.
        attempts: ``(B,)`` attempts used (1 = solved from ``q0`` or never restarted).
    """

    converged: torch.Tensor
    iterations: torch.Tensor
    pos_err: torch.Tensor
    rot_err: torch.Tensor
    attempts: torch.Tensor = field(default_factory=lambda: torch.zeros(0, dtype=torch.long))

    @property
    def success_rate(self) -> float:
        return float(self.converged.to(torch.float64).mean()) if self.converged.numel() else float("nan")


class DLSIK:
    """Damped least squares IK: ``dq = J_W^T (J_W J_W^T + lambda^2 I)^-1 e_W`` (paper Sec. III-B).

    ``e = [p* - p; w log(R* R^T)]`` is the palm pose error in the base frame with the orientation part
    weighted by ``w = rot_weight`` (``J_W`` scales the angular rows of the geometric Jacobian the same
    way). Each iteration

    * projects onto the joint limits: joints sitting on a limit whose step would push past it are
      removed from the Jacobian, the step is recomputed, and ``q`` is clamped into the limits;
    * adds an optional null-space pull ``(I - J^+ J) k (q_rest - q)``;
    * scales the step so no joint moves more than ``max_step``;
    * adapts lambda per target in the Levenberg-Marquardt way: a step that lowers ``|e_W|`` is
      kept and lambda halves, a step that does not is rejected and lambda quadruples.

    Targets not solved from ``q0`` are retried from ``restarts`` seeded random configurations within
    the limits; the best attempt is kept.

    Args:
        chain: kinematic chain of the palm frame.
        limits: joint position limits (checked against the chain's model range).
        config: solver options.
    """

    def __init__(
        self, chain: RobotChain, limits: JointLimits | None = None, config: IKConfig | None = None
    ) -> None:
        self.chain = chain
        self.limits = limits if limits is not None else JointLimits()
        self.config = config if config is not None else IKConfig()
        chain.check_limits(self.limits)

    def _bounds(self, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.limits.tensors(like.dtype, like.device)

    def _rest(self, like: torch.Tensor) -> torch.Tensor:
        lower, upper = self._bounds(like)
        if self.config.rest is None:
            return 0.5 * (lower + upper)
        return torch.tensor(self.config.rest, dtype=like.dtype, device=like.device)

    @staticmethod
    def _check_inputs(target_p: torch.Tensor, target_R: torch.Tensor, q: torch.Tensor) -> None:
        for name, x in (("target_p", target_p), ("target_R", target_R), ("q", q)):
            if not isinstance(x, torch.Tensor):
                raise ShapeError(f"{name} must be a torch tensor, got {type(x).__name__}")
        if q.ndim != 2 or q.shape[1] != N_JOINTS:
            raise ShapeError(f"q must have shape (B, {N_JOINTS}), got {tuple(q.shape)}")
        B = q.shape[0]
        if tuple(target_p.shape) != (B, 3):
            raise ShapeError(f"target_p must have shape (B, 3) = ({B}, 3), got {tuple(target_p.shape)}")
        if tuple(target_R.shape) != (B, 3, 3):
            raise ShapeError(f"target_R must have shape (B, 3, 3) = ({B}, 3, 3), got {tuple(target_R.shape)}")
        if not (
            torch.isfinite(target_p).all() and torch.isfinite(target_R).all() and torch.isfinite(q).all()
        ):
            raise DataError("IK inputs contain NaN or infinite values")

    def _error(
        self, p: torch.Tensor, R: torch.Tensor, target_p: torch.Tensor, target_R: torch.Tensor
    ) -> torch.Tensor:
        """Weighted pose error ``e_W (B, 6)`` in the base frame."""
        rot = matrix_to_axis_angle(target_R @ R.transpose(-1, -2))
        return torch.cat([target_p - p, self.config.rot_weight * rot], dim=-1)

    def _step(
        self,
        q: torch.Tensor,
        J: torch.Tensor,
        e: torch.Tensor,
        lam: torch.Tensor,
        lower: torch.Tensor,
        upper: torch.Tensor,
        rest: torch.Tensor,
    ) -> torch.Tensor:
        """One projected, clipped DLS update from ``q`` (B, 7) with damping ``lam`` (B,)."""
        cfg = self.config
        w = J.new_tensor([1.0, 1.0, 1.0, cfg.rot_weight, cfg.rot_weight, cfg.rot_weight])
        Jw = J * w[None, :, None]
        eye6 = torch.eye(6, dtype=J.dtype, device=J.device)
        free = torch.ones_like(q)
        for second in (False, True):  # second pass without the joints the first pass pushed past a limit
            if second and cfg.limit_damping is not None:
                lam = lam.clamp_min(cfg.limit_damping)
            Jf = Jw * free[:, None, :]
            A = Jf @ Jf.transpose(-1, -2) + (lam**2)[:, None, None] * eye6
            # Jf^+ = Jf^T A^-1; solve once for the error and the Jacobian (null-space projector).
            rhs = torch.cat([e[:, :, None], Jf], dim=-1)
            sol = torch.linalg.solve(A, rhs)
            dq = (Jf.transpose(-1, -2) @ sol[:, :, :1])[..., 0]
            if cfg.null_gain > 0:
                P = torch.eye(N_JOINTS, dtype=J.dtype, device=J.device) - Jf.transpose(-1, -2) @ sol[:, :, 1:]
                dq = dq + (P @ (cfg.null_gain * (rest - q) * free)[..., None])[..., 0]
            blocked = ((q <= lower) & (dq < 0)) | ((q >= upper) & (dq > 0))
            if not blocked.any():
                break
            free = free * (~blocked).to(q.dtype)
        scale = (cfg.max_step / dq.abs().amax(-1).clamp_min(1e-12)).clamp(max=1.0)
        return torch.minimum(torch.maximum(q + scale[:, None] * dq, lower), upper)

    def dls_step(
        self, q: torch.Tensor, target_p: torch.Tensor, target_R: torch.Tensor, iters: int = 1
    ) -> torch.Tensor:
        """A few DLS updates toward the targets with fixed damping, for the online loop.

        No step is rejected here: at 500 Hz the target moves little between ticks, so one or two
        updates per tick track it.

        Args:
            q: ``(B, 7)`` current joint angles, rad.
            target_p: ``(B, 3)`` palm target positions in the base frame, m.
            target_R: ``(B, 3, 3)`` palm target rotations in the base frame.
            iters: updates to run.

        Returns:
            ``(B, 7)`` new joint angles within the limits.
        """
        self._check_inputs(target_p, target_R, q)
        target_p, target_R = target_p.to(q.dtype), target_R.to(q.dtype)
        lower, upper = self._bounds(q)
        rest = self._rest(q)
        lam = q.new_full((q.shape[0],), self.config.damping)
        q = torch.minimum(torch.maximum(q, lower), upper)
        with torch.no_grad():
            for _ in range(iters):
                p, R, J = self.chain.fk_jacobian(q)
                q = self._step(q, J, self._error(p, R, target_p, target_R), lam, lower, upper, rest)
        return q

    @torch.no_grad()
    def _attempt(
        self, target_p: torch.Tensor, target_R: torch.Tensor, q: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """One LM-damped attempt from ``q``: ``(q, converged, iterations, pos_err, rot_err)``."""
        cfg = self.config
        lower, upper = self._bounds(q)
        rest = self._rest(q)
        B = q.shape[0]
        q = torch.minimum(torch.maximum(q, lower), upper)
        lam = q.new_full((B,), cfg.damping)
        iterations = torch.zeros(B, dtype=torch.long, device=q.device)
        p, R, J = self.chain.fk_jacobian(q)
        e = self._error(p, R, target_p, target_R)
        cost = (e * e).sum(-1)

        def errors(p: torch.Tensor, R: torch.Tensor, tp: torch.Tensor, tR: torch.Tensor):
            return (tp - p).norm(dim=-1), rotation_angle_between(R, tR)

        pos_err, rot_err = errors(p, R, target_p, target_R)
        done = (pos_err < cfg.pos_tol) & (rot_err < cfg.rot_tol)
        stalled = torch.zeros(B, dtype=torch.long, device=q.device)
        for _ in range(cfg.max_iters):
            active = ~done & (stalled < cfg.patience)
            if not active.any():
                break
            idx = active.nonzero()[:, 0]
            q_new = self._step(q[idx], J[idx], e[idx], lam[idx], lower, upper, rest)
            p_new, R_new, J_new = self.chain.fk_jacobian(q_new)
            e_new = self._error(p_new, R_new, target_p[idx], target_R[idx])
            cost_new = (e_new * e_new).sum(-1)
            better = cost_new < cost[idx]
            stalled[idx] = torch.where(cost_new < 0.999 * cost[idx], 0, stalled[idx] + 1)
            keep = idx[better]
            q[keep], p[keep], R[keep], J[keep] = q_new[better], p_new[better], R_new[better], J_new[better]
            e[keep], cost[keep] = e_new[better], cost_new[better]
            lam[idx] = torch.where(better, lam[idx] * 0.5, lam[idx] * 4.0).clamp(
                cfg.damping_min, cfg.damping_max
            )
            iterations[idx] += 1
            pe, re = errors(p[idx], R[idx], target_p[idx], target_R[idx])
            pos_err[idx], rot_err[idx] = pe, re
            done[idx] = (pe < cfg.pos_tol) & (re < cfg.rot_tol)
        return q, done, iterations, pos_err, rot_err

    def solve(
        self, target_p: torch.Tensor, target_R: torch.Tensor, q0: torch.Tensor
    ) -> tuple[torch.Tensor, IKInfo]:
        """Joint angles that put the palm at the target poses.

        Args:
            target_p: ``(B, 3)`` palm target positions in the base frame, m.
            target_R: ``(B, 3, 3)`` palm target rotations in the base frame.
            q0: ``(B, 7)`` start configurations, rad (e.g. the home configuration repeated).

        Returns:
            ``q (B, 7)`` within the joint limits, in the dtype of ``q0``, and an :class:`IKInfo`.
            Targets that did not converge keep the best configuration found.
        """
        self._check_inputs(target_p, target_R, q0)
        target_p, target_R = target_p.to(q0.dtype), target_R.to(q0.dtype)
        q, converged, iterations, pos_err, rot_err = self._attempt(target_p, target_R, q0.clone())
        attempts = torch.ones_like(iterations)
        lower, upper = self._bounds(q0)
        gen = torch.Generator(device=q0.device).manual_seed(self.config.seed)
        weight = self.config.rot_weight
        for _ in range(self.config.restarts):
            failed = (~converged).nonzero()[:, 0]
            if failed.numel() == 0:
                break
            u = torch.rand(failed.numel(), N_JOINTS, generator=gen, dtype=q0.dtype, device=q0.device)
            q_r, conv_r, it_r, pe_r, re_r = self._attempt(
                target_p[failed], target_R[failed], lower + (upper - lower) * u
            )
            iterations[failed] += it_r
            attempts[failed] += 1
            better = conv_r | (pe_r + weight * re_r < pos_err[failed] + weight * rot_err[failed])
            take = failed[better]
            q[take], converged[take] = q_r[better], conv_r[better]
            pos_err[take], rot_err[take] = pe_r[better], re_r[better]
        return q, IKInfo(converged, iterations, pos_err, rot_err, attempts)
