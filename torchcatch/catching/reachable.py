"""The reachable space of the arm and hand: palm poses from joint-space sampling, as a Gaussian mixture.

The paper (Sec. II-B2, Fig. 6-8) samples the joint space within conservative joint ranges (ten slices
per joint), runs forward kinematics of the hand, discards the poses with the palm below ``z = 0.1 m``
(the table) or facing the ground, and fits a GMM to the remaining 9-D pose vectors
``eta = [p; R[:, 0]; R[:, 1]]``. A pose is reachable when its likelihood is above a threshold.

:func:`reachable_samples` draws those samples (uniformly at random, or on the paper's grid) with the
torch chain in chunks, so memory stays bounded whatever the number of configurations.
:class:`ReachableSpace` holds the fitted mixture, its threshold and the filter it was trained under,
and reads and writes the ``"reach_gmm"`` model file.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from torch import Tensor, nn

from torchcatch.catching.spaces import sample_accepted_poses
from torchcatch.exceptions import ConfigError, DataError, ModelFileError, NotFittedError, ShapeError, unknown
from torchcatch.geometry import pose9_from_pR
from torchcatch.io import load_model, save_model
from torchcatch.mixtures import GaussianMixture
from torchcatch.robot.chain import RobotChain, sample_joint_grid, sample_joint_uniform
from torchcatch.robot.limits import JointLimits

__all__ = [
    "MODEL_KIND",
    "PALM_NORMALS",
    "ReachFilter",
    "ReachSamples",
    "reach_mask",
    "reachable_samples",
    "iter_reachable",
    "ReachableSpace",
]

MODEL_KIND = "reach_gmm"

# Signed palm-frame axis -> (column of R, sign). The torchcatch hand's outward palm normal is +x
# (torchcatch.sim.hand.PALM_NORMAL_AXIS = 0); the paper's Allegro hand had -x.
PALM_NORMALS: dict[str, tuple[int, float]] = {
    "+x": (0, 1.0),
    "-x": (0, -1.0),
    "+y": (1, 1.0),
    "-y": (1, -1.0),
    "+z": (2, 1.0),
    "-z": (2, -1.0),
}

_DTYPES = {"float32": torch.float32, "float64": torch.float64}


@dataclasses.dataclass
class ReachFilter:
    """Which palm poses count as usable (paper Sec. II-B2): above the table and not facing the ground.

    Attributes:
        z_min: palm positions below this height in the base frame are discarded, m (the paper: 0.1 m,
            the table surface being z = 0).
        palm_down_cone_deg: poses whose palm normal lies within this angle of straight down are
            discarded, deg, in [0, 180]. 90 discards every palm with a downward normal component
            (normal_z < 0); 0 keeps every orientation; 60 keeps palms tilted up to 30 deg below horizontal.
        palm_normal: the palm-frame axis that is the outward palm normal: ``"+x"`` for the torchcatch
            hand (see ``torchcatch.sim.hand``), ``"+z"`` for the bare arm's flange.
    """

    z_min: float = 0.1
    palm_down_cone_deg: float = 90.0
    palm_normal: Literal["+x", "-x", "+y", "-y", "+z", "-z"] = "+x"

    def __post_init__(self) -> None:
        if (
            isinstance(self.z_min, bool)
            or not isinstance(self.z_min, (int, float))
            or not math.isfinite(self.z_min)
        ):
            raise ConfigError(f"reach filter: 'z_min' must be a finite number (m), got {self.z_min!r}")
        cone = self.palm_down_cone_deg
        if isinstance(cone, bool) or not isinstance(cone, (int, float)) or not 0.0 <= cone <= 180.0:
            raise ConfigError(f"reach filter: 'palm_down_cone_deg' must be in [0, 180] deg, got {cone!r}")
        if self.palm_normal not in PALM_NORMALS:
            raise unknown("palm normal", self.palm_normal, PALM_NORMALS)

    @property
    def palm_normal_min_z(self) -> float:
        """A pose is kept when its palm normal's z component is at least this (``-cos(cone)``)."""
        if self.palm_down_cone_deg == 90.0:
            return 0.0  # exactly, rather than -cos(pi/2) = -6e-17
        return -math.cos(math.radians(self.palm_down_cone_deg))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class ReachSamples:
    """Kept samples of the joint space and their palm poses.

    Attributes:
        eta: ``(N, 9)`` palm poses ``[p; R[:, 0]; R[:, 1]]`` in the base frame.
        q: ``(N, 7)`` the joint configurations they come from, rad.
        n_drawn: configurations drawn (kept and discarded).
        n_passed: of those, how many passed the filter (random mode stops in the middle of a chunk,
            so this can exceed N).
    """

    eta: Tensor
    q: Tensor
    n_drawn: int
    n_passed: int

    @property
    def keep_fraction(self) -> float:
        """Fraction of the drawn configurations that pass the filter."""
        return self.n_passed / self.n_drawn if self.n_drawn else math.nan


def reach_mask(p: Tensor, R: Tensor, filt: ReachFilter | None = None) -> Tensor:
    """Which palm poses pass the filter: ``p_z >= z_min`` and the palm normal outside the downward cone.

    Args:
        p: ``(..., 3)`` palm positions in the base frame, m.
        R: ``(..., 3, 3)`` palm rotations in the base frame.
        filt: the filter; default :class:`ReachFilter()`.

    Returns:
        ``(...)`` bool, True for kept poses.
    """
    filt = filt if filt is not None else ReachFilter()
    if p.shape[-1:] != (3,) or R.shape[-2:] != (3, 3) or p.shape[:-1] != R.shape[:-2]:
        raise ShapeError(
            f"need p (..., 3) and R (..., 3, 3) with the same batch shape, got {tuple(p.shape)} and {tuple(R.shape)}"
        )
    axis, sign = PALM_NORMALS[filt.palm_normal]
    normal_z = sign * R[..., 2, axis]
    return (p[..., 2] >= filt.z_min) & (normal_z >= filt.palm_normal_min_z)


def _check_positive_int(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ConfigError(f"{name} must be a positive integer, got {value!r}")


def iter_reachable(
    chain: RobotChain,
    limits: JointLimits,
    n_configs: int,
    filt: ReachFilter | None = None,
    generator: torch.Generator | None = None,
    chunk_size: int = 10_000,
    dtype: torch.dtype = torch.float32,
) -> Iterator[tuple[Tensor, Tensor, int]]:
    """Draw ``n_configs`` uniform joint configurations in chunks and yield the kept ones per chunk.

    This is the evaluation's "fresh random configurations after the same filters": it never holds more
    than one chunk's FK at once.

    Args:
        chain: palm kinematic chain.
        limits: joint ranges to sample within.
        n_configs: configurations to draw (kept or not).
        filt: the filter (default :class:`ReachFilter()`).
        generator: seeded torch generator.
        chunk_size: configurations per FK call.
        dtype: FK dtype (float32 is about twice as fast and accurate to ~1e-6 m).

    Yields:
        ``(eta (m, 9), q (m, 7), drawn)`` per chunk: the kept poses, their configurations, and how many
        configurations the chunk drew.
    """
    _check_positive_int("n_configs", n_configs)
    _check_positive_int("chunk_size", chunk_size)
    for q in sample_joint_uniform(limits, int(n_configs), generator, chunk_size, dtype):
        p, R = chain.fk(q)
        keep = reach_mask(p, R, filt)
        yield pose9_from_pR(p[keep], R[keep]), q[keep], q.shape[0]


def reachable_samples(
    chain: RobotChain,
    limits: JointLimits,
    *,
    n_samples: int | None = 200_000,
    slices: int | None = None,
    filt: ReachFilter | None = None,
    generator: torch.Generator | None = None,
    chunk_size: int = 10_000,
    dtype: torch.dtype = torch.float32,
    max_draw_factor: int = 50,
) -> ReachSamples:
    """Palm poses of the arm over its joint ranges, without the discarded ones (paper Sec. II-B2).

    Two ways to cover the joint space:

    * ``slices=None``: uniform random configurations within ``limits`` until ``n_samples`` are kept;
    * ``slices=s``: the paper's regular grid, ``s`` values per joint (``s ** 7`` configurations; the
      paper's ten slices give 10^7, about five minutes of FK here). Every kept grid point is returned,
      or a uniform random subset of ``n_samples`` of them when ``n_samples`` is given.

    Args:
        chain: palm kinematic chain (:meth:`RobotChain.from_name`).
        limits: conservative joint ranges.
        n_samples: kept samples wanted (random mode), or the subset size (grid mode, ``None`` = all).
        slices: grid values per joint, >= 2; ``None`` samples at random.
        filt: z and palm-direction filter (default :class:`ReachFilter()`).
        generator: seeded torch generator (random draws and the grid subset).
        chunk_size: configurations per FK call; memory is a few chunks' transforms.
        dtype: dtype of the configurations and of FK.
        max_draw_factor: random mode gives up after drawing this many times ``n_samples`` configurations.

    Returns:
        :class:`ReachSamples` with ``eta (N, 9)``, ``q (N, 7)`` and the number of configurations drawn.

    Raises:
        ConfigError: bad counts; DataError: the filter keeps (almost) nothing.
    """
    _check_positive_int("chunk_size", chunk_size)
    _check_positive_int("max_draw_factor", max_draw_factor)
    if dtype not in _DTYPES.values():
        raise ConfigError(f"dtype must be torch.float32 or torch.float64, got {dtype}")
    if slices is None and n_samples is None:
        raise ConfigError("reachable_samples needs n_samples (random sampling) or slices (grid), got neither")
    if n_samples is not None:
        _check_positive_int("n_samples", n_samples)
    etas: list[Tensor] = []
    qs: list[Tensor] = []
    drawn = kept = 0
    if slices is None and n_samples is not None:
        cap = max_draw_factor * n_samples
        while kept < n_samples:
            if drawn >= cap:
                raise DataError(
                    f"the reach filter kept {kept} of {drawn} configurations, fewer than the {n_samples} "
                    f"asked for; loosen it (z_min, palm_down_cone_deg) or check the joint limits and palm_normal"
                )
            # Draw what the keep rate seen so far says is missing, plus 10%, in whole chunks.
            rate = kept / drawn if drawn and kept else 0.5
            want = min(cap - drawn, max(chunk_size, int(1.1 * (n_samples - kept) / rate)))
            for eta, q, m in iter_reachable(chain, limits, want, filt, generator, chunk_size, dtype):
                etas.append(eta)
                qs.append(q)
                drawn += m
                kept += eta.shape[0]
                if kept >= n_samples:
                    break
        eta_all, q_all = torch.cat(etas)[:n_samples], torch.cat(qs)[:n_samples]
    else:
        for q in sample_joint_grid(limits, slices, chunk_size, dtype):
            p, R = chain.fk(q)
            keep = reach_mask(p, R, filt)
            etas.append(pose9_from_pR(p[keep], R[keep]))
            qs.append(q[keep])
            drawn += q.shape[0]
        eta_all, q_all = torch.cat(etas), torch.cat(qs)
        kept = eta_all.shape[0]
        if kept == 0:
            raise DataError(f"the reach filter kept none of the {drawn} grid configurations")
        if n_samples is not None and n_samples < eta_all.shape[0]:
            idx = torch.randperm(eta_all.shape[0], generator=generator)[:n_samples]
            eta_all, q_all = eta_all[idx], q_all[idx]
    return ReachSamples(eta_all, q_all, drawn, kept)


class ReachableSpace(nn.Module):
    """The reachable space as a GMM over palm poses, with the likelihood threshold of Sec. II-B2:

        P(eta | M_reach) = sum_{l=1}^{L} pi_l N(eta | mu_l, Sigma_l)   (eq. 4 with the reach mixture),
        eta is reachable  <=>  log P(eta | M_reach) >= log rho.

    ``log rho`` is the mixture's ``log_threshold``, set on the training samples at a quantile
    (:meth:`GaussianMixture.fit_threshold`). The filter the samples were drawn under travels with the
    model, so an evaluation can draw fresh samples under the same rules.

    Args:
        gmm: fitted 9-D mixture with a threshold.
        robot: robot name (e.g. ``"iiwa"``), checked when loading.
        hand: hand name (e.g. ``"torchcatch_hand"``), checked when loading.
        filt: the z and palm filter of the training samples.
        limits: the joint ranges the training samples were drawn within.
    """

    def __init__(
        self,
        gmm: GaussianMixture,
        robot: str,
        hand: str,
        filt: ReachFilter | None = None,
        limits: JointLimits | None = None,
    ) -> None:
        super().__init__()
        if not isinstance(gmm, GaussianMixture):
            raise TypeError(f"gmm must be a GaussianMixture, got {type(gmm).__name__}")
        if not gmm.is_fitted:
            raise NotFittedError("ReachableSpace needs a fitted GaussianMixture")
        if gmm.dim != 9:
            raise ShapeError(f"the reachable space is over 9-D poses; the mixture has dim {gmm.dim}")
        self.gmm = gmm
        self.robot = robot
        self.hand = hand
        self.filt = filt if filt is not None else ReachFilter()
        self.limits = limits if limits is not None else JointLimits()

    @property
    def log_threshold(self) -> float:
        return float(self.gmm.log_threshold)

    @property
    def threshold_quantile(self) -> float:
        return float(self.gmm.threshold_quantile)

    @property
    def n_components(self) -> int:
        return self.gmm.n_components

    def _check_threshold(self) -> None:
        if math.isnan(self.log_threshold):
            raise NotFittedError(
                "the reachable space has no threshold; call gmm.fit_threshold(eta, quantile)"
            )

    def log_prob(self, eta: Tensor | np.ndarray) -> Tensor:
        """log P(eta | M_reach): ``eta (..., 9)`` -> ``(...)``, differentiable in eta."""
        return self.gmm.log_prob(eta)

    def forward(self, eta: Tensor | np.ndarray) -> Tensor:
        return self.log_prob(eta)

    def accepts(self, eta: Tensor | np.ndarray, log_threshold: float | None = None) -> Tensor:
        """Whether each pose is in the reachable space: ``eta (..., 9)`` -> ``(...)`` bool.

        Args:
            eta: palm poses in the base frame.
            log_threshold: another threshold to test against (default: the model's own).
        """
        if log_threshold is None:
            self._check_threshold()
            return self.gmm.accepts(eta)
        with torch.no_grad():
            return self.gmm.log_prob(eta) >= log_threshold

    @torch.no_grad()
    def sample_accepted(
        self,
        n: int,
        generator: torch.Generator | None = None,
        log_threshold: float | None = None,
        batch: int = 4096,
        max_batches: int = 1000,
    ) -> Tensor:
        """``n`` valid poses drawn from the mixture that the model accepts, ``(n, 9)``.

        A draw from a 9-D Gaussian has non-orthonormal rotation columns; each is projected onto a valid
        pose (Gram-Schmidt, :func:`orthonormalize_pose9`) and kept if the projected pose is accepted, as
        a planner would query it.

        Raises:
            DataError: fewer than ``n`` accepted poses within ``max_batches`` draws.
        """
        _check_positive_int("n", n)
        thr = self.log_threshold if log_threshold is None else float(log_threshold)
        if math.isnan(thr):
            self._check_threshold()
        return sample_accepted_poses(self.gmm, n, thr, generator, batch, max_batches)

    # ------------------------------------------------------------------ files
    def save(
        self, path: str | Path, config: Mapping[str, Any] | None = None, meta: Mapping[str, Any] | None = None
    ) -> Path:
        """Write the model file (kind ``"reach_gmm"``): mixture tensors, the config that produced it,
        and meta with the robot, hand, filter, joint limits and the mixture's constructor arguments."""
        self._check_threshold()
        header_meta = {
            **dict(meta or {}),
            "robot": self.robot,
            "hand": self.hand,
            "filter": self.filt.to_dict(),
            "limits": {"lower": list(self.limits.lower), "upper": list(self.limits.upper)},
            "gmm": self.gmm.config_dict(),
            "log_threshold": self.log_threshold,
            "threshold_quantile": self.threshold_quantile,
        }
        return save_model(path, self.gmm.state_dict(), kind=MODEL_KIND, config=config, meta=header_meta)

    @classmethod
    def load(
        cls,
        path: str | Path,
        robot: str | None = None,
        hand: str | None = None,
        device: torch.device | str | None = None,
    ) -> ReachableSpace:
        """Read a model file written by :meth:`save`.

        Args:
            path: the ``.safetensors`` file.
            robot, hand: when given, the file must have been made for them.

        Raises:
            ModelFileError: missing file, another kind or format version, another robot or hand.
        """
        expect = {k: v for k, v in (("robot", robot), ("hand", hand)) if v is not None}
        tensors, header = load_model(path, kind=MODEL_KIND, expect=expect)
        meta = header["meta"]
        try:
            gmm_cfg = dict(meta["gmm"])
            dtype_name = gmm_cfg.pop("dtype", "float64")
            if dtype_name not in _DTYPES:
                raise unknown("dtype", dtype_name, _DTYPES)
            gmm = GaussianMixture(**gmm_cfg, dtype=_DTYPES[dtype_name], device=device)
            gmm.load_state_dict(tensors)
            filt = ReachFilter(**meta["filter"])
            limits = JointLimits(lower=list(meta["limits"]["lower"]), upper=list(meta["limits"]["upper"]))
            return cls(gmm, meta["robot"], meta["hand"], filt, limits)
        except (KeyError, TypeError, RuntimeError) as err:
            raise ModelFileError(f"{path}: incomplete or inconsistent reach_gmm model file: {err}") from err

    def extra_repr(self) -> str:
        return (
            f"robot={self.robot!r}, hand={self.hand!r}, n_components={self.n_components}, "
            f"threshold_quantile={self.threshold_quantile:g}"
        )
