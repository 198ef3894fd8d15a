"""Forecasting a flight by integrating an acceleration model with classic RK4.

The quaternion is renormalized after every step and its rate projected onto the tangent space
(``q_dot ⊥ q``), so that a long forecast neither drifts off the unit sphere nor accumulates a
norm-changing rate. Forecasts are batched over starting states and run without autograd.

An SVR-based :class:`~torchcatch.flight.ObjectDynamics` is integrated as one RBF expansion
(:func:`rbf_expansion`): by a compiled numba kernel (``backend="numba"``, the default for float64 CPU states
when numba imports; :mod:`torchcatch.flight._forecast_numba`) or a TorchScript loop (``backend="torch"``),
the same method and numbers as the generic path (:func:`rk4_step` per step, any model). The EKF's single
steps and Jacobians have compiled versions too (:func:`fast_rk4_step`, :func:`fast_jacobian`).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from torchcatch.exceptions import ConfigError
from torchcatch.flight.dynamics import AccelerationModel, body_features, check_state
from torchcatch.geometry import pose9_from_pR, quat_mul, quat_rate_to_angular_velocity, quat_to_matrix

__all__ = [
    "Forecast",
    "forecast",
    "rk4_step",
    "fast_rk4_step",
    "fast_jacobian",
    "project_quaternion_",
    "rbf_expansion",
    "BACKENDS",
]

BACKENDS = ("auto", "numba", "torch")


@dataclass(frozen=True)
class Forecast:
    """A batch of forecast trajectories.

    Attributes:
        t: ``(T,)`` times (s) of the slices; ``t[0]`` is the start time.
        zeta: ``(B, T, 14)`` states ``[p, q, p_dot, q_dot]`` at those times.
    """

    t: Tensor
    zeta: Tensor

    @property
    def position(self) -> Tensor:
        """``(B, T, 3)`` position of the object frame (m)."""
        return self.zeta[..., 0:3]

    @property
    def quaternion(self) -> Tensor:
        """``(B, T, 4)`` unit orientation quaternion (w, x, y, z)."""
        return self.zeta[..., 3:7]

    @property
    def velocity(self) -> Tensor:
        """``(B, T, 3)`` linear velocity (m/s)."""
        return self.zeta[..., 7:10]

    @property
    def quat_rate(self) -> Tensor:
        """``(B, T, 4)`` quaternion time derivative (1/s)."""
        return self.zeta[..., 10:14]

    @property
    def rotation(self) -> Tensor:
        """``(B, T, 3, 3)`` rotation matrix ``R_base_obj``."""
        return quat_to_matrix(self.quaternion)

    @property
    def angular_velocity(self) -> Tensor:
        """``(B, T, 3)`` angular velocity in the base frame (rad/s)."""
        return quat_rate_to_angular_velocity(self.quaternion, self.quat_rate, frame="world")

    @property
    def eta(self) -> Tensor:
        """``(B, T, 9)`` pose vector ``[p; R[:, 0]; R[:, 1]]`` as the catch planner uses it."""
        return pose9_from_pR(self.position, self.rotation)


def project_quaternion_(zeta: Tensor) -> Tensor:
    """In place: ``q <- q / |q|`` and ``q_dot <- (I - q q^T) q_dot / |q|``, the rate of ``q / |q|``.

    Args:
        zeta: ``(B, 14)`` states, modified in place.

    Returns:
        ``zeta``.
    """
    q, q_dot = zeta[:, 3:7], zeta[:, 10:14]
    norm = torch.linalg.vector_norm(q, dim=1, keepdim=True)
    q.div_(norm)
    q_dot.addcmul_(q, (q * q_dot).sum(dim=1, keepdim=True), value=-1.0).div_(norm)
    return zeta


def rk4_step(model: AccelerationModel, zeta: Tensor, h: float, out: Tensor | None = None) -> Tensor:
    """One classic RK4 step of ``zeta_dot = [xi_dot; f(zeta)]``, then :func:`project_quaternion_`.

    Written in the Runge-Kutta-Nystrom form of the same method (identical results for a second-order
    system, about half the tensor operations), because forecasting calls it hundreds of times per plan.

    Args:
        model: acceleration model, ``(B, 14) -> (B, 7)``.
        zeta: ``(B, 14)`` state at the start of the step (not modified).
        h: step (s).
        out: optional ``(B, 14)`` tensor to write the result into (must not alias ``zeta``).

    Returns:
        ``(B, 14)`` state after the step.
    """
    x, v = zeta[:, :7], zeta[:, 7:]
    stage = torch.empty_like(zeta)
    sx, sv = stage[:, :7], stage[:, 7:]
    a1 = model(zeta)
    torch.add(x, v, alpha=0.5 * h, out=sx)
    torch.add(v, a1, alpha=0.5 * h, out=sv)
    a2 = model(stage)
    sx.add_(a1, alpha=0.25 * h * h)
    torch.add(v, a2, alpha=0.5 * h, out=sv)
    a3 = model(stage)
    torch.add(x, v, alpha=h, out=sx).add_(a2, alpha=0.5 * h * h)
    torch.add(v, a3, alpha=h, out=sv)
    a4 = model(stage)
    out = torch.empty_like(zeta) if out is None else out
    a23 = a2 + a3
    torch.add(x, v, alpha=h, out=out[:, :7]).add_(a1 + a23, alpha=h * h / 6.0)
    torch.add(v, a1 + a4, alpha=h / 6.0, out=out[:, 7:]).add_(a23, alpha=h / 3.0)
    return project_quaternion_(out)


def rbf_expansion(model: object, dtype: torch.dtype) -> tuple[Tensor, ...] | None:
    """The learned dynamics as one RBF expansion in raw input units, or ``None`` if it is not one.

    The inputs are the model's features: ``zeta`` itself, or the body features for ``inputs="body"``
    (whose outputs then go through :func:`~torchcatch.flight.dynamics.body_acceleration`).

    For an :class:`~torchcatch.flight.ObjectDynamics` wrapping a fitted multi-output
    :class:`~torchcatch.kernels.KernelSVR`, ``f(zeta) = b' + exp(2g u S^T - g|S|^2 - g|u|^2) A'`` with
    ``u = zeta * scale + shift`` (the input standardization) and the output scaling folded into ``A'`` and
    ``b'``. Returns ``(S_t, s_term, A, b, scale, shift, gamma)`` with ``S_t = 2 g S^T``,
    ``s_term = -g |S|^2``, cast to ``dtype``; cached on the model.
    """
    regressor = getattr(model, "regressor", None)
    cache = getattr(model, "_rbf_expansion_cache", None)
    sv = getattr(regressor, "support_vectors", None)
    if cache is not None and sv is not None:  # first: the checks below are ~20 us of nn.Module lookups
        if cache[0] == (dtype, sv.data_ptr(), model.acc_std.data_ptr(), model.zeta_std.data_ptr()):
            return cache[1]
    needed = ("support_vectors", "dual_coef", "intercept", "gamma", "vector_output")
    if regressor is None or not all(hasattr(regressor, n) for n in needed):
        return None
    # vector_output is 1 for a model fitted on 1-D targets; the dynamics have D = 7 outputs
    if int(regressor.vector_output) != 0 or regressor.support_vectors.numel() == 0:
        return None
    key = (dtype, regressor.support_vectors.data_ptr(), model.acc_std.data_ptr(), model.zeta_std.data_ptr())
    g = float(regressor.gamma)
    S = regressor.support_vectors.to(torch.float64)
    A = regressor.dual_coef.to(torch.float64).T * model.acc_std.to(torch.float64)
    b = model.acc_mean.to(torch.float64) + model.acc_std.to(torch.float64) * regressor.intercept.to(
        torch.float64
    )
    scale = 1.0 / model.zeta_std.to(torch.float64)
    shift = -model.zeta_mean.to(torch.float64) * scale
    out = tuple(
        t.to(dtype).contiguous()
        for t in (
            2.0 * g * S.T,
            -g * (S * S).sum(1),
            A,
            b,
            scale,
            shift,
            torch.tensor(g, dtype=torch.float64),
        )
    )
    object.__setattr__(model, "_rbf_expansion_cache", (key, out))
    return out


@torch.jit.script
def _rbf_accel(
    z: Tensor, S_t: Tensor, s_term: Tensor, A: Tensor, b: Tensor, scale: Tensor, shift: Tensor, gamma: float
) -> Tensor:
    u = torch.addcmul(shift, z, scale)
    arg = torch.addmm(s_term, u, S_t).sub_((u * u).sum(1, keepdim=True).mul_(gamma))
    return torch.addmm(b, torch.exp_(arg), A)


def _outer(a: Tensor, b: Tensor) -> Tensor:
    """Row-wise outer products, flattened: ``(B, m), (B, n) -> (B, m n)``."""
    return (a[:, :, None] * b[:, None, :]).flatten(1)


@functools.lru_cache(maxsize=4)
def body_maps(dtype: torch.dtype = torch.float64) -> tuple[Tensor, Tensor, Tensor]:
    """The body-frame maps as constant tensors of their multilinear forms (the fused path's few big ops).

    Every map of :func:`~torchcatch.flight.dynamics.body_features` and
    :func:`~torchcatch.flight.dynamics.body_acceleration` is multilinear in ``q``, ``q_dot`` and a vector once
    written homogeneously (``|q|^2 R(q / |q|)`` is quadratic in ``q``), so it is a matrix product with
    outer products of its arguments. Returns ``(C_feat (80, 9), C_pos (48, 3), C_quat (12, 4))``:

    * features = ``[q (x) q_dot, q (x) q, q (x) q (x) v] @ C_feat / |q|^2``;
    * ``p_ddot = (q (x) q (x) a_b) @ C_pos / |q|^2 + g``;
    * ``q_ddot = (q_dot (x) omega_b + q (x) alpha_b) @ C_quat``  (``C_quat``: ``(p, x) -> p (x) (0, x) / 2``).

    Built by evaluating the reference functions on basis vectors, so they cannot drift apart.
    """
    eye4, eye3 = torch.eye(4, dtype=torch.float64), torch.eye(3, dtype=torch.float64)

    def rot(q: Tensor) -> Tensor:  # |q|^2 R(q / |q|), (3, 3)
        return (q @ q) * quat_to_matrix(q / torch.linalg.vector_norm(q))

    def quadratic(fn) -> Tensor:  # (4, 4, ...) symmetric bilinear form of a quadratic map, by polarization
        diag = [fn(eye4[j]) for j in range(4)]
        return torch.stack(
            [
                torch.stack(
                    [
                        diag[j] if j == k else 0.5 * (fn(eye4[j] + eye4[k]) - diag[j] - diag[k])
                        for k in range(4)
                    ]
                )
                for j in range(4)
            ]  # fmt: skip
        )

    c_omega = torch.stack([
        torch.stack([body_features(torch.cat([torch.zeros(3), eye4[j], torch.zeros(3), eye4[k]]).to(torch.float64)[None])[0, :3]
                     for k in range(4)]) for j in range(4)
    ])  # fmt: skip  # (4, 4, 3): 2 vec(conj(q) (x) q_dot) at unit q is bilinear
    c_up = quadratic(lambda q: rot(q).T @ eye3[2])  # (4, 4, 3)
    c_v = quadratic(lambda q: rot(q).T)  # (4, 4, 3, 3): [j, k, i, l] -> R^T[i, l]
    c_feat = torch.zeros(80, 9, dtype=torch.float64)
    c_feat[:16, :3] = c_omega.reshape(16, 3)
    c_feat[16:32, 3:6] = c_up.reshape(16, 3)
    c_feat[32:, 6:] = c_v.permute(0, 1, 3, 2).reshape(48, 3)  # rows (j, k, l), columns i
    c_pos = quadratic(lambda q: rot(q)).permute(0, 1, 3, 2).reshape(48, 3)
    c_quat = 0.5 * torch.stack(
        [
            torch.stack(
                [
                    quat_mul(eye4[j], torch.cat([torch.zeros(1, dtype=torch.float64), eye3[l]]))
                    for l in range(3)
                ]
            )
            for j in range(4)
        ]  # fmt: skip
    ).reshape(12, 4)
    return tuple(t.to(dtype).contiguous() for t in (c_feat, c_pos, c_quat))


@torch.jit.script
def _body_rbf_accel(
    z: Tensor,
    S_t: Tensor,
    s_term: Tensor,
    A: Tensor,
    b: Tensor,
    scale: Tensor,
    shift: Tensor,
    gamma: float,
    c_feat: Tensor,
    c_pos: Tensor,
    c_quat: Tensor,
    prior: list[Tensor],
) -> Tensor:
    # body_acceleration(z, rbf(body_features(z))) in ~25 ops instead of ~80 (see body_maps); prior: [] or
    # [P^T (9, 6)], the model's quadratic prior in omega_b added to the outputs.
    q = z[:, 3:7]
    qd = z[:, 10:14]
    inv_n2 = 1.0 / (q * q).sum(1, keepdim=True)
    qq = _outer(q, q)
    feat = torch.cat([_outer(q, qd), qq, _outer(qq, z[:, 7:10])], 1).mm(c_feat).mul_(inv_n2)
    y = _rbf_accel(feat, S_t, s_term, A, b, scale, shift, gamma)
    if len(prior) > 0:
        omega = feat[:, :3]
        y = y + _outer(omega, omega).mm(prior[0])
    p_ddot = _outer(qq, y[:, :3]).mm(c_pos).mul_(inv_n2)
    p_ddot[:, 2] += -9.81  # GRAVITY
    q_ddot = (_outer(qd, feat[:, :3]) + _outer(q, y[:, 3:6])).mm(c_quat)
    return torch.cat([p_ddot, q_ddot], 1)


@torch.jit.script
def _accel(
    z: Tensor,
    S_t: Tensor,
    s_term: Tensor,
    A: Tensor,
    b: Tensor,
    scale: Tensor,
    shift: Tensor,
    gamma: float,
    maps: list[Tensor],
) -> Tensor:
    if len(maps) >= 3:  # ObjectDynamics(inputs="body"): features in, body accelerations out (maps[3]: prior)
        return _body_rbf_accel(z, S_t, s_term, A, b, scale, shift, gamma, maps[0], maps[1], maps[2], maps[3:])
    return _rbf_accel(z, S_t, s_term, A, b, scale, shift, gamma)


@torch.jit.script
def _rbf_rk4(
    traj: Tensor,
    hs: list[float],
    S_t: Tensor,
    s_term: Tensor,
    A: Tensor,
    b: Tensor,
    scale: Tensor,
    shift: Tensor,
    gamma: float,
    maps: list[Tensor],
) -> Tensor:
    # The same Runge-Kutta-Nystrom form and quaternion projection as rk4_step, in one TorchScript loop:
    # a forecast is ~100 steps of ~40 tiny ops, where Python's per-op overhead would dominate.
    for k in range(len(hs)):
        h = hs[k]
        z = traj[k]
        x = z[:, :7]
        v = z[:, 7:]
        a1 = _accel(z, S_t, s_term, A, b, scale, shift, gamma, maps)
        a2 = _accel(
            torch.cat([x + (0.5 * h) * v, v + (0.5 * h) * a1], 1),
            S_t,
            s_term,
            A,
            b,
            scale,
            shift,
            gamma,
            maps,
        )
        a3 = _accel(
            torch.cat([x + (0.5 * h) * v + (0.25 * h * h) * a1, v + (0.5 * h) * a2], 1),
            S_t,
            s_term,
            A,
            b,
            scale,
            shift,
            gamma,
            maps,
        )
        a4 = _accel(
            torch.cat([x + h * v + (0.5 * h * h) * a2, v + h * a3], 1),
            S_t,
            s_term,
            A,
            b,
            scale,
            shift,
            gamma,
            maps,
        )
        a23 = a2 + a3
        out = traj[k + 1]
        out[:, :7] = x + h * v + (h * h / 6.0) * (a1 + a23)
        out[:, 7:] = v + (h / 6.0) * (a1 + a4) + (h / 3.0) * a23
        q = out[:, 3:7]
        qd = out[:, 10:14]
        norm = (q * q).sum(1, keepdim=True).sqrt()
        q.div_(norm)
        qd.sub_(q * (q * qd).sum(1, keepdim=True)).div_(norm)
    return traj


def _steps(horizon: float, dt: float) -> list[float]:
    """Step sizes covering ``horizon``: full ``dt`` steps, the last one shortened to land on it."""
    n = max(0, math.ceil(horizon / dt - 1e-9))
    if n == 0:
        return []
    last = horizon - (n - 1) * dt
    return [dt] * (n - 1) + [last]


def _slice_times(horizon: float, dt: float, t0: float) -> np.ndarray:
    """``(T,)`` slice times ``t0 + k dt`` of a forecast, the last one exactly ``t0 + horizon``."""
    out_t = t0 + _slice_offsets(float(horizon), float(dt))
    out_t[-1] = t0 + horizon
    return out_t


@functools.lru_cache(maxsize=64)
def _slice_offsets(horizon: float, dt: float) -> np.ndarray:
    """``dt * k`` of :func:`_slice_times` (shared: not to be written). Cached, as :func:`_time_grid`."""
    return dt * np.arange(len(_steps(horizon, dt)) + 1, dtype=np.float64)


@functools.lru_cache(maxsize=64)
def _time_grid(horizon: float, step: float) -> tuple[np.ndarray, np.ndarray]:
    """The RK4 ``steps`` of a forecast (:func:`_steps`) as an array and the nodes' times from ``t0 = 0``,
    ``[0, cumsum(steps)]``, to which the caller adds ``t0``. Cached: the online loop's horizons take a few
    values, and these list and array steps were ~15 us of each forecast. The arrays are shared: not to be
    written."""
    steps = np.array(_steps(horizon, step), dtype=np.float64)
    return steps, np.concatenate([[0.0], np.cumsum(steps)])


def _step_count(step: float, dt: float) -> int:
    """:func:`step_multiple`, raising the ConfigError of ``forecast(step=...)`` when it is 0."""
    k = step_multiple(step, dt)
    if k == 0:
        raise ConfigError(f"forecast: step ({step!r} s) must be a whole multiple of dt ({dt!r} s)")
    return k


def step_multiple(step: float, dt: float) -> int:
    """How many ``dt`` make ``step`` (both s, ``dt > 0``): ``k >= 1`` when ``step`` is a whole multiple of
    ``dt`` (to 1e-9 relative), else 0 (not a multiple, not positive or not finite)."""
    if not (math.isfinite(step) and step > 0):
        return 0
    k = round(step / dt)
    return k if k >= 1 and abs(step - k * dt) <= 1e-9 * step else 0


def _interpolated_forecast(
    model: AccelerationModel,
    zeta0: Tensor,
    horizon: float,
    dt: float,
    t0: float,
    fused: bool,
    backend: str,
    step: float,
    kernel_dtype: str = "float64",
) -> Forecast:
    """:func:`forecast` with RK4 steps of ``step`` and its slices every ``dt`` by Hermite interpolation.

    ``dt``, ``horizon``, ``backend`` and ``kernel_dtype`` are checked by :func:`forecast` before it calls this.
    """
    if not (isinstance(step, (int, float)) and math.isfinite(step) and step > 0):
        raise ConfigError(f"forecast: step must be a positive finite number of seconds, got {step!r}")
    k = _step_count(step, dt)
    nodes = forecast(
        model, zeta0, horizon, dt=k * dt, t0=t0, fused=fused, backend=backend, kernel_dtype=kernel_dtype
    )
    if k == 1 or nodes.t.shape[0] < 2:
        return nodes
    out_t = _slice_times(horizon, dt, t0)
    node_t = nodes.t.detach().cpu().numpy().astype(np.float64)
    zeta = nodes.zeta  # (B, N, 14)
    kernels = _numba_kernels() if backend != "torch" else None
    if (
        kernels is not None
        and zeta.dtype is torch.float64
        and zeta.device.type == "cpu"
        and not zeta.requires_grad
    ):
        out = torch.empty((zeta.shape[0], out_t.shape[0], zeta.shape[2]), dtype=zeta.dtype)
        kernels.hermite_slices(zeta.contiguous().numpy(), node_t, out_t, out.numpy())
    else:
        j = np.clip(np.searchsorted(node_t, out_t, side="right") - 1, 0, node_t.shape[0] - 2)
        h = node_t[j + 1] - node_t[j]
        s = np.clip((out_t - node_t[j]) / h, 0.0, 1.0)
        s2, s3 = s * s, s * s * s
        # The cubic Hermite basis (h00 x_j + h10 h x_dot_j + h01 x_j+1 + h11 h x_dot_j+1), its time derivative
        basis = np.stack(
            [
                2 * s3 - 3 * s2 + 1, (s3 - 2 * s2 + s) * h, -2 * s3 + 3 * s2, (s3 - s2) * h,
                (6 * s2 - 6 * s) / h, 3 * s2 - 4 * s + 1, (6 * s - 6 * s2) / h, 3 * s2 - 2 * s,
            ],
            axis=1,
        )  # fmt: skip
        w = torch.from_numpy(basis).to(zeta)[:, :, None]  # (T, 8, 1)
        a, b = zeta[:, j], zeta[:, j + 1]  # (B, T, 14)
        x = w[:, 0] * a[..., :7] + w[:, 1] * a[..., 7:] + w[:, 2] * b[..., :7] + w[:, 3] * b[..., 7:]
        xd = w[:, 4] * a[..., :7] + w[:, 5] * a[..., 7:] + w[:, 6] * b[..., :7] + w[:, 7] * b[..., 7:]
        out = torch.cat([x, xd], -1)  # at a step time the basis is (1, 0, 0, 0): the RK4 state exactly
        project_quaternion_(out.view(-1, out.shape[-1]))
    times = torch.from_numpy(out_t).to(nodes.t)
    return Forecast(t=times, zeta=out)


@functools.cache
def _numba_kernels():
    """The compiled forecast module, or ``None`` if numba does not import (imported on first use, ~0.3 s)."""
    try:
        from torchcatch.flight import _forecast_numba
    except ImportError:  # pragma: no cover - numba is a dependency
        return None
    return _forecast_numba


def _numba_args(
    model: object, expansion: tuple[Tensor, ...] | None, zeta0: Tensor | None, kernel_dtype: str = "float64"
) -> tuple | str:
    """The numba kernel's arguments after ``traj, hs`` (cached on the model), or why it cannot run.

    ``kernel_dtype="float32"``: the support vectors, their norms and the coefficients in float32 (for
    :func:`forecast`'s ``kernel_dtype``; the EKF's Jacobian kernels take float64 only)."""
    if kernel_dtype == "float32":
        args = _numba_args(model, expansion, zeta0)
        if isinstance(args, str):
            return args
        cache = getattr(model, "_rbf_numba_cache32", None)
        if cache is None or cache[0] is not args:
            f32 = tuple(np.ascontiguousarray(a, dtype=np.float32) for a in args[:3])
            cache = (args, (*f32, *args[3:]))
            object.__setattr__(model, "_rbf_numba_cache32", cache)
        return cache[1]
    if expansion is None:
        return f"an SVR-based ObjectDynamics (one RBF expansion), got a {type(model).__name__}"
    if zeta0 is not None and (zeta0.dtype != torch.float64 or zeta0.device.type != "cpu"):
        return f"float64 CPU states, got {zeta0.dtype} on {zeta0.device}"
    if _numba_kernels() is None:  # imported only when it can be used
        return "the numba package (pip install numba)"
    prior = getattr(model, "prior", None)
    cache = getattr(model, "_rbf_numba_cache", None)
    if cache is not None and cache[0] is expansion and cache[2] is prior:
        return cache[1]
    S_t, s_term, A, b, scale, shift, gamma = expansion
    body = getattr(model, "inputs", "state") == "body"
    n_in, n_out = (9, 6) if body else (14, 7)
    M = S_t.shape[1]
    shapes = [tuple(t.shape) for t in (S_t, s_term, A, b, scale, shift)]
    if shapes != [(n_in, M), (M,), (M, n_out), (n_out,), (n_in,), (n_in,)]:
        return f"an expansion with {n_in} inputs and {n_out} outputs, got shapes {shapes}"
    arrays = [np.ascontiguousarray(t.numpy()) for t in (S_t, s_term, A.T, b, scale, shift)]
    if body and prior is not None:  # the quadratic prior in omega_b (ObjectDynamics.prior); (0, 9): none
        prior_array = np.ascontiguousarray(prior.detach().to(torch.float64).numpy())
    else:
        prior_array = np.zeros((0, 9))
    args = (*arrays, float(gamma), body, prior_array)
    object.__setattr__(model, "_rbf_numba_cache", (expansion, args, prior))
    return args


def forecast_arrays(
    model: AccelerationModel,
    x0: np.ndarray,
    horizon: float,
    dt: float,
    t0: float,
    step: float | None = None,
    kernel_dtype: str = "float64",
) -> tuple[np.ndarray, np.ndarray] | None:
    """:func:`forecast` of one float64 state on the compiled path, in and out as NumPy: ``(t (T,), zeta (T, 14))``.

    The same steps, slices and numbers as ``forecast(model, x0[None], horizon, dt, t0, step=step,
    kernel_dtype=kernel_dtype)`` (a test checks them), without its input checks and tensors: for the online
    loop, which forecasts from the EKF's own (checked) state at every measurement, where they were ~0.2 ms of
    a ~0.5 ms forecast. ``step`` must be None or a whole multiple of ``dt`` (:func:`step_multiple`), as the
    caller's config checks.

    Returns:
        The arrays, or None when the compiled path cannot run (not an SVR-based model, no numba): then call
        :func:`forecast`.
    """
    kernels = _numba_kernels()
    if kernels is None:
        return None
    args = _numba_args(model, rbf_expansion(model, torch.float64), None, kernel_dtype)
    if isinstance(args, str):
        return None
    k = 1 if step is None else _step_count(step, dt)
    steps, node_t = _time_grid(float(horizon), float(k * dt))
    traj = np.empty((len(steps) + 1, 1, 14))
    traj[0, 0] = x0
    kernels.project_quaternion(traj[0, 0])
    if len(steps):
        kernels.rbf_rk4(traj, steps, *args)
    node_t = node_t + t0
    if len(steps):
        node_t[-1] = t0 + horizon
    if k == 1 or len(steps) == 0:
        return node_t, traj[:, 0]
    out_t = _slice_times(horizon, dt, t0)
    out = np.empty((1, out_t.shape[0], 14))
    kernels.hermite_slices(np.ascontiguousarray(traj.transpose(1, 0, 2)), node_t, out_t, out)
    return out_t, out[0]


def forecast_numpy(
    model: AccelerationModel,
    x0: np.ndarray,
    horizon: float,
    dt: float,
    t0: float,
    step: float | None = None,
    kernel_dtype: str = "float64",
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`forecast` of one float64 state ``x0 (14,)`` as NumPy arrays ``(t (T,), zeta (T, 14))``: on the
    compiled path without tensors (:func:`forecast_arrays`) when it can run, else through :func:`forecast`
    (the same numbers)."""
    out = forecast_arrays(model, x0, horizon, dt, t0, step, kernel_dtype)
    if out is not None:
        return out
    fc = forecast(
        model, torch.from_numpy(x0)[None], horizon, dt=dt, t0=t0, step=step, kernel_dtype=kernel_dtype
    )
    return fc.t.detach().cpu().numpy().astype(np.float64), fc.zeta[0].detach().cpu().numpy().astype(
        np.float64
    )


@torch.no_grad()
def fast_rk4_step(model: AccelerationModel, zeta: Tensor, h: float) -> Tensor:
    """:func:`rk4_step` (same method, same numbers to rounding), in the compiled kernel when it can run.

    For an SVR-based :class:`~torchcatch.flight.ObjectDynamics` on float64 CPU states with numba
    available this is ~6x faster than :func:`rk4_step` at batch 1 (the EKF takes one step per
    measurement); anything else goes to :func:`rk4_step`. ``zeta (B, 14)`` is not modified.
    """
    expansion = rbf_expansion(model, zeta.dtype)
    args = _numba_args(model, expansion, zeta)
    if not isinstance(args, tuple) or zeta.ndim != 2:
        return rk4_step(model, zeta, h)
    traj = torch.empty((2, *zeta.shape), dtype=zeta.dtype)
    traj[0].copy_(zeta)
    _numba_kernels().rbf_rk4(traj.numpy(), np.array([float(h)], dtype=np.float64), *args)
    return traj[1]


@torch.no_grad()
def fast_jacobian(model: AccelerationModel, zeta: Tensor) -> Tensor:
    """``model.jacobian(zeta)``, ``d xi_ddot / d zeta: (B, 7, 14)`` at ``zeta: (B, 14)``, compiled when it can be.

    For an SVR-based :class:`~torchcatch.flight.ObjectDynamics` on float64 CPU states with numba available
    (the models :func:`fast_rk4_step` compiles) the analytic Jacobian of the RBF expansion, the input scaling
    and, for ``inputs="body"``, the body maps (``_forecast_numba.rbf_jacobian``): equal to autograd to
    rounding, where ``ObjectDynamics.jacobian`` of a body model takes central differences (~1e-8 relative)
    and ~15x longer at batch 1 (~0.9 against ~0.06 ms for the shipped bottle model). Anything else goes to
    ``model.jacobian``. ``zeta`` is not modified.
    """
    expansion = rbf_expansion(model, zeta.dtype)
    args = _numba_args(model, expansion, zeta)
    if not isinstance(args, tuple) or zeta.ndim != 2 or zeta.shape[1] != 14:
        return model.jacobian(zeta)
    out = torch.empty((zeta.shape[0], 7, 14), dtype=zeta.dtype)
    _numba_kernels().rbf_jacobian(np.ascontiguousarray(zeta.detach().numpy()), out.numpy(), *args)
    return out


@torch.no_grad()
def forecast(
    model: AccelerationModel,
    zeta0: Tensor,
    horizon: float,
    dt: float = 0.01,
    t0: float = 0.0,
    fused: bool = True,
    backend: str = "auto",
    step: float | None = None,
    kernel_dtype: str = "float64",
) -> Forecast:
    """Integrate the flight from each starting state for ``horizon`` seconds with RK4.

    Args:
        model: any acceleration model (:class:`~torchcatch.flight.ObjectDynamics`, a baseline).
        zeta0: ``(B, 14)`` (or ``(14,)``) starting states; the quaternion need not be unit, it is
            normalized (and its rate projected) first.
        horizon: how far ahead (s), >= 0. If it is not a multiple of ``dt`` the last step is shorter.
        dt: spacing of the returned slices and RK4 step (s), > 0; 10 ms by default.
        t0: time of the starting states (s); ``Forecast.t`` starts there.
        fused: when the model is an SVR-based :class:`~torchcatch.flight.ObjectDynamics`, integrate it as one
            RBF expansion (same method and numbers as the generic path, to rounding); ``False``: the generic
            path, :func:`rk4_step` per step.
        backend: how the fused path runs. ``"numba"``: the compiled kernel (float64 CPU states; ~30x
            faster than TorchScript at batch 1, ``python -m eval.bench_dynamics``); ``"torch"``: the
            TorchScript loop; ``"auto"``: numba when it imports and the states are float64 on the CPU, else
            TorchScript. The first numba forecast of a process compiles the kernel (~6 s, once per install:
            numba caches it on disk; ~1 s to load it from there).
        step: RK4 step (s) when it should be longer than ``dt``: a whole multiple of it. The slices
            between steps are filled by cubic Hermite interpolation of ``[p, q]`` with their rates
            ``[p_dot, q_dot]`` (the rates from its derivative; the quaternion then renormalized and its
            rate projected); slices at step times are the RK4 states. ``None`` (default): ``dt``. At 20 ms
            for 10 ms slices this halves the cost; against 2.5 ms RK4 steps the shipped bottle model's
            0.6-s forecasts differ by 0.06 mm (position) and 2e-4 (quaternion), against 4e-3 mm and
            1e-5 at 10 ms steps.
        kernel_dtype: ``"float32"``: on the numba path the RBF expansion's three loops over the support
            vectors (distances, exp, sums) run in float32, twice as wide in SIMD (the states, features,
            scaling and integration stay float64): the expansion ~2x faster, a 0.6-s forecast of a shipped
            model at 20 ms steps ~1.45x (0.65 -> 0.45 ms); 1e-7 relative in the acceleration, and the forecasts
            move by 2-10 um (racket 44 um, 1.4e-4 in the quaternion), below the 20-ms step's own error.
            Other paths ignore it.
            ``"float64"`` (default): all float64.

    Returns:
        :class:`Forecast` with ``t: (T,)`` and ``zeta: (B, T, 14)``, ``T = ceil(horizon / dt) + 1``.

    Raises:
        ShapeError, DataError: bad ``zeta0``.  ConfigError: ``horizon < 0`` or ``dt <= 0`` or not finite; an
        unknown ``backend``; ``backend="numba"`` when it cannot run (no numba, no RBF expansion, not float64
        CPU states, ``fused=False``); ``step`` not a whole multiple of ``dt``.
    """
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise ConfigError(f"forecast: dt must be a positive finite number of seconds, got {dt!r}")
    if not (isinstance(horizon, (int, float)) and math.isfinite(horizon) and horizon >= 0):
        raise ConfigError(f"forecast: horizon must be a finite number of seconds >= 0, got {horizon!r}")
    if not (isinstance(backend, str) and backend in BACKENDS):
        raise ConfigError(
            f"forecast: backend must be one of {', '.join(map(repr, BACKENDS))}, got {backend!r}"
        )
    if backend == "numba" and not fused:
        raise ConfigError(
            "forecast: backend='numba' runs the fused path, but fused=False asks for the generic one"
        )
    if kernel_dtype not in ("float64", "float32"):
        raise ConfigError(f"forecast: kernel_dtype must be 'float64' or 'float32', got {kernel_dtype!r}")
    if step is not None:
        return _interpolated_forecast(model, zeta0, horizon, dt, t0, fused, backend, step, kernel_dtype)
    zeta0 = check_state(zeta0, "zeta0")
    steps = _steps(float(horizon), float(dt))
    # Time-major buffer: each step reads slice k and writes slice k + 1 with no copies.
    traj = torch.empty((len(steps) + 1, *zeta0.shape), dtype=zeta0.dtype, device=zeta0.device)
    project_quaternion_(traj[0].copy_(zeta0))
    expansion = rbf_expansion(model, zeta0.dtype) if fused else None
    nb_args = _numba_args(model, expansion, zeta0, kernel_dtype) if backend != "torch" and fused else None
    if backend == "numba" and isinstance(nb_args, str):
        raise ConfigError(f"forecast: backend='numba' needs {nb_args}; use backend='torch' or 'auto'")
    if isinstance(nb_args, tuple):
        if steps:
            _numba_kernels().rbf_rk4(traj.numpy(), np.array(steps, dtype=np.float64), *nb_args)
    elif expansion is not None and steps:
        *tensors, gamma = expansion
        maps = list(body_maps(zeta0.dtype)) if getattr(model, "inputs", "state") == "body" else []
        prior = getattr(model, "prior", None)
        if maps and prior is not None:
            maps.append(prior.to(zeta0.dtype).T.contiguous())
        _rbf_rk4(traj, steps, *tensors, float(gamma), maps)
    else:
        for k, h in enumerate(steps):
            rk4_step(model, traj[k], h, out=traj[k + 1])
    times = torch.tensor([0.0, *steps], dtype=zeta0.dtype, device=zeta0.device).cumsum(0) + t0
    if steps:
        times[-1] = t0 + horizon  # exact end time, no accumulated rounding
    return Forecast(t=times, zeta=traj.transpose(0, 1).contiguous())
