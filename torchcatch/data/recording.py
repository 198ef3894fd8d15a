"""Motion-capture-like recording of a simulated flight: sampled, noisy, with dropouts, only when visible.

A motion capture system (the paper uses OptiTrack at 240 Hz; its iCub simulation recorded 100 Hz)
reports the pose of the object's measurement frame. :func:`record` turns a simulator
:class:`~torchcatch.sim.throws.Flight` into such a recording:

* samples at ``rate_hz``; the simulator's timestep must divide the sampling period, so that every
  sample is an exact simulator state (:func:`sim_timestep_for` picks such a timestep);
* Gaussian position noise (``position_noise_m`` per axis) and orientation noise (a rotation vector
  with ``orientation_noise_deg`` per axis, applied in the object frame);
* dropouts: at each frame a dropout starts with probability ``dropout_prob`` and lasts 1 to
  ``dropout_max_frames`` frames (markers occluded); dropped frames are absent from the recording;
* visibility: a frame is seen only while the measurement frame is within ``visibility_range_m``
  of the robot base (3.5 m in the paper, section III-B); the recording spans the first to the
  last visible frame.

The true states on the full sampling grid are kept alongside, for evaluation.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch

from torchcatch.exceptions import ConfigError, DataError
from torchcatch.geometry import axis_angle_to_quat, quat_mul
from torchcatch.sim.throws import Flight, ThrowConfig, ThrowInit, sample_throw, simulate_throw

__all__ = ["RecordingConfig", "Recording", "sim_timestep_for", "record", "simulate_recording"]


@dataclasses.dataclass
class RecordingConfig:
    """How the measurement frame is recorded.

    Attributes:
        rate_hz: sampling rate (Hz); the paper uses 240 (real) and 100 (simulation).
        position_noise_m: standard deviation of the position noise per axis (m).
        orientation_noise_deg: standard deviation of the orientation noise per axis (deg).
        dropout_prob: probability per frame that a dropout starts.
        dropout_max_frames: a dropout lasts 1 to this many frames (uniform).
        visibility_range_m: frames are seen only within this distance of the robot base (m).
        robot_base: robot base position in the world (m).
    """

    rate_hz: float = 240.0
    position_noise_m: float = 0.0002  # OptiTrack-like motion capture: about 0.2 mm per axis
    orientation_noise_deg: float = 0.3  # from three markers about 10 cm apart
    dropout_prob: float = 0.01
    dropout_max_frames: int = 5
    visibility_range_m: float = 3.5
    robot_base: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if self.rate_hz <= 0:
            raise ConfigError(f"rate_hz must be positive, got {self.rate_hz}")
        if self.position_noise_m < 0 or self.orientation_noise_deg < 0:
            raise ConfigError(
                f"noise levels must be >= 0, got position_noise_m={self.position_noise_m}, "
                f"orientation_noise_deg={self.orientation_noise_deg}"
            )
        if not 0.0 <= self.dropout_prob < 1.0:
            raise ConfigError(f"dropout_prob must be in [0, 1), got {self.dropout_prob}")
        if self.dropout_max_frames < 1:
            raise ConfigError(f"dropout_max_frames must be >= 1, got {self.dropout_max_frames}")
        if self.visibility_range_m <= 0:
            raise ConfigError(f"visibility_range_m must be positive, got {self.visibility_range_m}")


@dataclasses.dataclass
class Recording:
    """One recorded throw: what the mocap saw, and the truth on the same sampling grid.

    Attributes:
        object: object name.
        rate_hz: sampling rate (Hz).
        t: (N,) times of the observed frames (s, since release).
        pos: (N, 3) measured measurement-frame position (m).
        quat: (N, 4) measured orientation (w, x, y, z), unit.
        observed: (M,) bool, which grid frames were observed; ``t == true_t[observed]``.
        true_t: (M,) the sampling grid from the first to the last visible frame (s).
        true_xi: (M, 7) true [p; q].
        true_xi_dot: (M, 7) true [dp/dt; dq/dt].
        true_xi_ddot: (M, 7) true [d2p/dt2; d2q/dt2].
        true_omega: (M, 3) true angular velocity, world frame (rad/s).
        true_com: (M, 3) true centre of mass of the whole object (m).
        init: the throw's initial state (at t = 0, possibly before the first visible frame).
    """

    object: str
    rate_hz: float
    t: np.ndarray
    pos: np.ndarray
    quat: np.ndarray
    observed: np.ndarray
    true_t: np.ndarray
    true_xi: np.ndarray
    true_xi_dot: np.ndarray
    true_xi_ddot: np.ndarray
    true_omega: np.ndarray
    true_com: np.ndarray
    init: ThrowInit

    def __len__(self) -> int:
        return len(self.t)


def sim_timestep_for(rate_hz: float, max_timestep: float = 0.002) -> float:
    """The largest simulator timestep <= ``max_timestep`` that divides the sampling period ``1/rate_hz``.

    100 Hz gives 2 ms; 240 Hz gives 1/720 s (1.39 ms).
    """
    if rate_hz <= 0 or max_timestep <= 0:
        raise ConfigError(f"rate_hz and max_timestep must be positive, got {rate_hz}, {max_timestep}")
    substeps = math.ceil((1.0 / rate_hz) / max_timestep - 1e-9)
    return 1.0 / (rate_hz * substeps)


def _dropout_mask(n: int, cfg: RecordingConfig, rng: np.random.Generator) -> np.ndarray:
    keep = np.ones(n, dtype=bool)
    k = 0
    while k < n:
        if rng.uniform() < cfg.dropout_prob:
            length = int(rng.integers(1, cfg.dropout_max_frames + 1))
            keep[k : k + length] = False
            k += length
        else:
            k += 1
    return keep


def record(flight: Flight, cfg: RecordingConfig, rng: np.random.Generator, init: ThrowInit) -> Recording:
    """Record ``flight`` as a motion capture system would.

    Args:
        flight: the simulator's true flight; its timestep must divide ``1 / cfg.rate_hz``.
        cfg: rate, noise, dropouts, visibility.
        rng: random generator for noise and dropouts.
        init: the initial state that produced ``flight`` (kept in the recording).

    Raises:
        ConfigError: the flight's timestep does not divide the sampling period.
        DataError: the object is never visible, or fewer than 2 frames are observed.
    """
    ratio = (1.0 / cfg.rate_hz) / flight.timestep
    step = round(ratio)
    if step < 1 or abs(ratio - step) > 1e-6:
        raise ConfigError(
            f"simulator timestep {flight.timestep} s does not divide the sampling period 1/{cfg.rate_hz} s;"
            f" simulate with sim_timestep_for({cfg.rate_hz}) = {sim_timestep_for(cfg.rate_hz)} s"
        )
    idx = np.arange(0, len(flight), step)
    dist = np.linalg.norm(flight.pos[idx] - np.asarray(cfg.robot_base), axis=-1)
    visible = dist <= cfg.visibility_range_m
    if not visible.any():
        raise DataError(
            f"{flight.object} throw is never within {cfg.visibility_range_m} m of the robot base "
            f"(closest {dist.min():.2f} m)"
        )
    first, last = np.flatnonzero(visible)[[0, -1]]
    idx, visible = idx[first : last + 1], visible[first : last + 1]
    observed = visible & _dropout_mask(len(idx), cfg, rng)
    observed[[0, -1]] = visible[[0, -1]]  # the recording spans the visible part: keep both ends
    if observed.sum() < 2:
        raise DataError(f"{flight.object} throw: only {int(observed.sum())} frame observed")

    seen = idx[observed]
    pos = flight.pos[seen] + rng.normal(scale=cfg.position_noise_m, size=(len(seen), 3))
    noise = rng.normal(scale=math.radians(cfg.orientation_noise_deg), size=(len(seen), 3))
    quat = quat_mul(torch.as_tensor(flight.quat[seen]), axis_angle_to_quat(torch.as_tensor(noise))).numpy()
    return Recording(
        object=flight.object,
        rate_hz=float(cfg.rate_hz),
        t=flight.t[seen].copy(),
        pos=pos,
        quat=quat,
        observed=observed,
        true_t=flight.t[idx].copy(),
        true_xi=flight.xi[idx],
        true_xi_dot=flight.xi_dot[idx],
        true_xi_ddot=flight.xi_ddot[idx],
        true_omega=flight.omega[idx].copy(),
        true_com=flight.com[idx].copy(),
        init=init,
    )


def simulate_recording(
    obj: str, throw: ThrowConfig, rec: RecordingConfig, rng: np.random.Generator
) -> tuple[Recording, Flight]:
    """Draw a throw of ``obj``, simulate it and record it.

    The simulator runs at :func:`sim_timestep_for` ``(rec.rate_hz, throw.timestep)``, so that samples
    fall on simulator steps.

    Returns:
        ``(recording, flight)``.
    """
    init = sample_throw(obj, throw, rng)
    flight = simulate_throw(
        obj,
        init.x0,
        init.v0,
        init.w0,
        q0=init.q0,
        internal_qpos=init.internal_qpos,
        timestep=sim_timestep_for(rec.rate_hz, throw.timestep),
        max_time=throw.max_time,
        density=throw.density,
        viscosity=throw.viscosity,
    )
    return record(flight, rec, rng, init), flight
