"""Measure the robot platform: torch FK against MuJoCo, and batched DLS IK on reachable targets.

``python -m eval.platform --config configs/eval/platform.yaml`` writes ``metrics.json`` (issue 3, item 5):

* ``fk_max_err_m``: max palm-position difference, torch chain (float64) vs MuJoCo, over random configurations;
  ``fk32_max_err_m`` the same for the float32 chain;
* ``ik_success_rate``, ``ik_median_pos_err_m``, ``ik_median_rot_err_deg``, ``ik_ms_per_target``: DLS IK on the
  palm poses of random configurations within the limits, started from the home configuration (restarts from
  seeded random configurations for the targets the start from home does not solve);
* ``hold_success`` and the scene PNG: from the simulator (see :func:`_hold_and_render`).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from eval.common import emit_metrics
from torchcatch import config
from torchcatch.exceptions import ConfigError
from torchcatch.robot.chain import RobotChain, RobotConfig, sample_joint_uniform
from torchcatch.robot.ik import DLSIK, IKConfig

_REPO = Path(__file__).resolve().parents[1]


@dataclass
class PlatformConfig:
    """Options of the platform evaluation.

    Attributes:
        robot_config: YAML of the robot (:class:`RobotConfig`); relative paths are tried from the current
            directory, then from the repository root.
        hand: overrides the robot config's hand when set (``bare`` needs no simulator).
        fk_configs: random configurations for the FK comparison.
        ik_targets: reachable targets for the IK (FK of random configurations within the limits).
        ik_dtype: dtype of the IK solve.
        ik: IK solver options.
        hold: run the simulator's hold trials and render the scene PNG.
        hold_trials: trials per object.
        out_dir: where ``metrics.json`` (and the PNG) go.
        seed: seed of the random configurations.
    """

    robot_config: Path = Path("configs/robot/iiwa.yaml")
    hand: str | None = None
    fk_configs: int = 1000
    ik_targets: int = 1000
    ik_dtype: str = "float64"
    ik: IKConfig = field(default_factory=IKConfig)
    hold: bool = True
    hold_trials: int = 20
    out_dir: Path = Path("runs/eval/platform")
    seed: int = 0


def _robot_config(cfg: PlatformConfig) -> RobotConfig:
    path = cfg.robot_config
    if not path.is_absolute() and not path.is_file() and (_REPO / path).is_file():
        path = _REPO / path
    overrides = {} if cfg.hand is None else {"hand": cfg.hand}
    return config.load(RobotConfig, path, overrides)


def _hold_and_render(cfg: PlatformConfig, robot: RobotConfig) -> dict[str, Any]:
    """``hold_success`` (object -> fraction held) and the scene PNG, from the simulator helper's code.

    LEAD: call site for ``torchcatch.sim.hold`` (issue 3, item 5). Expected there: a function running
    ``hold_trials`` trials per object (object placed in a grasp pose in the open hand, hand closes,
    arm moves at 1 rad/s for 2 s) that returns the fraction held, and a scene render to PNG. Until
    that module exists this returns ``hold_success: None`` with the reason.
    """
    try:
        from torchcatch.sim import hold  # noqa: F401  (written by the simulator helper)
    except ImportError as err:
        print(f"hold_success skipped: {err}", file=sys.stderr)
        return {"hold_success": None, "hold_status": f"torchcatch.sim.hold unavailable: {err}"}
    # LEAD: wire the real calls here. torchcatch.sim.hold currently offers a per-trial API,
    # hold_trial(object_name, grasp_pose, seed) -> HoldResult and power_grasp_pose(part, ...); e.g.
    #   rates = {name: mean(hold_trial(name, grasp_for(name), seed=cfg.seed + k).held
    #                       for k in range(cfg.hold_trials)) for name in OBJECT_NAMES}
    #   plus a render of build_scene(...) to cfg.out_dir / "scene.png" (MUJOCO_GL=egl).
    return {
        "hold_success": None,
        "hold_status": "torchcatch.sim.hold exists but is not wired in eval/platform.py",
    }


def run(cfg: PlatformConfig) -> dict[str, Any]:
    """Run the measurements of ``cfg``, write ``metrics.json`` in ``cfg.out_dir`` and return the metrics."""
    if cfg.ik_dtype not in ("float32", "float64"):
        raise ConfigError(
            f"key 'ik_dtype': unknown choice {cfg.ik_dtype!r}; valid choices: 'float32', 'float64'"
        )
    if cfg.fk_configs < 1 or cfg.ik_targets < 1:
        raise ConfigError("fk_configs and ik_targets must be >= 1")
    robot = _robot_config(cfg)
    chain = RobotChain.from_config(robot)
    torch.set_num_threads(1)
    gen = torch.Generator().manual_seed(cfg.seed)

    q = torch.cat(list(sample_joint_uniform(robot.limits, cfg.fk_configs, gen, dtype=torch.float64)))
    p_ref, _ = chain.mujoco_palm(q)
    p64, _ = chain.fk(q)
    p32, _ = chain.fk(q.float())
    metrics: dict[str, Any] = {
        "robot": robot.robot,
        "hand": robot.hand,
        "fk_max_err_m": float((p64 - p_ref).norm(dim=-1).max()),
        "fk32_max_err_m": float((p32.double() - p_ref).norm(dim=-1).max()),
    }

    dtype = torch.float64 if cfg.ik_dtype == "float64" else torch.float32
    q_true = torch.cat(list(sample_joint_uniform(robot.limits, cfg.ik_targets, gen, dtype=dtype)))
    target_p, target_R = chain.fk(q_true)
    q0 = robot.home_tensor(cfg.ik_targets, dtype)
    ik = DLSIK(chain, robot.limits, cfg.ik)
    ik.solve(target_p[:8], target_R[:8], q0[:8])  # warm-up, so the timing excludes first-call overhead
    t0 = time.perf_counter()
    _, info = ik.solve(target_p, target_R, q0)
    elapsed = time.perf_counter() - t0
    ok = info.converged
    metrics.update(
        {
            "ik_success_rate": info.success_rate,
            "ik_success_rate_from_home": float((ok & (info.attempts == 1)).double().mean()),
            "ik_median_pos_err_m": float(info.pos_err.double().median()),
            "ik_median_rot_err_deg": float(torch.rad2deg(info.rot_err.double()).median()),
            "ik_max_pos_err_converged_m": float(info.pos_err[ok].max()) if ok.any() else None,
            "ik_ms_per_target": 1e3 * elapsed / cfg.ik_targets,
            "ik_mean_iterations": float(info.iterations.double().mean()),
        }
    )
    if cfg.hold:
        metrics.update(_hold_and_render(cfg, robot))
    emit_metrics(cfg.out_dir, metrics)
    return metrics


def main(argv: list[str] | None = None) -> None:
    run(config.parse_cli(PlatformConfig, argv, prog="python -m eval.platform", description=__doc__))


if __name__ == "__main__":
    main()
