"""How many throws the arm could catch at all, at its joint speed limits: ``python -m eval.catch_ceiling
--config configs/eval/catching.yaml [--object hammer] [--seed 4000] [--out_dir runs/X] [--workers 2]``.

For each throw of ``eval.catching`` (the same config, seed and draw), the question is whether *any* catch exists
that the arm could get to in time, whatever the loop does. The arm waits in the ready posture ``q0`` until the
loop's first plan can be made: ``ekf_init_frames`` measurements after the object first comes within the
mocap's ``visibility_range_m`` (the object's own, as the loop's). A joint can then move at most
``v_max * (t - t_start - lead)`` by time ``t``: at each slice of the throw's true flight (every ``forecast_dt``,
the slices the loop plans on) the configurations the arm can be in form a box around ``q0`` (within the joint
limits). Gradient ascent in that box (``starts`` per slice: ``q0``, the DLS solutions from it for the planner's
optimum and for grasps drawn from the graspable space moved to the slice, the rest uniform; Adam on a sigmoid
parametrization, the forward kinematics of pytorch-kinematics) looks for a configuration whose palm pose is a
catch: the planner's feasibility rule (grasp and reach thresholds, the palm cone of eq. 12, the wrist shell) at that slice, within
``max_palm_reach`` and above ``min_catch_height``. A pose it finds is checked again by the planner's own rule
(:meth:`~torchcatch.catching.CatchPlanner.pose_figures`). ``reach_rules: false`` drops the reach model's
rules (the joints found prove the pose reachable): what the reach model's own limits cost.

The figure is optimistic: the velocity box ignores acceleration and torque limits, the flight is known exactly
from the first plan on, and the hand may arrive at ``t*`` exactly (``lead`` 0; the loop aims 0.05 s early).
A throw with no catch in time cannot be caught by any loop on this arm from this posture at a pose the models
call a catch, so per object ``ceiling = in_time / counted`` bounds the success rate that ``eval.catching`` can
reach (``counted``: the throws it does not exclude as unreachable,
:meth:`~torchcatch.catching.online.Catcher.catchable`), up to catches the models' rules do not cover (a box can
be held from a pose below the grasp threshold). The search is a sampled one: it can miss a catch (more
``starts`` or ``steps`` find more, near the edge of the time left), so the figure is an estimate, not a proof;
``metrics.json`` says what was used.
``speed_scales`` repeats the search with the velocity limits scaled (1.5: a 1.5 times faster arm).
The throws run through ``eval.catching``'s Lightning predict loop (:func:`~eval.catching.predict_records`;
``--workers N``: DDP on N CPU processes, the cores shared among them); a throw's search does not depend on
which process runs it or which other throws run (:func:`search_generator`). On 2 cores two processes take as
long as one: the search's batched kinematics use both cores either way.

Writes in ``out_dir/ceiling`` (next to a catching run's results if ``out_dir`` holds one):

* ``metrics.json`` (also the last stdout line): per object and overall, ``counted``, ``in_time`` and
  ``ceiling`` for each speed scale; with a catching run of the same seed in ``out_dir`` (its ``throws.jsonl``),
  ``outcome_by_in_time``: how many throws of each outcome had a catch in time;
* ``throws/<object>_<index>.json``: each throw's row, written as it finishes;
* ``throws.jsonl``: per throw, whether it was counted, the start time and, per speed scale, whether a catch was
  found in time and, for the catch with the most time to spare when the search first found one, its slice time,
  the slowest joint's need and the time left for it.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import torch

from eval.catching import CatchingEvalConfig, CatchModule, ThrowRunner, predict_records
from eval.common import emit_metrics
from eval.compare_catching import load_run
from torchcatch import config
from torchcatch.catching.online import true_flight_slices
from torchcatch.exceptions import ConfigError
from torchcatch.geometry.pose import gram_schmidt
from torchcatch.io import atomic_path, write_text
from torchcatch.sim.objects import object_names

# margins in the same units as the log-densities: 0.05 of cosine, 5 cm of height or reach, one nat
_COS_SCALE = 20.0
_LENGTH_SCALE = 20.0
_SOFTMIN_TEMPERATURE = 0.5
_IK_ITERS = 30
_EDGE = 1e-4  # a seed at its box's edge starts this far inside it (of the width): 0.1 mrad at 1 rad


@dataclasses.dataclass
class CatchCeilingConfig(CatchingEvalConfig):
    """:class:`~eval.catching.CatchingEvalConfig` (the same file: the throws, models and loop settings) and the
    search's options.

    Attributes:
        starts: starts per slice in its joint box: the ``ik_seeds`` and the ready posture, the rest uniform.
        ik_seeds: of them, the DLS solutions (from the ready posture, clamped into the box) for the planner's
            optimum at the slice and for ``ik_seeds - 1`` grasps drawn from the graspable space moved there.
        steps: Adam steps of the ascent.
        lr: Adam's step size (on the box's sigmoid parameters).
        check_every: steps between checks of the poses found (the search of a throw stops at the first catch).
        lead: s the palm must be there before the slice's time (the loop's ``motion.arrival_lead`` is 0.05).
        speed_scales: factors of the joint velocity limits to search with (1.0: the config's limits).
        reach_rules: a catch must also meet the reach model's rules (its threshold and wrist shell), as the
            planner's catches do. False: the joints found prove the pose reachable, and only the grasp
            threshold, the palm cone and the heights count (what the reach model's own limits cost).
        search_seed: seeds the random starts (each throw's from it and the throw, :func:`search_generator`).
    """

    starts: int = 64
    ik_seeds: int = 16
    steps: int = 120
    lr: float = 0.15
    check_every: int = 20
    lead: float = 0.0
    speed_scales: list[float] = dataclasses.field(default_factory=lambda: [1.0])
    reach_rules: bool = True
    search_seed: int = 0

    def __post_init__(self) -> None:
        super().__post_init__()
        for key in ("starts", "steps", "check_every", "ik_seeds"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"key '{key}': expected an int >= 1, got {value!r}")
        if self.ik_seeds >= self.starts:
            raise ConfigError(
                f"key 'ik_seeds': expected fewer than 'starts' ({self.starts}), got {self.ik_seeds}"
            )
        if not (math.isfinite(self.lr) and self.lr > 0):
            raise ConfigError(f"key 'lr': expected a step size > 0, got {self.lr!r}")
        if not (math.isfinite(self.lead) and self.lead >= 0):
            raise ConfigError(f"key 'lead': expected a time >= 0 (s), got {self.lead!r}")
        if not self.speed_scales or not all(math.isfinite(s) and s > 0 for s in self.speed_scales):
            raise ConfigError(
                f"key 'speed_scales': expected a non-empty list of factors > 0, got {self.speed_scales!r}"
            )
        if len({_scale_key(x) for x in self.speed_scales}) != len(self.speed_scales):
            raise ConfigError(f"key 'speed_scales': each factor once, got {self.speed_scales!r}")


@dataclasses.dataclass
class InTime:
    """The search's answer for one throw at one speed: ``found`` a catch in time, at slice time ``t_star``, whose
    slowest joint needs ``need`` s of the ``budget`` s left (None if none was found). Of the catches the search
    held when it first found one, this is the one with the most time to spare (``budget - need``): a lower bound
    on the throw's spare time."""

    found: bool
    t_star: float | None = None
    need: float | None = None
    budget: float | None = None


def search_generator(search_seed: int, name: str, index: int) -> torch.Generator:
    """The random starts' generator of throw ``index`` of object ``name``: from ``SeedSequence([search_seed, j,
    index])`` (``j``: the object's index in :func:`~torchcatch.sim.objects.object_names`), so that a throw's search
    is the same whichever other throws run (``--object``, ``--throws``)."""
    j = object_names().index(name)
    return torch.Generator().manual_seed(
        int(np.random.SeedSequence([search_seed, j, index]).generate_state(1)[0])
    )


def first_plan_time(flight: Any, catcher_cfg: Any) -> float | None:
    """When the loop can first plan: ``ekf_init_frames`` mocap frames (at ``rate_hz``) after the object first comes
    within ``visibility_range_m`` of ``robot_base``; None if it never does."""
    m = catcher_cfg.measurement
    d = np.linalg.norm(np.asarray(flight.pos) - np.asarray(m.robot_base), axis=1)
    seen = np.flatnonzero(d <= m.visibility_range_m)
    if seen.size == 0:
        return None
    return float(flight.t[seen[0]]) + (catcher_cfg.ekf_init_frames - 1) / m.rate_hz


class CeilingSearch:
    """The in-time catch search of one object (see the module docstring).

    Args:
        ik: the arm's :class:`~torchcatch.robot.DLSIK` (its chain of the palm frame, the loop's IK options).
        planner: the object's :class:`~torchcatch.catching.CatchPlanner` (its mixtures, thresholds, palm cone, shell).
        catcher_cfg: the object's :class:`~torchcatch.catching.online.CatcherConfig` (limits, reach, heights).
        q0: ``(7,)`` the ready posture.
        reach_rules: see :class:`CatchCeilingConfig`.
    """

    def __init__(
        self, ik: Any, planner: Any, catcher_cfg: Any, q0: np.ndarray, reach_rules: bool = True
    ) -> None:
        self.ik, self.chain, self.planner = ik, ik.chain, planner
        self.cfg, self.reach_rules = catcher_cfg, reach_rules
        self._grasps: dict[tuple[int, int], np.ndarray] = {}  # ik_seeds' grasp samples by (n, seed)
        dt = torch.float64
        self.q0 = torch.as_tensor(np.asarray(q0, dtype=np.float64))
        self.lower = torch.tensor(catcher_cfg.limits.lower, dtype=dt)
        self.upper = torch.tensor(catcher_cfg.limits.upper, dtype=dt)
        self.vmax = torch.tensor(catcher_cfg.limits.velocity_rad_s, dtype=dt)
        self.palm_d = float(planner.cfg.palm_d)
        self.th_g, self.th_r = float(planner.grasp_log_threshold), float(planner.reach_log_threshold)
        self.center = torch.tensor(catcher_cfg.reach_center, dtype=dt)
        self.max_reach = math.inf if catcher_cfg.max_palm_reach is None else float(catcher_cfg.max_palm_reach)
        self.min_z = (
            -math.inf if catcher_cfg.min_catch_height is None else float(catcher_cfg.min_catch_height)
        )
        sh = planner.shell
        self.shell = None if sh is None else (torch.tensor(sh.offset, dtype=dt), torch.tensor(sh.center, dtype=dt),
                                              float(sh.r_min), float(sh.r_max))  # fmt: skip

    def margins(
        self, q: torch.Tensor, p_obj: torch.Tensor, R_obj: torch.Tensor, v: torch.Tensor
    ) -> torch.Tensor:
        """``(S, N, M)`` the feasibility rule's margins (each >= 0 where it holds, in nats) of the palm poses of
        configurations ``q (S, N, 7)`` at slices of object poses ``p_obj (S, 3)``, ``R_obj (S, 3, 3)`` and
        velocities ``v (S, 3)``."""
        S, N, _ = q.shape
        p, R = self.chain.fk(q.reshape(S * N, 7))
        p, R = p.reshape(S, N, 3), R.reshape(S, N, 3, 3)
        eta = torch.cat([p, R[..., 0], R[..., 1]], dim=-1)
        log_g, log_r, cos = self.planner.rule_figures(eta, p_obj, R_obj, v)
        out = [log_g - self.th_g]
        if self.reach_rules:
            out.append(log_r - self.th_r)
        out.append(_COS_SCALE * (cos - self.palm_d))
        out.append(_LENGTH_SCALE * (p[..., 2] - self.min_z))
        if math.isfinite(self.max_reach):
            out.append(_LENGTH_SCALE * (self.max_reach - (p - self.center).norm(dim=-1)))
        if self.shell is not None and self.reach_rules:
            off, center, r_min, r_max = self.shell
            w = (p + (R @ off) - center).norm(dim=-1)
            out += [_LENGTH_SCALE * (w - r_min), _LENGTH_SCALE * (r_max - w)]
        return torch.stack(out, dim=-1)

    def ik_seeds(self, slices: tuple[torch.Tensor, ...], n: int, seed: int = 0) -> torch.Tensor:
        """``(T, n, 7)`` DLS solutions from ``q0`` at each slice ``(t, p, R, v)``: for the planner's optimum there
        (its ascent from the ready palm, no slice skipped) and ``n - 1`` grasps of the graspable space (the same
        draws at every slice) moved to it. Unconverged ones are as far as the IK got."""
        t, p_obj, R_obj, v = (x.to(torch.float64) for x in slices)
        T = t.shape[0]
        home = self.chain.fk_pose9(self.q0[None])[0]
        plan = self.planner.with_search_options(prune_slices=False, slice_stride=1).plan(
            t, p_obj, R_obj, v, home
        )
        etas = plan.slice_eta.to(torch.float64)[:, None]
        if n > 1:
            if (n, seed) not in self._grasps:  # the same draws for every throw
                self._grasps[(n, seed)] = self.planner.grasp_samples(4 * n, seed=seed)[: n - 1]
            g = self._grasps[(n, seed)]
            moved = self.planner.moved_samples(g, p_obj.numpy(), R_obj.numpy())
            etas = torch.cat([etas, torch.from_numpy(moved)], dim=1)
        etas = etas.reshape(-1, 9)
        R = gram_schmidt(etas[:, 3:6], etas[:, 6:9])
        q = self.ik.dls_step(self.q0.expand(etas.shape[0], 7).clone(), etas[:, :3], R, iters=_IK_ITERS)
        return q.reshape(T, -1, 7)

    def search(
        self, slices: tuple[torch.Tensor, ...], t_start: float, lead: float, speed_scale: float,
        starts: int, steps: int, lr: float, check_every: int, gen: torch.Generator, seeds: torch.Tensor | None = None,
    ) -> InTime:  # fmt: skip
        """Whether a catch exists in time on the slices ``(t, p, R, v)`` of :func:`true_flight_slices` for an arm
        that leaves ``q0`` at ``t_start`` (see the module docstring); ``seeds (T, k, 7)``: configurations to start
        from at each slice (:meth:`ik_seeds`, clamped into the boxes), k < ``starts``."""
        t, p_obj, R_obj, v = (x.to(torch.float64) for x in slices)
        budget = t - t_start - lead
        keep = budget >= 0.0
        if not bool(keep.any()):
            return InTime(False)
        t, p_obj, R_obj, v, budget = t[keep], p_obj[keep], R_obj[keep], v[keep], budget[keep]
        S = t.shape[0]
        reach = (self.vmax * speed_scale)[None] * budget[:, None]  # (S, 7)
        lo = torch.maximum(self.lower, self.q0 - reach)[:, None]
        hi = torch.minimum(self.upper, self.q0 + reach)[:, None]
        width = (hi - lo).clamp_min(1e-12)
        # starts uniform in each box, the first one at q0 itself, then the seeds
        u0 = torch.rand(S, starts, 7, generator=gen, dtype=torch.float64) * 0.96 + 0.02
        u0[:, 0] = ((self.q0 - lo[:, 0]) / width[:, 0]).clamp(0.02, 0.98)
        if seeds is not None:
            k = seeds.shape[1]
            u0[:, 1 : 1 + k] = ((seeds[keep] - lo) / width).clamp(_EDGE, 1.0 - _EDGE)
        z = torch.logit(u0).requires_grad_(True)
        opt = torch.optim.Adam([z], lr=lr)
        for step in range(1, steps + 1):
            q = lo + width * torch.sigmoid(z)
            m = self.margins(q, p_obj, R_obj, v)
            soft = -_SOFTMIN_TEMPERATURE * torch.logsumexp(-m / _SOFTMIN_TEMPERATURE, dim=-1)
            if step % check_every == 0 or step == steps or step == 1:
                hit = self._confirmed(q.detach(), m.detach().min(dim=-1).values, t, p_obj, R_obj, v, budget,
                                      speed_scale)  # fmt: skip
                if hit is not None:
                    return hit
            opt.zero_grad()
            (-soft.clamp_max(1.0)).sum().backward()  # a pose with every margin >= 1 needs no more
            opt.step()
        return InTime(False)

    def _confirmed(
        self, q: torch.Tensor, worst: torch.Tensor, t: torch.Tensor, p_obj: torch.Tensor, R_obj: torch.Tensor,
        v: torch.Tensor, budget: torch.Tensor, speed_scale: float,
    ) -> InTime | None:  # fmt: skip
        """Of the configurations whose every margin holds, the one with the most time to spare (the time left less
        the slowest joint's need) that the planner's own rule accepts."""
        ok = worst >= 0.0
        if not bool(ok.any()):
            return None
        need = ((q - self.q0).abs() / (self.vmax * speed_scale)).amax(dim=-1)  # (S, N)
        spare = budget[:, None] - need
        idx = torch.nonzero(ok)
        for s, n in idx[torch.argsort(spare[ok], descending=True, stable=True)].tolist():
            eta = self.chain.fk_pose9(q[s, n][None])[0]
            failed = self.planner.pose_figures(eta, p_obj[s], R_obj[s], v[s]).failed
            if not (set(failed) - (set() if self.reach_rules else {"reach", "shell"})):
                return InTime(True, float(t[s]), float(need[s, n]), float(budget[s]))
        return None


def _run_records(out_dir: Path, seed: int) -> dict[tuple[str, int], str] | None:
    """The outcomes of the catching run in ``out_dir`` (:func:`~eval.compare_catching.load_run`), if it holds one;
    a run of another seed than ``seed`` raises ``ConfigError``."""
    if not ((out_dir / "metrics.json").is_file() and (out_dir / "throws.jsonl").is_file()):
        return None
    metrics, outcomes, _, _ = load_run(out_dir)
    run_seed = metrics.get("seed")
    if run_seed != seed:
        raise ConfigError(
            f"the catching run in {out_dir} is of seed {run_seed}, this search of seed {seed}: pass --seed {run_seed} "
            "or another --out_dir"
        )
    return outcomes


def _scale_key(scale: float) -> str:
    return f"{scale:g}"


def search_throw(
    cfg: CatchCeilingConfig, runner: ThrowRunner, searches: dict[str, CeilingSearch], name: str, i: int
) -> dict[str, Any]:
    """The row of throw ``i`` of object ``name`` in ``throws.jsonl`` (without the catching run's outcome):
    whether it is counted, when the arm may leave the posture and, per speed scale, the search's
    :class:`InTime`. ``searches`` holds each object's :class:`CeilingSearch`, made on its first throw."""
    env, catcher = runner.parts(name)
    if name not in searches:
        searches[name] = CeilingSearch(
            catcher.ik, catcher.planner, catcher.cfg, catcher.home, cfg.reach_rules
        )
    search = searches[name]
    init, _ = runner.throw_init(name, i)
    env.set_next_throw(init)
    env.reset()
    flight = env.free_flight(max_time=cfg.classify.max_time + cfg.classify.hold_time)
    catcher.reset(env.arm_qpos())
    slices = true_flight_slices(catcher.cfg, flight, grasp_point=catcher.planner.grasp_point)
    row: dict[str, Any] = {"object": name, "index": i, "counted": bool(catcher.catchable(flight, slices))}
    t_start = first_plan_time(flight, catcher.cfg)
    row["t_start"] = t_start
    gen = search_generator(cfg.search_seed, name, i)
    seeds = (
        None if t_start is None or slices is None else search.ik_seeds(slices, cfg.ik_seeds, cfg.search_seed)
    )
    for scale in cfg.speed_scales:
        res = InTime(False)
        if seeds is not None:
            res = search.search(slices, t_start, cfg.lead, scale, cfg.starts, cfg.steps, cfg.lr,
                                cfg.check_every, gen, seeds)  # fmt: skip
        row[_scale_key(scale)] = dataclasses.asdict(res)
    return row


class CeilingModule(CatchModule):
    """The Lightning predict loop of :func:`~eval.catching.predict_records` with each throw's record its
    :func:`search_throw` row (each process keeps one :class:`CeilingSearch` per object)."""

    def __init__(self, cfg: CatchCeilingConfig, jobs: list[tuple[str, int]], throw_dir: Path) -> None:
        super().__init__(cfg, jobs, throw_dir)
        self.searches: dict[str, CeilingSearch] = {}

    def threads(self) -> int:
        """The cores shared among the processes: the search's batched kinematics use them."""
        return max(1, (os.cpu_count() or 1) // self.cfg.workers)

    def record(self, runner: ThrowRunner, name: str, index: int) -> dict[str, Any]:
        return search_throw(self.cfg, runner, self.searches, name, index)


def run(cfg: CatchCeilingConfig) -> dict[str, Any]:
    """Search every throw of ``cfg`` (``workers`` processes of the Lightning predict loop, as ``eval.catching``);
    write ``cfg.out_dir/ceiling`` and return the metrics."""
    t0 = time.perf_counter()
    outcomes = _run_records(Path(cfg.out_dir), cfg.seed)
    out = Path(cfg.out_dir) / "ceiling"
    out.mkdir(parents=True, exist_ok=True)
    jobs = [(name, i) for name in cfg.object_list for i in range(cfg.throws)]
    rows = predict_records(cfg, jobs, out / "throws", CeilingModule)
    for row in rows:
        key = (row["object"], row["index"])
        if outcomes is not None and key in outcomes:  # a run of other objects or fewer throws has none
            row["outcome"] = outcomes[key]
    write_text(out / "throws.jsonl", "".join(json.dumps(r) + "\n" for r in rows))
    metrics = _metrics(cfg, rows, time.perf_counter() - t0)
    plot(out / "ceiling.png", cfg, rows)
    emit_metrics(out, metrics)
    return metrics


def plot(path: Path, cfg: CatchCeilingConfig, rows: list[dict[str, Any]]) -> None:
    """``ceiling.png``: per object, the share of counted throws with a catch in time at each speed scale, and
    the share the catching run caught (with one)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = cfg.object_list
    bars: list[tuple[str, list[float]]] = []
    for scale in cfg.speed_scales:
        k = _scale_key(scale)
        bars.append(
            (f"catch in time, limits x{k}", [_share(rows, n, lambda r, k=k: r[k]["found"]) for n in names])
        )
    if any("outcome" in r for r in rows):
        bars.append(
            (
                "caught (eval.catching)",
                [
                    _share([r for r in rows if "outcome" in r], n, lambda r: r["outcome"] == "success")
                    for n in names
                ],
            )
        )
    fig, ax = plt.subplots(figsize=(1.6 * len(names) + 2.5, 3.6))
    width = 0.8 / len(bars)
    x = np.arange(len(names))
    for j, (label, values) in enumerate(bars):
        ax.bar(x + (j - (len(bars) - 1) / 2) * width, values, width, label=label)
    ax.axhline(0.9, color="k", lw=0.8, ls="--", label="issue target 0.9")
    ax.set_xticks(x, names)
    ax.set_ylim(0, 1.25)
    ax.set_ylabel("share of counted throws")
    ax.set_title(
        f"seed {cfg.seed}, {cfg.catcher.limits.velocity_preset} limits, from the ready posture", fontsize=9
    )
    ax.legend(fontsize=7, loc="upper center", ncol=len(bars) + 1)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def _share(rows: list[dict[str, Any]], name: str, pred: Any) -> float:
    counted = [r for r in rows if r["object"] == name and r["counted"]]
    return sum(bool(pred(r)) for r in counted) / len(counted) if counted else math.nan  # nan: no bar


def _metrics(cfg: CatchCeilingConfig, rows: list[dict[str, Any]], wall: float) -> dict[str, Any]:
    m: dict[str, Any] = {
        "seed": cfg.seed, "throws": cfg.throws, "velocity_preset": cfg.catcher.limits.velocity_preset,
        "lead": cfg.lead, "reach_rules": cfg.reach_rules, "starts": cfg.starts, "ik_seeds": cfg.ik_seeds, "steps": cfg.steps, "speed_scales": cfg.speed_scales,
    }  # fmt: skip
    groups = {name: [r for r in rows if r["object"] == name] for name in cfg.object_list}
    groups["overall"] = rows
    for key, rs in groups.items():
        counted = [r for r in rs if r["counted"]]
        entry: dict[str, Any] = {"counted": len(counted), "excluded_unreachable": len(rs) - len(counted)}
        for scale in cfg.speed_scales:
            k = _scale_key(scale)
            n = sum(r[k]["found"] for r in counted)
            entry[f"in_time_x{k}"] = n
            entry[f"ceiling_x{k}"] = n / len(counted) if counted else None
            entry[f"in_time_but_excluded_x{k}"] = sum(r[k]["found"] for r in rs if not r["counted"])
        if any("outcome" in r for r in rs):
            k = _scale_key(cfg.speed_scales[0])
            by = Counter((r["outcome"], r[k]["found"]) for r in rs if "outcome" in r)
            entry["outcome_by_in_time"] = {
                o: {"in_time": by[(o, True)], "not_in_time": by[(o, False)]}
                for o in sorted({o for o, _ in by}, key=str)
            }
        m[key] = entry
    m["wall_s"] = wall
    return m


def main(argv: list[str] | None = None) -> dict[str, Any]:
    cfg = config.parse_cli(CatchCeilingConfig, argv, prog="python -m eval.catch_ceiling", description=__doc__)
    print(f"eval.catch_ceiling: {len(cfg.object_list)} object(s) x {cfg.throws} throws", file=sys.stderr)
    return run(cfg)


if __name__ == "__main__":
    main()
