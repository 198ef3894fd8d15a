"""Paired comparison of two catching runs, and the interval and test behind it."""

from __future__ import annotations

import json
import math

import pytest

from eval.common import mcnemar_exact_p, wilson_interval
from torchcatch.exceptions import ConfigError, DataError


def test_wilson_interval_matches_the_closed_form_and_stays_in_0_1():
    lo, hi = wilson_interval(5, 10)
    assert lo == pytest.approx(0.2366, abs=1e-4) and hi == pytest.approx(0.7634, abs=1e-4)
    assert wilson_interval(0, 10) == (0.0, pytest.approx(0.2775, abs=1e-4))  # not empty at 0 ...
    assert wilson_interval(10, 10) == (pytest.approx(0.7225, abs=1e-4), 1.0)  # ... nor at n
    assert wilson_interval(0, 0) is None
    # it narrows as 1 / sqrt(n)
    w = [hi - lo for lo, hi in (wilson_interval(n // 2, n) for n in (100, 400))]
    assert w[0] / w[1] == pytest.approx(2.0, rel=0.02)
    with pytest.raises(ValueError, match="0 <= successes <= n"):
        wilson_interval(3, 2)


def test_mcnemar_exact_p_is_the_two_sided_binomial_test_of_the_discordant_pairs():
    assert mcnemar_exact_p(5, 0) == pytest.approx(2 * 0.5**5)
    assert mcnemar_exact_p(0, 5) == mcnemar_exact_p(5, 0)
    assert mcnemar_exact_p(7, 2) == pytest.approx(2 * (1 + 9 + 36) / 2**9)
    assert mcnemar_exact_p(3, 3) == 1.0 and mcnemar_exact_p(0, 0) == 1.0
    # by brute force: the probability of a split at least as uneven as 8 vs 3 under p = 1/2
    n = 11
    probs = [math.comb(n, i) / 2**n for i in range(n + 1)]
    assert mcnemar_exact_p(8, 3) == pytest.approx(sum(p for i, p in enumerate(probs) if min(i, n - i) <= 3))
    with pytest.raises(ValueError, match="counts >= 0"):
        mcnemar_exact_p(-1, 2)


def _run(path, seed, outcomes, velocities=None, parts=None):
    path.mkdir()
    (path / "metrics.json").write_text(json.dumps({"seed": seed, "success_rate_overall": 0.5}))
    v, touched = velocities or {}, parts or {}
    lines = [
        json.dumps(
            {
                "object": o,
                "index": i,
                "outcome": out,
                "contact_velocity_palm": v.get((o, i)),
                "first_contact_parts": touched.get((o, i)),
            }
        )  # fmt: skip
        for (o, i), out in outcomes.items()
    ]
    (path / "throws.jsonl").write_text("\n".join(lines) + "\n")


def test_compare_pairs_the_throws_counted_in_both_and_names_what_changed(tmp_path):
    from eval.compare_catching import compare, main

    a = {("bottle", 0): "success", ("bottle", 1): "bounced", ("bottle", 2): "unreachable",
         ("box", 0): "success", ("box", 1): "late", ("box", 2): "success"}  # fmt: skip
    b = {("bottle", 0): "success", ("bottle", 1): "success", ("bottle", 2): "success",
         ("box", 0): "limits", ("box", 1): "success", ("box", 2): "unreachable"}  # fmt: skip
    _run(tmp_path / "a", 7, a)
    _run(tmp_path / "b", 7, b)
    c = compare(tmp_path / "a", tmp_path / "b")
    assert c["throws_in_common"] == 6
    # bottle 2 (excluded in A) and box 2 (excluded in B) are left out of the pairs
    assert c["overall"]["counted_in_both"] == 4
    assert (c["overall"]["successes_a"], c["overall"]["successes_b"]) == (2, 3)
    assert (c["overall"]["only_a"], c["overall"]["only_b"]) == (1, 2)
    assert c["overall"]["mcnemar_p"] == pytest.approx(1.0)
    assert c["per_object"]["bottle"]["only_b"] == 1 and c["per_object"]["box"]["only_a"] == 1
    assert c["excluded_a_only"] == 1 and c["excluded_b_only"] == 1
    assert c["transitions"]["bounced -> success"] == 1 and "success -> success" not in c["transitions"]
    assert c["contact_direction"] is None  # neither run recorded which way the throws met the hand
    assert c["first_touch"] is None  # nor what they touched first
    before = (tmp_path / "b" / "metrics.json").read_text()
    main([str(tmp_path / "a"), str(tmp_path / "b")])
    assert json.loads((tmp_path / "b" / "comparison.json").read_text())["overall"] == json.loads(
        json.dumps(c["overall"])
    )
    assert (tmp_path / "b" / "metrics.json").read_text() == before  # the run's own metrics untouched


def test_compare_refuses_runs_of_other_throws_or_without_outputs(tmp_path):
    from eval.compare_catching import compare

    _run(tmp_path / "a", 1000, {("bottle", 0): "success"})
    _run(tmp_path / "b", 2000, {("bottle", 0): "success"})
    _run(tmp_path / "c", 1000, {("box", 0): "success"})
    with pytest.raises(ConfigError, match="different throws: seed 1000 .* and 2000"):
        compare(tmp_path / "a", tmp_path / "b")
    with pytest.raises(ConfigError, match="no throw .* in common"):
        compare(tmp_path / "a", tmp_path / "c")
    (tmp_path / "d").mkdir()
    with pytest.raises(DataError, match="not an eval.catching run .*metrics.json, throws.jsonl"):
        compare(tmp_path / "a", tmp_path / "d")
    (tmp_path / "e").mkdir()
    (tmp_path / "e" / "metrics.json").write_text("{}")
    (tmp_path / "e" / "throws.jsonl").write_text('{"object": "bottle"}\n')
    with pytest.raises(DataError, match="throws.jsonl:1: a throw record needs"):
        compare(tmp_path / "a", tmp_path / "e")


def test_compare_names_the_settings_that_differ_between_the_runs_configs(tmp_path):
    from eval.catching import CatchingEvalConfig
    from eval.compare_catching import compare
    from torchcatch import config

    outcomes = {("bottle", 0): "success"}
    for name, overrides in (
        ("a", {"out_dir": "runs/a", "workers": 1}),
        ("b", {"out_dir": "runs/b", "workers": 2, "catcher": {"follow_late": 0.1}, "close_lead": {"box": 0.04}}),
    ):  # fmt: skip
        _run(tmp_path / name, 1000, outcomes)
        cfg = config.from_dict(CatchingEvalConfig, overrides)
        (tmp_path / name / "config.yaml").write_text(config.dump(cfg))
    c = compare(tmp_path / "a", tmp_path / "b")
    # output folders and worker counts do not change what is caught: not listed
    assert c["config_diff"] == {"catcher.follow_late": [0.0, 0.1], "close_lead.box": [None, 0.04]}
    assert compare(tmp_path / "a", tmp_path / "a")["config_diff"] == {}
    (tmp_path / "a" / "config.yaml").unlink()  # a run from before config.yaml was written
    assert compare(tmp_path / "a", tmp_path / "b")["config_diff"] is None


def test_config_diff_compares_the_servo_lead_that_ran_not_the_configured_zero(tmp_path):
    """``servo_feedforward`` sets the lead from the servo's gains and leaves 0 in config.yaml: against a run with
    the same lead set by hand, only the switch differs; against one without a lead, the lead differs too."""
    from eval.catching import CatchingEvalConfig
    from eval.compare_catching import config_diff
    from torchcatch import config
    from torchcatch.sim.robot import servo_lag

    lead = servo_lag(3000.0)
    for name, overrides in (
        ("ff", {"servo_kp": 3000.0, "servo_feedforward": True}),
        ("hand", {"servo_kp": 3000.0, "catcher": {"motion": {"servo_lead": lead}}}),
    ):  # fmt: skip
        _run(tmp_path / name, 1000, {("bottle", 0): "success"})
        cfg = config.from_dict(CatchingEvalConfig, overrides)
        (tmp_path / name / "config.yaml").write_text(config.dump(cfg))
    assert config_diff(tmp_path / "ff", tmp_path / "hand") == {"servo_feedforward": [True, False]}
    _run(tmp_path / "none", 1000, {("bottle", 0): "success"})  # no lead at all
    (tmp_path / "none" / "config.yaml").write_text(config.dump(config.from_dict(CatchingEvalConfig, {})))
    diff = config_diff(tmp_path / "ff", tmp_path / "none")
    assert diff["catcher.motion.servo_lead"] == [lead, 0.0] and diff["servo_feedforward"] == [True, False]


def test_compare_counts_which_way_the_throws_counted_in_both_met_the_hand(tmp_path):
    from eval.compare_catching import compare

    tips, wrist, head_on = [-2.0, 0.0, 2.5], [-2.0, 0.0, -2.5], [-3.0, 0.0, 0.0]
    a = {("box", 0): "bounced", ("box", 1): "success", ("box", 2): "success", ("box", 3): "unreachable"}
    b = {("box", 0): "success", ("box", 1): "success", ("box", 2): "bounced", ("box", 3): "success"}
    va = {("box", 0): tips, ("box", 1): head_on, ("box", 2): wrist, ("box", 3): tips}
    vb = {("box", 0): wrist, ("box", 1): head_on, ("box", 2): wrist, ("box", 3): tips}
    _run(tmp_path / "a", 3, a, va)
    _run(tmp_path / "b", 3, b, vb)
    met = compare(tmp_path / "a", tmp_path / "b")["contact_direction"]
    # box 3 is excluded in A, so left out of both; each run's throws by their own direction
    assert met["a"]["toward_tips"] == {"throws": 1, "success": 0, "bounced": 1}
    assert met["b"]["toward_tips"] == {"throws": 0, "success": 0, "bounced": 0}
    assert met["b"]["toward_wrist"] == {"throws": 2, "success": 1, "bounced": 1}
    assert met["a"]["head_on"] == met["b"]["head_on"] == {"throws": 1, "success": 1, "bounced": 0}


def test_compare_counts_what_the_throws_counted_in_both_touched_first(tmp_path, capsys):
    from eval.compare_catching import compare, main

    a = {("box", 0): "bounced", ("box", 1): "success", ("box", 2): "unreachable", ("box", 3): "late"}
    b = {("box", 0): "success", ("box", 1): "success", ("box", 2): "success", ("box", 3): "late"}
    pa = {("box", 0): ["thumb"], ("box", 1): ["finger", "palm"], ("box", 2): ["thumb"]}  # box 3: no contact
    pb = {("box", 0): ["finger"], ("box", 1): ["finger", "palm"], ("box", 2): ["thumb"]}
    _run(tmp_path / "a", 3, a, parts=pa)
    _run(tmp_path / "b", 3, b, parts=pb)
    touched = compare(tmp_path / "a", tmp_path / "b")["first_touch"]
    # box 2 is excluded in A, so left out of both; each run's throws by what they touched first
    assert touched["a"]["thumb"] == {"throws": 1, "success": 0, "bounced": 1}
    assert touched["b"]["thumb"]["throws"] == 0 and touched["b"]["finger"] == {
        "throws": 1,
        "success": 1,
        "bounced": 0,
    }
    assert touched["a"]["several"] == touched["b"]["several"] == {"throws": 1, "success": 1, "bounced": 0}
    main([str(tmp_path / "a"), str(tmp_path / "b")])
    assert "touched first (throws/bounced, A -> B): palm 0/0 -> 0/0, finger 0/0 -> 1/0, thumb 1/1 -> 0/0" in (
        capsys.readouterr().err
    )
