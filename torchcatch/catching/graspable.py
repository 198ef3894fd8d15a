"""The graspable space of an object: simulated grasp demonstrations and their Gaussian mixture (Sec. II-B1).

The paper records hand poses in the object frame while a person moves the robot hand around the object
and closes it; here the demonstrations are made in MuJoCo the same way:

1. :func:`sample_grasp_candidates` draws palm poses around the object's graspable part
   (``ObjectSpec.graspable_part``): a grasp centre along the part, the palm normal pointing at it from a
   random direction around the part (``around``), the hand turned about its normal (``roll``) and about
   the finger direction (``tilt``), a random standoff (``gap``) and position of the part along the fingers
   (``palm_offset``), and fingers on either side (``flip``). See :func:`grasp_poses` for the geometry.
   An object that maps onto itself (``ObjectSpec.grasp_symmetries``: the box's other end) has each
   candidate moved to one of the part's copies, drawn uniformly.
   Each parameter is drawn from a normal distribution truncated to its range (``GraspSampling``), as a
   person varies a comfortable grasp; measured on the hammer, a GMM fitted to 240 such grasps accepts
   98% of held-out ones at the 99% threshold, against 95-96% for grasps drawn uniformly over the ranges.
2. :func:`collect_grasps` closes the hand on the object at each candidate pose and shakes the arm
   (:class:`torchcatch.sim.hold.HoldRig`); candidates where the open hand would start inside the object
   are rejected without simulation. A grasp holds when the object stays in the hand, its grasp point
   (:func:`grasp_point`) slips less than ``max_slip`` in the palm frame and the object turns less than
   ``max_rotation_deg`` (:class:`TrialConfig`). The successful poses are the demonstrations. Every
   trial is saved to ``<cache_dir>/<object>.npz`` with a JSON manifest after each batch, so an
   interrupted collection resumes where it stopped and a rerun with the same settings reads the cache (the
   settings include the graspable part and a digest of the arm, hand and object MJCF the trials ran in).
3. :class:`GraspableSpace` is the fitted mixture of eq. 4 with its likelihood threshold; a pose is
   graspable when ``log P(eta | M_grasp) >= log rho_grasp``.

Poses are the palm frame in the object's measurement frame as ``eta = [p; R[:, 0]; R[:, 1]]`` (9-D), the
palm frame of :mod:`torchcatch.sim.hand` (``+x`` out of the palm, ``+z`` along the fingers).

Trials for demonstrations are shorter than the platform's ``hold_success`` trial (0.5 s of shaking
instead of 2 s, :class:`TrialConfig`): a grasp that has not slipped within 0.5 s at 1 rad/s rarely fails
later, and 300 accepted grasps per object then take minutes rather than a quarter of an hour.
"""

from __future__ import annotations

import dataclasses
import json
import math
import multiprocessing as mp
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from torch import Tensor, nn

from torchcatch.catching.spaces import sample_accepted_poses
from torchcatch.exceptions import ConfigError, DataError, ModelFileError, NotFittedError, ShapeError, unknown
from torchcatch.geometry import pose9_from_pR
from torchcatch.io import atomic_path, load_model, read_json, save_model, write_json
from torchcatch.mixtures import GaussianMixture
from torchcatch.provenance import grasp_digest
from torchcatch.sim.objects import OBJECTS, GraspablePart, ObjectSpec, get_object

__all__ = [
    "MODEL_KIND",
    "CACHE_VERSION",
    "GraspSampling",
    "TrialConfig",
    "GraspDemonstrations",
    "TrialOutcomes",
    "grasp_poses",
    "grasp_point",
    "sample_grasp_parameters",
    "sample_grasp_candidates",
    "run_hold_trials",
    "collect_grasps",
    "GraspableSpace",
    "grasp_metrics",
]

MODEL_KIND = "grasp_gmm"
# 2: the slip is measured at the grasp point (TrialConfig.slip_at) and the rotation is bounded.
CACHE_VERSION = 2

_DTYPES = {"float32": torch.float32, "float64": torch.float64}
# Trial seeds: candidate i of a collection seeded s shakes the arm with seed s * _SEED_STRIDE + i.
_SEED_STRIDE = 10_000_019


# ---------------------------------------------------------------------- candidate poses
@dataclasses.dataclass
class GraspSampling:
    """Ranges of the candidate hand poses around a graspable part (uniform in each).

    Attributes:
        along: where along the part's segment, as fractions (0 = ``start``, 1 = ``end``), within [0, 1].
        around_deg: direction the palm faces the part from, about the part's axis, deg (cylinders: the
            full circle; slabs and edges: small deviations from the face normal or bisector).
        roll_deg: rotation of the hand about its palm normal, deg (the part no longer square across the palm).
        tilt_deg: rotation about the finger direction, deg (one end of the part closer to the palm).
        gap: distance from the palm surface to the part's surface, m.
        palm_offset: position of the grasp centre along the fingers from the palm centre, m.
        flip_probability: probability of the hand turned 180 deg about its normal (fingers on the other side).
        distribution: ``"uniform"`` over each range, or ``"normal"``: a normal distribution centred in
            the range with the range's ends at +-2 standard deviations, truncated there (like a person
            who varies a comfortable grasp, more often a little than a lot).
    """

    along: tuple[float, float] = (0.0, 1.0)
    around_deg: tuple[float, float] = (-180.0, 180.0)
    roll_deg: tuple[float, float] = (-30.0, 30.0)
    tilt_deg: tuple[float, float] = (-8.0, 8.0)
    gap: tuple[float, float] = (0.001, 0.012)
    palm_offset: tuple[float, float] = (0.005, 0.035)
    flip_probability: float = 0.5
    distribution: Literal["uniform", "normal"] = "normal"

    def __post_init__(self) -> None:
        if self.distribution not in ("uniform", "normal"):
            raise ConfigError(
                f"grasp sampling: unknown distribution {self.distribution!r}; valid choices: 'uniform', 'normal'"
            )
        for name in ("along", "around_deg", "roll_deg", "tilt_deg", "gap", "palm_offset"):
            lo, hi = (float(v) for v in getattr(self, name))
            if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                raise ConfigError(
                    f"grasp sampling: '{name}' must be a finite range [low, high], got {[lo, hi]}"
                )
            setattr(self, name, (lo, hi))
        if not (0.0 <= self.along[0] and self.along[1] <= 1.0):
            raise ConfigError(f"grasp sampling: 'along' must lie within [0, 1], got {list(self.along)}")
        if self.gap[0] < 0.0:
            raise ConfigError(f"grasp sampling: 'gap' must be >= 0 m, got {list(self.gap)}")
        if not 0.0 <= self.flip_probability <= 1.0:
            raise ConfigError(
                f"grasp sampling: 'flip_probability' must be in [0, 1], got {self.flip_probability}"
            )

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}


_PARAMS = ("along", "around", "roll", "tilt", "gap", "palm_offset", "flip")


def _part_frame(part: GraspablePart) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(start, axis, reference outward direction n0, surface offset) of a part, as in power_grasp_pose."""
    start, end = np.asarray(part.start, dtype=np.float64), np.asarray(part.end, dtype=np.float64)
    length = float(np.linalg.norm(end - start))
    if not length > 1e-9:
        raise ConfigError(f"graspable part segment has zero length: start {part.start}, end {part.end}")
    axis = (end - start) / length
    if part.kind == "cylinder":
        ref = np.eye(3)[int(np.argmin(np.abs(axis)))]
        n0 = ref - (ref @ axis) * axis
        surface = float(part.radius)
    elif part.kind in ("edge", "slab"):
        normals = np.asarray(part.normals, dtype=np.float64)
        if normals.shape != (2, 3):
            raise ConfigError(f"an {part.kind} part needs two face normals, got {normals.tolist()}")
        n0 = normals[0] + normals[1] if part.kind == "edge" else normals[0]
        surface = 0.0
    else:
        raise ConfigError(
            f"graspable part kind {part.kind!r} is not supported; valid kinds: 'cylinder', 'edge', 'slab'"
        )
    return start, end - start, n0 / np.linalg.norm(n0), surface


def _rotations(axis: int, angle: Tensor) -> Tensor:
    c, s = torch.cos(angle), torch.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = torch.zeros(angle.shape + (3, 3), dtype=angle.dtype)
    R[..., axis, axis] = 1.0
    R[..., i, i], R[..., i, j], R[..., j, i], R[..., j, j] = c, -s, s, c
    return R


def grasp_poses(part: GraspablePart, params: Mapping[str, Tensor]) -> Tensor:
    """Palm poses in the object frame from grasp parameters; the batched form of ``power_grasp_pose``.

    With ``c`` the grasp centre ``start + along (end - start)``, ``out`` the outward direction turned by
    ``around`` about the part's axis ``a``, the nominal hand is ``x = -out`` (palm normal at the part),
    ``y = +-a`` (``-a`` when flipped), ``z = x cross y``; then ``R = R_nominal Rx(roll) Rz(tilt)`` and
    ``p = c - R (surface + gap, 0, palm_offset)``: the grasp centre sits at those palm coordinates.

    Args:
        part: the object's graspable part.
        params: tensors of one shape ``(N,)``: ``along`` (fraction), ``around``, ``roll``, ``tilt`` (rad),
            ``gap``, ``palm_offset`` (m), ``flip`` (bool or 0/1).

    Returns:
        ``eta (N, 9)`` in the dtype of ``params["along"]``.
    """
    missing = [k for k in _PARAMS if k not in params]
    if missing:
        raise ConfigError(f"grasp parameters miss {missing}; expected {list(_PARAMS)}")
    along = torch.as_tensor(params["along"])
    dt = along.dtype if along.is_floating_point() else torch.float64
    v = {k: torch.as_tensor(params[k]).to(dt) for k in _PARAMS}
    start_np, seg_np, n0_np, surface = _part_frame(part)
    start, seg, n0 = (torch.as_tensor(x, dtype=dt) for x in (start_np, seg_np, n0_np))
    axis = seg / seg.norm()
    c = start + v["along"].unsqueeze(-1) * seg
    out = torch.cos(v["around"]).unsqueeze(-1) * n0 + torch.sin(v["around"]).unsqueeze(
        -1
    ) * torch.linalg.cross(axis, n0)
    x = -out
    y = torch.where(v["flip"].unsqueeze(-1) > 0.5, -axis, axis).expand_as(x)
    R = torch.stack([x, y, torch.linalg.cross(x, y)], dim=-1)
    R = R @ _rotations(0, v["roll"]) @ _rotations(2, v["tilt"])
    local = torch.stack([surface + v["gap"], torch.zeros_like(v["gap"]), v["palm_offset"]], dim=-1)
    p = c - (R @ local.unsqueeze(-1)).squeeze(-1)
    return pose9_from_pR(p, R)


def grasp_point(
    part: GraspablePart, eta: Tensor | np.ndarray, symmetries: np.ndarray | None = None
) -> np.ndarray:
    """The point of a graspable part's segment nearest to the palm centre, in the object frame.

    For a power grasp this is (within millimetres) the grasp centre of :func:`grasp_poses`: the point of
    the handle the hand closes around, where a hold trial measures the slip (``TrialConfig.slip_at``).

    Args:
        part: the object's graspable part.
        eta: ``(9,)`` or ``(N, 9)`` palm poses in the object frame.
        symmetries: ``(S, 4, 4)`` the object's symmetries (:meth:`ObjectSpec.symmetry_transforms`): the
            nearest point over the part's copies under them. None: the part alone.

    Returns:
        ``(3,)`` or ``(N, 3)``, float64.
    """
    x = _as_etas(np.atleast_2d(eta.detach().cpu().numpy() if isinstance(eta, Tensor) else eta))
    start, seg, _, _ = _part_frame(part)
    T = np.eye(4)[None] if symmetries is None else np.asarray(symmetries, dtype=np.float64)
    best = np.full(x.shape[0], np.inf)
    points = np.zeros((x.shape[0], 3))
    for Tk in T:
        s0, sk = Tk[:3, :3] @ start + Tk[:3, 3], Tk[:3, :3] @ seg
        t = np.clip((x[:, :3] - s0) @ sk / float(sk @ sk), 0.0, 1.0)
        pk = s0 + t[:, None] * sk
        d = np.linalg.norm(x[:, :3] - pk, axis=1)
        nearer = d < best
        best[nearer], points[nearer] = d[nearer], pk[nearer]
    return points[0] if np.ndim(eta) == 1 else points


def _spec(obj: str | ObjectSpec) -> ObjectSpec:
    if isinstance(obj, ObjectSpec):
        return obj
    if not isinstance(obj, str):
        raise ConfigError(f"object must be a name or an ObjectSpec, got {type(obj).__name__}")
    return get_object(obj)


def sample_grasp_parameters(
    n: int,
    sampling: GraspSampling | None = None,
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float64,
) -> dict[str, Tensor]:
    """Draws of the grasp parameters of :func:`grasp_poses` within ``sampling``'s ranges (see :class:`GraspSampling`).

    Returns:
        ``{name: (n,)}`` for ``along, around, roll, tilt, gap, palm_offset`` (angles in rad) and ``flip`` (bool).
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ConfigError(f"n must be a positive integer, got {n!r}")
    s = sampling if sampling is not None else GraspSampling()
    u = torch.rand(int(n), 7, generator=generator, dtype=dtype)
    if s.distribution == "normal":
        # Inverse-CDF draw of a standard normal truncated to [-2, 2], mapped onto [0, 1] (the flip column
        # stays uniform: it is a probability).
        lo = torch.special.ndtr(torch.tensor(-2.0, dtype=dtype))
        z = torch.special.ndtri(lo + (1.0 - 2.0 * lo) * u[:, :6])
        u = torch.cat([0.5 + z / 4.0, u[:, 6:]], dim=1)

    def span(col: int, rng: tuple[float, float], scale: float = 1.0) -> Tensor:
        return (rng[0] + (rng[1] - rng[0]) * u[:, col]) * scale

    deg = math.pi / 180.0
    return {
        "along": span(0, s.along),
        "around": span(1, s.around_deg, deg),
        "roll": span(2, s.roll_deg, deg),
        "tilt": span(3, s.tilt_deg, deg),
        "gap": span(4, s.gap),
        "palm_offset": span(5, s.palm_offset),
        "flip": u[:, 6] < s.flip_probability,
    }


def sample_grasp_candidates(
    obj: str | ObjectSpec,
    n: int,
    generator: torch.Generator | None = None,
    sampling: GraspSampling | None = None,
    dtype: torch.dtype = torch.float64,
) -> Tensor:
    """Candidate hand poses around an object's graspable part (to be tried in simulation).

    Args:
        obj: object name or spec.
        n: number of candidates.
        generator: seeded torch generator (``None``: torch's global one).
        sampling: parameter ranges (default :class:`GraspSampling()`).
        dtype: float64 or float32.

    Returns:
        ``eta (n, 9)``: palm poses ``[p; R[:, 0]; R[:, 1]]`` in the object's measurement frame, with
        orthonormal rotation columns.

    Raises:
        UnknownNameError: unknown object name.
        ConfigError: ``n < 1`` or bad ranges.
    """
    spec = _spec(obj)
    eta = grasp_poses(spec.graspable_part, sample_grasp_parameters(n, sampling, generator, dtype))
    if not spec.grasp_symmetries:
        return eta
    # Each candidate on one of the part's copies, drawn uniformly (the identity included).
    T = torch.as_tensor(spec.symmetry_transforms(), dtype=eta.dtype)
    k = torch.randint(len(T), (n,), generator=generator)
    rows = eta.unflatten(-1, (3, 3)) @ T[k, :3, :3].mT  # rows p, e1, e2 turned (eq. 5's move)
    rows[:, 0] += T[k, :3, 3]
    return rows.flatten(-2)


# ---------------------------------------------------------------------- hold trials
@dataclasses.dataclass
class TrialConfig:
    """The hold trial that decides whether a candidate is a successful grasp (:meth:`HoldRig.trial`).

    Attributes:
        duration: arm motion after the fingers closed, s (0.5 s for demonstrations; the platform's
            ``hold_success`` uses 2 s).
        arm_speed: peak joint speed of the shaking motion, rad/s.
        close_time: time the fingers get to close with the object's gravity compensated, s.
        max_slip: largest slip in the palm frame that still counts as held, m.
        max_start_penetration: a candidate whose open hand overlaps the object (or the arm) by more
            than this is rejected without simulation, m.
        slip_at: where the slip is measured: ``"grasp_point"``, the point of the graspable part nearest
            to the palm (:func:`grasp_point`), or ``"origin"``, the object frame's origin (as the
            platform's ``hold_success``). Far from the hand the origin turns with the object: a bottle
            whose origin is 25 cm below the neck "slips" 5 cm when it pivots 11 deg about a grasp that
            does not move, a hammer only after 35 deg.
        max_rotation_deg: a held object also turns less than this in the palm frame, deg (the same
            bound for every object, wherever its frame's origin is); ``None``: no bound.
    """

    duration: float = 0.5
    arm_speed: float = 1.0
    close_time: float = 0.2
    max_slip: float = 0.03
    max_start_penetration: float = 0.001
    slip_at: Literal["grasp_point", "origin"] = "grasp_point"
    max_rotation_deg: float | None = 45.0

    def __post_init__(self) -> None:
        for name in ("duration", "arm_speed", "close_time", "max_slip"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"trial: '{name}' must be positive, got {value}")
        if self.slip_at not in ("grasp_point", "origin"):
            raise ConfigError(
                f"trial: unknown 'slip_at' {self.slip_at!r}; valid choices: 'grasp_point', 'origin'"
            )
        if self.max_rotation_deg is not None and not (
            math.isfinite(self.max_rotation_deg) and 0 < self.max_rotation_deg <= 180
        ):
            raise ConfigError(
                f"trial: 'max_rotation_deg' must be in (0, 180] deg or null, got {self.max_rotation_deg}"
            )
        if not (math.isfinite(self.max_start_penetration) and self.max_start_penetration >= 0):
            raise ConfigError(
                f"trial: 'max_start_penetration' must be >= 0 m, got {self.max_start_penetration}"
            )


@dataclasses.dataclass(frozen=True)
class TrialOutcomes:
    """Outcomes of hold trials, one row per pose.

    Attributes:
        held: ``(N,)`` bool, the grasp held.
        simulated: ``(N,)`` bool, False where the start pose overlapped the robot (not held).
        slip: ``(N,)`` slip in the palm frame, m (``inf`` where not simulated).
        start_penetration: ``(N,)`` start overlap of the object with the robot, m.
        finger_state: ``(N,)`` finger state at the end.
        rotation: ``(N,)`` rotation of the object in the palm frame, deg (``inf`` where not simulated).
    """

    held: np.ndarray
    simulated: np.ndarray
    slip: np.ndarray
    start_penetration: np.ndarray
    finger_state: np.ndarray
    rotation: np.ndarray

    @staticmethod
    def empty() -> TrialOutcomes:
        return TrialOutcomes(*(np.zeros(0, dtype=t) for t in (bool, bool, float, float, float, float)))

    @staticmethod
    def concat(parts: Sequence[TrialOutcomes]) -> TrialOutcomes:
        if not parts:
            return TrialOutcomes.empty()
        return TrialOutcomes(
            *(np.concatenate([getattr(p, f.name) for p in parts]) for f in dataclasses.fields(TrialOutcomes))
        )

    def __len__(self) -> int:
        return int(self.held.shape[0])


# One rig per worker process (compiling the scene costs as much as a short trial).
_RIGS: dict[str, Any] = {}


def _rig(object_name: str) -> Any:
    if object_name not in _RIGS:
        from torchcatch.sim.hold import HoldRig

        _RIGS[object_name] = HoldRig.for_object(object_name)
    return _RIGS[object_name]


def _one_trial(
    job: tuple[str, np.ndarray, int, dict[str, Any]],
) -> tuple[bool, bool, float, float, float, float]:
    object_name, eta, seed, trial = job
    kw = dict(trial)
    slip_at, max_rotation_deg = kw.pop("slip_at"), kw.pop("max_rotation_deg")
    if slip_at == "grasp_point":
        spec = get_object(object_name)
        kw["slip_point"] = grasp_point(spec.graspable_part, eta, spec.symmetry_transforms())
    if max_rotation_deg is not None:
        kw["max_rotation"] = math.radians(max_rotation_deg)
    r = _rig(object_name).trial(eta, int(seed), **kw)
    return r.held, r.simulated, r.slip, r.start_penetration, r.finger_state, math.degrees(r.rotation)


def _init_worker() -> None:
    torch.set_num_threads(1)


class _Runner:
    """Runs hold trials inline (``workers=1``) or in a pool of spawned processes that each keep a rig."""

    def __init__(self, workers: int) -> None:
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ConfigError(f"workers must be a positive integer, got {workers!r}")
        self.workers = workers
        self._pool = mp.get_context("spawn").Pool(workers, initializer=_init_worker) if workers > 1 else None

    def __enter__(self) -> _Runner:
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._pool is not None:
            self._pool.terminate()
            self._pool.join()

    def run(self, object_name: str, etas: np.ndarray, seeds: np.ndarray, trial: TrialConfig) -> TrialOutcomes:
        kw = dataclasses.asdict(trial)
        jobs = [(object_name, e, int(s), kw) for e, s in zip(etas, seeds, strict=True)]
        if self._pool is None:
            rows = [_one_trial(j) for j in jobs]
        else:
            rows = self._pool.map(_one_trial, jobs, chunksize=max(1, len(jobs) // (4 * self.workers)))
        if not rows:
            return TrialOutcomes.empty()
        cols = list(zip(*rows, strict=True))
        return TrialOutcomes(
            held=np.array(cols[0], dtype=bool),
            simulated=np.array(cols[1], dtype=bool),
            slip=np.array(cols[2], dtype=float),
            start_penetration=np.array(cols[3], dtype=float),
            finger_state=np.array(cols[4], dtype=float),
            rotation=np.array(cols[5], dtype=float),
        )


def _as_etas(eta: Tensor | np.ndarray, name: str = "eta") -> np.ndarray:
    x = eta.detach().cpu().numpy() if isinstance(eta, Tensor) else np.asarray(eta)
    x = x.astype(np.float64)
    if x.ndim != 2 or x.shape[1] != 9:
        raise ShapeError(f"{name} must be (N, 9) pose vectors [p; R[:, 0]; R[:, 1]], got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise DataError(f"{name} has NaN or infinite values")
    return x


def run_hold_trials(
    object_name: str,
    eta: Tensor | np.ndarray,
    seeds: Sequence[int] | np.ndarray,
    trial: TrialConfig | None = None,
    workers: int = 1,
) -> TrialOutcomes:
    """Hold trials of an object at many grasp poses (in ``workers`` processes).

    Args:
        object_name: a shipped object.
        eta: ``(N, 9)`` palm poses in the object frame.
        seeds: ``(N,)`` seeds of the arm motion, one per trial.
        trial: the trial (default :class:`TrialConfig()`).
        workers: processes; 1 runs in this process.

    Returns:
        :class:`TrialOutcomes` in the order of ``eta``.
    """
    get_object(object_name)
    etas = _as_etas(eta)
    seeds_np = np.asarray(seeds, dtype=np.int64)
    if seeds_np.shape != (etas.shape[0],):
        raise ShapeError(f"seeds must be ({etas.shape[0]},), one per pose, got shape {seeds_np.shape}")
    with _Runner(workers) as runner:
        return runner.run(object_name, etas, seeds_np, trial or TrialConfig())


# ---------------------------------------------------------------------- demonstrations and their cache
@dataclasses.dataclass(frozen=True)
class GraspDemonstrations:
    """Every tried candidate of a collection and its outcome.

    Attributes:
        object_name: the object.
        eta: ``(N, 9)`` tried palm poses in the object frame.
        trial_seeds: ``(N,)`` seeds of their arm motion.
        outcomes: their :class:`TrialOutcomes`.
        from_cache: how many of the N came from the cache rather than being simulated now.
    """

    object_name: str
    eta: np.ndarray
    trial_seeds: np.ndarray
    outcomes: TrialOutcomes
    from_cache: int = 0

    @property
    def accepted(self) -> np.ndarray:
        """``(M, 9)`` the successful grasps: the demonstrations."""
        return self.eta[self.outcomes.held]

    @property
    def n_tried(self) -> int:
        return int(self.eta.shape[0])

    @property
    def n_accepted(self) -> int:
        return int(self.outcomes.held.sum())

    @property
    def n_start_collision(self) -> int:
        return int((~self.outcomes.simulated).sum())

    @property
    def acceptance_rate(self) -> float:
        """Accepted / tried (every candidate, start collisions included)."""
        return self.n_accepted / self.n_tried if self.n_tried else math.nan

    @property
    def simulated_acceptance_rate(self) -> float:
        """Accepted / simulated (candidates without a start collision)."""
        sim = int(self.outcomes.simulated.sum())
        return self.n_accepted / sim if sim else math.nan

    def summary(self) -> dict[str, Any]:
        return {
            "object": self.object_name,
            "n_tried": self.n_tried,
            "n_accepted": self.n_accepted,
            "n_start_collision": self.n_start_collision,
            "acceptance_rate": self.acceptance_rate,
            "simulated_acceptance_rate": self.simulated_acceptance_rate,
            "from_cache": self.from_cache,
        }


def _settings(
    object_name: str, seed: int, sampling: GraspSampling, trial: TrialConfig, batch_size: int
) -> dict:
    out = {
        "version": CACHE_VERSION,
        "object": object_name,
        "seed": int(seed),
        "batch_size": int(batch_size),
        "sampling": sampling.to_dict(),
        "trial": dataclasses.asdict(trial),
    }
    spec = get_object(object_name)
    record = _graspable_record(spec)
    out["part"] = record["part"]  # the candidates are drawn around it: grasps of another part are not these
    out["models"] = grasp_digest(object_name)  # the rig the trials ran in
    if spec.grasp_symmetries:  # the candidates depend on them (an object without any keeps its old caches)
        out["symmetries"] = record["symmetries"]
    return out


def _cache_paths(cache_dir: Path, object_name: str) -> tuple[Path, Path]:
    return cache_dir / f"{object_name}.npz", cache_dir / f"{object_name}.json"


def _read_cache(
    npz: Path, manifest: Path, settings: dict, overwrite: bool
) -> tuple[np.ndarray, np.ndarray, TrialOutcomes]:
    empty = (np.zeros((0, 9)), np.zeros(0, dtype=np.int64), TrialOutcomes.empty())
    if not manifest.is_file() or not npz.is_file():
        return empty
    stored = read_json(manifest)
    differ = sorted(k for k in settings if stored.get("settings", {}).get(k) != settings[k])
    if differ:
        if overwrite:
            return empty
        raise ConfigError(
            f"grasp cache {manifest} was collected with other settings (differing: {', '.join(differ)}); "
            "pass overwrite=True (train config: collect.overwrite) or another cache_dir"
        )
    with np.load(npz) as f:
        n = int(stored["n_tried"])
        out = TrialOutcomes(*(f[fl.name][:n] for fl in dataclasses.fields(TrialOutcomes)))
        return f["eta"][:n], f["trial_seeds"][:n], out


def _write_cache(
    npz: Path, manifest: Path, settings: dict, eta: np.ndarray, seeds: np.ndarray, out: TrialOutcomes
) -> None:
    npz.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(npz) as tmp, open(tmp, "wb") as fh:
        np.savez(
            fh, eta=eta, trial_seeds=seeds, **{f.name: getattr(out, f.name) for f in dataclasses.fields(out)}
        )
    # The manifest is written after the arrays: a crash between the two leaves a consistent prefix.
    write_json(
        manifest,
        {
            "settings": settings,
            "n_tried": int(eta.shape[0]),
            "n_accepted": int(out.held.sum()),
            "n_start_collision": int((~out.simulated).sum()),
            "arrays": npz.name,
        },
    )


def _batches(seed: int, start: int, batch_size: int) -> Iterator[int]:
    b = start
    while True:
        yield b
        b += 1


def collect_grasps(
    obj_name: str,
    n_accept: int = 300,
    seed: int = 0,
    cache_dir: str | Path | None = Path("data/grasps"),
    sampling: GraspSampling | None = None,
    trial: TrialConfig | None = None,
    workers: int = 1,
    batch_size: int = 32,
    max_trials: int = 20_000,
    overwrite: bool = False,
    progress: bool = True,
) -> GraspDemonstrations:
    """Simulated grasp demonstrations: try candidates until ``n_accept`` of them hold.

    Candidates come in batches of ``batch_size``; batch ``b`` is drawn from a generator seeded with
    ``seed`` and ``b``, and candidate ``i`` shakes the arm with seed ``seed * 10000019 + i``, so the
    outcome does not depend on how the work is split, on ``workers``, or on interruptions. After each
    batch every trial so far is written to ``<cache_dir>/<obj_name>.npz`` (atomic) and the manifest
    ``<obj_name>.json``; a later call with the same settings (object, seed, batch size, sampling and
    trial) resumes from there, and returns at once if enough grasps are cached.

    Args:
        obj_name: a shipped object.
        n_accept: successful grasps wanted.
        seed: seeds candidates and arm motions.
        cache_dir: cache folder; ``None`` keeps nothing on disk.
        sampling: candidate ranges (default :class:`GraspSampling()`).
        trial: the hold trial (default :class:`TrialConfig()`, 0.5 s of shaking).
        workers: processes running trials (each keeps its own compiled scene).
        batch_size: candidates per batch (and per cache write).
        max_trials: give up after this many candidates.
        overwrite: a cache with other settings is discarded instead of raising.
        progress: show a tqdm bar of accepted grasps.

    Returns:
        :class:`GraspDemonstrations` with every trial up to (and including) the ``n_accept``-th success.

    Raises:
        UnknownNameError: unknown object name.
        ConfigError: bad counts, or a cache made with other settings (and ``overwrite`` False).
        DataError: fewer than ``n_accept`` successes within ``max_trials`` candidates.
    """
    spec = get_object(obj_name)
    for name, value in (("n_accept", n_accept), ("batch_size", batch_size), ("max_trials", max_trials)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ConfigError(f"collect_grasps: '{name}' must be a positive integer, got {value!r}")
    sampling = sampling if sampling is not None else GraspSampling()
    trial = trial if trial is not None else TrialConfig()
    settings = _settings(obj_name, seed, sampling, trial, batch_size)
    paths = _cache_paths(Path(cache_dir), obj_name) if cache_dir is not None else None
    eta, seeds, outcomes = (
        _read_cache(*paths, settings, overwrite)
        if paths is not None
        else (np.zeros((0, 9)), np.zeros(0, np.int64), TrialOutcomes.empty())
    )
    from_cache = int(eta.shape[0])
    etas, seed_parts, outs = [eta], [seeds], [outcomes]
    n_tried, n_ok = from_cache, int(outcomes.held.sum())

    from tqdm import tqdm

    bar = tqdm(
        total=n_accept,
        initial=min(n_ok, n_accept),
        desc=f"grasps {obj_name}",
        unit="grasp",
        disable=not progress,
    )
    try:
        if n_ok < n_accept:
            with _Runner(workers) as runner:
                for b in _batches(seed, n_tried // batch_size, batch_size):
                    if n_ok >= n_accept:
                        break
                    if n_tried >= max_trials:
                        raise DataError(
                            f"{obj_name}: only {n_ok} of {n_tried} candidates held, fewer than the {n_accept} "
                            f"wanted; widen max_trials or adjust the sampling ranges"
                        )
                    gen = torch.Generator().manual_seed(int(seed) * 1_000_003 + b)
                    cand = sample_grasp_candidates(spec, batch_size, gen, sampling).numpy()
                    idx = np.arange(b * batch_size, (b + 1) * batch_size)
                    # A resumed run may have a partial batch cached (an older batch size cannot, settings
                    # include it); skip the rows already tried.
                    skip = n_tried - b * batch_size
                    cand, idx = cand[skip:], idx[skip:]
                    tseeds = int(seed) * _SEED_STRIDE + idx
                    res = runner.run(obj_name, cand, tseeds, trial)
                    etas.append(cand)
                    seed_parts.append(tseeds)
                    outs.append(res)
                    n_tried += len(res)
                    n_ok += int(res.held.sum())
                    bar.update(min(n_ok, n_accept) - bar.n)
                    bar.set_postfix(tried=n_tried, rate=f"{n_ok / n_tried:.2f}")
                    if paths is not None:
                        _write_cache(
                            *paths,
                            settings,
                            np.concatenate(etas),
                            np.concatenate(seed_parts),
                            TrialOutcomes.concat(outs),
                        )
    finally:
        bar.close()
    eta_all, seeds_all, out_all = np.concatenate(etas), np.concatenate(seed_parts), TrialOutcomes.concat(outs)
    # Keep the prefix up to the n_accept-th success, so a cached and a fresh run return the same thing.
    hits = np.flatnonzero(out_all.held)
    if hits.shape[0] >= n_accept:
        n = int(hits[n_accept - 1]) + 1
        eta_all, seeds_all = eta_all[:n], seeds_all[:n]
        out_all = TrialOutcomes(*(getattr(out_all, f.name)[:n] for f in dataclasses.fields(out_all)))
    return GraspDemonstrations(
        obj_name, eta_all, seeds_all, out_all, from_cache=min(from_cache, eta_all.shape[0])
    )


# ---------------------------------------------------------------------- the model
class GraspableSpace(nn.Module):
    """The graspable space of one object as a GMM over palm poses in its measurement frame (Sec. II-B1):

        P(eta | M_grasp) = sum_{k=1}^{K} pi_k N(eta | mu_k, Sigma_k)   (eq. 4),
        eta is a feasible grasp  <=>  log P(eta | M_grasp) >= log rho_grasp,

    with ``rho_grasp`` set so that a fraction of the training demonstrations lies below it
    (:meth:`GaussianMixture.fit_threshold`; the paper: 0.01, the shipped models: 0.005, which keeps about
    99% of held-out demonstrations above it). ``weights``, ``means``, ``covariances`` and
    ``log_threshold`` are the mixture's, so the catch planner takes this object directly.

    Args:
        gmm: fitted 9-D mixture with a threshold.
        object_name: the object (checked when loading).
    """

    def __init__(self, gmm: GaussianMixture, object_name: str) -> None:
        super().__init__()
        if not isinstance(gmm, GaussianMixture):
            raise TypeError(f"gmm must be a GaussianMixture, got {type(gmm).__name__}")
        if not gmm.is_fitted:
            raise NotFittedError("GraspableSpace needs a fitted GaussianMixture")
        if gmm.dim != 9:
            raise ShapeError(f"the graspable space is over 9-D poses; the mixture has dim {gmm.dim}")
        get_object(object_name)
        self.gmm = gmm
        self.object_name = object_name

    @property
    def weights(self) -> Tensor:
        return self.gmm.weights

    @property
    def means(self) -> Tensor:
        return self.gmm.means

    @property
    def covariances(self) -> Tensor:
        return self.gmm.covariances

    @property
    def log_threshold(self) -> Tensor:
        return self.gmm.log_threshold

    @property
    def threshold_quantile(self) -> float:
        return float(self.gmm.threshold_quantile)

    @property
    def n_components(self) -> int:
        return self.gmm.n_components

    def _check_threshold(self) -> None:
        if math.isnan(float(self.log_threshold)):
            raise NotFittedError("the graspable space has no threshold; call gmm.fit_threshold(eta, 0.01)")

    def log_prob(self, eta: Tensor | np.ndarray) -> Tensor:
        """log P(eta | M_grasp): ``eta (..., 9)`` in the object frame -> ``(...)``, differentiable in eta."""
        return self.gmm.log_prob(eta)

    def forward(self, eta: Tensor | np.ndarray) -> Tensor:
        return self.log_prob(eta)

    def accepts(self, eta: Tensor | np.ndarray) -> Tensor:
        """Whether each pose is a feasible grasp: ``eta (..., 9)`` -> ``(...)`` bool."""
        self._check_threshold()
        return self.gmm.accepts(eta)

    @torch.no_grad()
    def sample_accepted(
        self, n: int, generator: torch.Generator | None = None, batch: int = 1024, max_batches: int = 1000
    ) -> Tensor:
        """``n`` valid poses drawn from the mixture that the model accepts, ``(n, 9)``.

        Each draw is projected onto a valid pose (Gram-Schmidt on its rotation columns,
        :func:`orthonormalize_pose9`) and kept if the projected pose is accepted, as a planner would query it.

        Raises:
            DataError: fewer than ``n`` accepted poses within ``max_batches`` batches.
        """
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ConfigError(f"n must be a positive integer, got {n!r}")
        self._check_threshold()
        return sample_accepted_poses(self.gmm, n, float(self.log_threshold), generator, batch, max_batches)

    def save(
        self, path: str | Path, config: Mapping[str, Any] | None = None, meta: Mapping[str, Any] | None = None
    ) -> Path:
        """Write the model file (kind ``"grasp_gmm"``): mixture tensors, the producing config, and meta
        with the object name, the mixture's constructor arguments and the threshold."""
        self._check_threshold()
        header_meta = {
            **dict(meta or {}),
            "object": self.object_name,
            "gmm": self.gmm.config_dict(),
            "log_threshold": float(self.log_threshold),
            "threshold_quantile": self.threshold_quantile,
        }
        if self.object_name in OBJECTS:  # where on the object the grasps were taken
            header_meta["graspable"] = _graspable_record(OBJECTS[self.object_name])
        return save_model(path, self.gmm.state_dict(), kind=MODEL_KIND, config=config, meta=header_meta)

    @classmethod
    def load(
        cls, path: str | Path, object_name: str | None = None, device: torch.device | str | None = None
    ) -> GraspableSpace:
        """Read a model file written by :meth:`save`.

        Args:
            path: the ``.safetensors`` file.
            object_name: when given, the file must have been made for this object.

        Raises:
            ModelFileError: missing file, another kind or format version, or another object, or grasps
                taken on another graspable part (or symmetries) than the object's now.
        """
        tensors, header = load_model(
            path, kind=MODEL_KIND, expect=None if object_name is None else {"object": object_name}
        )
        meta = header["meta"]
        if object_name in OBJECTS and "graspable" in meta:
            now = _graspable_record(OBJECTS[object_name])
            if meta["graspable"] != now:
                raise ModelFileError(
                    f"{path}: grasps taken on {meta['graspable']}, but the {object_name}'s graspable part is "
                    f"now {now}: retrain it (python -m train.graspable --config configs/grasp/{object_name}.yaml)"
                )
        try:
            gmm_cfg = dict(meta["gmm"])
            dtype_name = gmm_cfg.pop("dtype", "float64")
            if dtype_name not in _DTYPES:
                raise unknown("dtype", dtype_name, _DTYPES)
            gmm = GaussianMixture(**gmm_cfg, dtype=_DTYPES[dtype_name], device=device)
            gmm.load_state_dict(tensors)
            return cls(gmm, meta["object"])
        except (KeyError, TypeError, RuntimeError) as err:
            raise ModelFileError(f"{path}: incomplete or inconsistent grasp_gmm model file: {err}") from err

    def extra_repr(self) -> str:
        return f"object={self.object_name!r}, n_components={self.n_components}, threshold_quantile={self.threshold_quantile:g}"


def _graspable_record(spec: ObjectSpec) -> dict[str, Any]:
    """The graspable part and symmetries of an object as the JSON a model header stores (lists, not tuples)."""
    return json.loads(
        json.dumps({"part": dataclasses.asdict(spec.graspable_part), "symmetries": spec.grasp_symmetries})
    )


# ---------------------------------------------------------------------- evaluation
def grasp_metrics(
    obj_name: str,
    model: GraspableSpace | str | Path,
    held_out: Tensor | np.ndarray,
    n_false_accept: int = 100,
    seed: int = 0,
    trial: TrialConfig | None = None,
    workers: int = 1,
) -> dict[str, Any]:
    """The graspable-space figures of issue 6 for one object.

    * ``grasp_holdout_accept``: fraction of the held-out successful grasps that the model accepts
      (likelihood above its threshold); target >= 0.97.
    * ``grasp_false_accept_rate``: of ``n_false_accept`` poses drawn from the model and accepted by it
      (projected onto valid rotations), the fraction whose simulated grasp fails (a start overlap with
      the object counts as a failure); target <= 0.1.

    Args:
        obj_name: the object.
        model: the graspable space, or the path of its model file.
        held_out: ``(M, 9)`` successful grasps not used in training.
        n_false_accept: accepted model samples to try in simulation (0 skips the simulation).
        seed: seeds the model samples and their arm motions.
        trial: the hold trial (default: the demonstrations' :class:`TrialConfig()`).
        workers: processes for the trials.

    Returns:
        ``grasp_holdout_accept``, ``grasp_false_accept_rate``, ``n_held_out``, ``n_false_accept``,
        ``n_false_accept_start_collision`` (accepted samples that overlapped the object at the start).

    Raises:
        ModelFileError: the model was made for another object.
        ShapeError, DataError: malformed held-out poses.
    """
    get_object(obj_name)
    space = GraspableSpace.load(model, obj_name) if isinstance(model, (str, Path)) else model
    if not isinstance(space, GraspableSpace):
        raise TypeError(f"model must be a GraspableSpace or a path, got {type(model).__name__}")
    if space.object_name != obj_name:
        raise ModelFileError(
            f"the graspable space was made for object {space.object_name!r}, expected {obj_name!r}"
        )
    if isinstance(n_false_accept, bool) or not isinstance(n_false_accept, int) or n_false_accept < 0:
        raise ConfigError(f"n_false_accept must be an integer >= 0, got {n_false_accept!r}")
    held = _as_etas(held_out, "held_out")
    out: dict[str, Any] = {
        "grasp_holdout_accept": float(space.accepts(torch.as_tensor(held)).double().mean())
        if held.shape[0]
        else math.nan,
        "n_held_out": int(held.shape[0]),
        "n_false_accept": n_false_accept,
    }
    if n_false_accept == 0:
        out.update(grasp_false_accept_rate=None, n_false_accept_start_collision=0)
        return out
    gen = torch.Generator().manual_seed(int(seed) + 7_777_777)
    etas = space.sample_accepted(n_false_accept, gen).to(torch.float64).numpy()
    # Arm-motion seeds away from those of the demonstrations (candidate i of seed s: s * 10000019 + i).
    seeds = (int(seed) + 1) * _SEED_STRIDE - 1 - np.arange(n_false_accept)
    res = run_hold_trials(obj_name, etas, seeds, trial, workers)
    out["grasp_false_accept_rate"] = float(1.0 - res.held.mean())
    out["n_false_accept_start_collision"] = int((~res.simulated).sum())
    return out
