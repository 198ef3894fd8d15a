"""eval.catch_ceiling: the first plan's time, the in-time search against a catch of known joints, the config."""

from __future__ import annotations

import dataclasses
import json
import math
import re
import types

import numpy as np
import pytest
import torch

from torchcatch.exceptions import ConfigError

pytest.importorskip("mujoco")

# joint offsets of the known catch from the ready posture: joint 4 the slowest, 0.35 rad
_DQ = np.array([0.25, -0.2, 0.15, -0.35, -0.1, 0.2, 0.1])


@pytest.fixture(scope="module")
def problem():
    """A planner whose only grasps lie within ~1 cm / ~1 deg of the palm pose of ``q* = q0 + _DQ``, and one slice
    with the object where that grasp puts it, flying into the palm."""
    from torchcatch.catching import CatchPlanner
    from torchcatch.catching.online import CatcherConfig
    from torchcatch.catching.planner import PlannerConfig
    from torchcatch.robot import DLSIK, IIWA_HOME, RobotChain

    chain = RobotChain.from_name("iiwa", "torchcatch_hand")
    q0 = np.asarray(IIWA_HOME, dtype=np.float64)
    q_star = q0 + _DQ
    p, R = (x[0] for x in chain.fk(torch.from_numpy(q_star)[None]))
    grip = torch.tensor([0.04, 0.0, 0.0], dtype=torch.float64)  # the object 4 cm in front of the palm
    p_obj, R_obj = p + R @ grip, R.clone()
    grasp_mean = torch.cat([-grip, torch.tensor([1.0, 0, 0, 0, 1.0, 0], dtype=torch.float64)])
    std = torch.tensor([0.01] * 3 + [0.02] * 6, dtype=torch.float64)
    grasp = (torch.ones(1), grasp_mean[None], torch.diag(std**2)[None])
    reach = (torch.ones(1), torch.cat([p, R[:, 0], R[:, 1]])[None], torch.eye(9, dtype=torch.float64)[None])
    # the grasp threshold 4.5 nats below the peak (the 9-D ellipsoid of Mahalanobis distance 3); reach anywhere
    peak = float(-0.5 * 9 * math.log(2 * math.pi) - torch.log(std).sum())
    planner = CatchPlanner(grasp, reach, PlannerConfig(palm_axis="+x", grasp_log_threshold=peak - 4.5,
                                                       reach_log_threshold=-1e6, backend="torch"))  # fmt: skip
    v = -5.0 * R[:, 0]  # into the palm (+x is its outward normal)
    cfg = CatcherConfig()
    slice_at = lambda t: (torch.tensor([t]), p_obj[None], R_obj[None], v[None])  # noqa: E731
    need = float(np.max(np.abs(_DQ) / np.asarray(cfg.limits.velocity_rad_s)))
    # the same grasps with a reach threshold no pose meets
    unreachable = CatchPlanner(grasp, reach, dataclasses.replace(planner.cfg, reach_log_threshold=1e6))
    ik = DLSIK(chain, cfg.limits, dataclasses.replace(cfg.motion.ik, rest=q0.tolist()))
    return types.SimpleNamespace(
        ik=ik, planner=planner, unreachable=unreachable, cfg=cfg, q0=q0, slice_at=slice_at, need=need
    )


def _search(
    problem, t_star, t_start=0.0, speed_scale=1.0, planner=None, reach_rules=True, ik_seeds=0, steps=200
):
    from eval.catch_ceiling import CeilingSearch

    planner = problem.planner if planner is None else planner
    search = CeilingSearch(problem.ik, planner, problem.cfg, problem.q0, reach_rules)
    slices = problem.slice_at(t_star)
    seeds = search.ik_seeds(slices, ik_seeds) if ik_seeds else None
    return search.search(slices, t_start, 0.0, speed_scale, starts=32, steps=steps, lr=0.1, check_every=10,
                         gen=torch.Generator().manual_seed(0), seeds=seeds)  # fmt: skip


def test_the_search_finds_the_catch_when_the_arm_has_the_time(problem):
    assert 0.1 < problem.need < 0.3
    res = _search(problem, t_star=problem.need + 0.2)
    assert res.found
    assert res.t_star == pytest.approx(problem.need + 0.2)
    assert res.need <= res.budget + 1e-9
    assert res.budget == pytest.approx(problem.need + 0.2)


def test_the_ik_seeds_start_on_the_catch(problem):
    from eval.catch_ceiling import CeilingSearch

    search = CeilingSearch(problem.ik, problem.planner, problem.cfg, problem.q0)
    slices = problem.slice_at(1.0)
    seeds = search.ik_seeds(slices, 4)
    assert seeds.shape == (1, 4, 7)
    # the planner's optimum (the first seed) is the grasp mean's pose, whose DLS solution is the known catch
    eta = problem.ik.chain.fk_pose9(seeds[0, :1])[0]
    assert problem.planner.pose_feasible(eta, *(x[0] for x in slices[1:]))
    # with them, the search needs no ascent step: the first check finds it
    res = _search(problem, t_star=problem.need + 0.2, ik_seeds=4, steps=1)
    assert res.found and res.need <= res.budget + 1e-9


def test_the_catch_reported_has_the_most_time_to_spare(problem):
    from eval.catch_ceiling import CeilingSearch

    search = CeilingSearch(problem.ik, problem.planner, problem.cfg, problem.q0)
    one = problem.slice_at(0.0)
    ts = torch.tensor([problem.need + 0.02, problem.need + 0.3])
    slices = (ts, *(torch.cat([x, x]) for x in one[1:]))  # the object held at the same pose at two times
    seeds = search.ik_seeds(slices, 4)
    res = search.search(slices, 0.0, 0.0, 1.0, starts=32, steps=1, lr=0.1, check_every=1,
                        gen=torch.Generator().manual_seed(0), seeds=seeds)  # fmt: skip
    assert res.found and res.t_star == pytest.approx(problem.need + 0.3)
    assert res.budget - res.need > 0.1  # the earlier slice has about 0.02 s to spare


def test_no_catch_is_found_in_a_fraction_of_the_time_the_joints_need(problem):
    # in 0.3 of the time the slowest joint gets 0.1 rad of its 0.35: the palm is tens of cm from the only grasps
    res = _search(problem, t_star=0.3 * problem.need)
    assert not res.found and res.t_star is None


def test_a_faster_arm_gets_there_in_the_same_time(problem):
    t = 0.6 * problem.need
    assert not _search(problem, t).found
    assert _search(problem, t, speed_scale=2.0).found


def test_without_the_reach_rules_a_pose_the_reach_model_refuses_counts(problem):
    t = problem.need + 0.2
    assert not _search(problem, t, planner=problem.unreachable).found
    assert _search(problem, t, planner=problem.unreachable, reach_rules=False).found


def test_no_time_left_at_any_slice_is_not_in_time(problem):
    res = _search(problem, t_star=0.5, t_start=0.6)
    assert not res.found


def test_the_first_plan_waits_for_the_ekf_frames_after_the_object_comes_into_view():
    from eval.catch_ceiling import first_plan_time
    from torchcatch.catching.online import CatcherConfig

    cfg = CatcherConfig()  # 240 Hz, 3.5 m from the base, 3 frames
    t = np.arange(0.0, 1.0, 0.002)
    pos = np.stack([-4.0 + 5.0 * t, np.zeros_like(t), np.ones_like(t)], axis=1)
    flight = types.SimpleNamespace(t=t, pos=pos)
    seen = t[np.flatnonzero(np.linalg.norm(pos, axis=1) <= 3.5)[0]]
    assert first_plan_time(flight, cfg) == pytest.approx(seen + 2 / 240)
    flight.pos = pos + np.array([0.0, 5.0, 0.0])  # passes 5 m from the base: never seen
    assert first_plan_time(flight, cfg) is None


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("starts", 0, "key 'starts': expected an int >= 1, got 0"),
        ("ik_seeds", 64, "key 'ik_seeds': expected fewer than 'starts' (64), got 64"),
        ("lead", -0.1, "key 'lead': expected a time >= 0"),
        ("speed_scales", [], "key 'speed_scales': expected a non-empty list"),
        ("speed_scales", [1.0, 0.0], "key 'speed_scales': expected a non-empty list of factors > 0"),
        ("speed_scales", [1.0, 1.5, 1.0], "key 'speed_scales': each factor once, got [1.0, 1.5, 1.0]"),
    ],
)
def test_bad_options_are_named(key, value, message):
    from eval.catch_ceiling import CatchCeilingConfig

    with pytest.raises(ConfigError, match=re.escape(message)):
        CatchCeilingConfig(**{key: value})


def test_a_catching_run_of_another_seed_is_refused(tmp_path):
    from eval.catch_ceiling import _run_records

    (tmp_path / "metrics.json").write_text('{"seed": 1000}')
    (tmp_path / "throws.jsonl").write_text('{"object": "box", "index": 0, "outcome": "late"}\n')
    assert _run_records(tmp_path, 1000) == {("box", 0): "late"}
    with pytest.raises(ConfigError, match="of seed 1000, this search of seed 4000"):
        _run_records(tmp_path, 4000)
    assert _run_records(tmp_path / "none", 4000) is None


def test_the_ceiling_counts_only_the_counted_throws():
    from eval.catch_ceiling import CatchCeilingConfig, _metrics

    cfg = CatchCeilingConfig(objects=["box", "hammer"], speed_scales=[1.0, 1.5])

    def row(name, counted, found1, found15, outcome=None):
        r = {"object": name, "counted": counted, "1": {"found": found1}, "1.5": {"found": found15}}
        return r if outcome is None else {**r, "outcome": outcome}

    rows = [
        row("box", True, True, True, "success"),
        row("box", True, False, True, "late"),
        row("box", False, True, True, "unreachable"),  # in time but excluded: not in the ceiling
        row("hammer", True, False, False),  # the catching run threw boxes only
    ]
    m = _metrics(cfg, rows, wall=1.0)
    assert m["box"]["counted"] == 2 and m["box"]["excluded_unreachable"] == 1
    assert m["box"]["in_time_x1"] == 1 and m["box"]["ceiling_x1"] == 0.5 and m["box"]["ceiling_x1.5"] == 1.0
    assert m["box"]["in_time_but_excluded_x1"] == 1
    assert m["box"]["outcome_by_in_time"]["late"] == {"in_time": 0, "not_in_time": 1}
    assert m["hammer"]["ceiling_x1"] == 0.0 and "outcome_by_in_time" not in m["hammer"]
    assert sum(v["in_time"] + v["not_in_time"] for v in m["overall"]["outcome_by_in_time"].values()) == 3
    assert m["overall"]["counted"] == 3 and m["overall"]["in_time_x1.5"] == 2


@pytest.mark.slow
def test_the_ceiling_of_a_catching_run_holds_its_caught_throws(tmp_path):
    """End to end on the shipped models: a catching run's caught throws have a catch in time (the loop got there)."""
    from eval.catch_ceiling import main as ceiling
    from eval.catching import main as catching
    from torchcatch.io import read_json

    common = ["--config", "configs/eval/catching.yaml", "--object", "bottle", "--throws", "3", "--seed", "1000",
              "--out_dir", str(tmp_path), "--progress_bar", "false"]  # fmt: skip
    run = catching([*common, "--video_throws", "0"])
    m = ceiling([*common, "--speed_scales", "[1.0, 2.0]"])
    assert read_json(tmp_path / "ceiling" / "metrics.json") == m
    assert (tmp_path / "ceiling" / "ceiling.png").is_file()
    rows = [json.loads(line) for line in (tmp_path / "ceiling" / "throws.jsonl").read_text().splitlines()]
    assert [r["index"] for r in rows] == [0, 1, 2]
    caught = [r for r in rows if r["outcome"] == "success"]
    assert caught, run["success_rate"]  # the shipped loop catches bottles 0-2 of seed 1000
    for r in caught:
        assert r["counted"] and r["1"]["found"] and r["1"]["need"] <= r["1"]["budget"] + 1e-9
        assert r["2"]["found"]  # a faster arm is in time wherever the slower one is
    assert m["bottle"]["counted"] == sum(r["counted"] for r in rows)
    # two processes of the predict loop give every row (the throws' own search seeds), with no catching run there
    w2 = [*common[:-4], "--progress_bar", "false", "--out_dir", str(tmp_path / "w2"), "--workers", "2"]
    m2 = ceiling([*w2, "--speed_scales", "[1.0, 2.0]"])
    rows2 = [
        json.loads(line) for line in (tmp_path / "w2" / "ceiling" / "throws.jsonl").read_text().splitlines()
    ]
    assert rows2 == [{k: v for k, v in r.items() if k != "outcome"} for r in rows]
    assert (
        m2["bottle"]["in_time_x1"] == m["bottle"]["in_time_x1"] and "outcome_by_in_time" not in m2["bottle"]
    )


def test_each_throw_has_its_own_search_seed():
    from eval.catch_ceiling import search_generator

    draw = lambda *key: torch.rand(4, generator=search_generator(*key))  # noqa: E731
    assert torch.equal(draw(0, "hammer", 3), draw(0, "hammer", 3))  # whatever ran before it
    assert not torch.equal(draw(0, "hammer", 3), draw(0, "hammer", 4))
    assert not torch.equal(draw(0, "hammer", 3), draw(0, "box", 3))
    assert not torch.equal(draw(0, "hammer", 3), draw(1, "hammer", 3))
