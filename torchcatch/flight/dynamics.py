"""Learned object dynamics: xi_ddot = f(xi, xi_dot), one regressor per output (paper eq. 1-3).

State layout used by the whole ``flight`` package (all in the robot base frame, SI units)::

    zeta = [p (3), q (4), p_dot (3), q_dot (4)]      (B, 14)   q = (w, x, y, z)
    xi_ddot = [p_ddot (3), q_ddot (4)]               (B, 7)

Anything with ``model(zeta) -> xi_ddot`` and ``model.jacobian(zeta) -> (B, 7, 14)`` is an
*acceleration model* (:class:`AccelerationModel`); forecasting and the EKF accept any of them:
:class:`ObjectDynamics` (learned), and the baselines in :mod:`torchcatch.flight.baselines`.

What the regressors see (``ObjectDynamics.inputs``):

* ``"state"``: the paper's eq. (1)-(3) as printed, D = 7 regressors of the 14-D state.
* ``"body"``: the same function f(xi, xi_dot) written in the object's own frame, D = 6 regressors of
  9 body-frame features (:func:`body_features`: angular velocity, the up direction and the
  measurement-frame velocity, all in object axes) giving the object-frame acceleration of the
  measurement-frame origin minus gravity and the angular acceleration (:func:`body_targets`), turned
  back into xi_ddot by :func:`body_acceleration`. A flight's physics does not depend on where it
  happens or which way it heads, so these features drop five input dimensions the regressors would
  otherwise have to learn to ignore from 20 throws (position, heading) and keep the ones the physics
  depends on (spin, attitude to gravity for the water, airspeed for the drag).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import torch
from torch import Tensor, nn

from torchcatch.exceptions import ConfigError, DataError, ModelFileError, ShapeError, TorchcatchError
from torchcatch.io import load_model, save_model

__all__ = [
    "STATE_DIM",
    "ACC_DIM",
    "INPUTS",
    "GRAVITY",
    "body_features",
    "body_targets",
    "body_acceleration",
    "regression_data",
    "quadratic_prior",
    "scaling",
    "AccelerationModel",
    "Regressor",
    "FunctionModel",
    "ObjectDynamics",
    "register_regressor",
    "check_state",
    "autograd_jacobian",
    "central_difference_jacobian",
]

STATE_DIM = 14
ACC_DIM = 7
KIND = "object_dynamics"
INPUTS = ("state", "body")
GRAVITY = -9.81  # m/s^2 along the base frame's z (the simulator's gravity)
# Regressor input and output sizes per input mode.
_DIMS = {"state": (STATE_DIM, ACC_DIM), "body": (9, 6)}


def _rotate(w: Tensor, u: Tensor, x: Tensor) -> Tensor:
    """``R(q) x`` for unit quaternions ``q = (w, u)``: ``x + w t + u x t`` with ``t = 2 u x x``."""
    t = 2.0 * torch.linalg.cross(u, x)
    return x + w * t + torch.linalg.cross(u, t)


def _qmul_pure(w: Tensor, u: Tensor, x: Tensor) -> Tensor:
    """``(w, u) (x) (0, x)``, quaternion product with a pure quaternion, ``(B, 4)``."""
    return torch.cat([-(u * x).sum(1, keepdim=True), w * x + torch.linalg.cross(u, x)], 1)


def _unit_parts(zeta: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor]:
    """``q, q_dot, |q|``, the unit quaternion's ``w (B, 1)`` and ``u (B, 3)``, and ``omega_b (B, 3)``.

    ``omega_b = 2 vec(conj(q) (x) q_dot) / |q|^2``, the body angular velocity.
    """
    q, qd = zeta[:, 3:7], zeta[:, 10:14]
    n = (q * q).sum(1, keepdim=True).sqrt()
    w, u = q[:, :1] / n, q[:, 1:] / n
    a, b = qd[:, :1] / n, qd[:, 1:] / n
    return q, qd, n, w, u, 2.0 * (w * b - a * u - torch.linalg.cross(u, b))


@torch.jit.script
def body_features(zeta: Tensor) -> Tensor:
    """``(B, 14)`` states -> ``(B, 9)`` features ``[omega_b, up_b, v_b]`` in the object's axes.

    ``omega_b = 2 vec(conj(q) (x) q_dot) / |q|^2`` (body angular velocity, rad/s), ``up_b = R^T e_z``,
    ``v_b = R^T p_dot`` (m/s), with ``R = R(q / |q|)``.
    """
    q, qd, n, w, u, omega = _unit_parts(zeta)
    up = torch.zeros_like(u)
    up[:, 2] = 1.0
    return torch.cat([omega, _rotate(w, -u, up), _rotate(w, -u, zeta[:, 7:10])], 1)


@torch.jit.script
def body_acceleration(zeta: Tensor, y: Tensor) -> Tensor:
    """``xi_ddot (B, 7)`` from states ``(B, 14)`` and body outputs ``y = [a_b, alpha_b] (B, 6)``.

    ``p_ddot = g + R a_b``; ``q_ddot = (q_dot (x) (0, omega_b) + q (x) (0, alpha_b)) / 2``, the derivative
    of ``q_dot = q (x) (0, omega_b) / 2``.
    """
    q, qd, n, w, u, omega = _unit_parts(zeta)
    p_ddot = _rotate(w, u, y[:, :3])
    p_ddot[:, 2] += -9.81  # GRAVITY (TorchScript cannot read module floats)
    q_ddot = 0.5 * (_qmul_pure(qd[:, :1], qd[:, 1:], omega) + _qmul_pure(q[:, :1], q[:, 1:], y[:, 3:6]))
    return torch.cat([p_ddot, q_ddot], 1)


def body_targets(zeta: Tensor, xi_ddot: Tensor) -> Tensor:
    """The inverse of :func:`body_acceleration`: ``(B, 6)`` body outputs ``[a_b, alpha_b]``.

    ``a_b = R^T (p_ddot - g)``; ``alpha_b = vec(2 conj(q) (x) (q_ddot - q_dot (x) (0, omega_b) / 2)) / |q|^2``.
    """
    q, qd, n, w, u, omega = _unit_parts(zeta)
    specific = xi_ddot[:, :3].clone()
    specific[:, 2] -= GRAVITY
    r = (xi_ddot[:, 3:7] - 0.5 * _qmul_pure(qd[:, :1], qd[:, 1:], omega)) / n
    alpha = 2.0 * (w * r[:, 1:] - r[:, :1] * u - torch.linalg.cross(u, r[:, 1:]))
    return torch.cat([_rotate(w, -u, specific), alpha], 1)


def _check_prior(prior: Any, inputs: str, where: str) -> Tensor | None:
    """``prior`` as a float64 ``(6, 9)`` tensor (or None), else an error naming what is wrong."""
    if prior is None:
        return None
    if inputs != "body":
        raise ConfigError(f"{where}: a prior needs inputs='body' (it is a form in omega_b), got {inputs!r}")
    prior = torch.as_tensor(prior, dtype=torch.float64)
    if prior.shape != (6, 9):
        raise ShapeError(f"{where}: prior must have shape (6, 9), got {tuple(prior.shape)}")
    if not bool(torch.isfinite(prior).all()):
        raise DataError(f"{where}: prior contains NaN or infinite values")
    return prior


def quadratic_prior(prior: Tensor, omega: Tensor) -> Tensor:
    """``(B, 6)`` body outputs of a quadratic prior: ``y_j = sum_ab prior[j, 3a + b] omega_a omega_b``.

    Args:
        prior: ``(6, 9)`` quadratic form (e.g. :meth:`~torchcatch.flight.RigidBodyModel.body_prior`).
        omega: ``(B, 3)`` body angular velocities (the first three :func:`body_features`).
    """
    return (omega[:, :, None] * omega[:, None, :]).flatten(1) @ prior.to(omega.dtype).T


@runtime_checkable
class AccelerationModel(Protocol):
    """What forecasting and the EKF need from a dynamics model."""

    def __call__(self, zeta: Tensor) -> Tensor:
        """``zeta: (B, 14) -> xi_ddot: (B, 7)``."""
        ...

    def jacobian(self, zeta: Tensor) -> Tensor:
        """``zeta: (B, 14) -> d xi_ddot / d zeta: (B, 7, 14)``."""
        ...


@runtime_checkable
class Regressor(Protocol):
    """A multi-output regressor as :class:`ObjectDynamics` uses it (``KernelSVR`` is one).

    ``fit(X, Y)`` is only needed by :meth:`ObjectDynamics.fit`; ``jacobian`` is optional (autograd
    through ``predict`` is the fallback).
    """

    def predict(self, X: Tensor) -> Tensor:
        """``X: (M, d) -> (M, D)``."""
        ...


def scaling(x: Tensor) -> tuple[Tensor, Tensor]:
    """Column mean and std for standardizing regressor inputs or outputs.

    A coordinate that never varies (e.g. a quaternion component of a non-spinning object) keeps unit
    scale instead of blowing rounding noise up to order one.
    """
    mean, std = x.mean(0), x.std(0)
    return mean, torch.where(std > 1e-9 * (1.0 + mean.abs()), std, torch.ones_like(std))


def regression_data(
    zeta: Tensor, xi_ddot: Tensor, inputs: str = "state", prior: Tensor | None = None
) -> tuple[Tensor, Tensor]:
    """The regressors' inputs and targets for states ``(N, 14)`` and accelerations ``(N, 7)``.

    ``"state"``: ``(zeta, xi_ddot)`` unchanged; ``"body"``: ``(body_features(zeta), body_targets(zeta, xi_ddot))``,
    minus the ``(6, 9)`` ``prior``'s outputs (:func:`quadratic_prior`) if one is given: the residual the
    regressors of a model with that prior fit.
    """
    if inputs not in INPUTS:
        raise ConfigError(f"inputs must be one of {INPUTS}, got {inputs!r}")
    if inputs == "state":
        if prior is not None:
            raise ConfigError(f"a prior needs inputs='body' (it is a form in omega_b), got {inputs!r}")
        return zeta, xi_ddot
    X, Y = body_features(zeta), body_targets(zeta, xi_ddot)
    return X, Y if prior is None else Y - quadratic_prior(prior, X[:, :3])


def check_state(zeta: Any, name: str = "zeta", allow_single: bool = True) -> Tensor:
    """Check a state batch: a tensor of shape ``(B, 14)`` (or ``(14,)`` if ``allow_single``), finite.

    Returns:
        ``(B, 14)`` tensor (a single state gets a batch dimension; floating dtype kept, else float64).

    Raises:
        ShapeError: wrong shape.  DataError: NaN or infinite values, or a zero quaternion.
    """
    zeta = torch.as_tensor(zeta)
    if not zeta.is_floating_point():
        zeta = zeta.to(torch.float64)
    if allow_single and zeta.ndim == 1:
        zeta = zeta.unsqueeze(0)
    if zeta.ndim != 2 or zeta.shape[1] != STATE_DIM:
        allowed = "(B, 14) or (14,)" if allow_single else "(B, 14)"
        raise ShapeError(f"{name}: expected shape {allowed}, got {tuple(zeta.shape)}")
    if not bool(torch.isfinite(zeta).all()):
        raise DataError(f"{name}: contains NaN or infinite values")
    if bool((zeta[:, 3:7].norm(dim=1) < 1e-12).any()):
        raise DataError(f"{name}: quaternion zeta[:, 3:7] has zero norm")
    return zeta


def central_difference_jacobian(fn: Callable[[Tensor], Tensor], x: Tensor, rel_step: float = 1e-6) -> Tensor:
    """Jacobian of a row-wise function by central differences, all ``2 d`` probes in one batched call.

    Args:
        fn: ``(B, d) -> (B, D)``, rows independent.
        x: ``(B, d)``, float64 for an accurate result.
        rel_step: probe ``h_i = rel_step (1 + |x_i|)``.

    Returns:
        ``(B, D, d)``.
    """
    B, d = x.shape
    h = rel_step * (1.0 + x.detach().abs())  # (B, d)
    probes = torch.diag_embed(h)  # (B, d, d)
    X = torch.cat([x[:, None, :] + probes, x[:, None, :] - probes], 1).reshape(B * 2 * d, d)
    with torch.no_grad():
        Y = fn(X).reshape(B, 2, d, -1)
    return ((Y[:, 0] - Y[:, 1]) / (2.0 * h[:, :, None])).transpose(1, 2)


def autograd_jacobian(fn: Callable[[Tensor], Tensor], x: Tensor) -> Tensor:
    """Jacobian of a row-wise function by autograd, one backward pass per output.

    ``fn`` must treat rows independently (row i of the output depends on row i of the input only),
    which holds for every acceleration model; then the gradient of the column sum is the per-row Jacobian.

    Args:
        fn: ``(B, d) -> (B, D)``.
        x: ``(B, d)``.

    Returns:
        ``(B, D, d)``.
    """
    with torch.enable_grad():
        xg = x.detach().requires_grad_(True)
        y = fn(xg)
        rows = [
            torch.autograd.grad(y[:, i].sum(), xg, retain_graph=i + 1 < y.shape[1], allow_unused=True)[0]
            for i in range(y.shape[1])
        ]
    rows = [torch.zeros_like(x) if r is None else r for r in rows]
    return torch.stack(rows, dim=1).detach()


class FunctionModel(nn.Module):
    """Adapter: a torch callable ``fn(X: (M, d)) -> (M, D)`` as a :class:`Regressor`.

    Used for known dynamics in tests and for quick experiments. ``jacobian`` is the given closed form,
    or autograd through ``fn``. It wraps Python code, so it cannot be saved to a model file.

    Args:
        fn: row-wise differentiable function.
        jacobian: optional closed form ``(M, d) -> (M, D, d)``.
    """

    def __init__(self, fn: Callable[[Tensor], Tensor], jacobian: Callable[[Tensor], Tensor] | None = None):
        super().__init__()
        if not callable(fn):
            raise ConfigError(f"FunctionModel: fn must be callable, got {type(fn).__name__}")
        self.fn = fn
        self._jacobian = jacobian

    def predict(self, X: Tensor) -> Tensor:
        return self.fn(X)

    def forward(self, X: Tensor) -> Tensor:
        return self.fn(X)

    def jacobian(self, X: Tensor) -> Tensor:
        if self._jacobian is not None:
            return self._jacobian(X)
        return autograd_jacobian(self.fn, X)


_REGRESSORS: dict[str, type] = {}


def register_regressor(cls: type, name: str | None = None) -> type:
    """Make a regressor class loadable from model files (``KernelSVR`` is known without registering).

    The class must be an ``nn.Module`` built by ``cls(**hparams)`` whose fitted state is its
    ``state_dict``. Usable as a decorator.
    """
    _REGRESSORS[name or cls.__name__] = cls
    return cls


def _regressor_class(name: str) -> type:
    if name == "KernelSVR" and name not in _REGRESSORS:
        from torchcatch.kernels import KernelSVR  # late: kernels is optional for baselines-only use

        register_regressor(KernelSVR)
    if name not in _REGRESSORS:
        raise ModelFileError(f"model file needs regressor {name!r}; known: {', '.join(sorted(_REGRESSORS))}")
    return _REGRESSORS[name]


def _load_into(module: nn.Module, state: Mapping[str, Tensor]) -> None:
    """``load_state_dict`` that first gives buffers the saved shapes (support-vector counts vary)."""
    try:
        module.load_state_dict(state, strict=True)
        return
    except RuntimeError:
        pass
    for key, value in state.items():
        owner_path, _, leaf = key.rpartition(".")
        owner = module.get_submodule(owner_path) if owner_path else module
        current = getattr(owner, leaf, None)
        if isinstance(current, nn.Parameter):
            setattr(owner, leaf, nn.Parameter(torch.empty_like(value), requires_grad=current.requires_grad))
        elif current is None or isinstance(current, Tensor):
            if leaf in owner._buffers or current is None:
                owner.register_buffer(leaf, torch.empty_like(value))
    module.load_state_dict(state, strict=True)


class ObjectDynamics(nn.Module):
    r"""Learned flight dynamics of one object, paper eq. (1)-(3).

    .. math::
        \ddot\xi = f(\zeta), \quad \zeta = [\xi; \dot\xi] \in \mathbb{R}^{14}, \quad
        f(\zeta) = \mu_a + \sigma_a \odot g\big((\zeta - \mu_\zeta) / \sigma_\zeta\big)

    where ``g`` holds the D = 7 regressors (eq. 2; with ``KernelSVR`` each output is
    :math:`\sum_m \alpha_m K(\zeta, \zeta_m) + b`, eq. 3) fitted on standardized inputs and outputs.
    Standardization makes one RBF width ``gamma`` sensible for positions (m), quaternions (unitless)
    and their rates, and makes ``epsilon`` a fraction of each output's standard deviation.

    With ``inputs="body"`` the regressors see :func:`body_features` instead of ``zeta`` and give the 6
    body outputs of :func:`body_targets`, which :func:`body_acceleration` turns into ``xi_ddot``
    (same formula, ``zeta`` replaced by the 9 features and the 7 outputs by 6).

    Args:
        regressor: fitted regressor, ``predict(X: (M, n_in)) -> (M, n_out)``, optionally ``jacobian``.
        zeta_mean, zeta_std: ``(n_in,)`` input scaling (default 0 and 1); n_in = 14 or 9.
        acc_mean, acc_std: ``(n_out,)`` output scaling (default 0 and 1); n_out = 7 or 6.
        hparams: what ``type(regressor)(**hparams)`` needs to rebuild it when loading a file.
        dtype: dtype of the scaling buffers; inputs are cast to it and outputs cast back.
        object_name: the object the model is for (set by :meth:`load`).
        inputs: ``"state"`` (the paper's 14-D state) or ``"body"`` (body-frame features).
        prior: ``(6, 9)`` quadratic form of a physics prior in the body angular velocity, added to the
            body outputs (:func:`quadratic_prior`; :meth:`~torchcatch.flight.RigidBodyModel.body_prior`
            gives the torque-free rigid body's), so that the regressors model only the residual; body
            inputs only. None (default): the regressors are the whole model, as in the paper.
    """

    def __init__(
        self,
        regressor: Regressor,
        zeta_mean: Tensor | None = None,
        zeta_std: Tensor | None = None,
        acc_mean: Tensor | None = None,
        acc_std: Tensor | None = None,
        hparams: Mapping[str, Any] | None = None,
        dtype: torch.dtype = torch.float64,
        object_name: str | None = None,
        inputs: str = "state",
        prior: Tensor | None = None,
    ):
        super().__init__()
        if inputs not in INPUTS:
            raise ConfigError(f"ObjectDynamics: inputs must be one of {INPUTS}, got {inputs!r}")
        prior = _check_prior(prior, inputs, "ObjectDynamics")
        self.inputs = inputs
        n_in, n_out = _DIMS[inputs]
        if not callable(getattr(regressor, "predict", None)):
            raise ConfigError(
                f"ObjectDynamics: regressor must have predict(X), got {type(regressor).__name__}"
            )
        self.regressor = regressor
        self.hparams = dict(hparams or {})
        self.object_name = object_name

        def vec(value: Tensor | None, n: int, fill: float, name: str) -> Tensor:
            out = (
                torch.full((n,), fill, dtype=dtype) if value is None else torch.as_tensor(value, dtype=dtype)
            )
            if out.shape != (n,):
                raise ShapeError(f"ObjectDynamics: {name} must have shape ({n},), got {tuple(out.shape)}")
            if not bool(torch.isfinite(out).all()):
                raise DataError(f"ObjectDynamics: {name} contains NaN or infinite values")
            if name.endswith("std") and not bool((out > 0).all()):
                raise DataError(f"ObjectDynamics: {name} must be positive, got {out.tolist()}")
            return out.clone()

        self.register_buffer("zeta_mean", vec(zeta_mean, n_in, 0.0, "zeta_mean"))
        self.register_buffer("zeta_std", vec(zeta_std, n_in, 1.0, "zeta_std"))
        self.register_buffer("acc_mean", vec(acc_mean, n_out, 0.0, "acc_mean"))
        self.register_buffer("acc_std", vec(acc_std, n_out, 1.0, "acc_std"))
        self.register_buffer("prior", None if prior is None else prior.to(dtype).clone())
        # Derived once so that the hot path (4 calls per RK4 step) is two fused multiply-adds.
        self.register_buffer("_in_scale", 1.0 / self.zeta_std, persistent=False)
        self.register_buffer("_in_shift", -self.zeta_mean / self.zeta_std, persistent=False)
        self.register_load_state_dict_post_hook(lambda module, keys: module._refresh())

    def _refresh(self) -> None:
        self._in_scale = 1.0 / self.zeta_std
        self._in_shift = -self.zeta_mean / self.zeta_std

    def features(self, zeta: Tensor) -> Tensor:
        """What the regressors are a function of: ``zeta`` itself or :func:`body_features` ``(B, 9)``."""
        return body_features(zeta) if self.inputs == "body" else zeta

    def standardize(self, zeta: Tensor) -> Tensor:
        """``zeta: (B, 14)`` -> the regressor's input ``(B, n_in)`` (features, standardized)."""
        return self._scale(self.features(zeta.to(self._in_scale.dtype)))

    def _scale(self, feat: Tensor) -> Tensor:
        """Features ``(B, n_in)`` -> the regressor's (standardized) input."""
        return torch.addcmul(self._in_shift, feat, self._in_scale)

    def forward(self, zeta: Tensor) -> Tensor:
        """Acceleration ``xi_ddot: (B, 7)`` at states ``zeta: (B, 14)``."""
        if zeta.ndim != 2 or zeta.shape[-1] != STATE_DIM:
            raise ShapeError(f"ObjectDynamics: zeta must have shape (B, 14), got {tuple(zeta.shape)}")
        feat = self.features(zeta.to(self._in_scale.dtype))  # the prior reads omega_b from them too
        y = torch.addcmul(self.acc_mean, self.regressor.predict(self._scale(feat)), self.acc_std)
        if self.prior is not None:
            y = y + quadratic_prior(self.prior, feat[:, :3])
        if self.inputs == "body":
            y = body_acceleration(zeta.to(y.dtype), y)
        return y.to(zeta.dtype)

    def jacobian(self, zeta: Tensor) -> Tensor:
        """``d xi_ddot / d zeta: (B, 7, 14)`` at ``zeta: (B, 14)``.

        Closed form through the regressor's own ``jacobian`` and the scaling (chain rule:
        ``J = diag(sigma_a) J_g diag(1 / sigma_zeta)``); autograd through ``forward`` if it has none. A
        body-input model uses central differences in one batched forward pass (:func:`central_difference_jacobian`,
        ~0.6 ms against ~10 ms for seven backward passes through the body maps; agrees with autograd to ~1e-8
        relative, plenty for an EKF).
        """
        if zeta.ndim != 2 or zeta.shape[-1] != STATE_DIM:
            raise ShapeError(f"ObjectDynamics: zeta must have shape (B, 14), got {tuple(zeta.shape)}")
        if self.inputs == "body":
            return central_difference_jacobian(self.forward, zeta)
        reg_jac = getattr(self.regressor, "jacobian", None)
        if reg_jac is None:
            return autograd_jacobian(self.forward, zeta)
        jac = reg_jac(self.standardize(zeta))
        if jac.shape != (zeta.shape[0], ACC_DIM, STATE_DIM):
            raise ShapeError(
                f"ObjectDynamics: regressor jacobian must have shape (B, 7, 14), got {tuple(jac.shape)}"
            )
        return (jac * (self.acc_std[:, None] * self._in_scale[None, :])).to(zeta.dtype)

    @classmethod
    def fit(
        cls,
        zeta: Tensor,
        xi_ddot: Tensor,
        C: float,
        gamma: float,
        epsilon: float,
        regressor_factory: Callable[..., Any] | None = None,
        inputs: str = "state",
        prior: Tensor | None = None,
    ) -> ObjectDynamics:
        """Standardize the data, then fit one regressor per output (``KernelSVR`` by default).

        Args:
            zeta: ``(N, 14)`` states from all training throws.
            xi_ddot: ``(N, 7)`` accelerations at those states.
            C: SVR box constraint (> 0), for standardized outputs.
            gamma: RBF width (> 0) on standardized inputs.
            epsilon: tube half-width (>= 0) in units of each output's standard deviation.
            regressor_factory: ``factory(C=, gamma=, epsilon=)`` returning an unfitted regressor with
                ``fit(X, Y)``; default ``torchcatch.kernels.KernelSVR``.
            inputs: ``"state"`` or ``"body"`` (see the class).
            prior: ``(6, 9)`` physics prior (see the class): the regressors are fitted to the targets
                minus the prior.

        Returns:
            A fitted model (float64 scaling).

        Raises:
            ShapeError, DataError, ConfigError: bad shapes, non-finite data, bad hyperparameters.
        """
        zeta = torch.as_tensor(zeta, dtype=torch.float64)
        xi_ddot = torch.as_tensor(xi_ddot, dtype=torch.float64)
        if zeta.ndim != 2 or zeta.shape[1] != STATE_DIM:
            raise ShapeError(f"ObjectDynamics.fit: zeta must have shape (N, 14), got {tuple(zeta.shape)}")
        if xi_ddot.ndim != 2 or xi_ddot.shape[1] != ACC_DIM:
            raise ShapeError(
                f"ObjectDynamics.fit: xi_ddot must have shape (N, 7), got {tuple(xi_ddot.shape)}"
            )
        if zeta.shape[0] != xi_ddot.shape[0]:
            raise ShapeError(
                f"ObjectDynamics.fit: zeta has {zeta.shape[0]} rows but xi_ddot has {xi_ddot.shape[0]}"
            )
        if zeta.shape[0] < 2:
            raise DataError(f"ObjectDynamics.fit: need at least 2 samples, got {zeta.shape[0]}")
        for name, value in (("zeta", zeta), ("xi_ddot", xi_ddot)):
            if not bool(torch.isfinite(value).all()):
                raise DataError(f"ObjectDynamics.fit: {name} contains NaN or infinite values")
        for name, value, low in (("C", C, 0.0), ("gamma", gamma, 0.0)):
            if not value > low:
                raise ConfigError(f"ObjectDynamics.fit: {name} must be positive, got {value!r}")
        if not epsilon >= 0:
            raise ConfigError(f"ObjectDynamics.fit: epsilon must be >= 0, got {epsilon!r}")

        if inputs not in INPUTS:
            raise ConfigError(f"ObjectDynamics.fit: inputs must be one of {INPUTS}, got {inputs!r}")
        prior = _check_prior(prior, inputs, "ObjectDynamics.fit")
        X, Y = regression_data(zeta, xi_ddot, inputs, prior)
        z_mean, z_std = scaling(X)
        a_mean, a_std = scaling(Y)
        if regressor_factory is None:
            from torchcatch.kernels import KernelSVR  # late: baselines must work without kernels

            regressor_factory = KernelSVR
        hparams = {"C": float(C), "gamma": float(gamma), "epsilon": float(epsilon)}
        regressor = regressor_factory(**hparams)
        regressor.fit((X - z_mean) / z_std, (Y - a_mean) / a_std)
        return cls(regressor, z_mean, z_std, a_mean, a_std, hparams=hparams, inputs=inputs, prior=prior)

    def save(self, path: str | Path, object_name: str, config: Mapping[str, Any] | None = None) -> Path:
        """Write the model (scaling and regressor state) as a safetensors model file.

        Args:
            path: destination ``.safetensors`` file (written atomically).
            object_name: the object the model was learned for; checked by :meth:`load`.
            config: the config that produced the model, stored in the file.

        Raises:
            ModelFileError: the regressor is not an ``nn.Module`` of a loadable class.
        """
        if not isinstance(object_name, str) or not object_name:
            raise ConfigError(
                f"ObjectDynamics.save: object_name must be a non-empty str, got {object_name!r}"
            )
        reg = self.regressor
        if isinstance(reg, FunctionModel) or not isinstance(reg, nn.Module):
            raise ModelFileError(
                f"cannot save a model whose regressor is a {type(reg).__name__}: only nn.Module regressors "
                "built from hyperparameters (e.g. KernelSVR) can be written to a file"
            )
        tensors = {name: getattr(self, name) for name in ("zeta_mean", "zeta_std", "acc_mean", "acc_std")}
        if self.prior is not None:
            tensors["prior"] = self.prior
        tensors.update({f"regressor.{k}": v for k, v in reg.state_dict().items()})
        meta = {"object": object_name, "regressor": type(reg).__name__, "hparams": self.hparams,
                "inputs": self.inputs}  # fmt: skip
        return save_model(path, tensors, KIND, config=config, meta=meta)

    @classmethod
    def load(cls, path: str | Path, object_name: str | None = None) -> ObjectDynamics:
        """Read a model written by :meth:`save`.

        Args:
            path: the model file.
            object_name: if given, the file must be for this object; ``model.object_name`` tells which it is.

        Raises:
            ModelFileError: missing file, another kind or format version, another object, or a
                regressor state that does not load.
        """
        tensors, header = load_model(
            path, KIND, expect=None if object_name is None else {"object": object_name}
        )
        meta = header["meta"]
        reg_cls = _regressor_class(meta.get("regressor", ""))
        try:
            regressor = reg_cls(**meta.get("hparams", {}))
            state = {k[len("regressor.") :]: v for k, v in tensors.items() if k.startswith("regressor.")}
            _load_into(regressor, state)
            model = cls(
                regressor,
                tensors["zeta_mean"],
                tensors["zeta_std"],
                tensors["acc_mean"],
                tensors["acc_std"],
                hparams=meta.get("hparams"),
                dtype=tensors["zeta_mean"].dtype,
                object_name=meta["object"],
                inputs=meta.get("inputs", "state"),  # files written before body features were state models
                prior=tensors.get("prior"),  # files without one have none
            )
        except (KeyError, RuntimeError, TypeError, TorchcatchError) as err:
            raise ModelFileError(
                f"{path}: could not rebuild the {meta.get('regressor')} model: {err}"
            ) from err
        return model
