"""Measure the flight data: ``python -m eval.flight --config configs/eval/flight.yaml``.

Per object, over ``n_throws`` seeded throws:

* ``vel_rmse`` (m/s), ``acc_rmse`` (m/s^2): preprocessed linear velocity and acceleration of the
  measurement frame against the simulator's true ones, at the recording noise of the config;
  ``quat_rate_rmse`` (1/s) and ``quat_acc_rmse`` (1/s^2) for the quaternion part of xi_dot, xi_ddot;
* ``ballistic_dev_m_at_0.5s``: mean distance at 0.5 s between the measurement frame in air and in
  vacuum from the same initial state (the ballistic flight, ground ignored);
* ``throws_per_s``: simulator throughput on one thread (throws flown to z < 0, without recording);
  ``seconds_per_20_throws`` is the same figure as the time for 20 throws.

Writes ``metrics.json`` (printed as the last stdout line) and ``flight_<object>.png`` with a few
throws (position and orientation over time, measured and true).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from eval.common import emit_metrics
from torchcatch.config import parse_cli, to_dict
from torchcatch.data.preprocess import PreprocessConfig, preprocess
from torchcatch.data.recording import Recording, RecordingConfig, record, sim_timestep_for
from torchcatch.exceptions import DataError
from torchcatch.sim.objects import get_object, object_names
from torchcatch.sim.throws import TABLE1, ThrowConfig, ballistic_deviation, sample_throw, simulate_throw

# Issue 4 targets.
MIN_BALLISTIC_DEV_M = 0.03
NON_BALLISTIC = ("bottle", "racket", "box")
MAX_SECONDS_PER_20 = 10.0


@dataclasses.dataclass
class FlightEvalConfig:
    """Options of the flight evaluation.

    Attributes:
        seed: seed of every draw.
        objects: objects to measure.
        n_throws: throws per object.
        preset: throw ranges: ``"default"`` is Table I where the paper has it, else the paper's
            simulation ranges; or force ``"paper_sim"`` / ``"table1"``.
        ballistic_at_s: time at which the ballistic deviation is measured (s).
        n_plot: throws drawn per object.
        out_dir: where metrics.json and the figures go.
        throw: simulator options (its preset is replaced by ``preset``).
        recording: mocap rate and noise.
        preprocess: filter and spline options.
    """

    seed: int = 0
    objects: list[str] = dataclasses.field(default_factory=object_names)
    n_throws: int = 20
    preset: Literal["default", "paper_sim", "table1"] = "default"
    ballistic_at_s: float = 0.5
    n_plot: int = 3
    out_dir: str = "runs/eval_flight"
    throw: ThrowConfig = dataclasses.field(default_factory=ThrowConfig)
    recording: RecordingConfig = dataclasses.field(default_factory=RecordingConfig)
    preprocess: PreprocessConfig = dataclasses.field(default_factory=PreprocessConfig)

    def __post_init__(self) -> None:
        for name in self.objects:
            get_object(name)


def _rmse(errors: list[np.ndarray]) -> float:
    return float(np.sqrt(np.mean(np.concatenate(errors) ** 2)))


def _plot(path: Path, name: str, recs: list[Recording], trajs: list[list[Any]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
    for i, (rec, segs) in enumerate(zip(recs, trajs, strict=True)):
        c = f"C{i}"
        for d, ls in zip(range(3), ("-", "--", ":"), strict=True):
            axes[0].plot(rec.true_t, rec.true_xi[:, d], color=c, ls=ls, lw=1.2)
            axes[0].plot(rec.t, rec.pos[:, d], ".", color=c, ms=1.5)
        for d, ls in zip(range(4), ("-", "--", ":", "-."), strict=True):
            axes[1].plot(rec.true_t, rec.true_xi[:, 3 + d], color=c, ls=ls, lw=1.2)
            for seg in segs:
                axes[1].plot(seg.t, seg.xi[:, 3 + d], color="k", ls=ls, lw=0.5, alpha=0.5)
    axes[0].set_ylabel("position x (-), y (--), z (:) [m]")
    axes[1].set_ylabel("quaternion w, x, y, z [-]")
    axes[1].set_xlabel("time since release [s]")
    axes[0].set_title(f"{name}: true (lines) and measured (dots) flights; preprocessed quaternion in black")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _measure(cfg: FlightEvalConfig, name: str, out: Path) -> dict[str, float]:
    preset = cfg.preset
    if preset == "default":
        preset = "table1" if name in TABLE1 else "paper_sim"
    throw = dataclasses.replace(cfg.throw, preset=preset)
    rng = np.random.default_rng([cfg.seed, object_names().index(name)])
    inits = [sample_throw(name, throw, rng) for _ in range(cfg.n_throws)]
    dt = sim_timestep_for(cfg.recording.rate_hz, throw.timestep)
    kw = {"timestep": dt, "max_time": throw.max_time, "density": throw.density, "viscosity": throw.viscosity}

    simulate_throw(name, inits[0].x0, inits[0].v0, inits[0].w0, **kw)  # compile the model outside the timing
    t0 = time.perf_counter()
    flights = [
        simulate_throw(name, i.x0, i.v0, i.w0, q0=i.q0, internal_qpos=i.internal_qpos, **kw) for i in inits
    ]
    sim_s = time.perf_counter() - t0

    ev, ea, eqd, eqdd = [], [], [], []
    recs, trajs = [], []
    for init, flight in zip(inits, flights, strict=True):
        try:
            rec = record(flight, cfg.recording, rng, init)
        except DataError:  # never visible: not a recordable throw
            continue
        segs = preprocess(rec.t, rec.pos, rec.quat, cfg.preprocess, source=f"{name} throw")
        for seg in segs:
            k = np.round((seg.t.numpy() - rec.true_t[0]) * rec.rate_hz).astype(int)
            ev.append(seg.xi_dot[:, :3].numpy() - rec.true_xi_dot[k, :3])
            ea.append(seg.xi_ddot[:, :3].numpy() - rec.true_xi_ddot[k, :3])
            eqd.append(seg.xi_dot[:, 3:].numpy() - rec.true_xi_dot[k, 3:])
            eqdd.append(seg.xi_ddot[:, 3:].numpy() - rec.true_xi_ddot[k, 3:])
        recs.append(rec)
        trajs.append(segs)
    dev = [
        ballistic_deviation(name, i, cfg.ballistic_at_s, dt, throw.density, throw.viscosity) for i in inits
    ]
    if cfg.n_plot > 0:
        _plot(out / f"flight_{name}.png", name, recs[: cfg.n_plot], trajs[: cfg.n_plot])
    return {
        "preset": preset,
        "rate_hz": cfg.recording.rate_hz,
        "n_throws": len(inits),
        "n_recorded": len(recs),
        "n_samples": int(sum(len(e) for e in ev)),
        "vel_rmse": _rmse(ev),
        "acc_rmse": _rmse(ea),
        "quat_rate_rmse": _rmse(eqd),
        "quat_acc_rmse": _rmse(eqdd),
        f"ballistic_dev_m_at_{cfg.ballistic_at_s:g}s": float(np.mean(dev)),
        "ballistic_dev_min_m": float(np.min(dev)),
        "throws_per_s": len(inits) / sim_s,
        "seconds_per_20_throws": 20.0 * sim_s / len(inits),
        "sim_timestep_s": dt,
    }


def run(cfg: FlightEvalConfig) -> dict[str, Any]:
    """Measure every object of ``cfg``; writes metrics.json and the figures, returns the metrics."""
    torch.set_num_threads(1)
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    per_object = {name: _measure(cfg, name, out) for name in cfg.objects}
    key = f"ballistic_dev_m_at_{cfg.ballistic_at_s:g}s"
    targets = {
        "ballistic_dev_ok": all(
            per_object[n][key] >= MIN_BALLISTIC_DEV_M for n in NON_BALLISTIC if n in per_object
        ),
        "20_throws_under_10s": all(
            m["seconds_per_20_throws"] < MAX_SECONDS_PER_20 for m in per_object.values()
        ),
    }
    metrics = {**per_object, "targets": targets, "config": to_dict(cfg)}
    emit_metrics(out, metrics)
    return metrics


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    return run(parse_cli(FlightEvalConfig, argv, prog="python -m eval.flight", description=__doc__))


if __name__ == "__main__":
    main()
