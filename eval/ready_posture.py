"""Search a ready posture: the arm configuration from which it gets to the planned catches fastest.

    python -m eval.ready_posture [--catching_config configs/eval/catching.yaml --throws 12 --seed 7]

1. Catch targets: ``throws`` aimed throws per object drawn with ``seed`` (training seeds, not the
   evaluation's), flown without the robot; the planner on each true flight (the slices the online loop
   would plan on, from 0.25 s after release, when the loop has a forecast) from the palm pose of
   ``IIWA_HOME`` gives the catching pose of the feasible ones.
2. Candidates: ``samples`` uniform random configurations (each joint kept ``margin`` rad inside its
   limits) whose palm lies within ``radius`` of the targets' mean position, with the palm normal within
   ``normal_angle_deg`` of their mean normal.
3. Score: from each candidate (and from ``IIWA_HOME``, the baseline of the same run), the batched DLS IK
   solves every target without restarts (the arm moves continuously from where it waits, its null space
   pulled to the candidate); the time of a move is that of its slowest joint at the velocity limits,
   ``max_j |dq_j| / v_j``, and a target the IK does not reach counts as ``fail_time`` s. The best
   candidate has the lowest mean time (failures included).

Writes ``metrics.json`` (the baseline and the best candidates with their figures) and prints the YAML
lines for ``home_qpos`` and ``catcher.motion.ik.rest``.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from eval.catching import CatchingEvalConfig, ThrowRunner, _load_grasp, throw_for
from eval.common import emit_metrics
from torchcatch import config
from torchcatch.exceptions import ConfigError


@dataclasses.dataclass
class ReadyConfig:
    """Options of the search (see the module docstring)."""

    catching_config: Path = Path("configs/eval/catching.yaml")
    throws: int = 12
    seed: int = 7
    plan_after: float = 0.25
    samples: int = 2_000_000
    margin: float = 0.3
    radius: float = 0.15
    normal_angle_deg: float = 32.0
    max_candidates: int = 120
    fail_time: float = 2.0
    ik_iters: int = 200
    out_dir: Path = Path("runs/eval/ready_posture")

    def __post_init__(self) -> None:
        for key in ("throws", "samples", "max_candidates", "ik_iters"):
            if getattr(self, key) < 1:
                raise ConfigError(f"key '{key}': expected an int >= 1, got {getattr(self, key)!r}")
        for key in ("radius", "normal_angle_deg", "fail_time"):
            if not getattr(self, key) > 0:
                raise ConfigError(f"key '{key}': expected a positive number, got {getattr(self, key)!r}")


def catch_targets(cfg: ReadyConfig, ev: CatchingEvalConfig) -> tuple[torch.Tensor, torch.Tensor, list[str]]:
    """``(P (N, 3), R (N, 3, 3), objects)``: the planned catching poses of the feasible throws."""
    from torchcatch.catching import CatchPlanner
    from torchcatch.catching.online import plan_true_flight
    from torchcatch.geometry import gram_schmidt, pose9_from_pR
    from torchcatch.robot import IIWA_HOME
    from torchcatch.sim.throws import aim_throw, sample_throw, simulate_throw

    runner = ThrowRunner(ev)
    chain, reach, *_ = runner._shared_parts()
    p0, R0 = chain.fk(torch.tensor([IIWA_HOME], dtype=torch.float64))
    hand = pose9_from_pR(p0[0], R0[0])
    rng = np.random.default_rng(cfg.seed)
    P, R, names = [], [], []
    for name in ev.object_list:
        planner = CatchPlanner(_load_grasp(ev, name, runner.used), reach, ev.planner_for(name))
        throw = throw_for(ev, name)
        for _ in range(cfg.throws):
            init = sample_throw(name, throw, rng)
            if ev.aim is not None:
                init = aim_throw(name, init, ev.aim, rng, throw)
            fl = simulate_throw(name, init.x0, init.v0, init.w0, init.q0, init.internal_qpos,
                                timestep=throw.timestep, density=throw.density, viscosity=throw.viscosity)  # fmt: skip
            res = plan_true_flight(planner, ev.catcher, fl, hand, start=cfg.plan_after)
            if res is None:
                continue
            if res.feasible:
                eta = res.eta.to(torch.float64)
                P.append(eta[:3])
                R.append(gram_schmidt(eta[3:6], eta[6:9]))
                names.append(name)
    if not P:
        raise ConfigError("no throw gave a feasible catch: nothing to place the ready posture by")
    return torch.stack(P), torch.stack(R), names


def move_times(
    chain, limits, q0: torch.Tensor, P: torch.Tensor, R: torch.Tensor, cfg: ReadyConfig
) -> torch.Tensor:
    """(N,) time of the slowest joint to get from ``q0 (7,)`` to each target (``fail_time`` if IK fails)."""
    from torchcatch.robot import DLSIK, IKConfig

    ik = DLSIK(chain, limits, IKConfig(max_iters=cfg.ik_iters, restarts=0, rest=q0.tolist(), null_gain=0.1))
    q, info = ik.solve(P, R, q0.expand(len(P), 7).clone())
    vmax = torch.tensor(limits.velocity_rad_s, dtype=torch.float64)
    t = ((q - q0).abs() / vmax).max(1).values
    return torch.where(info.converged, t, torch.full_like(t, cfg.fail_time))


def _figures(t: torch.Tensor, fail: float) -> dict[str, float]:
    return {
        "mean_s": float(t.mean()),
        "median_s": float(t.median()),
        "p75_s": float(torch.quantile(t, 0.75)),
        "reached": float((t < fail).double().mean()),
    }


def run(cfg: ReadyConfig) -> dict:
    from torchcatch.robot import IIWA_HOME, RobotChain

    torch.set_num_threads(1)
    ev = config.load(CatchingEvalConfig, cfg.catching_config)
    P, R, names = catch_targets(cfg, ev)
    chain = RobotChain.from_name("iiwa", "torchcatch_hand")
    limits = ev.catcher.limits
    lo, hi = (t.to(torch.float64) for t in limits.tensors(torch.float64))
    normal = R[:, :, 0].mean(0)
    normal = normal / normal.norm()
    centre = P.mean(0)
    cos_min = math.cos(math.radians(cfg.normal_angle_deg))
    gen = torch.Generator().manual_seed(cfg.seed)
    found = []
    for start in range(0, cfg.samples, 100_000):
        n = min(100_000, cfg.samples - start)
        q = (
            lo
            + cfg.margin
            + (hi - lo - 2 * cfg.margin) * torch.rand(n, 7, generator=gen, dtype=torch.float64)
        )
        p, Rq = chain.fk(q)
        ok = ((p - centre).norm(dim=1) <= cfg.radius) & ((Rq[:, :, 0] @ normal) >= cos_min)
        found.append(q[ok])
    cands = torch.cat(found)[: cfg.max_candidates]
    home = torch.tensor(IIWA_HOME, dtype=torch.float64)
    baseline = _figures(move_times(chain, limits, home, P, R, cfg), cfg.fail_time)
    scored = []
    for q0 in tqdm(
        cands, desc="ready-posture candidates", disable=not (ev.progress_bar and sys.stderr.isatty())
    ):
        scored.append((_figures(move_times(chain, limits, q0, P, R, cfg), cfg.fail_time), q0))
    if not scored:
        raise ConfigError(
            f"no sampled configuration puts the palm within {cfg.radius} m of {centre.tolist()} facing "
            f"{normal.tolist()}: raise 'samples', 'radius' or 'normal_angle_deg'"
        )
    scored.sort(key=lambda s: s[0]["mean_s"])
    best_fig, best_q = scored[0]
    metrics = {
        "targets": len(P),
        "targets_per_object": {n: names.count(n) for n in ev.object_list},
        "target_mean_position": centre.tolist(),
        "target_mean_normal": normal.tolist(),
        "candidates": len(scored),
        "velocity_preset": limits.velocity_preset,
        "iiwa_home": {"qpos": list(IIWA_HOME), **baseline},
        "best": {"qpos": [round(float(v), 3) for v in best_q], **best_fig},
        "next": [{"qpos": [round(float(v), 3) for v in q], **f} for f, q in scored[1:6]],
        "seed": cfg.seed,
    }
    emit_metrics(cfg.out_dir, metrics)
    q_txt = "[" + ", ".join(f"{float(v):.3f}" for v in best_q) + "]"
    print(f"home_qpos: {q_txt}\ncatcher.motion.ik.rest: {q_txt}", file=sys.stderr)
    return metrics


def main(argv: list[str] | None = None) -> dict:
    cfg = config.parse_cli(ReadyConfig, argv, prog="python -m eval.ready_posture", description=__doc__)
    return run(cfg)


if __name__ == "__main__":
    main()
