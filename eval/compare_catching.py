"""Compare two closed-loop catching runs throw by throw: ``python -m eval.compare_catching RUN_A RUN_B``.

Two runs of ``python -m eval.catching`` with the same seed throw the same throws (the throw, the
measurement noise and the aim come from ``(seed, object, index)``), so a change is judged on the pairs,
not on two success rates whose counted sets differ: per object and overall, the throws counted in both
runs (neither excluded as unreachable), the successes of each, the throws only one of them caught, and
the exact McNemar p-value of those discordant pairs (the chance of a split at least that uneven if the
change did nothing). A difference of a few throws in 150 is usually within it; the outcome transitions
(``success -> bounced``, ...) say where the change acted.

Where the runs record which way each throw met the hand (``contact_velocity_palm``), ``contact_direction`` counts
the throws counted in both by direction, in each run (``{"a": {direction: {throws, success, bounced}}, "b": ...}``;
each run's throws by their own direction): whether a change moved where objects meet the hand. Where they record
which part of the hand each throw touched first (``first_contact_parts``), ``first_touch`` counts them the same way
(palm, finger, thumb, or several at once).

Each run's ``config.yaml`` (written by ``eval.catching``) is compared too: ``config_diff`` lists every
setting that differs (``{key: [a, b]}``, output and logging options left out), so that a comparison says
what changed between the runs and not only what the runs were named. ``catcher.motion.servo_lead`` is the lead
that ran: ``servo_feedforward`` sets it from the servo's gains (``servo_lag(servo_kp, servo_damping_ratio)``) and
leaves the configured 0 in ``config.yaml``.

Writes ``comparison.json`` in ``--out_dir`` (default: RUN_B) and prints it as the last stdout line.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
from pathlib import Path
from typing import Any

import yaml

from eval.common import count_by_kind, mcnemar_exact_p, settings_diff, wilson_interval
from torchcatch.catching.online import CONTACT_DIRECTIONS, FIRST_TOUCHES, contact_direction, first_touch
from torchcatch.config import flat_keys
from torchcatch.exceptions import ConfigError, DataError
from torchcatch.io import read_json, write_json
from torchcatch.sim.robot import servo_lag

_ByThrow = dict[tuple[str, int], str]  # {(object, index): an outcome, a direction or a first touch}


def load_run(
    run: str | Path,
) -> tuple[dict[str, Any], _ByThrow, _ByThrow, _ByThrow]:
    """``(metrics, {(object, index): outcome}, {(object, index): direction}, {(object, index): first touch})`` of an
    ``eval.catching`` output folder. The directions (:func:`~torchcatch.catching.online.contact_direction`) are
    those of the throws whose records hold ``contact_velocity_palm``, the first touches
    (:func:`~torchcatch.catching.online.first_touch`) those of the ones that hold ``first_contact_parts`` (runs
    before they were recorded: none).

    Raises:
        DataError: no ``metrics.json`` or ``throws.jsonl`` there, or a record without object, index or outcome.
    """
    run = Path(run)
    files = run / "metrics.json", run / "throws.jsonl"
    missing = [f.name for f in files if not f.is_file()]
    if missing:
        raise DataError(f"{run}: not an eval.catching run (missing {', '.join(missing)})")
    metrics = read_json(files[0])
    outcomes: _ByThrow = {}
    directions: _ByThrow = {}
    touches: _ByThrow = {}
    for n, line in enumerate(files[1].read_text().splitlines(), 1):
        if not line.strip():
            continue
        rec = json.loads(line)
        if not all(k in rec for k in ("object", "index", "outcome")):
            raise DataError(f"{files[1]}:{n}: a throw record needs 'object', 'index' and 'outcome'")
        key = (rec["object"], int(rec["index"]))
        outcomes[key] = rec["outcome"]
        if rec.get("contact_velocity_palm") is not None:
            directions[key] = contact_direction(rec["contact_velocity_palm"])
        if rec.get("first_contact_parts"):
            touches[key] = first_touch(rec["first_contact_parts"])
    return metrics, outcomes, directions, touches


def config_diff(run_a: str | Path, run_b: str | Path) -> dict[str, list[Any]] | None:
    """``{dotted key: [value in A, value in B]}`` of the settings that differ between the runs' ``config.yaml``;
    None when a run has none (written by ``eval.catching`` since it records its config)."""
    paths = Path(run_a) / "config.yaml", Path(run_b) / "config.yaml"
    if not all(p.is_file() for p in paths):
        return None
    fa, fb = (flat_keys(yaml.safe_load(p.read_text()) or {}) for p in paths)
    for flat in (fa, fb):  # the lead that ran: servo_feedforward sets it from the servo's gains
        if flat.get("servo_feedforward"):
            kp, ratio = flat.get("servo_kp", 1000.0), flat.get("servo_damping_ratio", 1.0)
            flat["catcher.motion.servo_lead"] = servo_lag(kp, ratio)
    return settings_diff(fa, fb)


def _paired(a: dict[tuple[str, int], str], b: dict[tuple[str, int], str], keys: list) -> dict[str, Any]:
    both = [k for k in keys if a[k] != "unreachable" and b[k] != "unreachable"]
    ok_a = sum(a[k] == "success" for k in both)
    ok_b = sum(b[k] == "success" for k in both)
    only_a = sum(a[k] == "success" and b[k] != "success" for k in both)
    only_b = sum(b[k] == "success" and a[k] != "success" for k in both)
    return {
        "counted_in_both": len(both),
        "successes_a": ok_a,
        "successes_b": ok_b,
        "rate_a_ci95": wilson_interval(ok_a, len(both)),
        "rate_b_ci95": wilson_interval(ok_b, len(both)),
        "only_a": only_a,
        "only_b": only_b,
        "mcnemar_p": mcnemar_exact_p(only_a, only_b),
    }


def compare(run_a: str | Path, run_b: str | Path) -> dict[str, Any]:
    """The paired comparison of two runs (see the module docstring).

    Raises:
        DataError: a run folder without its outputs.
        ConfigError: the runs threw different throws (another seed, or no throw in common).
    """
    ma, a, da, ta = load_run(run_a)
    mb, b, db, tb = load_run(run_b)
    if ma.get("seed") != mb.get("seed"):
        raise ConfigError(
            f"the runs threw different throws: seed {ma.get('seed')!r} ({run_a}) and {mb.get('seed')!r} "
            f"({run_b}); compare runs of the same seed"
        )
    keys = sorted(set(a) & set(b))
    if not keys:
        raise ConfigError(f"{run_a} and {run_b} have no throw (object, index) in common")
    objects = sorted({k[0] for k in keys})
    transitions = collections.Counter(f"{a[k]} -> {b[k]}" for k in keys if a[k] != b[k])
    both = [k for k in keys if a[k] != "unreachable" and b[k] != "unreachable"]
    return {
        "run_a": str(run_a),
        "run_b": str(run_b),
        "seed": ma.get("seed"),
        "throws_in_common": len(keys),
        "overall": _paired(a, b, keys),
        "per_object": {o: _paired(a, b, [k for k in keys if k[0] == o]) for o in objects},
        "excluded_a_only": sum(a[k] == "unreachable" and b[k] != "unreachable" for k in keys),
        "excluded_b_only": sum(b[k] == "unreachable" and a[k] != "unreachable" for k in keys),
        "transitions": dict(transitions.most_common()),
        "contact_direction": (
            {
                "a": count_by_kind(((da[k], a[k]) for k in both if k in da), CONTACT_DIRECTIONS),
                "b": count_by_kind(((db[k], b[k]) for k in both if k in db), CONTACT_DIRECTIONS),
            }
            if da or db
            else None
        ),
        "first_touch": (
            {
                "a": count_by_kind(((ta[k], a[k]) for k in both if k in ta), FIRST_TOUCHES),
                "b": count_by_kind(((tb[k], b[k]) for k in both if k in tb), FIRST_TOUCHES),
            }
            if ta or tb
            else None
        ),
        "config_diff": config_diff(run_a, run_b),
    }


def _table(c: dict[str, Any]) -> str:
    rows = [("", "counted", "A", "B", "only A", "only B", "p")]
    for name, r in [*c["per_object"].items(), ("overall", c["overall"])]:
        rows.append((name, *(str(r[k]) for k in ("counted_in_both", "successes_a", "successes_b", "only_a", "only_b")),
                     f"{r['mcnemar_p']:.3f}"))  # fmt: skip
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(x.rjust(w) for x, w in zip(r, widths, strict=True)) for r in rows)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(prog="python -m eval.compare_catching", description=__doc__.split("\n\n")[0])
    ap.add_argument("run_a", help="output folder of the first eval.catching run (the baseline)")
    ap.add_argument("run_b", help="output folder of the second run (the change)")
    ap.add_argument("--out_dir", default=None, help="where comparison.json goes (default: RUN_B)")
    args = ap.parse_args(argv)
    c = compare(args.run_a, args.run_b)
    diff = c["config_diff"]
    if diff is None:
        print("config: not compared (a run without config.yaml)", file=sys.stderr)
    else:
        changed = ", ".join(f"{k}: {va!r} -> {vb!r}" for k, (va, vb) in diff.items())
        print(f"config: {changed or 'the same'}", file=sys.stderr)
    print(_table(c), file=sys.stderr)
    for key, kinds, what in (("contact_direction", CONTACT_DIRECTIONS, "met the hand"),
                             ("first_touch", FIRST_TOUCHES, "touched first")):  # fmt: skip
        if c[key] is not None:
            ca, cb = c[key]["a"], c[key]["b"]
            met = ", ".join(
                f"{d} {ca[d]['throws']}/{ca[d]['bounced']} -> {cb[d]['throws']}/{cb[d]['bounced']}"
                for d in kinds
            )
            print(f"{what} (throws/bounced, A -> B): {met}", file=sys.stderr)
    out = Path(args.out_dir if args.out_dir is not None else args.run_b)
    write_json(out / "comparison.json", c)  # not metrics.json: RUN_B's own metrics stay as they are
    print(json.dumps(c), flush=True)
    return c


if __name__ == "__main__":
    main()
