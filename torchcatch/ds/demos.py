"""Catching-motion demonstrations: reaches from the ready posture to catching poses, done by the arm.

The paper records kinesthetic demonstrations of the hand moving from the start posture to catching
poses (Sec. II-C, III-B, Fig. 14-15) and learns the hand position and orientation DS from them in the
target's frame. Here the human is replaced by a human-like reference, executed by the arm:

1. catching poses are drawn in front of the robot where objects arrive (a box in the base frame),
   kept only if they pass the reachable-space filter (above the table, palm not facing the ground),
   face the thrower (palm normal ``R[:, 0]`` near ``-x``), stay within a rotation of the start
   orientation, and are solved by the IK from the home configuration; the pose kept is the FK of
   that solution, so it is exactly reachable. Farthest-point selection spreads them out;
2. the reference is a minimum-jerk path in Cartesian space for the palm position and a slerp with a
   minimum-jerk time law for its orientation (Flash and Hogan 1985), 0.4-0.8 s long, growing with the
   distance to cover;
3. the reference is tracked at 500 Hz by :meth:`~torchcatch.robot.DLSIK.dls_step`, each tick's joint
   step scaled down to the joint velocity limits, and the target is held for a settling time; what is
   recorded is the FK of the joint trajectory, i.e. what the arm actually did;
4. the records are expressed in the target's frame: ``x_h = p - p*`` (attractor at the origin) and
   ``x_o = log(R*^T R)`` (scaled axis-angle relative to the target), with the velocities from the
   Jacobian and the joint rates, ``x_h_dot = J_v q_dot`` and ``x_o_dot = J_r^{-1}(x_o) R^T J_w q_dot``;
5. the fingers (the hand's synergy, ``xi_f = 1 - s``: 1 open, 0 closed) close as the hand nears the
   object, ``xi_f = o (1 - exp(-(|x_h| / d_c)^2))``, for the CDS (:func:`finger_demonstrations`).
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from torchcatch.ds.cds import HandFingerDemos
from torchcatch.exceptions import ConfigError, DataError
from torchcatch.geometry import axis_angle_to_matrix, matrix_to_axis_angle, rotation_angle_between
from torchcatch.io import atomic_path
from torchcatch.robot import DLSIK, IIWA_HOME, IKConfig, JointLimits, RobotChain

__all__ = [
    "ReachDemoConfig",
    "ReachDemos",
    "minimum_jerk",
    "sample_catching_poses",
    "reach_demonstrations",
    "finger_demonstrations",
    "axis_angle_rate",
]

FORMAT_VERSION = 1
_DRAW_BATCH = 4096  # candidate poses per draw


@dataclasses.dataclass
class ReachDemoConfig:
    """How the catching-motion demonstrations are made (``demos:`` in ``configs/motion/*.yaml``).

    Attributes:
        n_demos: demonstrations (catching poses); the paper recorded about 20.
        source: where candidate poses come from: ``"sample"`` (positions uniform in the box,
            orientations the start orientation turned by a random rotation), ``"reach_model"`` (draws
            accepted by the reachable-space model at ``reach_model``), or ``"auto"`` (the model if its
            file exists, else sampling). Either way the filters below and the IK check apply.
        reach_model: the reachable-space model file (``source`` ``"reach_model"`` or ``"auto"``).
        n_candidates: candidate poses that pass the box and palm filters to collect before the IK check.
        max_draws: give up drawing candidates after this many.
        box_min: lower corner of the box of catching positions in the base frame, m.
        box_max: upper corner, m (objects arrive at x in about [-0.9, -0.2], z in [0.3, 1.3]).
        z_min: reachable-space filter: palm above this height, m (the paper's table: 0.1 m).
        palm_down_cone_deg: reachable-space filter: palm normal outside this cone around straight
            down, deg (90: the normal's z component must be >= 0), as in
            :class:`~torchcatch.catching.reachable.ReachFilter`.
        facing_cone_deg: the palm normal must lie within this angle of ``-x`` (towards the thrower).
        max_rotation_deg: largest rotation of a catching pose from the start orientation, deg; keeps
            the scaled axis-angle away from its cut at pi and the hand upright.
        duration: shortest and longest reach, s; a reach's duration grows linearly with its distance
            over the candidates' range of distances, and is made longer (up to the longest) when the
            joints would otherwise need more than ``speed_fraction`` of their speed limits.
        speed_fraction: share of the joint speed limits a reach is planned to use at its peak.
        rate: control and recording rate, Hz (the simulator's 500 Hz).
        settle: time the final target is held after the reference ends, s.
        ik_iters: DLS updates per tick.
        damping: DLS damping, m.
        end_position_tol: a demonstration must end this close to its target, m ...
        end_rotation_tol: ... and this close in orientation, rad; a reach that does not is replaced.
        finger_open: the fingers' start (open) state ``o`` of ``xi_f = 1 - s``.
        closing_distance: ``d_c``: the fingers are mostly closed within this distance of the target, m.
        seed: seeds the candidate poses and the selection.
    """

    n_demos: int = 20
    source: Literal["auto", "sample", "reach_model"] = "auto"
    reach_model: Path = Path("models/reach/iiwa.safetensors")
    n_candidates: int = 100
    max_draws: int = 200_000
    box_min: tuple[float, float, float] = (-0.9, -0.4, 0.3)
    box_max: tuple[float, float, float] = (-0.2, 0.4, 1.3)
    z_min: float = 0.1
    palm_down_cone_deg: float = 90.0
    facing_cone_deg: float = 60.0
    max_rotation_deg: float = 60.0
    duration: tuple[float, float] = (0.4, 0.8)
    rate: float = 500.0
    speed_fraction: float = 0.7
    settle: float = 0.25
    ik_iters: int = 2
    damping: float = 1e-2
    end_position_tol: float = 2e-3
    end_rotation_tol: float = 1e-2
    finger_open: float = 1.0
    closing_distance: float = 0.1
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("n_demos", "n_candidates", "max_draws", "ik_iters"):
            if getattr(self, name) < 1:
                raise ConfigError(f"demos: '{name}' must be >= 1, got {getattr(self, name)}")
        for name in (
            "rate",
            "speed_fraction",
            "damping",
            "end_position_tol",
            "end_rotation_tol",
            "finger_open",
            "closing_distance",
        ):
            if not getattr(self, name) > 0:
                raise ConfigError(f"demos: '{name}' must be > 0, got {getattr(self, name)}")
        if self.settle < 0:
            raise ConfigError(f"demos: 'settle' must be >= 0, got {self.settle}")
        if not 0 < self.duration[0] <= self.duration[1]:
            raise ConfigError(
                f"demos: 'duration' must be (shortest, longest) with 0 < shortest <= longest, got {self.duration}"
            )
        if not all(lo < hi for lo, hi in zip(self.box_min, self.box_max, strict=True)):
            raise ConfigError(
                f"demos: need box_min < box_max on every axis, got {self.box_min} and {self.box_max}"
            )
        for name in ("palm_down_cone_deg", "facing_cone_deg", "max_rotation_deg"):
            if not 0 <= getattr(self, name) <= 180:
                raise ConfigError(f"demos: '{name}' must be in [0, 180] deg, got {getattr(self, name)}")
        if self.n_candidates < self.n_demos:
            raise ConfigError(
                f"demos: 'n_candidates' ({self.n_candidates}) must be >= 'n_demos' ({self.n_demos})"
            )


@dataclasses.dataclass
class ReachDemos:
    """Recorded reaches, one entry per demonstration (all float64, sampled at ``rate``).

    Attributes:
        rate: sample rate, Hz.
        target_p: (n, 3) catching positions p* in the base frame, m.
        target_R: (n, 3, 3) catching orientations R* in the base frame.
        duration: (n,) planned durations of the minimum-jerk references, s.
        reach_time: (n,) executed reach times, s: longer than planned where the joint speed limits
            stretched the reference (the settling time after it is not included).
        q: list of (T_i, 7) joint trajectories, rad.
        p: list of (T_i, 3) palm positions in the base frame, m.
        R: list of (T_i, 3, 3) palm orientations in the base frame.
        x_pos: list of (T_i, 3) ``x_h = p - p*``, m.
        v_pos: list of (T_i, 3) its velocity, m/s.
        x_ori: list of (T_i, 3) ``x_o = log(R*^T R)``, rad.
        v_ori: list of (T_i, 3) its time derivative, rad/s.
        clipped_fraction: (n,) fraction of ticks whose joint step was scaled to the velocity limits.
        source: where the catching poses came from (``"sample"`` or ``"reach_model"``).
    """

    rate: float
    target_p: torch.Tensor
    target_R: torch.Tensor
    duration: torch.Tensor
    reach_time: torch.Tensor
    q: list[torch.Tensor]
    p: list[torch.Tensor]
    R: list[torch.Tensor]
    x_pos: list[torch.Tensor]
    v_pos: list[torch.Tensor]
    x_ori: list[torch.Tensor]
    v_ori: list[torch.Tensor]
    clipped_fraction: torch.Tensor
    source: str = "sample"

    def __len__(self) -> int:
        return len(self.q)

    def times(self, i: int) -> torch.Tensor:
        """(T_i,) time stamps of demonstration ``i``, s."""
        return torch.arange(self.q[i].shape[0], dtype=torch.float64) / self.rate

    def subsample(self, every: int) -> ReachDemos:
        """Every ``every``-th sample of each demonstration, the last one always kept (it is at the target)."""
        if every < 1:
            raise ConfigError(f"subsample must be >= 1, got {every}")

        def pick(xs: list[torch.Tensor]) -> list[torch.Tensor]:
            out = []
            for x in xs:
                idx = torch.arange(0, x.shape[0], every)
                if idx[-1] != x.shape[0] - 1:
                    idx = torch.cat([idx, torch.tensor([x.shape[0] - 1])])
                out.append(x[idx])
            return out

        fields = {f: pick(getattr(self, f)) for f in ("q", "p", "R", "x_pos", "v_pos", "x_ori", "v_ori")}
        # Time stamps stay uniform except for the appended last sample; rate is kept for the velocities'
        # units, and times() is only exact on the original records.
        return dataclasses.replace(self, rate=self.rate / every, **fields)

    def summary(self) -> dict[str, Any]:
        """Figures worth reporting: counts, durations, distances, peak speeds, end errors."""
        dist = torch.stack([x[0].norm() for x in self.x_pos])
        ang = torch.stack([x[0].norm() for x in self.x_ori])
        speed = torch.stack([v.norm(dim=-1).max() for v in self.v_pos])
        end_pos = torch.stack([x[-1].norm() for x in self.x_pos])
        end_rot = torch.stack([x[-1].norm() for x in self.x_ori])
        return {
            "n_demos": len(self),
            "source": self.source,
            "n_samples": int(sum(x.shape[0] for x in self.q)),
            "duration_s": [float(self.duration.min()), float(self.duration.max())],
            "reach_time_s": [float(self.reach_time.min()), float(self.reach_time.max())],
            "distance_m": [float(dist.min()), float(dist.max())],
            "rotation_deg": [math.degrees(float(ang.min())), math.degrees(float(ang.max()))],
            "peak_speed_m_s": [float(speed.min()), float(speed.max())],
            "end_position_error_m": float(end_pos.max()),
            "end_rotation_error_rad": float(end_rot.max()),
            "clipped_fraction_max": float(self.clipped_fraction.max()),
        }

    # ------------------------------------------------------------------ cache files
    def save(self, path: str | Path, config: dict[str, Any] | None = None) -> Path:
        """Write an ``.npz`` (no pickle) with the records and JSON metadata (format version, config)."""
        lengths = np.array([x.shape[0] for x in self.q], dtype=np.int64)
        meta = {"format_version": FORMAT_VERSION, "kind": "reach_demos", "rate": self.rate,
                "source": self.source, "config": config or {}}  # fmt: skip
        arrays = {
            f: torch.cat(getattr(self, f)).numpy()
            for f in ("q", "p", "R", "x_pos", "v_pos", "x_ori", "v_ori")
        }
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            np.savez(
                fh,
                meta=np.array(json.dumps(meta)),
                lengths=lengths,
                target_p=self.target_p.numpy(),
                target_R=self.target_R.numpy(),
                duration=self.duration.numpy(),
                reach_time=self.reach_time.numpy(),
                clipped_fraction=self.clipped_fraction.numpy(),
                **arrays,
            )
        return path

    @classmethod
    def load(cls, path: str | Path) -> tuple[ReachDemos, dict[str, Any]]:
        """Read a file written by :meth:`save`; returns ``(demos, config it was made with)``.

        Raises:
            DataError: missing or unreadable file, another kind or format version.
        """
        path = Path(path)
        if not path.is_file():
            raise DataError(f"demonstration file not found: {path}")
        try:
            with np.load(path, allow_pickle=False) as f:
                data = {k: f[k] for k in f.files}
            meta = json.loads(str(data["meta"]))
        except (OSError, ValueError, KeyError) as err:
            raise DataError(f"{path}: not a demonstration file: {err}") from err
        if meta.get("kind") != "reach_demos" or meta.get("format_version") != FORMAT_VERSION:
            raise DataError(
                f"{path}: kind {meta.get('kind')!r} version {meta.get('format_version')!r}; "
                f"expected 'reach_demos' version {FORMAT_VERSION}"
            )
        splits = np.cumsum(data["lengths"])[:-1]

        def split(name: str) -> list[torch.Tensor]:
            return [torch.as_tensor(a) for a in np.split(data[name], splits)]

        demos = cls(
            rate=float(meta["rate"]),
            target_p=torch.as_tensor(data["target_p"]),
            target_R=torch.as_tensor(data["target_R"]),
            duration=torch.as_tensor(data["duration"]),
            reach_time=torch.as_tensor(data["reach_time"]),
            clipped_fraction=torch.as_tensor(data["clipped_fraction"]),
            source=str(meta["source"]),
            **{f: split(f) for f in ("q", "p", "R", "x_pos", "v_pos", "x_ori", "v_ori")},
        )
        return demos, meta["config"]


def minimum_jerk(tau: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Minimum-jerk time law ``s = 10 tau^3 - 15 tau^4 + 6 tau^5`` and ``ds/dtau``, tau clamped to [0, 1]."""
    tau = tau.clamp(0.0, 1.0)
    s = tau**3 * (10 - 15 * tau + 6 * tau**2)
    s_dot = 30 * tau**2 * (1 - tau) ** 2
    return s, s_dot


def axis_angle_rate(x: torch.Tensor, omega_body: torch.Tensor) -> torch.Tensor:
    """Time derivative of a scaled axis-angle ``x`` of ``R`` given the body angular velocity of ``R``.

    ``R_dot = R [omega]_x`` gives ``x_dot = J_r^{-1}(x) omega`` with
    ``J_r^{-1} = I + [x]_x / 2 + (1 / theta^2 - (1 + cos theta) / (2 theta sin theta)) [x]_x^2``.

    Args:
        x: (..., 3) rotation vectors, angle below pi.
        omega_body: (..., 3) angular velocities in the rotated frame, rad/s.

    Returns:
        (..., 3) ``x_dot``, rad/s.
    """
    theta = x.norm(dim=-1, keepdim=True)
    small = theta < 1e-4
    th = torch.where(small, torch.ones_like(theta), theta)
    coeff = 1 / th**2 - (1 + torch.cos(th)) / (2 * th * torch.sin(th))
    coeff = torch.where(small, torch.full_like(theta, 1.0 / 12.0), coeff)  # the series' limit at 0
    cross = torch.linalg.cross(x, omega_body, dim=-1)
    return omega_body + 0.5 * cross + coeff * torch.linalg.cross(x, cross, dim=-1)


def _random_rotations(n: int, max_angle: float, gen: torch.Generator) -> torch.Tensor:
    """(n, 3, 3) rotations with uniformly random axes and angles uniform in [0, max_angle]."""
    axis = torch.randn(n, 3, generator=gen, dtype=torch.float64)
    axis = axis / axis.norm(dim=-1, keepdim=True)
    angle = torch.rand(n, 1, generator=gen, dtype=torch.float64) * max_angle
    return axis_angle_to_matrix(axis * angle)


def _pose_mask(p: torch.Tensor, R: torch.Tensor, R_home: torch.Tensor, cfg: ReachDemoConfig) -> torch.Tensor:
    lo, hi = p.new_tensor(cfg.box_min), p.new_tensor(cfg.box_max)
    normal = R[..., :, 0]
    down_ok = (
        normal[..., 2] >= 0.0
        if cfg.palm_down_cone_deg == 90.0
        else normal[..., 2] >= -math.cos(math.radians(cfg.palm_down_cone_deg))
    )
    return (
        ((p >= lo) & (p <= hi)).all(-1)
        & (p[..., 2] >= cfg.z_min)
        & down_ok
        & (-normal[..., 0] >= math.cos(math.radians(cfg.facing_cone_deg)))
        & (rotation_angle_between(R, R_home.expand_as(R)) <= math.radians(cfg.max_rotation_deg))
    )


def _farthest_points(points: torch.Tensor, n: int, gen: torch.Generator) -> list[int]:
    """Greedy farthest-point order of ``points (N, D)``, starting at a random one; the first ``n`` indices."""
    first = int(torch.randint(points.shape[0], (1,), generator=gen))
    chosen = [first]
    dist = (points - points[first]).norm(dim=-1)
    for _ in range(min(n, points.shape[0]) - 1):
        nxt = int(dist.argmax())
        chosen.append(nxt)
        dist = torch.minimum(dist, (points - points[nxt]).norm(dim=-1))
    return chosen


def _resolve_source(cfg: ReachDemoConfig) -> str:
    if cfg.source == "auto":
        return "reach_model" if Path(cfg.reach_model).is_file() else "sample"
    return cfg.source


def sample_catching_poses(
    chain: RobotChain,
    cfg: ReachDemoConfig,
    limits: JointLimits | None = None,
    home: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, str]:
    """Reachable catching poses in front of the robot, farthest-first.

    Args:
        chain: the arm's kinematic chain.
        cfg: the box, the filters, the candidate count and the seed.
        limits: joint limits of the IK; default :class:`JointLimits()`.
        home: (7,) start configuration; default ``IIWA_HOME``.

    Returns:
        ``(p (M, 3), R (M, 3, 3), q (M, 7), source)``: every candidate that passes, ordered so that any
        prefix is spread over the box (farthest-point order in position and orientation), with the IK
        solution from home and where the candidates came from.

    Raises:
        DataError: fewer than ``cfg.n_demos`` candidates pass.
    """
    limits = limits if limits is not None else JointLimits()
    home = torch.as_tensor(IIWA_HOME if home is None else home, dtype=torch.float64).reshape(1, -1)
    gen = torch.Generator().manual_seed(cfg.seed)
    _, R_home = chain.fk(home)
    source = _resolve_source(cfg)
    space = None
    if source == "reach_model":
        from torchcatch.catching.reachable import ReachableSpace  # only needed for this source

        space = ReachableSpace.load(cfg.reach_model)
    lo, hi = torch.tensor(cfg.box_min, dtype=torch.float64), torch.tensor(cfg.box_max, dtype=torch.float64)
    kept_p, kept_R, n_kept, drawn = [], [], 0, 0
    # Draw in batches until enough candidates pass: the reachable-space model covers the whole
    # workspace in every orientation, so only a small share of its draws lies in the box facing -x.
    while n_kept < cfg.n_candidates and drawn < cfg.max_draws:
        n = min(_DRAW_BATCH, cfg.max_draws - drawn)
        if space is not None:
            eta = space.sample_accepted(n, generator=gen).to(torch.float64)
            c0, c1 = eta[:, 3:6], eta[:, 6:9]
            p, R = eta[:, :3], torch.stack([c0, c1, torch.linalg.cross(c0, c1, dim=-1)], dim=-1)
        else:
            p = lo + (hi - lo) * torch.rand(n, 3, generator=gen, dtype=torch.float64)
            R = _random_rotations(n, math.radians(cfg.max_rotation_deg), gen) @ R_home
        keep = _pose_mask(p, R, R_home, cfg)
        kept_p.append(p[keep])
        kept_R.append(R[keep])
        n_kept += int(keep.sum())
        drawn += n
    p, R = torch.cat(kept_p)[: cfg.n_candidates], torch.cat(kept_R)[: cfg.n_candidates]
    if p.shape[0] < cfg.n_demos:
        raise DataError(
            f"only {p.shape[0]} of {drawn} drawn candidate poses ({source}) pass the box and palm filters; "
            f"need n_demos={cfg.n_demos}: raise max_draws or widen the box / cones"
        )
    ik = DLSIK(chain, limits, IKConfig(max_iters=150, restarts=0, seed=cfg.seed))
    q, info = ik.solve(p, R, home.expand(p.shape[0], -1).clone())
    # Keep the pose the arm really has at the solution: its FK, still within the filters.
    p_fk, R_fk = chain.fk(q)
    keep = info.converged & _pose_mask(p_fk, R_fk, R_home, cfg)
    p, R, q = p_fk[keep], R_fk[keep], q[keep]
    if p.shape[0] < cfg.n_demos:
        raise DataError(
            f"only {p.shape[0]} candidate poses are reached by the IK from the home configuration; "
            f"need n_demos={cfg.n_demos}: raise n_candidates"
        )
    # One radian of orientation counts like 0.2 m of position (the IK's own weighting).
    features = torch.cat([p, 0.2 * matrix_to_axis_angle(R_home.transpose(-1, -2) @ R)], dim=-1)
    order = _farthest_points(features, p.shape[0], gen)
    return p[order], R[order], q[order], source


@torch.no_grad()
def _execute(
    chain: RobotChain,
    ik: DLSIK,
    home: torch.Tensor,
    target_p: torch.Tensor,
    target_R: torch.Tensor,
    duration: torch.Tensor,
    cfg: ReachDemoConfig,
    vmax: torch.Tensor,
) -> tuple[list[torch.Tensor], torch.Tensor, torch.Tensor]:
    """Track the minimum-jerk references of B reaches at once.

    Returns the joint records, the fraction of ticks clipped to the speed limits, and the executed
    reach times (until the reference's clock reached its duration), s.

    When a tick's joint step has to be scaled down to the speed limits, the reference's clock advances
    by the same fraction of the tick: the arm stays on the minimum-jerk path and the reach is stretched
    in time, rather than lagging behind the reference and snapping onto the target at the end.
    """
    B = target_p.shape[0]
    dt = 1.0 / cfg.rate
    p0, R0 = chain.fk(home.reshape(1, -1))
    delta_p = target_p - p0
    rot = matrix_to_axis_angle(R0.transpose(-1, -2) @ target_R)  # (B, 3) in the start frame
    q = home.reshape(1, -1).expand(B, -1).clone()
    qs = [q]
    clock = torch.zeros(B, dtype=torch.float64)  # the reference's time, s
    end = duration + cfg.settle
    length = torch.zeros(B, dtype=torch.long)  # ticks recorded per reach, set when its clock ends
    reached = torch.zeros(B, dtype=torch.long)  # tick at which the clock passed the duration
    clipped = torch.zeros(B, dtype=torch.float64)
    max_ticks = int(math.ceil(4 * float(end.max()) * cfg.rate))
    for _ in range(max_ticks):
        running = length == 0
        if not running.any():
            break
        s, _ = minimum_jerk((clock + dt) / duration)
        ref_p = p0 + s[:, None] * delta_p
        ref_R = R0 @ axis_angle_to_matrix(s[:, None] * rot)
        step = ik.dls_step(q, ref_p, ref_R, iters=cfg.ik_iters) - q
        # Scale the whole step (not each joint) so the palm keeps its direction of motion.
        scale = (vmax * dt / step.abs().clamp_min(1e-15)).amin(-1).clamp(max=1.0)
        clipped += ((scale < 1.0) & running).to(torch.float64)
        q = q + scale[:, None] * step
        clock = clock + scale * dt
        qs.append(q)
        reached = torch.where((reached == 0) & (clock >= duration - 1e-9), len(qs) - 1, reached)
        length = torch.where(running & (clock >= end - 1e-9), len(qs), length)
    length = torch.where(length == 0, len(qs), length)  # hit max_ticks: checked by the end errors
    traj = torch.stack(qs, dim=1)  # (B, ticks + 1, 7)
    reached = torch.where(reached == 0, length - 1, reached)
    trajs = [traj[i, : int(length[i])] for i in range(B)]
    return trajs, clipped / (length - 1).to(torch.float64), reached.to(torch.float64) / cfg.rate


def _record(
    chain: RobotChain, q: torch.Tensor, p_star: torch.Tensor, R_star: torch.Tensor, rate: float
) -> dict:
    """FK and target-frame states and velocities of one joint trajectory ``q (T, 7)``."""
    q_dot = torch.empty_like(q)
    q_dot[1:-1] = (q[2:] - q[:-2]) * (rate / 2)
    q_dot[0] = (q[1] - q[0]) * rate
    q_dot[-1] = (q[-1] - q[-2]) * rate
    p, R, J = chain.fk_jacobian(q)
    twist = (J @ q_dot[..., None])[..., 0]
    x_ori = matrix_to_axis_angle(R_star.transpose(-1, -2) @ R)
    omega_body = (R.transpose(-1, -2) @ twist[:, 3:, None])[..., 0]
    return {
        "q": q,
        "p": p,
        "R": R,
        "x_pos": p - p_star,
        "v_pos": twist[:, :3],
        "x_ori": x_ori,
        "v_ori": axis_angle_rate(x_ori, omega_body),
    }


def reach_demonstrations(
    cfg: ReachDemoConfig | None = None,
    chain: RobotChain | None = None,
    limits: JointLimits | None = None,
    home: torch.Tensor | None = None,
) -> ReachDemos:
    """Generate the catching-motion demonstrations (see the module docstring).

    Args:
        cfg: options; default :class:`ReachDemoConfig()`.
        chain: the arm; default ``RobotChain.from_name("iiwa", "torchcatch_hand")``.
        limits: joint position and velocity limits; default :class:`JointLimits()` (LWR 4+ speeds).
        home: (7,) start configuration; default ``IIWA_HOME``.

    Returns:
        :class:`ReachDemos` with ``cfg.n_demos`` reaches that end at their targets within the
        configured tolerances. A reach that does not (the arm stuck on a limit) is replaced by the
        next candidate pose.

    Raises:
        DataError: not enough candidate poses, or not enough reaches end at their targets.
    """
    cfg = cfg if cfg is not None else ReachDemoConfig()
    chain = chain if chain is not None else RobotChain.from_name("iiwa", "torchcatch_hand")
    limits = limits if limits is not None else JointLimits()
    home = torch.as_tensor(IIWA_HOME if home is None else home, dtype=torch.float64).reshape(-1)
    cand_p, cand_R, cand_q, source = sample_catching_poses(chain, cfg, limits, home)
    ik = DLSIK(chain, limits, IKConfig(damping=cfg.damping, damping_min=min(cfg.damping, 1e-4)))
    vmax = limits.velocity_tensor()
    p0, _ = chain.fk(home.reshape(1, -1))
    # A reach's duration grows with its distance (scaled over the whole candidate set, so it does not
    # depend on which candidates end up replaced) and is lengthened, up to the longest duration, until
    # a minimum-jerk move of the joints to the IK solution would peak at `speed_fraction` of the
    # joint speed limits (peak rate of a minimum-jerk law: 1.875 distance / duration).
    dist_all = (cand_p - p0).norm(dim=-1)
    d_lo, d_hi = float(dist_all.min()), float(dist_all.max())
    t_lo, t_hi = cfg.duration
    t_joint = 1.875 * ((cand_q - home).abs() / vmax).amax(-1) / cfg.speed_fraction

    def durations(idx: torch.Tensor) -> torch.Tensor:
        frac = (dist_all[idx] - d_lo) / max(d_hi - d_lo, 1e-9)
        return torch.maximum(t_lo + (t_hi - t_lo) * frac, t_joint[idx]).clamp(t_lo, t_hi)

    accepted: list[tuple[int, torch.Tensor, float, float]] = []
    next_idx, n_cand = 0, cand_p.shape[0]
    while len(accepted) < cfg.n_demos and next_idx < n_cand:
        want = min(cfg.n_demos - len(accepted), n_cand - next_idx)
        idx = torch.arange(next_idx, next_idx + want)
        next_idx += want
        dur = durations(idx)
        trajs, clip, reach_time = _execute(chain, ik, home, cand_p[idx], cand_R[idx], dur, cfg, vmax)
        p_end, R_end = chain.fk(torch.stack([t[-1] for t in trajs]))
        pos_err = (p_end - cand_p[idx]).norm(dim=-1)
        rot_err = rotation_angle_between(R_end, cand_R[idx])
        for j in range(want):
            if pos_err[j] <= cfg.end_position_tol and rot_err[j] <= cfg.end_rotation_tol:
                accepted.append((int(idx[j]), trajs[j], float(clip[j]), float(reach_time[j])))
    if len(accepted) < cfg.n_demos:
        raise DataError(
            f"only {len(accepted)} of {n_cand} reaches end within {cfg.end_position_tol} m / "
            f"{cfg.end_rotation_tol} rad of their targets; need n_demos={cfg.n_demos}"
        )
    idx = torch.tensor([a[0] for a in accepted])
    records = [_record(chain, a[1], cand_p[a[0]], cand_R[a[0]], cfg.rate) for a in accepted]
    return ReachDemos(
        rate=cfg.rate,
        target_p=cand_p[idx],
        target_R=cand_R[idx],
        duration=durations(idx),
        reach_time=torch.tensor([a[3] for a in accepted], dtype=torch.float64),
        clipped_fraction=torch.tensor([a[2] for a in accepted], dtype=torch.float64),
        source=source,
        **{f: [r[f] for r in records] for f in ("q", "p", "R", "x_pos", "v_pos", "x_ori", "v_ori")},
    )


def finger_demonstrations(
    demos: ReachDemos, finger_open: float = 1.0, closing_distance: float = 0.1
) -> HandFingerDemos:
    """Hand-finger demonstrations for the CDS from the reaches: the fingers close as the hand nears.

    ``xi_f = o (1 - exp(-(Psi / d_c)^2))`` with ``Psi = |x_h|`` (the coupling of eq. 13) and its
    derivative ``xi_f_dot = o exp(-(Psi / d_c)^2) 2 Psi Psi_dot / d_c^2``, ``Psi_dot = x_h . x_h_dot / Psi``;
    the synergy command is ``s = 1 - xi_f`` (0 open, 1 closed).

    Args:
        demos: the reaches.
        finger_open: ``o``, the open finger state.
        closing_distance: ``d_c``, m.

    Returns:
        :class:`~torchcatch.ds.cds.HandFingerDemos` with the hand positions ``x_h`` (the demonstrations'
        lengths differ; ``t`` holds the time stamps of the longest).
    """
    if not (finger_open > 0 and closing_distance > 0):
        raise ConfigError(
            f"finger_open and closing_distance must be > 0, got {finger_open} and {closing_distance}"
        )
    fingers, fingers_dot = [], []
    for x, v in zip(demos.x_pos, demos.v_pos, strict=True):
        psi = x.norm(dim=-1, keepdim=True)
        psi_dot = torch.where(psi > 1e-12, (x * v).sum(-1, keepdim=True) / psi.clamp_min(1e-12), 0.0)
        g = torch.exp(-((psi / closing_distance) ** 2))
        fingers.append(finger_open * (1 - g))
        fingers_dot.append(finger_open * g * 2 * psi * psi_dot / closing_distance**2)
    longest = max(range(len(demos)), key=lambda i: demos.x_pos[i].shape[0])
    t = torch.arange(demos.x_pos[longest].shape[0], dtype=torch.float64) / demos.rate
    return HandFingerDemos(t, list(demos.x_pos), list(demos.v_pos), fingers, fingers_dot)
