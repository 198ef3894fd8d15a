"""Extended Kalman filter on the object state with a learned (or physics) process model.

The paper couples its learned dynamics with an EKF for robustness to noisy sensing (Sec. II-A).
State ``x = zeta = [p, q, p_dot, q_dot]`` (14-D, base frame), measurement ``z = [p, q]`` (7-D pose
from motion capture). Quaternions are handled as 4-vectors in the filter ("additive" quaternion EKF):
the measured quaternion is flipped to the predicted one's hemisphere before the innovation, and the
state quaternion is renormalized (its rate projected onto the tangent space) after every step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from torchcatch.exceptions import ConfigError, DataError, NotFittedError, ShapeError
from torchcatch.flight.dynamics import STATE_DIM, AccelerationModel
from torchcatch.flight.forecast import (
    Forecast,
    _numba_args,
    _numba_kernels,
    fast_rk4_step,
    forecast,
    project_quaternion_,
    rbf_expansion,
)
from torchcatch.geometry import quat_continuity

__all__ = ["EKFConfig", "PoseEKF", "init_from_measurements"]

MEAS_DIM = 7


@dataclass
class EKFConfig:
    """Noise levels and steps of :class:`PoseEKF`.

    Attributes:
        meas_pos_std: measurement noise std of each position coordinate (m).
        meas_quat_std: measurement noise std of each quaternion component (unitless; ~half the
            orientation error in radians).
        accel_noise_std: std of the white acceleration noise the model does not explain (m/s^2 per
            sqrt(Hz)): over a prediction of ``h`` seconds the velocity variance grows by ``std^2 h``.
        quat_accel_noise_std: the same for the quaternion's second derivative (1/s^2 per sqrt(Hz)).
        init_vel_std: prior std of the velocity (m/s) when a single measurement initializes the filter.
        init_quat_rate_std: prior std of the quaternion rate (1/s) in that case.
        max_step: longest RK4 sub-step of a prediction (s); longer gaps are split evenly.
    """

    meas_pos_std: float = 0.002
    meas_quat_std: float = 0.005
    accel_noise_std: float = 0.5
    quat_accel_noise_std: float = 1.0
    init_vel_std: float = 3.0
    init_quat_rate_std: float = 5.0
    max_step: float = 0.01

    def __post_init__(self) -> None:
        for name in ("meas_pos_std", "meas_quat_std", "init_vel_std", "init_quat_rate_std", "max_step"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"EKFConfig: {name} must be a positive number, got {value!r}")
        for name in ("accel_noise_std", "quat_accel_noise_std"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ConfigError(f"EKFConfig: {name} must be a number >= 0, got {value!r}")

    def meas_var(self) -> Tensor:
        """``(7,)`` measurement variances."""
        return torch.tensor([self.meas_pos_std**2] * 3 + [self.meas_quat_std**2] * 4, dtype=torch.float64)


def _valid_pose(z: Tensor) -> bool:
    return bool(torch.isfinite(z).all()) and float(z[3:7].norm()) > 1e-6


def _as_pose(meas: Any, name: str) -> Tensor:
    z = torch.as_tensor(meas, dtype=torch.float64)
    if z.shape != (MEAS_DIM,):
        raise ShapeError(
            f"{name}: a pose measurement must have shape (7,) = [p (3), q (4)], got {tuple(z.shape)}"
        )
    return z


def init_from_measurements(times: Any, meas: Any, cfg: EKFConfig) -> tuple[float, Tensor, Tensor]:
    """Initial state and covariance from the first few pose measurements (least-squares differences).

    Fits, per coordinate, a polynomial in time (constant for one measurement, line for two, parabola
    for three or more) and takes its value and slope at the last time. The covariance is the exact
    least-squares one for the configured measurement noise, so the filter starts consistent.
    Invalid rows (NaN, infinite, zero quaternion) are skipped.

    Args:
        times: ``(K,)`` strictly increasing times (s).
        meas: ``(K, 7)`` poses ``[p, q]``.
        cfg: noise levels.

    Returns:
        ``(t, x, P)``: the last valid time, state ``(14,)`` and covariance ``(14, 14)``, float64.

    Raises:
        ShapeError: wrong shapes.  DataError: no valid measurement, or times not increasing.
    """
    times = torch.as_tensor(times, dtype=torch.float64)
    meas = torch.as_tensor(meas, dtype=torch.float64)
    if times.ndim != 1 or meas.ndim != 2 or meas.shape != (times.shape[0], MEAS_DIM):
        raise ShapeError(
            f"init_from_measurements: expected times (K,) and meas (K, 7), got {tuple(times.shape)} "
            f"and {tuple(meas.shape)}"
        )
    keep = torch.tensor([_valid_pose(z) for z in meas] if len(meas) else [], dtype=torch.bool)
    if not bool(torch.isfinite(times).all()):
        raise DataError("init_from_measurements: times contain NaN or infinite values")
    times, meas = times[keep], meas[keep]
    if meas.shape[0] == 0:
        raise DataError("init_from_measurements: no valid measurement (all NaN, infinite or zero quaternion)")
    if meas.shape[0] > 1 and not bool((times.diff() > 0).all()):
        raise DataError(f"init_from_measurements: times must be strictly increasing, got {times.tolist()}")
    meas = meas.clone()
    meas[:, 3:7] = quat_continuity(meas[:, 3:7] / meas[:, 3:7].norm(dim=1, keepdim=True), dim=0)
    var = cfg.meas_var()
    x = torch.zeros(STATE_DIM, dtype=torch.float64)
    P = torch.zeros(STATE_DIM, STATE_DIM, dtype=torch.float64)
    k = meas.shape[0]
    if k == 1:
        x[:7] = meas[0]
        P[:7, :7] = torch.diag(var)
        P[7:10, 7:10] = torch.eye(3, dtype=torch.float64) * cfg.init_vel_std**2
        P[10:, 10:] = torch.eye(4, dtype=torch.float64) * cfg.init_quat_rate_std**2
    else:
        tau = times - times[-1]
        V = torch.stack([tau**i for i in range(min(k, 3))], dim=1)  # (K, degree + 1)
        coef = torch.linalg.lstsq(V, meas).solution  # (degree + 1, 7)
        x[:7], x[7:] = coef[0], coef[1]
        M = torch.linalg.inv(V.T @ V)[:2, :2]  # covariance of (value, slope) per unit noise variance
        eye = torch.diag(var)
        P[:7, :7], P[:7, 7:], P[7:, :7], P[7:, 7:] = (
            M[0, 0] * eye,
            M[0, 1] * eye,
            M[1, 0] * eye,
            M[1, 1] * eye,
        )
    project_quaternion_(x[None])
    return float(times[-1]), x, P


def _compiled_predict(
    model: AccelerationModel, x: Tensor, P: Tensor, h: float, n: int, Q: Tensor
) -> tuple[Tensor, Tensor, bool] | None:
    """``n`` prediction sub-steps of ``h`` (s) in one compiled kernel call, or ``None`` if the model has none.

    For the models :func:`~torchcatch.flight.forecast.fast_rk4_step` compiles (SVR-based
    :class:`~torchcatch.flight.ObjectDynamics`, numba available): the analytic Jacobian, ``F``, the RK4 step
    and ``F P F^T + Q`` per sub-step, then ``(P + P^T) / 2`` (``_forecast_numba.ekf_predict``), the same
    method as the torch loop of :meth:`PoseEKF.predict`. ``x (14,)``, ``P (14, 14)``, ``Q (14, 14)``
    (float64) are not modified. Returns the new ``(x, P)`` and whether both are finite.
    """
    args = _numba_args(model, rbf_expansion(model, x.dtype), x)
    if not isinstance(args, tuple):
        return None
    x = x.clone(memory_format=torch.contiguous_format)
    P = P.clone(memory_format=torch.contiguous_format)
    finite = _numba_kernels().ekf_predict(
        x.numpy(), P.numpy(), float(h), int(n), Q.contiguous().numpy(), *args
    )
    return x, P, bool(finite)


class PoseEKF:
    r"""EKF with state ``[xi; xi_dot]`` (14-D) and pose measurements (7-D).

    Process model: ``d/dt [xi; xi_dot] = [xi_dot; f(xi, xi_dot)]`` with any acceleration model ``f``
    (the learned SVR dynamics, eq. 1-3, or a baseline). The state is propagated with RK4 sub-steps of
    at most ``cfg.max_step``; the covariance with the second-order transition
    ``F = I + h A + h^2 A^2 / 2``, ``A = [[0, I], [df/dxi, df/dxi_dot]]`` (the first terms of the exact
    ``exp(h A)``, i.e. consistent with the RK4 step to second order), and the continuous white-noise
    process noise ``Q = s^2 [[h^3/3, h^2/2], [h^2/2, h]]`` per coordinate.
    Measurement ``z = H x + v``, ``H = [I_7, 0]``, updated in Joseph form.

    For an SVR-based :class:`~torchcatch.flight.ObjectDynamics` (numba available) a prediction is one
    compiled kernel call (analytic Jacobian, ``F``, RK4 step and ``F P F^T + Q`` per sub-step; the same
    numbers as the torch loop with an exact Jacobian, to rounding); other models (the baselines) run the
    torch loop with their ``jacobian``.

    Args:
        model: acceleration model with ``jacobian``.
        cfg: noise levels (:class:`EKFConfig`).

    Example::

        ekf = PoseEKF(model, EKFConfig())
        ekf.reset(times[:3], poses[:3])
        for t, z in stream:           # z is (7,), None (dropped) or contains NaN (rejected)
            state = ekf.update(t, z)
    """

    def __init__(self, model: AccelerationModel, cfg: EKFConfig | None = None):
        if not callable(getattr(model, "jacobian", None)):
            raise ConfigError(
                f"PoseEKF: the model needs a jacobian(zeta) method, {type(model).__name__} has none"
            )
        self.model = model
        self.cfg = EKFConfig() if cfg is None else cfg
        if not isinstance(self.cfg, EKFConfig):
            raise ConfigError(f"PoseEKF: cfg must be an EKFConfig, got {type(self.cfg).__name__}")
        self._R = torch.diag(self.cfg.meas_var())
        s2 = torch.tensor(
            [self.cfg.accel_noise_std**2] * 3 + [self.cfg.quat_accel_noise_std**2] * 4, dtype=torch.float64
        )
        self._S2 = torch.diag(s2)
        self._eye = torch.eye(STATE_DIM, dtype=torch.float64)
        self._x: Tensor | None = None
        self._q_cache: tuple[float, Tensor] | None = None
        self._P: Tensor | None = None
        self.t: float | None = None
        self.n_updates = 0  # measurements used
        self.n_dropped = 0  # None measurements (predict only)
        self.n_rejected = 0  # NaN / infinite / zero-quaternion measurements, not used
        self.last_nis: float | None = None  # normalized innovation squared of the last update

    # ----------------------------------------------------------------------------------------------
    def reset(self, t0: Any, meas: Any) -> Tensor:
        """Start the filter from one pose (``t0`` float, ``meas (7,)``) or a few (``t0 (K,)``, ``meas (K, 7)``).

        With several measurements the velocity comes from least-squares finite differences
        (:func:`init_from_measurements`); with one, it starts at zero with ``cfg.init_*_std``.

        Returns:
            ``(14,)`` initial state (at the last valid measurement's time).
        """
        meas_t = torch.as_tensor(meas, dtype=torch.float64)
        times = torch.as_tensor(t0, dtype=torch.float64)
        if meas_t.ndim == 1:
            _as_pose(meas_t, "PoseEKF.reset")
            meas_t, times = meas_t[None], times.reshape(1)
        self.t, self._x, self._P = init_from_measurements(times, meas_t, self.cfg)
        self.n_updates, self.n_dropped, self.n_rejected = meas_t.shape[0], 0, 0
        self.last_nis = None
        return self.state

    @property
    def state(self) -> Tensor:
        """``(14,)`` current state estimate ``[p, q, p_dot, q_dot]`` (a copy)."""
        return self._need()[0].clone()

    @property
    def covariance(self) -> Tensor:
        """``(14, 14)`` current state covariance (a copy)."""
        return self._need()[1].clone()

    def _need(self) -> tuple[Tensor, Tensor]:
        if self._x is None or self._P is None:
            raise NotFittedError("PoseEKF: call reset(t0, meas) before update or reading the state")
        return self._x, self._P

    # ----------------------------------------------------------------------------------------------
    def predict(self, t: float) -> Tensor:
        """Propagate state and covariance to time ``t`` (>= the filter's time) without a measurement.

        Returns:
            ``(14,)`` predicted state.
        """
        x, P = self._need()
        t = float(t)
        if not math.isfinite(t):
            raise DataError(f"PoseEKF: time must be finite, got {t!r}")
        dt = t - self.t
        if dt < 0:
            raise DataError(f"PoseEKF: time went backwards: filter at t={self.t}, measurement at t={t}")
        if dt > 0:
            n = max(1, math.ceil(dt / self.cfg.max_step - 1e-9))
            h = dt / n
            Q = self._process_noise(h)
            compiled = _compiled_predict(self.model, x, P, h, n, Q)
            if compiled is not None:
                x, P, finite = compiled
            else:
                A = torch.zeros(STATE_DIM, STATE_DIM, dtype=torch.float64)
                A[:7, 7:] = self._eye[:7, :7]
                for _ in range(n):
                    with torch.no_grad():
                        A[7:] = self.model.jacobian(x[None])[0].to(torch.float64)
                        F = self._eye + h * A + (0.5 * h * h) * (A @ A)
                        x = fast_rk4_step(self.model, x[None], h)[0]
                    P = F @ P @ F.T + Q
                finite = bool(torch.isfinite(x).all()) and bool(torch.isfinite(P).all())
                P = 0.5 * (P + P.T)
            if not finite:
                raise DataError(
                    f"PoseEKF: the process model gave NaN or infinite values predicting from t={self.t} to "
                    f"t={t}; state before: {self._x.tolist()}"
                )
            self._x, self._P = x, P
            self.t = t
        return self.state

    def _process_noise(self, h: float) -> Tensor:
        """``(14, 14)`` continuous white-noise Q over ``h`` seconds; cached, as ``h`` rarely changes."""
        if self._q_cache is None or self._q_cache[0] != h:
            S2 = self._S2
            Q = torch.cat(
                [
                    torch.cat([S2 * (h**3 / 3.0), S2 * (h**2 / 2.0)], 1),
                    torch.cat([S2 * (h**2 / 2.0), S2 * h], 1),
                ]
            )
            self._q_cache = (h, Q)
        return self._q_cache[1]

    def update(self, t: float, meas: Any | None) -> Tensor:
        """Predict to ``t`` and, if the measurement is usable, correct with it.

        Args:
            t: measurement time (s), not before the last one; any spacing is allowed.
            meas: ``(7,)`` pose ``[p, q]``; ``None`` for a dropped measurement (predict only). A
                measurement with NaN or infinite values, or a zero quaternion, is rejected: counted in
                ``n_rejected`` and treated as dropped, never propagated into the state.

        Returns:
            ``(14,)`` state estimate at ``t``.
        """
        self.predict(t)
        if meas is None:
            self.n_dropped += 1
            return self.state
        z = _as_pose(meas, "PoseEKF.update").clone()
        if not _valid_pose(z):
            self.n_rejected += 1
            return self.state
        x, P = self._x, self._P
        z[3:7] /= z[3:7].norm()
        if float(z[3:7] @ x[3:7]) < 0:  # q and -q are the same orientation: compare like with like
            z[3:7] = -z[3:7]
        innovation = z - x[:7]
        S = P[:7, :7] + self._R
        L = torch.linalg.cholesky(0.5 * (S + S.T))
        K = torch.cholesky_solve(P[:7, :].contiguous(), L).T  # P H^T S^-1, (14, 7)
        self.last_nis = float(innovation @ torch.cholesky_solve(innovation[:, None], L)[:, 0])
        x = x + K @ innovation
        IKH = self._eye.clone()
        IKH[:, :7] -= K
        P = IKH @ P @ IKH.T + K @ self._R @ K.T
        self._x = project_quaternion_(x[None])[0]
        self._P = 0.5 * (P + P.T)
        self.n_updates += 1
        return self.state

    def forecast(self, horizon: float, dt: float = 0.01) -> Forecast:
        """Forecast the flight from the current estimate (see :func:`~torchcatch.flight.forecast`)."""
        x, _ = self._need()
        return forecast(self.model, x[None], horizon, dt=dt, t0=self.t)
