"""Why one throw was caught or missed: ``python -m eval.trace_throw --config configs/eval/catching.yaml
--object NAME --index I [--seed S]``.

Runs throw ``index`` of ``object`` as ``eval.catching`` runs it with the same config and seed (its record is that
throw's line of ``throws.jsonl``), with the online loop's :class:`~torchcatch.catching.online.LoopTrace` on, and
holds each target against the throw's true flight (the free flight without the robot,
:meth:`~torchcatch.sim.catching_env.CatchingEnv.free_flight`). Writes in ``out_dir/trace/<object>_<index>``
(:func:`trace_dir`; ``out_dir`` is the catching config's, so a trace of a run's throw sits next to that run's
results and never overwrites them):

* ``trace.json``: the record, every decision of the loop (time, kind, the target's t* and the error of the
  forecast object pose at t* it was set on, against the true flight) and the summary;
* ``trace.png``: over the throw, the commanded palm's distance and angle from its target, the forecast errors of
  the targets' object poses, and the decisions, with t* and the first hand contact;
* ``closeup.png`` (``closeup``, on by default; ``MUJOCO_GL=egl``): the hand from the side and from in front of
  the palm, from 30 ms before the first hand contact (t* without one) to 90 ms after, with the object as it
  really came (how it met the hand: the part it struck, the fingers closing);
* ``metrics.json``: the summary (printed as the last line).

The summary says what the throw's outcome was decided by: how many targets were set and when the last one
was (its lead before t*), how far off the forecast it was set on was, how many later plans were feasible but
not in time, why ``follow_object`` did not move the target (``follow_outcomes``) and, for the corrections the
planner's test refused, which of its rules they broke (``follow_infeasible_by``: grasp or reach threshold, palm
cone, wrist shell).
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import torch

from eval.catching import CatchingEvalConfig, ThrowRunner
from eval.common import emit_metrics
from torchcatch import config
from torchcatch.catching.online import DECISIONS, FOLLOW_OUTCOMES, LoopTrace
from torchcatch.catching.planner import POSE_RULES
from torchcatch.exceptions import ConfigError
from torchcatch.geometry.rotations import quat_slerp, quat_to_matrix, rotation_angle_between
from torchcatch.io import atomic_path, write_json


@dataclasses.dataclass
class TraceThrowConfig(CatchingEvalConfig):
    """:class:`~eval.catching.CatchingEvalConfig` (the same file) and the throw to trace (written under its ``out_dir``,
    :func:`trace_dir`).

    Attributes:
        index: the throw's index among ``object``'s throws of the seed (``throws.jsonl``'s ``index``).
        closeup: also write ``closeup.png`` (:func:`closeup`).
    """

    index: int = 0
    closeup: bool = True

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.object is None:
            raise ConfigError("key 'object': the throw to trace needs its object (--object NAME)")
        if isinstance(self.index, bool) or not isinstance(self.index, int) or self.index < 0:
            raise ConfigError(f"key 'index': expected an int >= 0, got {self.index!r}")


def true_pose_at(flight: Any, t: float) -> tuple[np.ndarray, np.ndarray]:
    """The true flight's position ``(3,)`` and rotation ``(3, 3)`` at ``t`` (linear and slerp between its steps).

    Raises:
        ValueError: ``t`` outside the flight.
    """
    ts = np.asarray(flight.t, dtype=np.float64)
    if not ts[0] - 1e-9 <= t <= ts[-1] + 1e-9:
        raise ValueError(f"t = {t:.4f} s is outside the true flight ({ts[0]:.4f}-{ts[-1]:.4f} s)")
    i = int(np.clip(np.searchsorted(ts, t) - 1, 0, len(ts) - 2))
    u = float(np.clip((t - ts[i]) / (ts[i + 1] - ts[i]), 0.0, 1.0))
    p = (1.0 - u) * flight.pos[i] + u * flight.pos[i + 1]
    q = quat_slerp(torch.as_tensor(flight.quat[i]), torch.as_tensor(flight.quat[i + 1]), u)
    return np.asarray(p, dtype=np.float64), quat_to_matrix(q).double().numpy()


def forecast_error(
    decision: dict[str, Any], flight: Any, which: str = "object"
) -> tuple[float, float] | None:
    """How far a forecast object pose at a decision's t* is from the true flight's then: ``(cm, deg)``.

    ``which``: ``"object"``, the pose the target was set on (``object_p``, ``object_R``), or ``"newest"``, that
    measurement's forecast of it (``newest_p``, ``newest_R``, at its slice nearest t*, ``newest_t``). None without
    a target, that pose, or a t* inside the flight.
    """
    if which not in ("object", "newest"):
        raise ValueError(f"forecast_error: which must be 'object' or 'newest', got {which!r}")
    p_f, R_f = decision.get(f"{which}_p"), decision.get(f"{which}_R")
    if p_f is None or R_f is None:
        return None
    t_star = decision["t_star"] if which == "object" else decision["newest_t"]
    if not flight.t[0] <= t_star <= flight.t[-1]:
        return None  # the true free flight ends at the floor
    p, R = true_pose_at(flight, t_star)
    angle = rotation_angle_between(torch.as_tensor(R_f), torch.as_tensor(R))
    return 100.0 * float(np.linalg.norm(p_f - p)), math.degrees(float(angle))


def summarize(record: dict[str, Any], decisions: list[dict[str, Any]], errors: list[Any]) -> dict[str, Any]:
    """The trace's summary: the outcome, the decisions by kind, the targets set and the last one's lead and
    forecast error (cm, deg), and how late the plans refused after the last change were (the least late
    candidate of each, by the joint check: s over the time left)."""
    kinds = Counter(d["kind"] for d in decisions)
    follows = Counter(d["follow"] for d in decisions if "follow" in d)
    broken = Counter(rule for d in decisions for rule in d.get("follow_failed", ()))
    sets = [i for i, d in enumerate(decisions) if d["kind"] == "set"]
    changes = [i for i, d in enumerate(decisions) if d["kind"] in ("set", "followed")]
    last = changes[-1] if changes else None
    out: dict[str, Any] = {
        "object": record["object"],
        "index": record["index"],
        "outcome": record["outcome"],
        "catch_time": record["catch_time"],
        "hand_contact_time": record["hand_contact_time"],
        "palm_error_at_catch": record["palm_error_at_catch"],
        "decisions": {k: kinds.get(k, 0) for k in DECISIONS},
        "follow_outcomes": {k: follows.get(k, 0) for k in FOLLOW_OUTCOMES},
        # of the corrections refused as infeasible, how many broke each of the planner's rules
        "follow_infeasible_by": {k: broken.get(k, 0) for k in POSE_RULES},
        "targets_set": len(sets),
        "first_set_t": decisions[sets[0]]["t"] if sets else None,
        "last_change_t": decisions[last]["t"] if last is not None else None,
        "last_change_lead_s": decisions[last]["t_star"] - decisions[last]["t"] if last is not None else None,
        "last_target_forecast_error_cm": None,
        "last_target_forecast_error_deg": None,
        "first_target_forecast_error_cm": None,
        "first_target_forecast_error_deg": None,
        "refused_after_last_change": None,
    }
    after = decisions[0 if last is None else last + 1 :]
    late = [d["excess"] for d in after if d["kind"] == "not_in_time" and "excess" in d]
    if late:
        refused = sum(d["kind"] == "not_in_time" for d in after)
        q = np.percentile(late, [0, 50, 100])
        out["refused_after_last_change"] = {
            "plans": refused, "ik_converged": len(late), "excess_min_s": q[0], "excess_median_s": q[1],
            "excess_max_s": q[2],
        }  # fmt: skip
    for key, i in (("last_target", last), ("first_target", sets[0] if sets else None)):
        if i is not None and errors[i] is not None:
            out[f"{key}_forecast_error_cm"], out[f"{key}_forecast_error_deg"] = errors[i]
    return out


def plot(
    path: Path, trace: Any, decisions: list[dict[str, Any]], errors: list[Any], newest: list[Any],
    summary: dict[str, Any],
) -> None:  # fmt: skip
    """``trace.png``: palm distance and angle from the target, the targets' forecast errors, the decisions."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(8, 7.5), sharex=True)
    ticks = np.asarray(trace.ticks, dtype=np.float64).reshape(-1, 3)
    ax = axes[0]
    ax.plot(ticks[:, 0], 100 * ticks[:, 1], color="C0", label="palm (commanded) from target [cm]")
    ax2 = ax.twinx()
    ax2.plot(ticks[:, 0], ticks[:, 2], color="C1", alpha=0.7, label="angle [deg]")
    ax.set_ylabel("distance [cm]")
    ax2.set_ylabel("angle [deg]", color="C1")
    ax.legend(loc="upper right", fontsize=8)
    ax = axes[1]
    for errs, style, what in ((errors, "-", "the target's"), (newest, ":", "newest")):
        pts = [(d["t"], *e) for d, e in zip(decisions, errs, strict=True) if e is not None]
        if pts:
            a = np.array(pts)
            ax.plot(a[:, 0], a[:, 1], style, color="C2", label=f"{what} object pose at t*: position [cm]")
            ax.plot(a[:, 0], a[:, 2], style, color="C3", label=f"{what}: orientation [deg]")
    if ax.lines:
        ax.legend(loc="upper right", fontsize=7)
    ax.set_ylabel("forecast error at t*")
    ax = axes[2]
    for j, kind in enumerate(DECISIONS):
        t = [d["t"] for d in decisions if d["kind"] == kind]
        ax.plot(t, np.full(len(t), j), "|", markersize=10, label=kind)
    ax.set_yticks(range(len(DECISIONS)), DECISIONS)
    ax.set_xlabel("time since release [s]")
    for a in axes:
        a.grid(alpha=0.3)
        for t, style in ((summary["catch_time"], "--"), (summary["hand_contact_time"], ":")):
            if t is not None:
                a.axvline(t, color="k", linestyle=style, linewidth=1)
    fig.suptitle(
        f"{summary['object']} throw {summary['index']}: {summary['outcome']} "
        f"(-- t* of the last target, : first hand contact)"
    )
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


# the close-up's instants, s after the first hand contact (t* without one), and its snapshot period in ticks
CLOSEUP_OFFSETS = (-0.03, -0.015, 0.0, 0.015, 0.03, 0.06, 0.09)
_SNAPSHOT_EVERY = 3


def closeup_time(record: dict[str, Any]) -> float | None:
    """The instant the close-up centres on: the first hand contact, else t*, else None (no target)."""
    for key in ("hand_contact_time", "catch_time"):
        if record.get(key) is not None:
            return float(record[key])
    return None


def closeup(
    path: Path, env: Any, snapshots: list[tuple[float, np.ndarray]], lookat: np.ndarray, palm_R: np.ndarray,
    t0: float, title: str,
) -> None:  # fmt: skip
    """``closeup.png``: the scene at :data:`CLOSEUP_OFFSETS` after ``t0`` (the snapshots nearest them), seen from
    the palm's side (along its y axis) and from in front of it (against its normal), centred on ``lookat``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ts = np.array([t for t, _ in snapshots])
    views = (("from the side", palm_R[:, 1]), ("facing the palm", -palm_R[:, 0]))
    fig, axes = plt.subplots(len(views), len(CLOSEUP_OFFSETS), figsize=(2.4 * len(CLOSEUP_OFFSETS), 4.2))
    for j, dt in enumerate(CLOSEUP_OFFSETS):
        k = int(np.argmin(np.abs(ts - (t0 + dt))))
        for i, (name, forward) in enumerate(views):
            ax = axes[i, j]
            ax.imshow(env.render_state(snapshots[k][1], lookat, forward, width=320, height=240))
            ax.set_xticks([])
            ax.set_yticks([])
            if i == 0:
                ax.set_title(f"{1e3 * (ts[k] - t0):+.0f} ms", fontsize=9)
            if j == 0:
                ax.set_ylabel(name, fontsize=9)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)


def trace_dir(cfg: TraceThrowConfig) -> Path:
    """Where the trace of ``cfg``'s throw is written: ``out_dir/trace/<object>_<index>``."""
    return Path(cfg.out_dir) / "trace" / f"{cfg.object}_{cfg.index}"


def run(cfg: TraceThrowConfig) -> dict[str, Any]:
    """Trace the throw; returns the summary (also written to :func:`trace_dir`'s ``metrics.json``)."""
    torch.set_num_threads(1)
    runner = ThrowRunner(cfg)
    env, catcher = runner.parts(cfg.object)
    catcher.trace = LoopTrace()
    record, result = runner.run(cfg.object, cfg.index, snapshot_every=_SNAPSHOT_EVERY if cfg.closeup else 0)
    trace = catcher.trace
    flight = env.free_flight(max_time=cfg.classify.max_time + cfg.classify.hold_time)
    decisions = trace.decisions
    errors = [forecast_error(d, flight) for d in decisions]
    newest = [forecast_error(d, flight, "newest") for d in decisions]
    summary = {"seed": cfg.seed, **summarize(record, decisions, errors)}
    out = trace_dir(cfg)
    out.mkdir(parents=True, exist_ok=True)
    rows = [
        {
            "t": d["t"],
            "kind": d["kind"],
            "t_star": d.get("t_star"),
            "excess": d.get("excess"),
            "follow": d.get("follow"),
            "follow_failed": list(d["follow_failed"]) if "follow_failed" in d else None,
            "forecast_error_cm": None if e is None else e[0],
            "forecast_error_deg": None if e is None else e[1],
            "newest_error_cm": None if n is None else n[0],
            "newest_error_deg": None if n is None else n[1],
        }
        for d, e, n in zip(decisions, errors, newest, strict=True)
    ]
    write_json(out / "trace.json", {"summary": summary, "record": record, "decisions": rows})
    plot(out / "trace.png", trace, decisions, errors, newest, summary)
    t0 = closeup_time(record)
    picture = out / "closeup.png"
    picture.unlink(missing_ok=True)  # an earlier trace's
    if cfg.closeup and t0 is not None and result.snapshots:
        if catcher.target is not None:  # the last target: where the palm was sent
            p_palm, R_palm = catcher.target.p.numpy(), catcher.target.R.numpy()
        else:  # the object met the hand without a target: where the arm was commanded
            p_palm, R_palm, _ = catcher.kin.fk_jacobian(catcher.q_cmd)
        what = "first hand contact" if record.get("hand_contact_time") is not None else "t*"
        closeup(
            picture, env, result.snapshots, p_palm, R_palm, t0,
            f"{cfg.object} throw {cfg.index} (seed {cfg.seed}): {record['outcome']}; times from the {what}",
        )  # fmt: skip
    print(
        f"eval.trace_throw: {cfg.object} throw {cfg.index} (seed {cfg.seed}): {record['outcome']}; "
        f"{summary['targets_set']} target(s) set, "
        + (
            f"the last change at t = {summary['last_change_t']:.3f} s, {summary['last_change_lead_s']:.3f} s "
            f"before its t*"
            if summary["last_change_t"] is not None
            else "no target"
        )
        + (
            f", set on a forecast {summary['last_target_forecast_error_cm']:.1f} cm / "
            f"{summary['last_target_forecast_error_deg']:.0f} deg off the true pose at t*"
            if summary["last_target_forecast_error_cm"] is not None
            else ""
        )
        + f"; decisions {summary['decisions']}; follow_object {summary['follow_outcomes']}, the infeasible ones by "
        f"rule {summary['follow_infeasible_by']}; {out / 'trace.png'}"
        + (f", {picture}" if picture.is_file() else ""),
        file=sys.stderr,
    )
    emit_metrics(out, summary)
    return summary


def main(argv: list[str] | None = None) -> dict[str, Any]:
    cfg = config.parse_cli(TraceThrowConfig, argv, prog="python -m eval.trace_throw", description=__doc__)
    return run(cfg)


if __name__ == "__main__":
    main()
