"""Extended Kalman filter on the object state with a learned (or physics) process model.

The paper couples its learned dynamics with an EKF for robustness to noisy sensing (Sec. II-A).
State ``x = zeta = [p, q, p_dot, q_dot]`` (14-D, base frame), measurement ``z = [p, q]`` (7-D pose
from motion capture). Quaternions are handled as 4-vectors in the filter ("additive" quaternion EKF):
the measured quaternion is flipped to the predicted one's hemisphere before the innovation, and the
state quaternion is renormalized (its rate projected onto the tangent space) after every step.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch
from torch import Tensor

from torchcatch.exceptions import ConfigError, DataError, NotFittedError, ShapeError, unknown
from torchcatch.flight.dynamics import GRAVITY, STATE_DIM, AccelerationModel
from torchcatch.flight.forecast import (
    Forecast,
    _numba_args,
    _numba_kernels,
    fast_rk4_step,
    forecast,
    forecast_numpy,
    project_quaternion_,
    rbf_expansion,
)
from torchcatch.geometry import quat_continuity

__all__ = ["EKFConfig", "PoseEKF", "init_from_measurements"]

MEAS_DIM = 7
_INIT_FITS = ("parabola", "ballistic")


def check_numbers(cfg: Any, names: tuple[str, ...], allow_zero: bool = False) -> None:
    """A ConfigError naming the first of ``cfg``'s fields ``names`` that is not a finite number > 0 (>= 0)."""
    for name in names:
        value = getattr(cfg, name)
        ok = (
            isinstance(value, (int, float))
            and math.isfinite(value)
            and (value >= 0 if allow_zero else value > 0)
        )
        if not ok:
            what = "a number >= 0" if allow_zero else "a positive number"
            raise ConfigError(f"{type(cfg).__name__}: {name} must be {what}, got {value!r}")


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
        init_fit: how a start from three or more measurements gets its velocity (least squares, at the
            last time): ``"parabola"`` fits value, slope and curvature per coordinate; ``"ballistic"``
            fits a line, to the positions less gravity's part (``GRAVITY`` along z) and to the
            quaternion. From three measurements 1/240 s apart the parabola's slope has 3.6 times the
            line's noise (2.55 against 0.71 sigma / h); a line's bias is the curvature it leaves out,
            for the position none but the drag's.
    """

    meas_pos_std: float = 0.002
    meas_quat_std: float = 0.005
    accel_noise_std: float = 0.5
    quat_accel_noise_std: float = 1.0
    init_vel_std: float = 3.0
    init_quat_rate_std: float = 5.0
    max_step: float = 0.01
    init_fit: Literal["parabola", "ballistic"] = "parabola"

    def __post_init__(self) -> None:
        if self.init_fit not in _INIT_FITS:
            raise ConfigError(str(unknown("init_fit", self.init_fit, _INIT_FITS)))
        check_numbers(
            self, ("meas_pos_std", "meas_quat_std", "init_vel_std", "init_quat_rate_std", "max_step")
        )
        check_numbers(self, ("accel_noise_std", "quat_accel_noise_std"), allow_zero=True)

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


def _pose_array(meas: Any, name: str) -> np.ndarray:
    """``meas`` as a C-contiguous, writeable float64 ``(7,)`` array, not copied if it is one or a CPU tensor.

    The same conversion and shape check as :func:`_as_pose` (which it falls back to), for the compiled
    correction, which reads the array and does not modify it (writeable: numba compiles read-only arrays
    separately). A float64 numpy array is the fastest input (no torch call).
    """
    z = None
    if isinstance(meas, np.ndarray):
        if meas.dtype == np.float64:
            z = meas if meas.flags.writeable else meas.copy()
    elif isinstance(meas, Tensor) and meas.dtype is torch.float64:
        try:
            z = meas.numpy()  # refuses a tensor on another device or one that requires grad
        except (RuntimeError, TypeError):
            z = None
    if z is None:
        z = _as_pose(meas, name).detach().cpu().numpy()
    elif z.shape != (MEAS_DIM,):
        _as_pose(meas, name)  # raises the ShapeError
    return z if z.flags.c_contiguous else np.ascontiguousarray(z)


def pose_correction(x: Tensor, P: Tensor, z: Tensor, R: Tensor, t: float) -> tuple[Tensor, Tensor, float]:
    """The EKF correction with the usable pose ``z (7,)`` of a state ``x (n,)`` whose first 7 are ``[p, q]``.

    ``P (n, n)``, ``R (7, 7)`` the measurement covariance, ``t`` the filter's time (for the error). The quaternion's
    sign is matched to the state's, the gain from the Cholesky factor of ``S = P[:7, :7] + R``, the covariance in
    Joseph form, symmetrized. Returns the new ``(x, P, nis)``; ``x``'s quaternion is not yet projected.

    Raises:
        torch.linalg.LinAlgError: ``S`` is not positive definite.
    """
    z = z.clone()
    z[3:7] /= z[3:7].norm()
    if float(z[3:7] @ x[3:7]) < 0:  # q and -q are the same orientation: compare like with like
        z[3:7] = -z[3:7]
    innovation = z - x[:7]
    S = P[:7, :7] + R
    try:
        L = torch.linalg.cholesky(0.5 * (S + S.T))
    except torch.linalg.LinAlgError as err:
        order = re.search(r"leading minor of order (\d+)", str(err))
        detail = f"its leading minor of order {order[1]} is not positive definite" if order else str(err)
        raise _not_positive_definite(t, detail) from err
    K = torch.cholesky_solve(P[:7, :].contiguous(), L).T  # P H^T S^-1, (n, 7)
    nis = float(innovation @ torch.cholesky_solve(innovation[:, None], L)[:, 0])
    IKH = torch.eye(x.shape[0], dtype=x.dtype)
    IKH[:, :7] -= K
    P = IKH @ P @ IKH.T + K @ R @ K.T
    return x + K @ innovation, 0.5 * (P + P.T), nis


def _not_positive_definite(t: float, detail: str) -> torch.linalg.LinAlgError:
    """The error of a correction whose innovation covariance has no Cholesky factor (both paths raise it)."""
    return torch.linalg.LinAlgError(
        f"PoseEKF.update at t={t}: the innovation covariance S = P[:7, :7] + R is not positive definite "
        f"({detail}), so the state covariance P is not a valid covariance; state and covariance are left "
        "at the prediction"
    )


def init_from_measurements(times: Any, meas: Any, cfg: EKFConfig) -> tuple[float, Tensor, Tensor]:
    """Initial state and covariance from the first few pose measurements (least-squares differences).

    Fits, per coordinate, a polynomial in time (constant for one measurement, line for two, parabola
    for three or more; with ``cfg.init_fit == "ballistic"`` a line, the positions' gravity term
    taken out first) and takes its value and slope at the last time. The covariance is the exact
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
        # In NumPy: torch's LAPACK (MKL) gives results that differ in the last bits with the arrays' memory
        # alignment, so the same throw could start from different states from run to run.
        tau = (times - times[-1]).detach().cpu().numpy()
        ballistic = cfg.init_fit == "ballistic"
        V = np.stack([tau**i for i in range(min(k, 2 if ballistic else 3))], axis=1)  # (K, degree + 1)
        z = meas.detach().cpu().numpy()
        if ballistic:  # p(tau) - g tau^2 / 2 is a line in free flight without drag
            z = z.copy()
            z[:, 2] -= 0.5 * GRAVITY * tau**2
        coef = torch.from_numpy(np.linalg.lstsq(V, z, rcond=None)[0])  # (degree + 1, 7)
        x[:7], x[7:] = coef[0], coef[1]
        M = np.linalg.inv(V.T @ V)[:2, :2]  # covariance of (value, slope) per unit noise variance
        eye = torch.diag(var)
        P[:7, :7], P[:7, 7:], P[7:, :7], P[7:, 7:] = (
            float(M[0, 0]) * eye,
            float(M[0, 1]) * eye,
            float(M[1, 0]) * eye,
            float(M[1, 1]) * eye,
        )
    project_quaternion_(x[None])
    return float(times[-1]), x, P


def _predict_kernel(model: AccelerationModel, x: Tensor) -> tuple[Callable[..., bool], tuple] | None:
    """The compiled prediction ``(ekf_predict, its model arguments)`` for ``model``, or ``None`` (none).

    For the models :func:`~torchcatch.flight.forecast.fast_rk4_step` compiles (SVR-based
    :class:`~torchcatch.flight.ObjectDynamics`, float64 CPU state ``x``, numba available):
    ``_forecast_numba.ekf_predict(x, P, h, n, Q, *args)`` takes ``n`` sub-steps of ``h`` (s) in place on
    ``x (14,)`` and ``P (14, 14)`` (the analytic Jacobian, ``F``, the RK4 step and ``F P F^T + Q`` per
    sub-step, then ``(P + P^T) / 2``: the same method as the torch loop of :meth:`PoseEKF.predict`) and
    returns whether both are finite (if not, it leaves them as they were).
    """
    args = _numba_args(model, rbf_expansion(model, x.dtype), x)
    if not isinstance(args, tuple):
        return None
    return _numba_kernels().ekf_predict, args


def _correct_kernel() -> Callable[..., tuple[int, float]] | None:
    """The compiled correction ``_forecast_numba.ekf_correct`` (for any model), or ``None`` without numba.

    ``ekf_correct(x, P, z, r)`` corrects ``x (14,)`` and ``P (14, 14)`` in place with the pose ``z (7,)`` and
    the measurement variances ``r (7,)``, as the torch path of :meth:`PoseEKF.update`, and returns
    ``(status, nis)``: ``0`` corrected, ``-1`` unusable measurement, ``k > 0`` ``S`` not positive definite
    at its leading minor of order ``k`` (nothing modified in the last two cases).
    """
    kernels = _numba_kernels()
    return None if kernels is None else kernels.ekf_correct


class PoseEKF:
    r"""EKF with state ``[xi; xi_dot]`` (14-D) and pose measurements (7-D).

    Process model: ``d/dt [xi; xi_dot] = [xi_dot; f(xi, xi_dot)]`` with any acceleration model ``f``
    (the learned SVR dynamics, eq. 1-3, or a baseline). The state is propagated with RK4 sub-steps of
    at most ``cfg.max_step``; the covariance with the second-order transition
    ``F = I + h A + h^2 A^2 / 2``, ``A = [[0, I], [df/dxi, df/dxi_dot]]`` (the first terms of the exact
    ``exp(h A)``, i.e. consistent with the RK4 step to second order), and the continuous white-noise
    process noise ``Q = s^2 [[h^3/3, h^2/2], [h^2/2, h]]`` per coordinate.
    Measurement ``z = H x + v``, ``H = [I_7, 0]``, updated in Joseph form.

    With numba available the work is done by compiled kernels on the filter's own float64 buffers (the
    tensors behind :attr:`state` and :attr:`covariance`, written in place): the measurement correction
    for any model (``_forecast_numba.ekf_correct``), and for an SVR-based
    :class:`~torchcatch.flight.ObjectDynamics` the whole prediction (analytic Jacobian, ``F``, RK4 step and
    ``F P F^T + Q`` per sub-step; ``_forecast_numba.ekf_predict``). Both give the numbers of the torch code
    (with an exact Jacobian) to rounding; other models predict with the torch loop and their ``jacobian``,
    and without numba everything runs in torch. Which kernels apply is decided at :meth:`reset` (and again
    if :attr:`model` is replaced).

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
        var = self.cfg.meas_var()
        self._R = torch.diag(var)
        self._r = var.numpy()  # (7,) the measurement variances, for the compiled correction
        s2 = torch.tensor(
            [self.cfg.accel_noise_std**2] * 3 + [self.cfg.quat_accel_noise_std**2] * 4, dtype=torch.float64
        )
        # Q(h) = h^3 / 3 B3 + h^2 / 2 B2 + h B1 with B_k the blocks of diag(s2): one (3,) @ (3, 196) product
        # (each entry one nonzero term, so exactly S2 * (h^3 / 3) etc.) into a buffer, Q shares its memory
        eye7 = np.eye(7)
        blocks = np.zeros((3, STATE_DIM, STATE_DIM))
        blocks[0, :7, :7] = blocks[1, :7, 7:] = blocks[1, 7:, :7] = blocks[2, 7:, 7:] = eye7 * s2.numpy()
        self._q_blocks = blocks.reshape(3, -1)
        self._Q = torch.zeros(STATE_DIM, STATE_DIM, dtype=torch.float64)
        self._Qn = self._Q.numpy()
        self._q_h: float | None = None  # the h that _Q is for
        self._eye = torch.eye(STATE_DIM, dtype=torch.float64)
        # State and covariance live in these buffers for the filter's life, written in place; the numpy
        # views share their memory and are what the compiled kernels write. Valid once t is set (reset).
        self._x = torch.zeros(STATE_DIM, dtype=torch.float64)
        self._P = torch.zeros(STATE_DIM, STATE_DIM, dtype=torch.float64)
        self._xn, self._Pn = self._x.numpy(), self._P.numpy()
        self._kernels_for: AccelerationModel | None = None  # the model the two below were resolved for
        self._predict_fn: tuple[Callable[..., bool], tuple] | None = None
        self._correct_fn: Callable[..., tuple[int, float]] | None = None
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
        t, x, P = init_from_measurements(times, meas_t, self.cfg)
        self._x.copy_(x)
        self._P.copy_(P)
        self.t = t
        self._resolve_kernels()
        self.n_updates, self.n_dropped, self.n_rejected = meas_t.shape[0], 0, 0
        self.last_nis = None
        return self.state

    def _resolve_kernels(self) -> None:
        """Which compiled kernels the filter uses with :attr:`model` (none without numba)."""
        self._predict_fn = _predict_kernel(self.model, self._x)
        self._correct_fn = _correct_kernel()
        self._kernels_for = self.model

    @property
    def state(self) -> Tensor:
        """``(14,)`` current state estimate ``[p, q, p_dot, q_dot]`` (a copy)."""
        self._need()
        return torch.from_numpy(self._xn.copy())

    @property
    def zeta(self) -> Tensor:
        """:attr:`state`: the ``[p, q, p_dot, q_dot]`` estimate, as a sliding-mass filter's ``zeta`` (a copy)."""
        return self.state

    def zeta_numpy(self) -> np.ndarray:
        """:attr:`zeta` as a float64 NumPy array ``(14,)`` (a copy), without a tensor."""
        self._need()
        return self._xn.copy()

    @property
    def covariance(self) -> Tensor:
        """``(14, 14)`` current state covariance (a copy)."""
        self._need()
        return torch.from_numpy(self._Pn.copy())

    def _need(self) -> tuple[Tensor, Tensor]:
        if self.t is None:
            raise NotFittedError("PoseEKF: call reset(t0, meas) before update or reading the state")
        return self._x, self._P

    # ----------------------------------------------------------------------------------------------
    def predict(self, t: float) -> Tensor:
        """Propagate state and covariance to time ``t`` (>= the filter's time) without a measurement.

        Returns:
            ``(14,)`` predicted state.

        Raises:
            DataError: ``t`` not finite or before the filter's time; the process model gave NaN or
                infinite values (the filter is then left as it was).
        """
        self._predict(t)
        return self.state

    def _predict(self, t: float) -> None:
        """:meth:`predict` in place, without the copy of the state."""
        self._need()
        t = float(t)
        if not math.isfinite(t):
            raise DataError(f"PoseEKF: time must be finite, got {t!r}")
        dt = t - self.t
        if dt < 0:
            raise DataError(f"PoseEKF: time went backwards: filter at t={self.t}, measurement at t={t}")
        if dt == 0:
            return
        n = max(1, math.ceil(dt / self.cfg.max_step - 1e-9))
        h = dt / n
        Q = self._process_noise(h)
        if self._kernels_for is not self.model:
            self._resolve_kernels()
        if self._predict_fn is not None:
            kernel, args = self._predict_fn
            if not kernel(self._xn, self._Pn, h, n, self._Qn, *args):  # then x, P are left as they were
                raise self._not_finite(t)
        else:
            x, P = self._x, self._P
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
                raise self._not_finite(t)
            self._x.copy_(x)
            self._P.copy_(P)
        self.t = t

    def _not_finite(self, t: float) -> DataError:
        return DataError(
            f"PoseEKF: the process model gave NaN or infinite values predicting from t={self.t} to "
            f"t={t}; state before: {self._xn.tolist()}"
        )

    def _process_noise(self, h: float) -> Tensor:
        """``(14, 14)`` continuous white-noise ``Q = s^2 [[h^3/3, h^2/2], [h^2/2, h]]`` over ``h`` seconds.

        Written into the filter's buffer (the same tensor every call: use it before the next call). ``h``
        differs from step to step by rounding even at a fixed rate, so it is rebuilt unless ``h`` is equal.
        """
        if self._q_h != h:
            np.dot(np.array([h**3 / 3.0, h**2 / 2.0, h]), self._q_blocks, out=self._Qn.reshape(-1))
            self._q_h = h
        return self._Q

    def update(self, t: float, meas: Any | None) -> Tensor:
        """Predict to ``t`` and, if the measurement is usable, correct with it.

        Args:
            t: measurement time (s), not before the last one; any spacing is allowed.
            meas: ``(7,)`` pose ``[p, q]``; ``None`` for a dropped measurement (predict only). A
                measurement with NaN or infinite values, or a zero quaternion, is rejected: counted in
                ``n_rejected`` and treated as dropped, never propagated into the state. Anything
                ``torch.as_tensor`` takes; a float64 numpy array is read fastest (no torch call), then a
                float64 CPU tensor.

        Returns:
            ``(14,)`` state estimate at ``t`` (a copy).

        Raises:
            ShapeError: ``meas`` is not ``(7,)`` (after the prediction to ``t``).
            DataError: as :meth:`predict`.
            torch.linalg.LinAlgError: ``S = P[:7, :7] + R`` is not positive definite (only if the covariance
                was corrupted); the filter is left at the prediction.
        """
        self.observe(t, meas)
        return self.state

    def observe(self, t: float, meas: Any | None) -> None:
        """:meth:`update` without its returned copy of the state (the online loop reads the filter's arrays:
        :meth:`zeta_numpy`, :meth:`forecast_numpy`)."""
        self._predict(t)
        if meas is None:
            self.n_dropped += 1
            return
        if self._correct_fn is not None:
            status, nis = self._correct_fn(self._xn, self._Pn, _pose_array(meas, "PoseEKF.update"), self._r)
            if status > 0:
                raise _not_positive_definite(
                    self.t, f"its leading minor of order {status} is not positive definite"
                )
        else:
            nis = self._correct_torch(_as_pose(meas, "PoseEKF.update").detach())
            status = 0 if nis is not None else -1
        if status < 0:
            self.n_rejected += 1
            return
        self.last_nis = nis
        self.n_updates += 1

    def _correct_torch(self, z: Tensor) -> float | None:
        """The correction in torch ops (the path without numba; the kernel's reference): its NIS, or ``None``.

        ``None`` (nothing changed) for an unusable measurement ``z (7,)``. Writes the filter's buffers.
        """
        if not _valid_pose(z):
            return None
        x, P, nis = pose_correction(self._x, self._P, z, self._R, self.t)
        self._x.copy_(project_quaternion_(x[None])[0])
        self._P.copy_(P)
        return nis

    def forecast(
        self, horizon: float, dt: float = 0.01, step: float | None = None, kernel_dtype: str = "float64"
    ) -> Forecast:
        """Forecast the flight from the current estimate (see :func:`~torchcatch.flight.forecast`: slices
        every ``dt``, RK4 steps of ``step``, by default ``dt``, the RBF loops in ``kernel_dtype``)."""
        x, _ = self._need()
        return forecast(self.model, x[None], horizon, dt=dt, t0=self.t, step=step, kernel_dtype=kernel_dtype)

    def forecast_numpy(
        self, horizon: float, dt: float = 0.01, step: float | None = None, kernel_dtype: str = "float64"
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`forecast` as NumPy arrays ``(t (T,), zeta (T, 14))``: the same numbers, on the compiled
        path without tensors when it can run (:func:`~torchcatch.flight.forecast.forecast_arrays`)."""
        self._need()
        return forecast_numpy(self.model, self._xn, horizon, dt, float(self.t), step, kernel_dtype)
