"""The reachable space of the arm and hand: palm poses from joint-space sampling, as a Gaussian mixture.

The paper (Sec. II-B2, Fig. 6-8) samples the joint space within conservative joint ranges (ten slices
per joint), runs forward kinematics of the hand, discards the poses with the palm below ``z = 0.1 m``
(the table) or facing the ground, and fits a GMM to the remaining 9-D pose vectors
``eta = [p; R[:, 0]; R[:, 1]]``. A pose is reachable when its likelihood is above a threshold.

:func:`reachable_samples` draws those samples (uniformly at random, or on the paper's grid) with the
torch chain in chunks, so memory stays bounded whatever the number of configurations.
:class:`WristShell` is the kinematic bound the mixture cannot express (the wrist centre's distance from
the shoulder), learned from FK of the same chain. :class:`ReachableSpace` holds the fitted mixture, its
threshold, the filter it was trained under and the shell, and reads and writes the ``"reach_gmm"``
model file.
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
from torchcatch.geometry import pose9_from_pR, pose9_to_pR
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
    "WristShell",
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


# Joints of a 7-DOF S-R-S arm (IIWA, LWR 4+): 1-3 meet in the shoulder, 4 is the elbow, 5-7 meet in the wrist.
_ELBOW_JOINT = 3
_WRIST_JOINTS = slice(4, 7)
# A fit residual above this (m) means the axes do not meet in a point: the arm is not S-R-S.
_SPHERICAL_TOL = 1e-6


def _lstsq(A: Tensor, b: Tensor) -> Tensor:
    """The least-squares solution of ``A x = b`` (float64), in NumPy: torch's LAPACK (MKL) returns last-bit
    differences that follow the arrays' memory alignment, and a fit should not change from run to run."""
    A_np, b_np = (x.detach().cpu().numpy() for x in (A, b))
    return torch.from_numpy(np.linalg.lstsq(A_np, b_np, rcond=None)[0]).to(A.device)


@dataclasses.dataclass(frozen=True)
class WristShell:
    """A kinematic bound of the reachable space that a Gaussian mixture cannot express: the wrist shell.

    The IIWA (like the paper's LWR 4+) is a spherical-shoulder, revolute-elbow, spherical-wrist arm:
    joints 1-3 meet in the shoulder centre ``s`` and joints 5-7 in the wrist centre, a point fixed in
    the palm frame at ``offset``. Whatever the other joints do, the wrist centre
    ``w(eta) = p + R offset`` lies at a distance from ``s`` that depends on the elbow angle alone, so
    every reachable pose has ``r_min <= |w(eta) - s| <= r_max``. This couples the palm position with
    its orientation: a palm 0.9 m away is reachable pointing outward but not pointing back at the
    shoulder. The mixture's smooth density leaks past this edge in position *and* orientation (most
    model-accepted poses the IK cannot reach break it), so the reachable space is the mixture's
    super-level set intersected with the shell.

    Everything is learned from forward kinematics of the chain (:meth:`fit`); nothing comes from a
    hand-entered link length.

    Attributes:
        offset: ``(3,)`` the wrist centre in the palm frame, m.
        center: ``(3,)`` the shoulder centre in the base frame, m.
        r_min: smallest wrist-centre distance from the shoulder (folded elbow), m, margin included.
        r_max: largest (straight elbow), m, margin included.
        margin: what was added on both sides of the training samples' range, m.
        residual: largest residual of the two fits, m (how far the joint axes are from meeting in
            a shoulder and a wrist point; ~1e-15 for the IIWA).
    """

    offset: tuple[float, float, float]
    center: tuple[float, float, float]
    r_min: float
    r_max: float
    margin: float = 0.0
    residual: float = 0.0

    def __post_init__(self) -> None:
        for name in ("offset", "center"):
            v = getattr(self, name)
            if len(v) != 3 or not all(math.isfinite(float(x)) for x in v):
                raise ConfigError(f"wrist shell: '{name}' must be 3 finite numbers (m), got {v!r}")
            object.__setattr__(self, name, tuple(float(x) for x in v))
        if not (math.isfinite(self.r_min) and math.isfinite(self.r_max) and 0.0 <= self.r_min < self.r_max):
            raise ConfigError(
                f"wrist shell: need finite 0 <= r_min < r_max (m), got r_min={self.r_min!r}, r_max={self.r_max!r}"
            )

    def wrist_center(self, eta: Tensor | np.ndarray) -> Tensor:
        """Wrist centre ``p + R offset`` of palm poses ``eta (..., 9)`` (columns orthonormalized), ``(..., 3)``."""
        eta = torch.as_tensor(eta)
        p, R = pose9_to_pR(eta)
        return p + R @ torch.tensor(self.offset, dtype=eta.dtype, device=eta.device)

    def distance(self, eta: Tensor | np.ndarray) -> Tensor:
        """Distance of the wrist centre from the shoulder centre, ``eta (..., 9)`` -> ``(...)`` m."""
        w = self.wrist_center(eta)
        return torch.linalg.vector_norm(w - torch.tensor(self.center, dtype=w.dtype, device=w.device), dim=-1)

    def contains(self, eta: Tensor | np.ndarray) -> Tensor:
        """Whether each pose's wrist centre lies in the shell, ``eta (..., 9)`` -> ``(...)`` bool."""
        with torch.no_grad():
            d = self.distance(eta)
        return (d >= self.r_min) & (d <= self.r_max)

    def project(self, eta: Tensor | np.ndarray) -> Tensor:
        """The nearest pose with the same orientation whose wrist centre lies in the shell, ``(..., 9)``.

        The palm moves along the shoulder-to-wrist ray until the wrist distance is within
        ``[r_min, r_max]`` (poses inside are returned unchanged, with orthonormalized columns): for a
        planner whose density ascent ended just outside the shell. Differentiable in ``eta``.
        """
        eta = torch.as_tensor(eta)
        p, R = pose9_to_pR(eta)
        center = torch.tensor(self.center, dtype=p.dtype, device=p.device)
        v = self.wrist_center(eta) - center
        r = torch.linalg.vector_norm(v, dim=-1, keepdim=True)
        shift = v * (r.clamp(self.r_min, self.r_max) / r.clamp_min(1e-12) - 1.0)
        return pose9_from_pR(p + shift, R)

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def fit(
        cls,
        chain: RobotChain,
        limits: JointLimits,
        eta: Tensor,
        generator: torch.Generator | None = None,
        margin: float = 0.0005,
        n_fit: int = 2000,
    ) -> WristShell:
        """Learn the shell from forward kinematics and set its radii on the training poses.

        1. wrist centre: pairs of configurations that differ only in joints 5-7 put the wrist centre
           at the same place, ``p_a + R_a c = p_b + R_b c``: least squares in ``c``;
        2. shoulder centre: configurations sharing the elbow angle keep ``|w - s|`` constant,
           ``2 w . s + k_g = |w|^2`` per elbow group ``g``: least squares in ``s`` and the ``k_g``;
        3. ``r_min``, ``r_max``: the range of ``|w(eta) - s|`` over the training poses, widened by
           ``margin`` on both sides (float32 FK and the samples' distance from the true extremes).

        Args:
            chain: the palm chain the poses come from.
            limits: its joint ranges.
            eta: ``(N, 9)`` training poses (FK samples within ``limits``).
            generator: seeds the fitting configurations.
            margin: widening of the radius range, m, >= 0.
            n_fit: configurations per least-squares fit.

        Raises:
            ConfigError: bad margin or n_fit; DataError: the axes do not meet in a shoulder and a
            wrist point (not a spherical-shoulder, spherical-wrist arm), or no poses.
        """
        if isinstance(margin, bool) or not isinstance(margin, (int, float)) or not 0.0 <= margin < math.inf:
            raise ConfigError(f"wrist shell: 'margin' must be a finite number >= 0 (m), got {margin!r}")
        _check_positive_int("wrist shell: 'n_fit'", n_fit)
        eta = torch.as_tensor(eta, dtype=torch.float64)
        if eta.ndim != 2 or eta.shape[1] != 9 or eta.shape[0] == 0:
            raise DataError(
                f"wrist shell: need training poses of shape (N, 9) with N >= 1, got {tuple(eta.shape)}"
            )

        def draw(m: int) -> Tensor:
            return next(sample_joint_uniform(limits, m, generator, chunk_size=m, dtype=torch.float64))

        qa, qb = draw(n_fit), draw(n_fit)
        qb[:, : _WRIST_JOINTS.start] = qa[:, : _WRIST_JOINTS.start]
        (pa, Ra), (pb, Rb) = chain.fk(qa), chain.fk(qb)
        A, b = (Ra - Rb).reshape(-1, 3), (pb - pa).reshape(-1)
        offset = _lstsq(A, b)
        res_w = float((A @ offset - b).abs().max())

        groups = 20
        per = max(2, -(-n_fit // groups))
        q = draw(groups * per)
        q[:, _ELBOW_JOINT] = q[::per, _ELBOW_JOINT].repeat_interleave(per)
        p, R = chain.fk(q)
        w = p + R @ offset
        onehot = torch.eye(groups, dtype=torch.float64).repeat_interleave(per, dim=0)
        A2, b2 = torch.cat([2.0 * w, onehot], dim=1), (w * w).sum(-1)
        center = _lstsq(A2, b2)[:3]
        # Within an elbow group the distance must not vary: its spread is the shoulder fit's residual.
        spread = torch.linalg.vector_norm(w - center, dim=-1).view(groups, per)
        res_s = float((spread.amax(1) - spread.amin(1)).max())
        residual = max(res_w, res_s)
        if not residual <= _SPHERICAL_TOL:
            raise DataError(
                f"wrist shell: the arm's joint axes do not meet in a shoulder and a wrist point (fit residual "
                f"{residual:.3g} m > {_SPHERICAL_TOL:g} m); the shell needs a spherical-shoulder, "
                f"spherical-wrist 7-joint arm"
            )
        shell = cls(tuple(offset.tolist()), tuple(center.tolist()), 0.0, 1.0)
        d = shell.distance(eta)
        return cls(
            shell.offset,
            shell.center,
            max(0.0, float(d.min()) - margin),
            float(d.max()) + margin,
            float(margin),
            residual,
        )


class ReachableSpace(nn.Module):
    """The reachable space as a GMM over palm poses, with the likelihood threshold of Sec. II-B2:

        P(eta | M_reach) = sum_{l=1}^{L} pi_l N(eta | mu_l, Sigma_l)   (eq. 4 with the reach mixture),
        eta is reachable  <=>  log P(eta | M_reach) >= log rho  and  eta is feasible.

    ``log rho`` is the mixture's ``log_threshold``, set on the training samples at a quantile
    (:meth:`GaussianMixture.fit_threshold`). "Feasible" (:meth:`feasible`) is what the density cannot
    say: the pose passes the filter the training samples were drawn under (above the table, palm not
    facing the ground) and, when the model has one, its wrist centre lies in the :class:`WristShell`.
    Without the shell, 42-44% of the poses drawn from the IIWA's K = 48 mixture above its 0.1%
    threshold are unreachable (IK with many restarts fails, and so does position-only IK for 40% of
    them): the density leaks past the edge of the workspace, in position and in orientation. The
    filter and the shell travel with the model, so an evaluation or a planner applies the same rules.

    A planner that climbs the mixture density (:class:`~torchcatch.catching.planner.CatchPlanner`)
    must also require :meth:`feasible` of its chosen pose: the density alone is not the reachable set.

    Args:
        gmm: fitted 9-D mixture with a threshold.
        robot: robot name (e.g. ``"iiwa"``), checked when loading.
        hand: hand name (e.g. ``"torchcatch_hand"``), checked when loading.
        filt: the z and palm filter of the training samples.
        limits: the joint ranges the training samples were drawn within.
        shell: the wrist shell learned from the same FK samples (:meth:`WristShell.fit`); ``None``
            leaves the density and the filter as the only tests.
    """

    def __init__(
        self,
        gmm: GaussianMixture,
        robot: str,
        hand: str,
        filt: ReachFilter | None = None,
        limits: JointLimits | None = None,
        shell: WristShell | None = None,
    ) -> None:
        super().__init__()
        if not isinstance(gmm, GaussianMixture):
            raise TypeError(f"gmm must be a GaussianMixture, got {type(gmm).__name__}")
        if not gmm.is_fitted:
            raise NotFittedError("ReachableSpace needs a fitted GaussianMixture")
        if gmm.dim != 9:
            raise ShapeError(f"the reachable space is over 9-D poses; the mixture has dim {gmm.dim}")
        if shell is not None and not isinstance(shell, WristShell):
            raise TypeError(f"shell must be a WristShell or None, got {type(shell).__name__}")
        self.gmm = gmm
        self.robot = robot
        self.hand = hand
        self.filt = filt if filt is not None else ReachFilter()
        self.limits = limits if limits is not None else JointLimits()
        self.shell = shell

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

    @torch.no_grad()
    def feasible(self, eta: Tensor | np.ndarray) -> Tensor:
        """The tests besides the density: filter and wrist shell, ``eta (..., 9)`` -> ``(...)`` bool.

        The rotation columns are orthonormalized first (:func:`pose9_to_pR`), as everywhere a 9-D
        vector is read as a pose.
        """
        eta = torch.as_tensor(eta)
        if eta.shape[-1:] != (9,):
            raise ShapeError(f"eta must be (..., 9) palm poses, got shape {tuple(eta.shape)}")
        p, R = pose9_to_pR(eta)
        ok = reach_mask(p, R, self.filt)
        if self.shell is not None:
            ok = ok & self.shell.contains(eta)
        return ok

    def accepts(
        self, eta: Tensor | np.ndarray, log_threshold: float | None = None, density_only: bool = False
    ) -> Tensor:
        """Whether each pose is in the reachable space: ``eta (..., 9)`` -> ``(...)`` bool.

        Args:
            eta: palm poses in the base frame.
            log_threshold: another threshold to test against (default: the model's own).
            density_only: test the density alone, without :meth:`feasible` (the paper's rule; for
                measuring what the filter and the shell add).
        """
        if log_threshold is None:
            self._check_threshold()
            dense = self.gmm.accepts(eta)
        else:
            with torch.no_grad():
                dense = self.gmm.log_prob(eta) >= log_threshold
        return dense if density_only else dense & self.feasible(eta)

    @torch.no_grad()
    def sample_accepted(
        self,
        n: int,
        generator: torch.Generator | None = None,
        log_threshold: float | None = None,
        batch: int = 4096,
        max_batches: int = 1000,
        density_only: bool = False,
    ) -> Tensor:
        """``n`` valid poses drawn from the mixture that the model accepts, ``(n, 9)``.

        A draw from a 9-D Gaussian has non-orthonormal rotation columns; each is projected onto a valid
        pose (Gram-Schmidt, :func:`orthonormalize_pose9`) and kept if the projected pose is accepted, as
        a planner would query it: above the threshold and (unless ``density_only``) :meth:`feasible`.

        Raises:
            DataError: fewer than ``n`` accepted poses within ``max_batches`` draws.
        """
        _check_positive_int("n", n)
        _check_positive_int("batch", batch)
        _check_positive_int("max_batches", max_batches)
        thr = self.log_threshold if log_threshold is None else float(log_threshold)
        if math.isnan(thr):
            self._check_threshold()
        if density_only:
            return sample_accepted_poses(self.gmm, n, thr, generator, batch, max_batches)
        out: list[Tensor] = []
        got = 0
        for _ in range(max_batches):
            # One batch of density-accepted projected draws, then the feasibility tests.
            eta = sample_accepted_poses(self.gmm, batch, thr, generator, batch, max_batches)
            eta = eta[self.feasible(eta)]
            out.append(eta)
            got += eta.shape[0]
            if got >= n:
                return torch.cat(out)[:n]
        raise DataError(
            f"only {got} of {max_batches * batch} density-accepted samples are feasible (filter and wrist "
            f"shell); wanted {n}"
        )

    # ------------------------------------------------------------------ files
    def save(
        self, path: str | Path, config: Mapping[str, Any] | None = None, meta: Mapping[str, Any] | None = None
    ) -> Path:
        """Write the model file (kind ``"reach_gmm"``): mixture tensors, the config that produced it,
        and meta with the robot, hand, filter, joint limits, wrist shell (``null`` when there is
        none) and the mixture's constructor arguments."""
        self._check_threshold()
        header_meta = {
            **dict(meta or {}),
            "robot": self.robot,
            "hand": self.hand,
            "filter": self.filt.to_dict(),
            "limits": {"lower": list(self.limits.lower), "upper": list(self.limits.upper)},
            "shell": None if self.shell is None else self.shell.to_dict(),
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
            # Files written before the wrist shell existed have no "shell" key: density and filter only.
            shell = None if meta.get("shell") is None else WristShell(**meta["shell"])
            return cls(gmm, meta["robot"], meta["hand"], filt, limits, shell)
        except (KeyError, TypeError, RuntimeError, ConfigError) as err:
            raise ModelFileError(f"{path}: incomplete or inconsistent reach_gmm model file: {err}") from err

    def extra_repr(self) -> str:
        return (
            f"robot={self.robot!r}, hand={self.hand!r}, n_components={self.n_components}, "
            f"threshold_quantile={self.threshold_quantile:g}, shell={self.shell is not None}"
        )
