"""Forecast accuracy of the learned dynamics: ``python -m eval.prediction --config configs/eval/prediction.yaml``.

The paper's Fig. 12 and 13. For each object and each held-out test throw (noisy mocap measurements
with dropouts, as recorded in the dataset), the *catch time* ``t_c`` is the moment the true flight
comes closest to ``catch_center``. For a lead time ``h`` (how long before the catch the prediction
is made), an EKF runs over the measurements up to ``t_c - h``; its state is integrated forward to
``t_c`` (RK4) and compared with the true pose there. So ``h`` is at once the forecast horizon and
(counted backwards from the catch, as in the paper) the part of the flight not yet observed.

Three process models share the same EKF structure and noise settings:

* ``svr``: the learned :class:`~torchcatch.flight.ObjectDynamics` (``<model_dir>/<object>.safetensors``);
* ``ballistic``: gravity only, constant angular velocity;
* ``rigid_body``: torque-free rigid body with the object's mass distribution (inertia and centre of
  mass read from its MJCF), no drag;
* ``svr_sliding_mass`` (the objects of ``sliding_mass``, the water bottle): the water as a hidden state
  (:class:`~torchcatch.flight.SlidingMassModel`: the MJCF's shell and sliding mass, the air from the
  learned model of the object with the same shell) with its 20-D :class:`~torchcatch.flight.SlidingMassEKF`.

``metrics.json`` holds, per object and model, ``pos_err_m`` and ``ori_err_deg`` (mean over test
throws; ``*_median`` too) at each of ``horizons``, the number of throws each figure averages, under
``from_true_state`` the same errors of forecasts started from the true state every
``true_state_every_s`` along each test throw (the model alone, without the filter, on many more
starts than one catch per throw: the steadier figure for comparing two models), for the learned
model under ``state_parts`` which part of the filter's state costs its forecasts (:func:`state_part_errors`:
the errors ``state_parts_horizon`` ahead from the EKF's state, from it with the true velocity, quaternion
rate or both, and from the true state, by the time since the first measurement), and
under ``scaling`` the SVR+EKF errors after training on 20, 50 and 100 throws (``train_throws``) at the
shipped model's hyperparameters. Figures: ``fig12_prediction_error.png`` (error vs lead time) and
``fig13_<object>.png`` (one throw of ``plot_object`` with the predictions from ``fig13_lead_s`` before
the catch).

Every model file is checked (format version, object) before anything is computed or written.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from eval.common import emit_metrics
from torchcatch.config import parse_cli, to_dict
from torchcatch.data.dataset import load_recordings
from torchcatch.data.recording import Recording
from torchcatch.exceptions import ConfigError, DataError
from torchcatch.flight import (
    BallisticModel,
    EKFConfig,
    ObjectDynamics,
    PoseEKF,
    RigidBodyModel,
    SlidingMassEKF,
    SlidingMassModel,
    SlidingMassNoise,
    forecast,
)
from torchcatch.geometry import quat_angle_between
from torchcatch.io import write_json
from torchcatch.sim.objects import get_object

SLIDING = "svr_sliding_mass"
MODELS = ("svr", "ballistic", "rigid_body", SLIDING)
# Targets of issue 5 (0.1 s decides a catch: replanning stops 0.09 s before contact).
TARGET_HORIZON = 0.1
MAX_POS_ERR_M = 0.015
MAX_ORI_ERR_DEG = 6.0
MUST_BEAT_BASELINES = ("bottle", "water_bottle", "racket", "box")


@dataclasses.dataclass
class PredictionEvalConfig:
    """Options of the prediction evaluation.

    Attributes:
        seed: seed of every random draw (dataset generation).
        objects: objects to evaluate.
        model_dir: where ``<object>.safetensors`` are (written by ``train.dynamics``).
        data_dir: test throws come from ``<data_dir>/<object>`` (generated from ``data_config`` if missing).
        data_config: ``train.throws`` config of each dataset; ``{object}`` is replaced.
        n_test: test throws per object (the paper tests ten); 0 uses all.
        horizons: lead times reported in metrics.json (s).
        curve_lead_s: largest lead time of the Fig. 12 curve (s).
        curve_step_frames: spacing of the curve's lead times, in sampling frames.
        catch_center: the catch time of a throw is when its true position is closest to this point (m).
        init_measurements: measurements that initialize the EKF (finite differences).
        forecast_dt: RK4 step of the forecasts (s).
        ekf: EKF noise settings (the same for every process model).
        sliding_mass: objects evaluated also with ``svr_sliding_mass``, each mapped to the object whose
            learned dynamics give the air on the same shell (``{water_bottle: bottle}``; {} for none).
        sliding_mass_noise: that filter's noise and prior for the sliding mass.
        train_throws: training-set sizes of the scaling study; empty skips it.
        scaling_data_dir: datasets with ``max(train_throws)`` training throws go here.
        plot_object: object drawn in the Fig. 13 figure ('' for none).
        fig13_lead_s: lead time of the predictions drawn in Fig. 13 (s).
        true_state_every_s: spacing of the true states the ``from_true_state`` forecasts start from (s);
            0 skips them.
        state_parts_horizon: horizon (s) of the ``state_parts`` study of the learned model (where the
            filter's state costs the forecast, :func:`state_part_errors`); 0 skips it.
        state_parts_every_frames: spacing of its starts, in sampling frames.
        state_parts_bins: its bins of the time since the throw's first measurement (s): edges after 0,
            the last bin open.
        out_dir: where metrics.json and the figures go.
    """

    seed: int = 0
    objects: list[str] = dataclasses.field(
        default_factory=lambda: ["bottle", "water_bottle", "racket", "box", "hammer"]
    )
    model_dir: str = "models/dynamics"
    data_dir: str = "data"
    data_config: str = "configs/data/{object}.yaml"
    n_test: int = 10
    horizons: list[float] = dataclasses.field(default_factory=lambda: [0.1, 0.2, 0.3, 0.5])
    curve_lead_s: float = 0.5
    curve_step_frames: int = 6
    catch_center: tuple[float, float, float] = (0.0, 0.0, 0.5)
    init_measurements: int = 3
    forecast_dt: float = 0.01
    ekf: EKFConfig = dataclasses.field(default_factory=EKFConfig)
    sliding_mass: dict[str, str] = dataclasses.field(default_factory=dict)
    sliding_mass_noise: SlidingMassNoise = dataclasses.field(default_factory=SlidingMassNoise)
    train_throws: list[int] = dataclasses.field(default_factory=lambda: [20, 50, 100])
    scaling_data_dir: str = "data/scaling"
    plot_object: str = "water_bottle"
    fig13_lead_s: float = 0.5
    true_state_every_s: float = 0.05
    state_parts_horizon: float = 0.4
    state_parts_every_frames: int = 6
    state_parts_bins: list[float] = dataclasses.field(default_factory=lambda: [0.05, 0.15, 0.3])
    out_dir: str = "runs/eval_prediction"

    def __post_init__(self) -> None:
        if not self.objects:
            raise ConfigError("objects: needs at least one object")
        for name in self.objects:
            get_object(name)
        if self.plot_object and self.plot_object not in self.objects:
            raise ConfigError(
                f"plot_object {self.plot_object!r} is not one of the evaluated objects {self.objects}"
            )
        bad = [h for h in self.horizons if not (math.isfinite(h) and h > 0)]
        if not self.horizons or bad:
            raise ConfigError(f"horizons must be a non-empty list of positive seconds, got {self.horizons}")
        if self.n_test < 0:
            raise ConfigError(f"n_test must be >= 0 (0: all), got {self.n_test}")
        if self.curve_step_frames < 1 or not self.curve_lead_s > 0:
            raise ConfigError(
                f"curve_step_frames must be >= 1 and curve_lead_s > 0, got {self.curve_step_frames}, "
                f"{self.curve_lead_s}"
            )
        if self.init_measurements < 1:
            raise ConfigError(f"init_measurements must be >= 1, got {self.init_measurements}")
        if not self.forecast_dt > 0:
            raise ConfigError(f"forecast_dt must be > 0, got {self.forecast_dt}")
        if not self.true_state_every_s >= 0:
            raise ConfigError(f"true_state_every_s must be >= 0 (0: none), got {self.true_state_every_s}")
        if not (math.isfinite(self.state_parts_horizon) and self.state_parts_horizon >= 0):
            raise ConfigError(
                f"state_parts_horizon must be >= 0 seconds (0: none), got {self.state_parts_horizon}"
            )
        if self.state_parts_every_frames < 1:
            raise ConfigError(f"state_parts_every_frames must be >= 1, got {self.state_parts_every_frames}")
        edges = self.state_parts_bins
        if not all(math.isfinite(e) and e > 0 for e in edges) or sorted(set(edges)) != list(edges):
            raise ConfigError(
                f"state_parts_bins must be increasing positive seconds (the edges after 0), got {edges}"
            )
        for name, air in self.sliding_mass.items():
            if name not in self.objects:
                raise ConfigError(
                    f"sliding_mass: {name!r} is not one of the evaluated objects {self.objects}"
                )
            if not get_object(name).internal_joints:
                raise ConfigError(f"sliding_mass: {name!r} has no internal joints (nothing slides in it)")
            if get_object(air).internal_joints:
                raise ConfigError(
                    f"sliding_mass: the air model of {name!r} must be a rigid object, got {air!r}"
                )
        if any(n < 1 for n in self.train_throws):
            raise ConfigError(f"train_throws must be positive counts, got {self.train_throws}")


# --------------------------------------------------------------------------------------------------
def load_models(cfg: PredictionEvalConfig) -> dict[str, ObjectDynamics]:
    """Load and check every object's model file (raises ``ModelFileError`` before any work)."""
    return {
        name: ObjectDynamics.load(Path(cfg.model_dir) / f"{name}.safetensors", object_name=name)
        for name in cfg.objects
    }


def sliding_models(cfg: PredictionEvalConfig) -> dict[str, SlidingMassModel]:
    """The ``svr_sliding_mass`` model of each object of ``cfg.sliding_mass`` (its air model file checked first).

    Raises:
        ConfigError: the air model's object has another shell.  ModelFileError: as :func:`load_models`.
    """
    return {
        name: SlidingMassModel.with_air_of(get_object(name), get_object(air), cfg.model_dir)
        for name, air in cfg.sliding_mass.items()
    }


def make_filter(model: Any, cfg: PredictionEvalConfig) -> PoseEKF | SlidingMassEKF:
    """The EKF of a process model: the 20-D one for a sliding-mass model, else :class:`PoseEKF`."""
    if isinstance(model, SlidingMassModel):
        return SlidingMassEKF(model, cfg.ekf, cfg.sliding_mass_noise)
    return PoseEKF(model, cfg.ekf)


def forecast_poses(model: Any, x0: Tensor, horizon: float, dt: float) -> tuple[Tensor, Tensor]:
    """Forecast ``x0 (B, n)`` (14- or 20-D states) ``horizon`` ahead: ``(t (T,) from 0, poses (B, T, 7))``."""
    if isinstance(model, SlidingMassModel):
        t, X = model.forecast(x0, horizon, dt)
        return t, X[..., :7]
    fc = forecast(model, x0, horizon, dt=dt)
    return fc.t - fc.t[0], fc.zeta[..., :7]


def true_states(model: Any, rec: Recording) -> Tensor:
    """A recording's true states in ``model``'s layout: ``(M, 14)``, or ``(M, 20)`` with the sliding mass."""
    if isinstance(model, SlidingMassModel):
        return model.true_state(rec.true_xi, rec.true_xi_dot, rec.true_com, rec.true_t)
    return torch.as_tensor(np.concatenate([rec.true_xi, rec.true_xi_dot], axis=1))


def baselines(name: str) -> dict[str, Any]:
    """The physics baselines of one object: ballistic, and rigid body with the MJCF's mass distribution."""
    spec = get_object(name)
    return {
        "ballistic": BallisticModel(),
        "rigid_body": RigidBodyModel(spec.inertia, spec.com_in_measurement),
    }


def catch_index(rec: Recording, center: Sequence[float]) -> int:
    """Grid index at which the true measurement-frame position is closest to ``center``."""
    d = np.linalg.norm(rec.true_xi[:, :3] - np.asarray(center, dtype=np.float64), axis=1)
    return int(np.argmin(d))


def filter_states(
    model: Any, rec: Recording, cut_indices: Sequence[int], cfg: PredictionEvalConfig
) -> dict[int, Tensor]:
    """Run the EKF over the measurements and return its state right after each cut grid index.

    A grid frame without a measurement (a dropout) is a predict-only step. Cuts before the
    ``init_measurements``-th measurement have no estimate and are left out.

    Args:
        model: process model (acceleration model with ``jacobian``).
        rec: one recorded throw.
        cut_indices: grid indices (into ``rec.true_t``).
        cfg: EKF settings.

    Returns:
        grid index -> state (``(14,)``, ``(20,)`` for a sliding-mass model) at ``rec.true_t[index]``.
    """
    obs = np.nonzero(rec.observed)[0]
    if len(obs) < cfg.init_measurements:
        return {}
    meas = np.concatenate([rec.pos, rec.quat], axis=1)
    k0 = int(obs[cfg.init_measurements - 1])
    wanted = sorted(k for k in set(cut_indices) if k >= k0)
    if not wanted:
        return {}
    ekf = make_filter(model, cfg)
    ekf.reset(rec.t[: cfg.init_measurements], meas[: cfg.init_measurements])
    row_of = {int(k): i for i, k in enumerate(obs)}
    out: dict[int, Tensor] = {}
    if wanted[0] == k0:
        out[k0] = ekf.state
    for k in range(k0 + 1, wanted[-1] + 1):
        row = row_of.get(k)
        ekf.update(float(rec.true_t[k]), None if row is None else meas[row])
        if k in wanted:
            out[k] = ekf.state
    return out


def forecast_errors(
    model: Any, rec: Recording, k_catch: int, leads: Sequence[int], cfg: PredictionEvalConfig
) -> dict[int, tuple[float, float]]:
    """Position (m) and orientation (deg) error at the catch for each lead (in frames).

    Returns:
        lead (frames) -> (position error, orientation error); leads without an estimate are missing.
    """
    cuts = {k_catch - lead: lead for lead in leads if k_catch - lead >= 0}
    states = filter_states(model, rec, list(cuts), cfg)
    true = torch.as_tensor(rec.true_xi[k_catch], dtype=torch.float64)
    out = {}
    for k, state in states.items():
        horizon = float(rec.true_t[k_catch] - rec.true_t[k])
        end = forecast_poses(model, state[None], horizon, cfg.forecast_dt)[1][:, -1]
        out[cuts[k]] = _pose_errors(end, true[None])[0]
    return out


def true_state_errors(model: Any, recs: list[Recording], cfg: PredictionEvalConfig) -> dict[str, Any]:
    """Errors of forecasts started from the true state every ``cfg.true_state_every_s`` of each throw.

    For a horizon ``h`` every start with a true pose ``h`` later (the nearest grid frame) counts once.

    Returns:
        ``pos_err_m``, ``ori_err_deg`` (means), their ``*_median`` and ``n_starts``, each keyed by horizon.
    """
    errs: dict[float, list[tuple[float, float]]] = {h: [] for h in cfg.horizons}
    for rec in recs:
        step = max(1, round(cfg.true_state_every_s * rec.rate_hz))
        starts = np.arange(0, len(rec.true_t), step)
        t_fc, poses = forecast_poses(
            model, true_states(model, rec)[starts], max(cfg.horizons), cfg.forecast_dt
        )
        for h in cfg.horizons:
            j = int(torch.argmin((t_fc - h).abs()))
            k = starts + round(h * rec.rate_hz)
            ok = k < len(rec.true_t)
            if not ok.any():
                continue
            errs[h].extend(_pose_errors(poses[torch.as_tensor(ok), j], torch.as_tensor(rec.true_xi[k[ok]])))
    out: dict[str, Any] = {name: {} for name in (*_STATS, "n_starts")}
    for h, e in errs.items():
        key = f"{h:g}"
        out["n_starts"][key] = len(e)
        for name, value in _error_stats(e).items():
            out[name][key] = value
    return out


# The states the state_parts study forecasts from: the filter's, with some of its parts replaced by the truth's
# (slices of the 14-D zeta = [p, q, v, q_dot]), and the true state.
STATE_PARTS: dict[str, tuple[slice, ...]] = {
    "filter": (),
    "true_velocity": (slice(7, 10),),
    "true_quat_rate": (slice(10, 14),),
    "true_rates": (slice(7, 14),),
    "true_state": (slice(0, 14),),
}


def state_part_errors(model: Any, recs: list[Recording], cfg: PredictionEvalConfig) -> dict[str, Any]:
    """Where the filter's state costs the forecast: errors ``cfg.state_parts_horizon`` ahead of forecasts from
    the EKF's state every ``cfg.state_parts_every_frames`` frames of each throw, and from that state with its
    velocity, its quaternion rate or both replaced by the true ones, and from the true state
    (:data:`STATE_PARTS`), binned by the time since the throw's first measurement.

    For a 14-D model (not a sliding-mass one). Returns ``bins_s`` (the bins' [low, high) edges, the last
    high null), ``n_starts``, the median ``velocity_err_m_s`` and ``quat_rate_err`` of the filter's state
    (norms of the differences), and ``pos_err_m_median`` / ``ori_err_deg_median`` per state (lists over
    the bins; NaN for an empty bin).
    """
    h = cfg.state_parts_horizon
    edges = [0.0, *cfg.state_parts_bins, math.inf]
    since: list[float] = []
    v_err: list[float] = []
    w_err: list[float] = []
    errs: dict[str, list[tuple[float, float]]] = {name: [] for name in STATE_PARTS}
    for rec in recs:
        hk = round(h * rec.rate_hz)
        cuts = list(range(0, len(rec.true_t) - hk, cfg.state_parts_every_frames))
        states = filter_states(model, rec, cuts, cfg)
        if not states:  # too few measurements
            continue
        ks = sorted(states)
        filt = torch.stack([states[k] for k in ks]).to(torch.float64)
        truth = true_states(model, rec)[ks].to(torch.float64)
        target = torch.as_tensor(rec.true_xi[np.asarray(ks) + hk])
        t_first = float(rec.true_t[np.flatnonzero(rec.observed)[0]])
        since.extend(float(rec.true_t[k]) - t_first for k in ks)
        v_err.extend((filt[:, 7:10] - truth[:, 7:10]).norm(dim=1).tolist())
        w_err.extend((filt[:, 10:14] - truth[:, 10:14]).norm(dim=1).tolist())
        for name, parts in STATE_PARTS.items():
            x0 = filt.clone()
            for part in parts:
                x0[:, part] = truth[:, part]
            end = forecast_poses(model, x0, hk / rec.rate_hz, cfg.forecast_dt)[1][:, -1]
            errs[name].extend(_pose_errors(end, target))
    t = np.asarray(since)
    bins = [(lo, hi) for lo, hi in zip(edges[:-1], edges[1:], strict=True)]
    masks = [(t >= lo) & (t < hi) for lo, hi in bins]

    def medians(values: Sequence[float]) -> list[float]:
        x = np.asarray(values, dtype=np.float64)
        return [float(np.median(x[m])) if m.any() else float("nan") for m in masks]

    return {
        "horizon_s": h,
        "bins_s": [[lo, None if math.isinf(hi) else hi] for lo, hi in bins],
        "n_starts": [int(m.sum()) for m in masks],
        "velocity_err_m_s": medians(v_err),
        "quat_rate_err": medians(w_err),
        "pos_err_m_median": {n: medians([p for p, _ in e]) for n, e in errs.items()},
        "ori_err_deg_median": {n: medians([o for _, o in e]) for n, e in errs.items()},
    }


_STATS = ("pos_err_m", "ori_err_deg", "pos_err_m_median", "ori_err_deg_median")


def _pose_errors(pred: Tensor, true: Tensor) -> list[tuple[float, float]]:
    """(position error m, orientation error deg) of each forecast pose ``pred (B, 7)`` against ``true (B, 7)``."""
    pos = (pred[:, :3] - true[:, :3]).norm(dim=1)
    ori = torch.rad2deg(quat_angle_between(pred[:, 3:7], true[:, 3:7]))
    return list(zip(pos.tolist(), ori.tolist(), strict=True))


def _error_stats(errs: Sequence[tuple[float, float]]) -> dict[str, float]:
    """Means and medians of (position, orientation) errors, keyed as in metrics.json; NaN when empty."""
    e = np.asarray(errs, dtype=np.float64).reshape(-1, 2)
    if not len(e):
        return dict.fromkeys(_STATS, float("nan"))
    pos, ori = e[:, 0], e[:, 1]
    return dict(
        zip(_STATS, map(float, (pos.mean(), ori.mean(), np.median(pos), np.median(ori))), strict=True)
    )


def _leads(rate_hz: float, cfg: PredictionEvalConfig) -> tuple[dict[float, int], list[int]]:
    horizons = {h: round(h * rate_hz) for h in cfg.horizons}
    n_curve = round(cfg.curve_lead_s * rate_hz)
    curve = list(range(0, n_curve + 1, cfg.curve_step_frames))
    return horizons, curve


def evaluate_object(
    name: str, models: dict[str, Any], recs: list[Recording], cfg: PredictionEvalConfig
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Errors of every model on the test throws of one object: (metrics, curves)."""
    rate = recs[0].rate_hz
    horizons, curve = _leads(rate, cfg)
    leads = sorted(set(curve) | set(horizons.values()))
    per_model: dict[str, dict[int, list[tuple[float, float]]]] = {m: {} for m in models}
    for rec in recs:
        k_catch = catch_index(rec, cfg.catch_center)
        for m, model in models.items():
            for lead, err in forecast_errors(model, rec, k_catch, leads, cfg).items():
                per_model[m].setdefault(lead, []).append(err)
    metrics: dict[str, Any] = {}
    curves: dict[str, Any] = {"lead_s": [lead / rate for lead in curve]}
    for m, errs in per_model.items():
        entry: dict[str, Any] = {name: {} for name in (*_STATS, "n_throws")}
        for h, lead in horizons.items():
            key = f"{h:g}"
            entry["n_throws"][key] = len(errs.get(lead, []))
            for name, value in _error_stats(errs.get(lead, [])).items():
                entry[name][key] = value
        if cfg.true_state_every_s > 0:
            entry["from_true_state"] = true_state_errors(models[m], recs, cfg)
        if m == "svr" and cfg.state_parts_horizon > 0:
            entry["state_parts"] = state_part_errors(models[m], recs, cfg)
        metrics[m] = entry
        curves[m] = {
            "pos_err_m": [
                float(np.mean([p for p, _ in errs.get(lead, [(np.nan, np.nan)])])) for lead in curve
            ],
            "ori_err_deg": [
                float(np.mean([o for _, o in errs.get(lead, [(np.nan, np.nan)])])) for lead in curve
            ],
        }
    return metrics, curves


# --------------------------------------------------------------------------------------------------
def _plot_fig12(path: Path, curves: dict[str, Any]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(curves)
    fig, axes = plt.subplots(2, len(names), figsize=(3.6 * len(names), 6), squeeze=False)
    styles = {
        "svr": ("C0", "SVR-RBF + EKF"),
        "ballistic": ("C1", "ballistic"),
        "rigid_body": ("C2", "rigid body"),
        SLIDING: ("C3", "sliding mass (water) + SVR air + EKF"),
    }
    for j, name in enumerate(names):
        lead = np.asarray(curves[name]["lead_s"])
        for m in MODELS:
            if m not in curves[name]:
                continue
            color, label = styles[m]
            axes[0, j].plot(lead, 100 * np.asarray(curves[name][m]["pos_err_m"]), color=color, label=label)
            axes[1, j].plot(lead, curves[name][m]["ori_err_deg"], color=color, label=label)
        axes[0, j].set_title(name)
        for ax in axes[:, j]:
            ax.invert_xaxis()  # as in the paper: time before the catch, counting down to 0
            ax.grid(alpha=0.3)
        axes[1, j].set_xlabel("prediction made this long before the catch [s]")
    axes[0, 0].set_ylabel("position error at the catch [cm]")
    axes[1, 0].set_ylabel("orientation error at the catch [deg]")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("Forecast error vs. lead time (cf. paper Fig. 12); mean over test throws")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_fig13(
    path: Path, name: str, rec: Recording, models: dict[str, Any], cfg: PredictionEvalConfig
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k_catch = catch_index(rec, cfg.catch_center)
    lead = round(cfg.fig13_lead_s * rec.rate_hz)
    k_cut = max(k_catch - lead, int(np.nonzero(rec.observed)[0][cfg.init_measurements - 1]))
    horizon = float(rec.true_t[-1] - rec.true_t[k_cut])
    fig, axes = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    for d, ls in zip(range(3), ("-", "--", ":"), strict=True):
        axes[0].plot(
            rec.true_t, rec.true_xi[:, d], color="k", ls=ls, lw=1.5, label="true" if d == 0 else None
        )
    for d, ls in zip(range(4), ("-", "--", ":", "-."), strict=True):
        axes[1].plot(rec.true_t, rec.true_xi[:, 3 + d], color="k", ls=ls, lw=1.5)
    for m, color in (("svr", "C0"), ("rigid_body", "C2"), ("ballistic", "C1"), (SLIDING, "C3")):
        if m not in models:
            continue
        state = filter_states(models[m], rec, [k_cut], cfg).get(k_cut)
        if state is None:
            continue
        t_fc, poses = forecast_poses(models[m], state[None], horizon, cfg.forecast_dt)
        t_fc = t_fc.numpy() + float(rec.true_t[k_cut])
        z = poses[0].numpy().copy()
        # the forecast may come back with the opposite quaternion sign: draw it in the truth's hemisphere
        true_q = rec.true_xi[np.clip(np.searchsorted(rec.true_t, t_fc), 0, len(rec.true_t) - 1), 3:]
        z[:, 3:7] *= np.sign((z[:, 3:7] * true_q).sum(1, keepdims=True) + 1e-12)
        for d, ls in zip(range(3), ("-", "--", ":"), strict=True):
            axes[0].plot(t_fc, z[:, d], color=color, ls=ls, lw=1.2, label=m if d == 0 else None)
        for d, ls in zip(range(4), ("-", "--", ":", "-."), strict=True):
            axes[1].plot(t_fc, z[:, 3 + d], color=color, ls=ls, lw=1.2)
    for ax in axes:
        ax.axvline(rec.true_t[k_cut], color="grey", lw=0.8)
        ax.axvline(rec.true_t[k_catch], color="grey", lw=0.8, ls="--")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("position x (-), y (--), z (:) [m]")
    axes[1].set_ylabel("quaternion w, x, y, z [-]")
    axes[1].set_xlabel("time since release [s]; grey: last measurement used, dashed: catch")
    axes[0].legend(fontsize=8)
    axes[0].set_title(
        f"{name}: true flight and predictions from {cfg.fig13_lead_s:g} s before the catch (cf. Fig. 13)"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# --------------------------------------------------------------------------------------------------
def _test_recordings(cfg: PredictionEvalConfig, name: str) -> list[Recording]:
    from train.dynamics import DynamicsConfig, ensure_dataset

    root = ensure_dataset(DynamicsConfig(object=name, seed=cfg.seed, data_dir=cfg.data_dir,
                                         data_config=cfg.data_config))  # fmt: skip
    recs = load_recordings(root, "test")
    if not recs:
        raise DataError(f"{root}: no test throws")
    return recs[: cfg.n_test] if cfg.n_test else recs


def scaling_study(
    cfg: PredictionEvalConfig, name: str, shipped: ObjectDynamics, recs: list[Recording]
) -> dict[str, Any]:
    """SVR+EKF errors after training on each of ``cfg.train_throws`` throws, with the shipped model's
    hyperparameters, inputs, physics prior and preprocessing.

    The training set is subsampled to the shipped model's ``max_samples``, so that more throws cover
    more of the state space at the same SVR problem size.
    """
    from torchcatch.config import from_dict
    from torchcatch.data.preprocess import PreprocessConfig
    from train.dynamics import DynamicsConfig, ensure_dataset, load_samples

    header_cfg = _shipped_config(cfg, name)
    out: dict[str, Any] = {}
    base = DynamicsConfig(
        object=name,
        seed=cfg.seed,
        data_dir=cfg.scaling_data_dir,
        data_config=cfg.data_config,
        max_samples=int(header_cfg.get("max_samples", 1200)),
        inputs=shipped.inputs,  # the shipped model's inputs and preprocessing, like its hyperparameters
        preprocess=from_dict(PreprocessConfig, header_cfg.get("preprocess")),
    )
    ensure_dataset(base, max(cfg.train_throws))
    hp = {k: float(shipped.hparams[k]) for k in ("C", "gamma", "epsilon")}
    for n in cfg.train_throws:
        samples = load_samples(dataclasses.replace(base, max_train_throws=n))
        t0 = time.perf_counter()
        model = ObjectDynamics.fit(
            samples.zeta, samples.target, **hp, inputs=base.inputs, prior=shipped.prior
        )
        fit_s = time.perf_counter() - t0
        metrics, _ = evaluate_object(name, {"svr": model}, recs, cfg)
        out[str(n)] = {**metrics["svr"], "n_samples": len(samples.zeta), "stride": samples.stride,
                       "fit_seconds": fit_s}  # fmt: skip
    return out


def _shipped_config(cfg: PredictionEvalConfig, name: str) -> dict[str, Any]:
    from torchcatch.io import load_model

    _, header = load_model(Path(cfg.model_dir) / f"{name}.safetensors", "object_dynamics")
    return header.get("config") or {}


def run(cfg: PredictionEvalConfig) -> dict[str, Any]:
    """Evaluate every object; writes metrics.json, curves.json and the figures, returns the metrics."""
    torch.set_num_threads(1)
    learned = load_models(cfg)  # bad model files fail here, before anything is written
    sliding = sliding_models(cfg)
    t0 = time.perf_counter()
    results: dict[str, Any] = {}
    curves: dict[str, Any] = {}
    scaling: dict[str, Any] = {}
    fig13: tuple[str, Recording, dict[str, Any]] | None = None
    for name in cfg.objects:
        recs = _test_recordings(cfg, name)
        models = {"svr": learned[name], **baselines(name)}
        if name in sliding:
            models[SLIDING] = sliding[name]
        results[name], curves[name] = evaluate_object(name, models, recs, cfg)
        results[name]["n_test"] = len(recs)
        if name == cfg.plot_object:
            fig13 = (name, recs[0], models)
        if cfg.train_throws:
            scaling[name] = scaling_study(cfg, name, learned[name], recs)
    h = f"{TARGET_HORIZON:g}"
    targets: dict[str, Any] = {}
    if h in results[cfg.objects[0]]["svr"]["pos_err_m"]:
        targets["svr_at_0.1s_within_1.5cm_6deg"] = {
            n: results[n]["svr"]["pos_err_m"][h] <= MAX_POS_ERR_M
            and results[n]["svr"]["ori_err_deg"][h] <= MAX_ORI_ERR_DEG
            for n in cfg.objects
        }
    if sliding and h in results[next(iter(sliding))][SLIDING]["pos_err_m"]:
        targets[f"{SLIDING}_at_0.1s_within_1.5cm_6deg"] = {
            n: results[n][SLIDING]["pos_err_m"][h] <= MAX_POS_ERR_M
            and results[n][SLIDING]["ori_err_deg"][h] <= MAX_ORI_ERR_DEG
            for n in sliding
        }
        targets[f"{SLIDING}_beats_baselines_every_horizon"] = {
            n: all(
                results[n][SLIDING][k][hk] < min(results[n][b][k][hk] for b in ("ballistic", "rigid_body"))
                for k in ("pos_err_m", "ori_err_deg")
                for hk in results[n][SLIDING][k]
            )
            for n in sliding
        }
    targets["svr_beats_baselines_every_horizon"] = {
        n: all(
            results[n]["svr"][k][hk] < min(results[n][b][k][hk] for b in ("ballistic", "rigid_body"))
            for k in ("pos_err_m", "ori_err_deg")
            for hk in results[n]["svr"][k]
        )
        for n in cfg.objects
        if n in MUST_BEAT_BASELINES
    }
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    _plot_fig12(out / "fig12_prediction_error.png", curves)
    if fig13 is not None:
        _plot_fig13(out / f"fig13_{fig13[0]}.png", *fig13, cfg)
    write_json(out / "curves.json", curves)
    metrics = {
        **results,
        "scaling": scaling,
        "targets": targets,
        "seconds": time.perf_counter() - t0,
        "config": to_dict(cfg),
    }
    emit_metrics(out, metrics)
    return metrics


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    return run(parse_cli(PredictionEvalConfig, argv, prog="python -m eval.prediction", description=__doc__))


if __name__ == "__main__":
    main()
