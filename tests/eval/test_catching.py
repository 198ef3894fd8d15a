"""eval.catching end to end on a tiny config: one throw of one object, metrics.json, throws.jsonl, TensorBoard."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from torchcatch import config
from torchcatch.exceptions import ConfigError


def _tiny_reach(path):
    from torchcatch.catching.reachable import ReachableSpace
    from torchcatch.geometry import pose9_from_pR
    from torchcatch.mixtures import GaussianMixture
    from torchcatch.robot import JointLimits, RobotChain, sample_joint_uniform

    chain = RobotChain.from_name()
    gen = torch.Generator().manual_seed(0)
    q = torch.cat(list(sample_joint_uniform(JointLimits(), 3000, gen, dtype=torch.float64)))
    p, R = chain.fk(q)
    keep = p[:, 2] > 0.1
    eta = pose9_from_pR(p[keep], R[keep])
    gmm = GaussianMixture(6, dim=9, seed=0, reg_covar=1e-4)
    gmm.fit(eta)
    gmm.fit_threshold(eta, 0.01)
    ReachableSpace(gmm, "iiwa", "torchcatch_hand").save(path)


def test_config_rejects_unknown_objects_and_keys():
    from eval.catching import CatchingEvalConfig

    with pytest.raises(ConfigError, match="unknown object 'botle'"):
        config.from_dict(CatchingEvalConfig, {"object": "botle"})
    with pytest.raises(ConfigError, match="unknown key"):
        config.from_dict(CatchingEvalConfig, {"throwz": 3})


def test_close_lead_per_object_overrides_the_motion_config_of_that_object_only():
    from eval.catching import CatchingEvalConfig

    cfg = config.from_dict(
        CatchingEvalConfig,
        {"catcher": {"motion": {"close_lead": 0.03}}, "close_lead": {"water_bottle": 0.045}},
    )
    assert cfg.catcher_for("water_bottle").motion.close_lead == 0.045
    assert cfg.catcher_for("water_bottle").motion.preshape == cfg.catcher.motion.preshape  # the rest kept
    assert cfg.catcher_for("box") is cfg.catcher and cfg.catcher.motion.close_lead == 0.03
    with pytest.raises(ConfigError, match="key 'close_lead': unknown object 'botle'"):
        config.from_dict(CatchingEvalConfig, {"close_lead": {"botle": 0.04}})
    with pytest.raises(ConfigError, match=r"key 'close_lead.box': expected a time >= 0 \(s\), got -0.01"):
        config.from_dict(CatchingEvalConfig, {"close_lead": {"box": -0.01}})
    with pytest.raises(ConfigError, match="key 'close_lead.box': expected float"):
        config.from_dict(CatchingEvalConfig, {"close_lead": {"box": "soon"}})


def test_ekf_init_frames_per_object_overrides_that_objects_catcher_only():
    from eval.catching import CatchingEvalConfig

    cfg = config.from_dict(
        CatchingEvalConfig,
        {"ekf_init_frames": {"hammer": 8}, "close_lead": {"hammer": 0.045}, "servo_feedforward": True},
    )
    hammer = cfg.catcher_for("hammer")
    assert hammer.ekf_init_frames == 8 and hammer.motion.close_lead == 0.045  # both, and the lead fed forward
    assert hammer.motion.servo_lead == cfg.catcher_for("box").motion.servo_lead > 0.0
    assert cfg.catcher_for("box").ekf_init_frames == cfg.catcher.ekf_init_frames == 3
    with pytest.raises(ConfigError, match="key 'ekf_init_frames': unknown object 'hamer'"):
        config.from_dict(CatchingEvalConfig, {"ekf_init_frames": {"hamer": 8}})
    with pytest.raises(ConfigError, match=r"key 'ekf_init_frames.hammer': expected an int >= 1, got 0"):
        config.from_dict(CatchingEvalConfig, {"ekf_init_frames": {"hammer": 0}})


def test_approach_per_object_overrides_that_objects_motion_only():
    from eval.catching import CatchingEvalConfig

    cfg = config.from_dict(
        CatchingEvalConfig, {"approach": {"box": "joint"}, "close_lead": {"box": 0.02, "hammer": 0.045}}
    )
    box = cfg.catcher_for("box")
    assert box.motion.approach == "joint" and box.motion.close_lead == 0.02  # both overrides, one motion
    assert box.motion.joint_speed_fraction == cfg.catcher.motion.joint_speed_fraction  # the rest kept
    assert cfg.catcher_for("hammer").motion.approach == cfg.catcher.motion.approach == "ds"
    assert cfg.catcher_for("bottle") is cfg.catcher
    with pytest.raises(ConfigError, match="key 'approach': unknown object 'bx'"):
        config.from_dict(CatchingEvalConfig, {"approach": {"bx": "joint"}})
    with pytest.raises(
        ConfigError, match="key 'approach.box': unknown approach 'straight'; known: ds, joint"
    ):
        config.from_dict(CatchingEvalConfig, {"approach": {"box": "straight"}})


def test_palm_lean_per_object_overrides_that_objects_planner_only():
    from eval.catching import CatchingEvalConfig

    cfg = config.from_dict(CatchingEvalConfig, {"palm_lean": {"box": 30.0}})
    assert cfg.planner_for("box").palm_lean_deg == 30.0
    assert cfg.planner_for("box").palm_d == cfg.planner.palm_d  # the rest kept
    assert cfg.planner_for("hammer") is cfg.planner and cfg.planner.palm_lean_deg == 0.0
    with pytest.raises(ConfigError, match="key 'palm_lean': unknown object 'bx'"):
        config.from_dict(CatchingEvalConfig, {"palm_lean": {"bx": 30.0}})
    with pytest.raises(ConfigError, match=r"key 'palm_lean.box': key 'palm_lean_deg': expected an angle in"):
        config.from_dict(CatchingEvalConfig, {"palm_lean": {"box": 120.0}})


def test_servo_feedforward_sets_every_objects_servo_lead_to_the_servos_lag():
    from eval.catching import CatchingEvalConfig
    from torchcatch.sim.robot import servo_lag

    cfg = config.from_dict(
        CatchingEvalConfig, {"servo_kp": 3000.0, "servo_feedforward": True, "close_lead": {"hammer": 0.045}}
    )
    for name in ("box", "hammer"):
        assert cfg.catcher_for(name).motion.servo_lead == pytest.approx(2.0 / 3000.0**0.5)
    assert servo_lag(3000.0) == pytest.approx(0.03651, abs=1e-5)
    assert cfg.catcher_for("hammer").motion.close_lead == 0.045  # both changes, the rest kept
    assert cfg.catcher_for("box").motion.arrival_lead == cfg.catcher.motion.arrival_lead
    off = config.from_dict(CatchingEvalConfig, {"servo_kp": 3000.0})
    assert off.catcher_for("box") is off.catcher and off.catcher.motion.servo_lead == 0.0
    with pytest.raises(
        ConfigError, match="servo_feedforward sets catcher.motion.servo_lead .* set one of them"
    ):
        config.from_dict(
            CatchingEvalConfig, {"servo_feedforward": True, "catcher": {"motion": {"servo_lead": 0.03}}}
        )


def test_sliding_mass_config_names_bad_objects_and_loads_the_water_as_a_state():
    from eval.catching import CatchingEvalConfig, _load_dynamics
    from torchcatch.flight import ObjectDynamics, SlidingMassModel

    with pytest.raises(ConfigError, match="key 'sliding_mass.botle': unknown object 'botle'"):
        config.from_dict(CatchingEvalConfig, {"sliding_mass": {"botle": "bottle"}})
    with pytest.raises(ConfigError, match="key 'sliding_mass.water_bottle: botle': unknown object 'botle'"):
        config.from_dict(CatchingEvalConfig, {"sliding_mass": {"water_bottle": "botle"}})
    with pytest.raises(ConfigError, match="add --sliding_mass '{}'"):
        config.from_dict(
            CatchingEvalConfig,
            {"sliding_mass": {"water_bottle": "bottle"}, "catcher": {"forecast_source": "true_state"}},
        )
    cfg = config.from_dict(CatchingEvalConfig, {"sliding_mass": {"water_bottle": "box"}})
    with pytest.raises(ConfigError, match="'box' has another shell"):
        _load_dynamics(cfg, "water_bottle", {})
    used: dict[str, str] = {}
    cfg = config.from_dict(CatchingEvalConfig, {"sliding_mass": {"water_bottle": "bottle"}})
    model = _load_dynamics(cfg, "water_bottle", used)
    assert isinstance(model, SlidingMassModel) and model.air is not None
    assert "bottle.safetensors" in used["dynamics/water_bottle"]
    assert isinstance(_load_dynamics(cfg, "box", used), ObjectDynamics)  # the others keep their own


def test_shipped_config_loads():
    from eval.catching import _REPO, CatchingEvalConfig

    cfg = config.load(CatchingEvalConfig, _REPO / "configs/eval/catching.yaml")
    assert cfg.planner.palm_axis == "+x" and cfg.catcher.limits.velocity_preset == "lwr4"
    assert cfg.catcher.measurement.rate_hz == 240.0 and cfg.catcher.replan.stop_before_contact == 0.09
    assert cfg.sliding_mass == {"water_bottle": "bottle"} and cfg.catcher.sliding_mass_step == 0.01
    assert cfg.catcher.motion.ik.limit_damping == 0.05 and cfg.catcher.motion.ik.damping == 0.01


@pytest.mark.slow
def test_one_throw_of_one_object(tmp_path):
    from eval.catching import CatchingEvalConfig, run

    reach = tmp_path / "reach.safetensors"
    _tiny_reach(reach)
    overrides = {
        "object": "hammer",
        "throws": 1,
        "workers": 1,
        "models": {
            "reach": str(reach),
            "dynamics_dir": str(tmp_path),
            "grasp_dir": str(tmp_path),
            "motion_dir": str(tmp_path),
        },  # fmt: skip
        "allow_stand_ins": True,  # the tiny models of this test stand in for the shipped ones
        "stand_ins": {"grasp_samples": 200, "motion_demos": 3},
        "classify": {"hold_time": 0.2, "max_time": 0.8},
        "video_throws": 0,
        "progress_bar": False,
        "out_dir": str(tmp_path / "out"),
        "seed": 7,
    }
    cfg = config.from_dict(CatchingEvalConfig, overrides)
    metrics = run(cfg)
    saved = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert config.load(CatchingEvalConfig, tmp_path / "out" / "config.yaml") == cfg  # what ran, round-tripped
    assert saved["success_rate_overall"] == metrics["success_rate_overall"]
    for key in ("success_rate", "success_rate_overall", "failures", "excluded_unreachable", "plan_ms_median",
                "plan_ms_p99", "tick_ms_median", "tick_ms_p99"):  # fmt: skip
        assert key in saved
    assert set(saved["failures"]) == {"unreachable", "late", "bounced", "limits", "other"}
    lines = (tmp_path / "out" / "throws.jsonl").read_text().splitlines()
    assert len(lines) == 1 and json.loads(lines[0])["object"] == "hammer"
    assert sum(saved["failures"].values()) + saved["successes"] == 1
    assert saved["tick_ms_median"] > 0
    assert "stand-in" in saved["models"]["dynamics/hammer"]
    assert set(saved["contact_direction"]) == {"toward_tips", "toward_wrist", "across", "head_on"}
    assert set(saved["first_touch"]) == {"palm", "finger", "thumb", "several"}
    assert any((tmp_path / "out" / "tb").iterdir())


@pytest.mark.slow
def test_water_bottle_is_tracked_with_its_water_by_the_shipped_config(tmp_path):
    """Two throws of the water bottle with the shipped models: its dynamics are the sliding-mass model in the loop."""
    from eval.catching import _REPO, CatchingEvalConfig, run

    overrides = {"object": "water_bottle", "throws": 2, "workers": 1, "video_throws": 0, "progress_bar": False,
                 "out_dir": str(tmp_path / "out")}  # fmt: skip
    cfg = config.load(CatchingEvalConfig, _REPO / "configs/eval/catching.yaml", overrides)
    run(cfg)
    saved = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert saved["models"]["dynamics/water_bottle"].startswith("SlidingMassModel")
    records = [json.loads(line) for line in (tmp_path / "out" / "throws.jsonl").read_text().splitlines()]
    assert len(records) == 2 and saved["plan_ms_median"] > 0


def test_missing_model_file_is_an_error_without_stand_ins(tmp_path):
    from eval.catching import CatchingEvalConfig, run
    from torchcatch.exceptions import ModelFileError

    cfg = config.from_dict(
        CatchingEvalConfig,
        {
            "object": "hammer",
            "throws": 1,
            "models": {"motion_dir": str(tmp_path)},
            "out_dir": str(tmp_path / "o"),
        },
    )
    with pytest.raises(ModelFileError, match="missing motion model file"):
        run(cfg)
    assert not (tmp_path / "o" / "metrics.json").exists()


@pytest.mark.parametrize("source", ["model", "truth"])
def test_metrics_say_which_forecast_source_and_count_by_class(source):
    from eval.catching import CatchingEvalConfig, _metrics
    from eval.common import wilson_interval

    cfg = config.from_dict(
        CatchingEvalConfig,
        {"objects": ["bottle", "box"], "throws": 3, "catcher": {"forecast_source": source}},
    )
    outcomes = {"bottle": ["success", "unreachable", "limits"], "box": ["success", "success", "bounced"]}
    records = [
        {
            "object": name,
            "index": i,
            "outcome": o,
            "tick_ms_sample": [0.2, 0.4],
            "plan_ms": [0.1, 0.2, 0.3] if o == "unreachable" else [1.0, 3.0],
        }  # fmt: skip
        for name, outs in outcomes.items()
        for i, o in enumerate(outs)
    ]
    records[0]["contact_velocity_palm"] = [-3.0, 0.2, 2.5]  # the caught bottle slid toward the finger tips
    records[1]["contact_velocity_palm"] = [-3.0, 0.0, 0.1]  # excluded: not counted
    records[5]["contact_velocity_palm"] = [-2.0, 3.0, -0.5]  # the bounced box came across the palm
    records[0]["first_contact_parts"] = ["finger", "thumb"]
    records[1]["first_contact_parts"] = ["thumb"]  # excluded: not counted
    records[5]["first_contact_parts"] = ["thumb"]  # the bounced box met the open thumb first
    m = _metrics(cfg, records, wall=1.0)
    assert m["forecast_source"] == source
    met = m["contact_direction"]
    assert met["toward_tips"] == {"throws": 1, "success": 1, "bounced": 0}
    assert met["across"] == {"throws": 1, "success": 0, "bounced": 1}
    assert met["head_on"]["throws"] == met["toward_wrist"]["throws"] == 0
    touched = m["first_touch"]
    assert touched["several"] == {"throws": 1, "success": 1, "bounced": 0}
    assert touched["thumb"] == {"throws": 1, "success": 0, "bounced": 1}
    assert touched["palm"]["throws"] == touched["finger"]["throws"] == 0
    assert ("diagnostic" in m) == (source == "truth")  # a truth run says it is not the result
    assert m["success_rate"] == {"bottle": 0.5, "box": 2 / 3}  # unreachable throws are excluded
    assert m["success_rate_overall"] == 3 / 5 and m["excluded_unreachable"] == 1
    assert m["success_rate_ci95"] == {"bottle": wilson_interval(1, 2), "box": wilson_interval(2, 3)}
    assert m["success_rate_overall_ci95"] == wilson_interval(3, 5)
    assert m["failures"] == {"unreachable": 1, "late": 0, "bounced": 1, "limits": 1, "other": 0}
    assert m["plan_ms_median"] == 1.0 and m["tick_ms_median"] == pytest.approx(0.3)
    assert m["plan_ms_median_counted"] == 2.0  # the excluded throw's cheap plans left out


def test_grasp_stand_in_covers_every_copy_of_the_graspable_part() -> None:
    """The box maps onto itself under a half turn: its stand-in accepts grasps at either end, as its model does."""
    from eval.catching import StandInConfig, _grasp_stand_in
    from torchcatch.geometry import pose9_from_pR
    from torchcatch.sim.hold import power_grasp_pose
    from torchcatch.sim.objects import get_object

    spec = get_object("box")
    gmm = _grasp_stand_in("box", StandInConfig(grasp_samples=400), seed=0)
    nominal = power_grasp_pose(spec.graspable_part, along=0.5)
    T = torch.as_tensor(np.stack([S @ nominal for S in spec.symmetry_transforms()]))
    assert len(T) == 2
    assert gmm.accepts(pose9_from_pR(T[:, :3, 3], T[:, :3, :3])).all()
    # and a grasp away from both ends (the part moved to the box's middle) is not accepted
    middle = nominal.copy()
    middle[:3, 3] -= 0.5 * (T[1, :3, 3].numpy() + nominal[:3, 3])
    far = torch.as_tensor(middle)[None]
    assert not gmm.accepts(pose9_from_pR(far[:, :3, 3], far[:, :3, :3])).any()


def _key_module():
    """A :class:`~eval.catching.CatchModule` whose record is its throw's key (no simulation): the predict loop's
    bookkeeping alone."""
    from eval.catching import CatchModule

    class KeyModule(CatchModule):
        def record(self, runner, name, index):
            return {"object": name, "index": index, "ran": True}

    return KeyModule


def test_resume_keeps_the_records_of_an_interrupted_run_of_the_same_settings(tmp_path):
    from eval.catching import CatchingEvalConfig, predict_records

    jobs = [("box", 0), ("box", 1), ("hammer", 0), ("hammer", 1)]
    throw_dir = tmp_path / "throws"
    cfg = CatchingEvalConfig(objects=["box", "hammer"], throws=2, progress_bar=False, out_dir=tmp_path)
    module = _key_module()
    assert [r["index"] for r in predict_records(cfg, jobs, throw_dir, module)] == [0, 1, 0, 1]
    # an interrupted run: hammer 1 never written, box 1's record kept (marked to see that it is not run again)
    (throw_dir / "hammer_00001.json").unlink()
    (throw_dir / "box_00001.json").write_text(json.dumps({"object": "box", "index": 1, "ran": "before"}))
    resumed = CatchingEvalConfig(
        objects=["box", "hammer"],
        throws=2,
        resume=True,
        workers=1,
        video_throws=0,
        out_dir=tmp_path / "elsewhere",
    )  # the progress bar, the video and the folder change no record
    records = predict_records(resumed, jobs, throw_dir, module)
    assert [r["ran"] for r in records] == [True, "before", True, True]
    # other settings: refused, named, and the records stay
    other = CatchingEvalConfig(
        objects=["box", "hammer"], throws=2, seed=1001, resume=True, progress_bar=False
    )
    with pytest.raises(ConfigError, match="seed: 1000 there, 1001 now"):
        predict_records(other, jobs, throw_dir, module)
    assert json.loads((throw_dir / "box_00001.json").read_text())["ran"] == "before"
    # without resume every throw runs again
    assert [r["ran"] for r in predict_records(cfg, jobs, throw_dir, module)] == [True] * 4


def test_resume_refuses_records_that_do_not_say_their_settings(tmp_path):
    from eval.catching import CatchingEvalConfig, predict_records

    (tmp_path / "box_00000.json").write_text("{}")
    cfg = CatchingEvalConfig(objects=["box"], throws=1, resume=True, progress_bar=False)
    with pytest.raises(ConfigError, match="no config.yaml or code.sha256"):
        predict_records(cfg, [("box", 0)], tmp_path, _key_module())
    assert (tmp_path / "box_00000.json").read_text() == "{}"


def test_resume_refuses_records_of_other_model_files(tmp_path):
    from eval.catching import CatchingEvalConfig, ModelPaths, code_digest, predict_records

    dynamics = tmp_path / "dynamics"
    dynamics.mkdir()
    (dynamics / "box.safetensors").write_bytes(b"trained once")
    models = ModelPaths(dynamics_dir=dynamics)
    cfg = CatchingEvalConfig(objects=["box"], throws=1, progress_bar=False, models=models)
    throw_dir = tmp_path / "throws"
    predict_records(cfg, [("box", 0)], throw_dir, _key_module())
    before = code_digest(cfg)
    assert (throw_dir / "code.sha256").read_text().strip() == before
    (dynamics / "box.safetensors").write_bytes(b"trained again")  # retrained between the two runs
    assert code_digest(cfg) != before
    resumed = CatchingEvalConfig(objects=["box"], throws=1, progress_bar=False, models=models, resume=True)
    with pytest.raises(ConfigError, match="written by other code or models"):
        predict_records(resumed, [("box", 0)], throw_dir, _key_module())
    assert (throw_dir / "box_00000.json").is_file()


def test_code_digest_covers_the_throws_data_configs(tmp_path):
    from eval.catching import _REPO, CatchingEvalConfig, code_digest

    (tmp_path / "box.yaml").write_text((_REPO / "configs" / "data" / "box.yaml").read_text())
    cfg = CatchingEvalConfig(objects=["box"], throws=1, data_config=str(tmp_path / "{object}.yaml"))
    before = code_digest(cfg)
    assert code_digest(cfg) == before
    (tmp_path / "box.yaml").write_text((tmp_path / "box.yaml").read_text() + "\n# the ranges edited\n")
    assert (
        code_digest(cfg) != before
    )  # the throws are drawn from its ranges: a resume must not keep old records
    assert code_digest(CatchingEvalConfig(objects=["box"], throws=1, throw_source="config")) == code_digest(
        CatchingEvalConfig(
            objects=["box"], throws=1, throw_source="config", data_config=str(tmp_path / "x.yaml")
        )
    )  # with the config's own ranges the data configs are not read


@pytest.mark.slow
def test_restart_search_finds_the_catch_the_ascent_from_the_arms_palm_misses():
    """Seed 1000's racket 4 with the shipped models: its flight passes through the catchable space, but from the
    arm's palm the ascent finds no feasible slice on any of the loop's ~160 plans; restarted from the reach
    components' means, it does."""
    from eval.catching import _REPO, CatchingEvalConfig, ThrowRunner

    def runner(restart):
        overrides = {"seed": 1000, "catcher.restart_search": restart}
        return ThrowRunner(
            config.load(CatchingEvalConfig, _REPO / "configs/eval/catching.yaml", overrides=overrides)
        )

    off, _ = runner(False).run("racket", 4)
    assert off["catchable"] and not off["loop_feasible"] and off["plans_restarted"] == 0
    on, _ = runner(True).run("racket", 4)
    assert on["loop_feasible"] and on["plans_restarted"] > 0 and on["feasible_plans"] > 0


def test_a_model_trained_with_another_mjcf_is_refused_with_its_retrain_command(tmp_path):
    import shutil

    from eval.catching import _REPO, CatchingEvalConfig, ModelPaths, _load_grasp
    from torchcatch.exceptions import ModelFileError
    from torchcatch.io import write_json

    shutil.copy(_REPO / "models" / "grasp" / "box.safetensors", tmp_path / "box.safetensors")
    cfg = CatchingEvalConfig(objects=["box"], throws=1, models=ModelPaths(grasp_dir=tmp_path))
    used: dict[str, str] = {}
    assert _load_grasp(cfg, "box", used) is not None  # no mjcf.json next to it: taken as it is
    write_json(tmp_path / "mjcf.json", {"box.safetensors": "the digest of a box before an edit"})
    with pytest.raises(
        ModelFileError,
        match=r"trained with another MJCF.*python -m train.graspable --config configs/grasp/box",
    ):
        _load_grasp(cfg, "box", used)
