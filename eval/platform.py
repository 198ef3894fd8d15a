"""Measure the robot platform: torch FK against MuJoCo, and batched DLS IK on reachable targets.

``python -m eval.platform --config configs/eval/platform.yaml`` writes ``metrics.json`` (issue 3, item 5):

* ``fk_max_err_m``: max palm-position difference, torch chain (float64) vs MuJoCo, over random configurations;
  ``fk32_max_err_m`` the same for the float32 chain;
* ``ik_success_rate``, ``ik_median_pos_err_m``, ``ik_median_rot_err_deg``, ``ik_ms_per_target``: DLS IK on the
  palm poses of random configurations within the limits, started from the home configuration (restarts from
  seeded random configurations for the targets the start from home does not solve);
* ``hold_success``: object -> fraction of ``hold_trials`` trials in which the object, placed in its nominal
  grasp inside the open hand, is still held after the hand closed and the arm moved for 2 s at 1 rad/s
  (:func:`torchcatch.sim.hold.hold_success_rate`), with ``hold_max_slip_m``; and ``scene.png``, the arm
  holding an object, rendered offscreen (``MUJOCO_GL=egl``).
"""

from __future__ import annotations

import os

# Offscreen rendering of the scene PNG on the CPU: mujoco picks its GL backend when first imported.
os.environ.setdefault("MUJOCO_GL", "egl")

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
        hold_duration: arm motion per hold trial, s.
        hold_arm_speed: peak joint speed during a hold trial, rad/s.
        scene_png: write ``scene.png`` (the arm at home holding ``scene_object``; EGL offscreen).
        scene_object: the object in the hand in that picture.
        scene_size: (width, height) of the picture, pixels.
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
    hold_duration: float = 2.0
    hold_arm_speed: float = 1.0
    scene_png: bool = True
    scene_object: str = "hammer"
    scene_size: tuple[int, int] = (640, 480)
    out_dir: Path = Path("runs/eval/platform")
    seed: int = 0


def _robot_config(cfg: PlatformConfig) -> RobotConfig:
    path = cfg.robot_config
    if not path.is_absolute() and not path.is_file() and (_REPO / path).is_file():
        path = _REPO / path
    overrides = {} if cfg.hand is None else {"hand": cfg.hand}
    return config.load(RobotConfig, path, overrides)


def _render_scene(path: Path, object_name: str, width: int, height: int) -> Path:
    """A PNG of the arm at home holding ``object_name`` in its nominal grasp (fingers closed on it)."""
    import imageio.v2 as imageio
    import mujoco
    import numpy as np

    from torchcatch.sim.hand import set_synergy
    from torchcatch.sim.hold import HoldRig, nominal_grasp_pose
    from torchcatch.sim.robot import HOME_QPOS, JointPositionServo

    rig = HoldRig.for_object(object_name)
    rig.place(nominal_grasp_pose(object_name))
    m, d = rig.scene.model, rig.scene.data
    servo = JointPositionServo(rig.scene)
    set_synergy(m, d, 1.0)
    qadr = m.jnt_qposadr[m.body_jntadr[rig.root]]
    held = d.qpos[qadr : qadr + 7].copy()
    for _ in range(100):  # 0.2 s: the fingers close around the object, held still as in a hold trial
        servo.command(HOME_QPOS)
        mujoco.mj_step(m, d)
        d.qpos[qadr : qadr + 7] = held
    mujoco.mj_forward(m, d)
    cam = mujoco.MjvCamera()
    cam.lookat[:] = 0.7 * d.site_xpos[rig.scene.palm_site] + 0.3 * np.array([0.0, 0.0, 0.6])
    cam.distance, cam.azimuth, cam.elevation = 1.6, 150.0, -15.0
    with mujoco.Renderer(m, height=height, width=width) as renderer:
        renderer.update_scene(d, camera=cam)
        image = renderer.render()
    path.parent.mkdir(parents=True, exist_ok=True)
    imageio.imwrite(path, image)
    return path


def _hold_and_render(cfg: PlatformConfig, robot: RobotConfig) -> dict[str, Any]:
    """``hold_success`` (object -> fraction held, issue 3) and the scene PNG.

    Each of ``hold_trials`` trials per object places the object in its nominal grasp inside the open
    hand (:func:`torchcatch.sim.hold.nominal_grasp_pose`), closes the hand and moves the arm for
    ``hold_duration`` s at ``hold_arm_speed`` rad/s with its own seed (:func:`hold_success_rate`).
    """
    from torchcatch.sim.hold import hold_success_rate
    from torchcatch.sim.objects import object_names

    if robot.robot != "iiwa" or robot.hand != "torchcatch_hand":
        return {
            "hold_success": None,
            "hold_status": f"hold trials need iiwa + torchcatch_hand, got {robot.robot} + {robot.hand}",
        }
    rates: dict[str, float] = {}
    slips: dict[str, float] = {}
    t0 = time.perf_counter()
    for name in object_names():
        rate, results = hold_success_rate(
            name, cfg.hold_trials, seed=cfg.seed, duration=cfg.hold_duration, arm_speed=cfg.hold_arm_speed
        )
        rates[name] = rate
        slips[name] = max(r.slip for r in results)
    out: dict[str, Any] = {
        "hold_success": rates,
        "hold_max_slip_m": slips,
        "hold_trials": cfg.hold_trials,
        "hold_s": time.perf_counter() - t0,
    }
    if cfg.scene_png:
        out["scene_png"] = str(_render_scene(cfg.out_dir / "scene.png", cfg.scene_object, *cfg.scene_size))
    return out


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
