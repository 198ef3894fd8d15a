"""CDS: coupled dynamical systems for hand-finger coordination (Shukla and Billard 2012).

Paper section II-C and Algorithm 1. Three models run in a loop: the *master* DS moves the hand,
the *inference* model maps the hand's distance to the target to a desired finger state, and the
*slave* DS moves the fingers towards it. The hand lives in the object's frame and the fingers are
measured from their closed (grasp) posture, so both attractors are 0.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from torchcatch.ds._em import fit_gmm, log_joint
from torchcatch.ds.gmr import ZeroBiasGMR
from torchcatch.ds.seds import SEDS, FitInfo, _as_tensor
from torchcatch.exceptions import DataError, ShapeError
from torchcatch.io import load_model, save_model

__all__ = [
    "save_coupling",
    "load_coupling",
    "load_cds",
    "COUPLING_KIND",
    "CDS",
    "CDSConfig",
    "CDSStep",
    "CDSRollout",
    "CouplingModel",
    "HandFingerDemos",
    "distance_to_target",
    "hand_finger_demonstrations",
]


def distance_to_target(xi_h: torch.Tensor) -> torch.Tensor:
    """Coupling function Psi of eq. (13): the hand's distance to the target, ``(..., d) -> (..., 1)``."""
    return torch.linalg.vector_norm(xi_h, dim=-1, keepdim=True)


@dataclasses.dataclass
class CDSConfig:
    """Parameters of Algorithm 1.

    Attributes:
        alpha: speed gain of the finger update ``xi_f += alpha * xi_f_dot * dt``.
        beta: gain on the finger error fed to the slave, ``xi_f_dot = f_f(beta (xi_f - xi_f_desired))``.
        dt: integration step, s.
        epsilon: convergence threshold on both velocities.
        max_steps: a rollout stops after this many steps.
    """

    alpha: float = 1.0
    beta: float = 1.0
    dt: float = 0.01
    epsilon: float = 1e-3
    max_steps: int = 5000

    def __post_init__(self) -> None:
        for name in ("alpha", "beta", "dt", "epsilon"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        if self.max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {self.max_steps!r}")


class CouplingModel(ZeroBiasGMR):
    """The CDS inference model ``P(Psi(xi_h), xi_f)`` read through GMR.

    ``E[xi_f | Psi] = sum_k h_k(Psi) A_k Psi`` with ``b_k = 0`` by construction, so
    ``lim_{Psi -> 0} E[xi_f | Psi] = 0`` (eq. 14) holds exactly; the parameters maximize the
    likelihood (the "variant of SEDS" of the paper, without stability constraints since input and
    output dimensions differ).

    Args:
        n_components: number of Gaussians K.
        max_iter: L-BFGS iterations of the likelihood fit.
        seed: seeds the EM initialization.
    """

    def __init__(self, n_components: int, max_iter: int = 200, seed: int = 0) -> None:
        super().__init__(n_components)
        self.max_iter, self.seed = int(max_iter), int(seed)

    def fit(self, psi: torch.Tensor, xi_f: torch.Tensor) -> float:
        """Fit on samples of the coupling variable and the finger state.

        Args:
            psi: (N, 1) values of Psi (>= 0).
            xi_f: (N, d_f) finger states relative to the closed posture.

        Returns:
            The final mean log-likelihood (normalized units).
        """
        psi, xi_f = _as_tensor(psi, "psi"), _as_tensor(xi_f, "xi_f")
        if psi.ndim != 2 or psi.shape[1] != 1 or xi_f.ndim != 2 or xi_f.shape[0] != psi.shape[0]:
            raise ShapeError(
                f"psi must be (N, 1) and xi_f (N, d_f), got {tuple(psi.shape)} and {tuple(xi_f.shape)}"
            )
        if not (torch.isfinite(psi).all() and torch.isfinite(xi_f).all()):
            raise DataError("psi and xi_f must be finite; found NaN or inf")
        if psi.shape[0] < 2 * self.n_components:
            raise DataError(f"need at least {2 * self.n_components} samples, got {psi.shape[0]}")
        self._allocate(1, xi_f.shape[1])
        self.in_scale = psi.pow(2).mean().sqrt().clamp_min(1e-12)
        self.out_scale = xi_f.pow(2).sum(-1).mean().sqrt().clamp_min(1e-12)
        z, w = psi / self.in_scale, xi_f / self.out_scale
        data = torch.cat([z, w], -1)
        priors, means, covs = fit_gmm(data, self.n_components, self.seed)
        joint = log_joint(data, priors, means, covs)
        self._init_from_responsibilities(z, w, priors, torch.softmax(joint, dim=-1))
        self.fitted = torch.ones((), dtype=torch.bool)
        opt = torch.optim.LBFGS(
            [self.logits, self.mu_in, self.chol_raw], max_iter=self.max_iter, line_search_fn="strong_wolfe"
        )

        def closure() -> torch.Tensor:
            opt.zero_grad()
            loss = -self._mean_log_likelihood(z, w)
            loss.backward()
            return loss

        opt.step(closure)
        with torch.no_grad():
            return float(self._mean_log_likelihood(z, w))


@dataclasses.dataclass
class CDSStep:
    """One tick of Algorithm 1 (all tensors batched like the inputs).

    Attributes:
        xi_h: (..., d_h) hand state after the step.
        xi_f: (..., d_f) finger state after the step.
        xi_h_dot: (..., d_h) hand velocity used.
        xi_f_dot: (..., d_f) finger velocity from the slave (before the ``alpha`` gain).
        xi_f_desired: (..., d_f) finger state inferred from the new hand state.
        converged: both velocities below epsilon for every batch element.
    """

    xi_h: torch.Tensor
    xi_f: torch.Tensor
    xi_h_dot: torch.Tensor
    xi_f_dot: torch.Tensor
    xi_f_desired: torch.Tensor
    converged: bool


@dataclasses.dataclass
class CDSRollout:
    """A rollout of Algorithm 1: states (T + 1, ..., d) including the start, and whether it converged."""

    xi_h: torch.Tensor
    xi_f: torch.Tensor
    xi_f_desired: torch.Tensor
    converged: bool
    steps: int


class CDS(nn.Module):
    """Coupled dynamical systems, Algorithm 1 of the paper (Shukla and Billard 2012).

    Per tick: ``xi_h <- xi_h + f_h(xi_h) dt`` (master), ``xi_f~ = E[xi_f | Psi(xi_h)]`` (inference,
    eq. 13-14), ``xi_f_dot = f_f(beta (xi_f - xi_f~))`` (slave), ``xi_f <- xi_f + alpha xi_f_dot dt``;
    until both velocities are below epsilon. With stable master and slave and eq. (14) the loop ends
    with the hand at the target and the fingers closed.

    Args:
        master: hand DS ``(..., d_h) -> (..., d_h)`` with its attractor at 0 (a SEDS or any callable).
        inference: the coupling model (1 -> d_f).
        slave: finger DS ``(..., d_f) -> (..., d_f)`` (a SEDS).
        config: alpha, beta, dt, epsilon, max_steps.
        coupling: Psi, ``(..., d_h) -> (..., 1)``, with ``Psi -> 0`` at the target (eq. 13).
    """

    def __init__(
        self,
        master: Callable[[torch.Tensor], torch.Tensor],
        inference: CouplingModel,
        slave: Callable[[torch.Tensor], torch.Tensor],
        config: CDSConfig | None = None,
        coupling: Callable[[torch.Tensor], torch.Tensor] = distance_to_target,
    ) -> None:
        super().__init__()
        self.master, self.inference, self.slave = master, inference, slave
        self.config = config or CDSConfig()
        self.coupling = coupling

    def infer_fingers(self, xi_h: torch.Tensor) -> torch.Tensor:
        """Desired finger state ``E[xi_f | Psi(xi_h)]``, ``(..., d_h) -> (..., d_f)``."""
        return self.inference(self.coupling(xi_h))

    def step(self, xi_h: torch.Tensor, xi_f: torch.Tensor, xi_h_dot: torch.Tensor | None = None) -> CDSStep:
        """One tick of Algorithm 1.

        Args:
            xi_h: (..., d_h) hand state in the target frame.
            xi_f: (..., d_f) finger state relative to the closed posture.
            xi_h_dot: (..., d_h) hand velocity to use instead of the master's (for instance the
                timing controller's boosted command, or a perturbation); None: the master's.

        Returns:
            :class:`CDSStep` with the new states.
        """
        cfg = self.config
        if xi_h.shape[:-1] != xi_f.shape[:-1]:
            raise ShapeError(
                f"xi_h {tuple(xi_h.shape)} and xi_f {tuple(xi_f.shape)} must share batch dimensions"
            )
        h_dot = self.master(xi_h) if xi_h_dot is None else xi_h_dot
        if h_dot.shape != xi_h.shape:
            raise ShapeError(
                f"hand velocity {tuple(h_dot.shape)} must have the shape of xi_h {tuple(xi_h.shape)}"
            )
        h_next = xi_h + h_dot * cfg.dt
        desired = self.infer_fingers(h_next)
        f_dot = self.slave(cfg.beta * (xi_f - desired))
        f_next = xi_f + cfg.alpha * f_dot * cfg.dt
        converged = bool(
            (torch.linalg.vector_norm(f_dot, dim=-1) < cfg.epsilon).all()
            and (torch.linalg.vector_norm(h_dot, dim=-1) < cfg.epsilon).all()
        )
        return CDSStep(h_next, f_next, h_dot, f_dot, desired, converged)

    @torch.no_grad()
    def rollout(
        self,
        xi_h: torch.Tensor,
        xi_f: torch.Tensor,
        max_steps: int | None = None,
        hand_velocity: Callable[[int, torch.Tensor], torch.Tensor | None] | None = None,
    ) -> CDSRollout:
        """Run Algorithm 1 until convergence or ``max_steps``.

        Args:
            xi_h: (..., d_h) start of the hand.
            xi_f: (..., d_f) start of the fingers.
            max_steps: default ``config.max_steps``.
            hand_velocity: optional ``(step, xi_h) -> xi_h_dot or None`` overriding the master (None
                keeps the master's velocity for that step).

        Returns:
            :class:`CDSRollout` with the trajectories (start included).
        """
        steps = self.config.max_steps if max_steps is None else max_steps
        hs, fs, ds = [xi_h], [xi_f], [self.infer_fingers(xi_h)]
        converged, n = False, 0
        for n in range(1, steps + 1):  # noqa: B007 - n is the step count reported below
            override = hand_velocity(n - 1, xi_h) if hand_velocity is not None else None
            out = self.step(xi_h, xi_f, override)
            xi_h, xi_f = out.xi_h, out.xi_f
            hs.append(xi_h)
            fs.append(xi_f)
            ds.append(out.xi_f_desired)
            if out.converged:
                converged = True
                break
        return CDSRollout(torch.stack(hs), torch.stack(fs), torch.stack(ds), converged, n)

    @classmethod
    def fit(
        cls,
        demos: HandFingerDemos,
        n_master: int = 3,
        n_inference: int = 4,
        n_slave: int = 2,
        config: CDSConfig | None = None,
        master: Callable[[torch.Tensor], torch.Tensor] | None = None,
        seds_options: dict | None = None,
        inference_iters: int = 200,
        still_fraction: float = 0.05,
        seed: int = 0,
    ) -> tuple[CDS, dict[str, FitInfo | float]]:
        """Learn the three models from hand-finger demonstrations.

        Args:
            demos: demonstrations (for instance from :func:`hand_finger_demonstrations`).
            n_master: Gaussians of the hand SEDS (unused when ``master`` is given).
            n_inference: Gaussians of the coupling model.
            n_slave: Gaussians of the finger SEDS.
            config: Algorithm 1 parameters.
            master: an already learned hand DS (the paper reuses the reaching DS).
            seds_options: extra keyword arguments for both SEDS fits.
            inference_iters: L-BFGS iterations of the coupling model's likelihood fit.
            still_fraction: finger samples slower than this fraction of their demonstration's peak
                finger speed are left out of the slave's data (the inference model uses them all).
            seed: seeds the initializations.

        Returns:
            ``(cds, infos)`` with the fit infos of ``"master"`` (if fitted) and ``"slave"`` and the
            final log-likelihood of ``"inference"``.

        Raises:
            ConvergenceError: a SEDS fit ends without meeting its stability constraints.
        """
        opts = {"seed": seed, **(seds_options or {})}
        infos: dict[str, FitInfo | float] = {}
        if master is None:
            master = SEDS(n_master, **opts)
            infos["master"] = master.fit(
                demos.hand, demos.hand_dot, attractor=torch.zeros(demos.hand[0].shape[-1])
            )
            master.check_constraints()
        # Fingers that wait open while the hand is far say "zero velocity at the open posture"; a slave
        # fitted on those samples barely moves when the hand arrives before the fingers have closed.
        # Only the samples in which the fingers move describe the finger dynamics.
        fingers, fingers_dot = [], []
        for f, fd in zip(demos.fingers, demos.fingers_dot, strict=True):
            f, fd = torch.as_tensor(f), torch.as_tensor(fd)
            speed = torch.linalg.vector_norm(fd, dim=-1)
            keep = speed > still_fraction * speed.max()
            keep[-1] = True  # the end point at the attractor
            fingers.append(f[keep])
            fingers_dot.append(fd[keep])
        slave = SEDS(n_slave, **opts)
        infos["slave"] = slave.fit(fingers, fingers_dot, attractor=torch.zeros(fingers[0].shape[-1]))
        slave.check_constraints()
        inference = CouplingModel(n_inference, max_iter=inference_iters, seed=seed)
        psi = torch.cat([distance_to_target(torch.as_tensor(h)) for h in demos.hand])
        infos["inference"] = inference.fit(psi, torch.cat([torch.as_tensor(f) for f in demos.fingers]))
        return cls(master, inference, slave, config), infos


@dataclasses.dataclass
class HandFingerDemos:
    """Hand-finger demonstrations, one tensor per demonstration.

    Attributes:
        t: (T,) time stamps, s.
        hand: list of (T, d_h) hand positions in the target frame (ending at 0).
        hand_dot: list of (T, d_h) hand velocities.
        fingers: list of (T, d_f) finger states relative to the closed posture (ending at 0).
        fingers_dot: list of (T, d_f) finger velocities.
    """

    t: torch.Tensor
    hand: list[torch.Tensor]
    hand_dot: list[torch.Tensor]
    fingers: list[torch.Tensor]
    fingers_dot: list[torch.Tensor]


def hand_finger_demonstrations(
    n_demos: int = 6,
    n_samples: int = 150,
    duration: float = 1.0,
    d_hand: int = 3,
    d_fingers: int = 1,
    start_distance: tuple[float, float] = (0.3, 0.6),
    closing_distance: float = 0.1,
    curvature: float = 0.2,
    seed: int = 0,
) -> HandFingerDemos:
    """Synthetic reach-and-grasp demonstrations in which the fingers close as the hand nears the object.

    The hand follows a minimum-jerk profile ``s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5`` from a random
    start to the target with a sideways arc of ``curvature * |start|``. Finger ``j`` is open at
    ``o_j`` (between 0.8 and 1.2) and closes with the distance to the target,
    ``xi_f = o_j (1 - exp(-(Psi / closing_distance)^2))``, so it is 0 (closed) at the target.

    Args:
        n_demos: number of demonstrations.
        n_samples: samples per demonstration.
        duration: length of each demonstration, s.
        d_hand: hand dimension.
        d_fingers: finger dimension.
        start_distance: range of the start's distance to the target, m.
        closing_distance: the fingers are mostly closed within this distance, m.
        curvature: arc height relative to the start distance.
        seed: seeds the starts.

    Returns:
        :class:`HandFingerDemos` (float64).
    """
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, duration, n_samples)
    tau = t / duration
    s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    s_dot = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / duration
    opening = rng.uniform(0.8, 1.2, size=d_fingers)
    out = HandFingerDemos(torch.as_tensor(t), [], [], [], [])
    for _ in range(n_demos):
        direction = rng.normal(size=d_hand)
        direction /= np.linalg.norm(direction)
        start = direction * rng.uniform(*start_distance)
        side = rng.normal(size=d_hand)
        side -= side.dot(direction) * direction
        side = side / max(np.linalg.norm(side), 1e-12) if d_hand > 1 else np.zeros(d_hand)
        height = curvature * np.linalg.norm(start)
        hand = start[None] * (1 - s)[:, None] + height * np.sin(np.pi * s)[:, None] * side[None]
        hand_dot = (-start[None] + height * np.pi * np.cos(np.pi * s)[:, None] * side[None]) * s_dot[:, None]
        psi = np.linalg.norm(hand, axis=1)
        psi_dot = np.where(psi > 1e-12, (hand * hand_dot).sum(1) / np.maximum(psi, 1e-12), 0.0)
        g = np.exp(-((psi / closing_distance) ** 2))
        fingers = opening[None] * (1 - g)[:, None]
        fingers_dot = opening[None] * (g * 2 * psi * psi_dot / closing_distance**2)[:, None]
        for lst, arr in zip(
            (out.hand, out.hand_dot, out.fingers, out.fingers_dot),
            (hand, hand_dot, fingers, fingers_dot),
            strict=True,
        ):
            lst.append(torch.as_tensor(arr))
    return out


# ------------------------------------------------------------------------------------------ model files
COUPLING_KIND = "cds_coupling"


def save_coupling(
    path: str | Path, model: CouplingModel, cds: CDSConfig, meta: dict[str, Any] | None = None
) -> Path:
    """Write the CDS inference model and the Algorithm 1 parameters (kind ``"cds_coupling"``)."""
    tensors = {k: v for k, v in model.state_dict().items() if k != "fitted"}
    options = {"n_components": model.n_components, "max_iter": model.max_iter, "seed": model.seed}
    header = {"d_fingers": model.d_out, "cds": dataclasses.asdict(cds), **(meta or {})}
    return save_model(path, tensors, COUPLING_KIND, options, header)


def load_coupling(path: str | Path) -> tuple[CouplingModel, CDSConfig]:
    """Read a file written by :func:`save_coupling`."""
    tensors, header = load_model(path, COUPLING_KIND)
    model = CouplingModel(**header["config"])
    model._allocate(1, int(header["meta"]["d_fingers"]))
    model.load_state_dict({**tensors, "fitted": torch.ones((), dtype=torch.bool)})
    return model, CDSConfig(**header["meta"]["cds"])


def load_cds(model_dir: str | Path) -> CDS:
    """The CDS from ``position``, ``fingers_slave`` and ``fingers_inference`` model files in ``model_dir``."""
    model_dir = Path(model_dir)
    master = SEDS.load(model_dir / "position.safetensors")
    slave = SEDS.load(model_dir / "fingers_slave.safetensors")
    inference, cds_cfg = load_coupling(model_dir / "fingers_inference.safetensors")
    return CDS(master, inference, slave, cds_cfg)
