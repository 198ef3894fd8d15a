"""Preprocessing of recorded throws as in the paper (section III-B), into learning samples.

For each throw, from measured times, positions and quaternions:

1. Checks: finite values, strictly increasing time, matching shapes.
2. Quaternions normalized and made sign-continuous (q and -q are the same rotation; a mocap system
   may flip between them).
3. Resampling onto a uniform grid at the median sampling period. Short dropouts (gaps up to
   ``max_gap_s``) are filled by cubic-spline interpolation of the observed frames; a longer gap
   splits the throw into segments, because bridging it would invent a flight the data does not
   show. Segments shorter than ``min_samples`` are dropped.
4. Zero-phase Butterworth low-pass (``cutoff_hz``, 25 Hz in the paper) with ``filtfilt``. The
   signal is first extended at both ends by a quadratic fitted to its first and last
   ``edge_fit_s`` seconds: a thrown object accelerates steadily, and scipy's default odd
   extension would bend the acceleration towards zero near the ends.
5. Filtered quaternions renormalized; a cubic spline through the filtered xi = [p; q] gives
   xi_dot and xi_ddot at the samples (scipy ``CubicSpline``).
6. Optionally (``trim_s`` > 0) the first and last ``trim_s`` seconds of each segment are dropped: there
   the extension and the filter's end effects are left in the second derivatives. On the simulated
   bottle (50 throws, 10 Hz) the body-frame targets of those ends are off the true accelerations by
   several times the interior's error, and an SVR trained without the first and last 30 ms is 0.15
   instead of 0.23 output standard deviations off the true accelerations of held-out throws.

The learning sample is zeta = [xi; xi_dot] (14-D) with target xi_ddot (7-D), paper eq. 1-2.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import numpy as np
import torch
from scipy.interpolate import CubicSpline
from scipy.signal import butter, filtfilt

from torchcatch.exceptions import ConfigError, DataError, ShapeError
from torchcatch.geometry import quat_continuity, quat_normalize, quat_rate_to_angular_velocity

__all__ = ["PreprocessConfig", "Trajectory", "preprocess", "check_throw_arrays"]


@dataclasses.dataclass
class PreprocessConfig:
    """Options of :func:`preprocess`.

    Attributes:
        cutoff_hz: Butterworth cutoff (Hz); must be below the Nyquist frequency of the recording.
        quat_cutoff_hz: the quaternions' own cutoff (Hz), None for ``cutoff_hz``. The orientation's noise
            (0.3 deg) puts more noise in the angular accelerations than the position's (0.2 mm) puts in the
            linear ones, so a lower cutoff can suit it.
        order: Butterworth order (filtfilt doubles its effect).
        max_gap_s: gaps up to this long are interpolated; longer ones split the throw (s).
        min_samples: fewest samples a segment needs to be filtered and differentiated.
        edge: how the signal is extended at its ends before filtering: ``"quadratic"`` (fitted to
            the first and last ``edge_fit_s``) or ``"odd"`` (scipy's odd reflection).
        edge_fit_s: length of the ends fitted by a quadratic to extend the signal before filtering (s).
        trim_s: seconds dropped at both ends of each segment after differentiating (>= 0; 0 keeps
            every sample). A segment left with fewer than ``min_samples`` is dropped.
    """

    cutoff_hz: float = 25.0
    quat_cutoff_hz: float | None = None
    order: int = 2
    max_gap_s: float = 0.025
    min_samples: int = 12
    edge: Literal["quadratic", "odd"] = "quadratic"
    edge_fit_s: float = 0.05
    trim_s: float = 0.0

    def __post_init__(self) -> None:
        if self.cutoff_hz <= 0:
            raise ConfigError(f"cutoff_hz must be positive, got {self.cutoff_hz}")
        if self.quat_cutoff_hz is not None and not self.quat_cutoff_hz > 0:
            raise ConfigError(
                f"quat_cutoff_hz must be positive or None (cutoff_hz), got {self.quat_cutoff_hz}"
            )
        if not 1 <= self.order <= 8:
            raise ConfigError(f"order must be in 1..8, got {self.order}")
        if self.max_gap_s < 0:
            raise ConfigError(f"max_gap_s must be >= 0, got {self.max_gap_s}")
        if self.min_samples < 4:
            raise ConfigError(
                f"min_samples must be >= 4 (a cubic spline needs 4 points), got {self.min_samples}"
            )
        if self.edge not in ("quadratic", "odd"):
            raise ConfigError(f"edge must be 'quadratic' or 'odd', got {self.edge!r}")
        if self.edge_fit_s <= 0:
            raise ConfigError(f"edge_fit_s must be positive, got {self.edge_fit_s}")
        if not self.trim_s >= 0:
            raise ConfigError(f"trim_s must be >= 0 (seconds dropped at each end), got {self.trim_s}")


@dataclasses.dataclass
class Trajectory:
    """A preprocessed throw segment on a uniform time grid (float64 tensors, world frame).

    Attributes:
        t: (T,) times (s).
        xi: (T, 7) [p; q]: measurement-frame position (m) and unit quaternion (w, x, y, z).
        xi_dot: (T, 7) time derivative of xi.
        xi_ddot: (T, 7) second time derivative of xi.
        source: where the throw came from (file name), for messages.
        segment: index of the segment within its throw (a long dropout splits a throw).
    """

    t: torch.Tensor
    xi: torch.Tensor
    xi_dot: torch.Tensor
    xi_ddot: torch.Tensor
    source: str = ""
    segment: int = 0

    def __len__(self) -> int:
        return self.t.shape[0]

    @property
    def pos(self) -> torch.Tensor:
        """(T, 3) position (m)."""
        return self.xi[:, :3]

    @property
    def quat(self) -> torch.Tensor:
        """(T, 4) unit quaternion (w, x, y, z)."""
        return self.xi[:, 3:]

    @property
    def vel(self) -> torch.Tensor:
        """(T, 3) linear velocity (m/s)."""
        return self.xi_dot[:, :3]

    @property
    def acc(self) -> torch.Tensor:
        """(T, 3) linear acceleration (m/s^2)."""
        return self.xi_ddot[:, :3]

    @property
    def omega(self) -> torch.Tensor:
        """(T, 3) angular velocity, world frame (rad/s), from q and dq/dt."""
        return quat_rate_to_angular_velocity(self.quat, self.xi_dot[:, 3:], frame="world")

    @property
    def zeta(self) -> torch.Tensor:
        """(T, 14) learning input [xi; xi_dot] (paper eq. 2)."""
        return torch.cat([self.xi, self.xi_dot], dim=-1)

    @property
    def target(self) -> torch.Tensor:
        """(T, 7) learning target xi_ddot."""
        return self.xi_ddot


def check_throw_arrays(t: np.ndarray, pos: np.ndarray, quat: np.ndarray, source: str = "") -> None:
    """Raise a clear error if a throw's arrays cannot be preprocessed.

    Args:
        t: (N,) times (s), strictly increasing.
        pos: (N, 3) positions.
        quat: (N, 4) quaternions (w, x, y, z).
        source: named in messages.

    Raises:
        ShapeError: wrong shapes.
        DataError: NaN or infinite values, or time not strictly increasing; names the row (0-based).
    """
    where = f"{source}: " if source else ""
    n = len(t)
    if t.ndim != 1 or pos.shape != (n, 3) or quat.shape != (n, 4):
        raise ShapeError(
            f"{where}expected t (N,), pos (N, 3), quat (N, 4); got {t.shape}, {pos.shape}, {quat.shape}"
        )
    for name, arr in (("t", t), ("pos", pos), ("quat", quat)):
        bad = ~np.isfinite(arr.reshape(n, -1)).all(axis=-1)
        if bad.any():
            raise DataError(f"{where}row {int(np.flatnonzero(bad)[0])}: {name} is NaN or infinite")
    step = np.diff(t)
    if (step <= 0).any():
        k = int(np.flatnonzero(step <= 0)[0]) + 1
        raise DataError(f"{where}row {k}: time {t[k]!r} is not after the previous row's {t[k - 1]!r}")


def _extend(x: np.ndarray, n_fit: int, n_pad: int, dt: float) -> np.ndarray:
    """``x`` (T, D) with ``n_pad`` samples prepended and appended from quadratics fitted to its ends."""
    k = np.arange(n_fit) * dt
    pad = np.arange(1, n_pad + 1) * dt
    head = np.polynomial.polynomial.polyfit(k, x[:n_fit], 2)  # (3, D), in time from the first sample
    tail = np.polynomial.polynomial.polyfit(k, x[::-1][:n_fit], 2)  # in time backwards from the last
    before = np.polynomial.polynomial.polyval(-pad[::-1], head).T
    after = np.polynomial.polynomial.polyval(-pad, tail).T
    return np.concatenate([before, x, after], axis=0)


def _segments(t: np.ndarray, period: float, max_gap_s: float) -> list[slice]:
    gaps = np.diff(t) - period
    cut = np.flatnonzero(gaps > max_gap_s + 0.5 * period) + 1
    bounds = [0, *cut.tolist(), len(t)]
    return [slice(a, b) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]


def preprocess(
    t: np.ndarray | torch.Tensor,
    pos: np.ndarray | torch.Tensor,
    quat: np.ndarray | torch.Tensor,
    cfg: PreprocessConfig | None = None,
    source: str = "",
) -> list[Trajectory]:
    """Filter and differentiate one recorded throw (see the module docstring).

    Args:
        t: (N,) times (s), strictly increasing; gaps are dropouts.
        pos: (N, 3) measured positions (m).
        quat: (N, 4) measured quaternions (w, x, y, z), any sign, near unit norm.
        cfg: options; default :class:`PreprocessConfig`.
        source: named in error messages and kept in the trajectories.

    Returns:
        One :class:`Trajectory` per segment (a gap longer than ``cfg.max_gap_s`` splits the throw).

    Raises:
        DataError: bad values, or no segment long enough to differentiate.
        ShapeError: wrong shapes.
    """
    cfg = cfg or PreprocessConfig()
    where = f"{source}: " if source else ""
    t, pos, quat = (np.asarray(torch.as_tensor(a, dtype=torch.float64)) for a in (t, pos, quat))
    check_throw_arrays(t, pos, quat, source)
    if len(t) < cfg.min_samples:
        raise DataError(
            f"{where}{len(t)} samples, too short to differentiate (need at least {cfg.min_samples})"
        )
    period = float(np.median(np.diff(t)))
    rate = 1.0 / period
    quat_cutoff = cfg.cutoff_hz if cfg.quat_cutoff_hz is None else cfg.quat_cutoff_hz
    for key, cutoff in (("cutoff_hz", cfg.cutoff_hz), ("quat_cutoff_hz", quat_cutoff)):
        if cutoff >= 0.5 * rate:
            raise DataError(
                f"{where}{key} {cutoff} Hz is not below the Nyquist frequency {0.5 * rate:.1f} Hz "
                f"of a {rate:.1f} Hz recording"
            )
    q = quat_continuity(quat_normalize(torch.as_tensor(quat)), dim=0).numpy()
    n_fit = max(3, round(cfg.edge_fit_s * rate))
    # One filter for all seven columns, or one for the positions and one for the quaternions; each padded by a few
    # of its time constants, so that its start-up transient dies out inside the extension.
    bands = (
        [(slice(0, 7), cfg.cutoff_hz)]
        if quat_cutoff == cfg.cutoff_hz
        else [(slice(0, 3), cfg.cutoff_hz), (slice(3, 7), quat_cutoff)]
    )
    filters = [
        (cols, butter(cfg.order, cutoff / (0.5 * rate)), max(3 * (cfg.order + 1), round(3.0 * rate / cutoff)))
        for cols, cutoff in bands
    ]
    n_trim = round(cfg.trim_s * rate)

    out = []
    for seg in _segments(t, period, cfg.max_gap_s):
        ts, xs = t[seg], np.concatenate([pos[seg], q[seg]], axis=-1)
        n = round((ts[-1] - ts[0]) / period) + 1
        if n < cfg.min_samples:
            continue
        grid = ts[0] + np.arange(n) * period
        x = CubicSpline(ts, xs, axis=0)(grid) if len(ts) != n or not np.allclose(ts, grid) else xs
        xf = np.empty_like(x)
        for cols, (b, a), n_pad in filters:
            if cfg.edge == "quadratic":
                ext = _extend(x[:, cols], min(n_fit, n), n_pad, period)
                xf[:, cols] = filtfilt(b, a, ext, axis=0, padtype=None)[n_pad : n_pad + n]
            else:
                xf[:, cols] = filtfilt(b, a, x[:, cols], axis=0, padtype="odd", padlen=min(n - 1, n_pad))
        xf[:, 3:] = quat_normalize(torch.as_tensor(xf[:, 3:])).numpy()
        spline = CubicSpline(grid, xf, axis=0)
        keep = slice(n_trim, n - n_trim)
        if keep.stop - keep.start < cfg.min_samples:
            continue
        out.append(
            Trajectory(
                t=torch.as_tensor(grid[keep]),
                xi=torch.as_tensor(xf[keep]),
                xi_dot=torch.as_tensor(spline(grid, 1)[keep]),
                xi_ddot=torch.as_tensor(spline(grid, 2)[keep]),
                source=source,
                segment=len(out),
            )
        )
    if not out:
        trimmed = f" after trimming {cfg.trim_s} s at each end" if cfg.trim_s > 0 else ""
        raise DataError(
            f"{where}no segment of at least {cfg.min_samples} samples{trimmed} between dropouts longer "
            f"than {cfg.max_gap_s} s: too short to differentiate"
        )
    return out
