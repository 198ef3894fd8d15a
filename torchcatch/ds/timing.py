"""The timing controller: a boost factor that makes a DS arrive at its target at a desired time.

Kim, Gribovskaya and Billard (2010) scale the master DS by a scalar ``nu``,
``x_dot = nu f(x - x_target)``, which leaves its streamlines unchanged and only changes how fast it
travels along them. At every tick the reaching time of the current boosted DS is predicted by
forward integration, and the boost is changed in proportion to the difference between that
prediction and the time left until the desired catch time t* (paper section II-C-2).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import torch

from torchcatch.exceptions import DataError, ShapeError

__all__ = ["TimingController", "TimingStep"]


@dataclasses.dataclass
class TimingStep:
    """What one tick of the timing controller returns.

    Attributes:
        x_dot: (d,) the boosted velocity command.
        boost: the boost factor nu used for it.
        predicted_time: the reaching time predicted with the previous boost, s (inf when not reached
            within the prediction horizon, nan when not predicted because the time is up or the hand
            has arrived).
        time_left: the time left until t*, s.
        arrived: the hand is within ``reach_radius`` of the target.
    """

    x_dot: torch.Tensor
    boost: float
    predicted_time: float
    time_left: float
    arrived: bool


class TimingController:
    """Boosted master DS ``x_dot = nu f(x - x_target)`` with nu adapted to arrive at t*.

    The boost update of Kim et al. (2010) is proportional to the timing error,
    ``nu <- nu + gain (nu / T_left) (T_pred(nu) - T_left)``, where ``T_pred`` is the time the boosted
    DS takes from the current state to within ``reach_radius`` of the target (found by integrating it
    forward) and ``T_left = t* - t``. A target that moves adds its velocity as a feed-forward; one whose
    prediction jumps is simply tracked, the next tick re-predicting from the new target.
    Scaling the proportional gain by ``nu / T_left`` makes it dimensionless: since a constant boost
    divides the reaching time, ``gain = 1`` is the Newton step for a static target.

    Args:
        ds: the master DS in the target frame, ``f: (..., d) -> (..., d)`` with its attractor at 0. A DS
            with a method ``reach_time(e (d,) ndarray, boost, h, t_end, radius) -> float`` (the online
            loop's compiled :class:`~torchcatch.catching.online.FrozenGMR`) does the forward integration
            of :meth:`predict_reach_time` itself, with the same steps.
        dt: control period, s.
        reach_radius: the hand has arrived when closer than this to the target, m.
        gain: proportional gain of the boost update (dimensionless, see above).
        boost_init: boost before the first update.
        boost_min: lower bound of the boost.
        boost_max: upper bound of the boost.
        prediction_steps: the forward integration uses about this many midpoint steps over the time
            left (never steps shorter than ``dt`` nor longer than ``max_prediction_dt``).
        max_prediction_dt: longest prediction step, s.
        horizon: the prediction gives up (``T_pred = inf``) after this many times the time left.
    """

    def __init__(
        self,
        ds: Callable[[torch.Tensor], torch.Tensor],
        dt: float = 0.002,
        reach_radius: float = 0.005,
        gain: float = 1.0,
        boost_init: float = 1.0,
        boost_min: float = 0.05,
        boost_max: float = 50.0,
        prediction_steps: int = 25,
        max_prediction_dt: float = 0.02,
        horizon: float = 4.0,
    ) -> None:
        checks = {"dt": dt, "reach_radius": reach_radius, "gain": gain, "boost_init": boost_init,
                  "boost_min": boost_min, "max_prediction_dt": max_prediction_dt, "horizon": horizon}  # fmt: skip
        for name, value in checks.items():
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        if not boost_min <= boost_init <= boost_max:
            raise ValueError(
                f"need boost_min <= boost_init <= boost_max, got {boost_min}, {boost_init}, {boost_max}"
            )
        if prediction_steps < 2:
            raise ValueError(f"prediction_steps must be >= 2, got {prediction_steps}")
        self.ds, self.dt, self.reach_radius, self.gain = ds, float(dt), float(reach_radius), float(gain)
        self.boost_init, self.boost_min, self.boost_max = (
            float(boost_init),
            float(boost_min),
            float(boost_max),
        )
        self.prediction_steps, self.max_prediction_dt = int(prediction_steps), float(max_prediction_dt)
        self.horizon = float(horizon)
        self.boost = self.boost_init

    def reset(self, boost: float | None = None) -> None:
        """Start a new reach (boost back to ``boost_init`` unless given)."""
        self.boost = self.boost_init if boost is None else float(boost)

    @staticmethod
    def _vector(value: torch.Tensor, name: str, dim: int | None = None) -> torch.Tensor:
        t = torch.as_tensor(value, dtype=torch.float64)
        if t.ndim != 1 or (dim is not None and t.shape[0] != dim):
            want = f"({dim},)" if dim is not None else "(d,)"
            raise ShapeError(f"{name}: expected shape {want}, got {tuple(t.shape)}")
        if not torch.isfinite(t).all():
            raise DataError(f"{name} must be finite; found NaN or inf")
        return t

    @torch.no_grad()
    def predict_reach_time(
        self,
        x: torch.Tensor,
        target: torch.Tensor,
        boost: float,
        time_left: float,
    ) -> float:
        """Time for ``x_dot = boost f(x - target)`` to come within ``reach_radius`` of the target.

        Integrates the relative state ``e = x - target``, ``e_dot = boost f(e)``, with the midpoint
        rule and interpolates the crossing of the radius inside the last step. (A moving target adds
        its velocity to the command as a feed-forward, see :meth:`step`, so the relative dynamics are
        the same.)

        Args:
            x: (d,) hand position.
            target: (d,) target position.
            boost: the boost factor.
            time_left: sets the step length (about ``time_left / prediction_steps``) and the horizon.

        Returns:
            The predicted reaching time in s; 0 if already within the radius; inf if not reached
            within ``horizon * time_left``.
        """
        e = (x - target).to(torch.float64)
        dist = math.sqrt(float(e.dot(e)))
        if dist < self.reach_radius:
            return 0.0
        h = min(max(time_left / self.prediction_steps, self.dt), self.max_prediction_dt)
        t, t_end = 0.0, self.horizon * max(time_left, self.dt)
        compiled = getattr(self.ds, "reach_time", None)
        if compiled is not None:  # the same integration in one compiled call (a FrozenGMR of the online loop)
            return float(compiled(e.numpy(), float(boost), h, t_end, self.reach_radius))
        while t < t_end:
            mid = e + 0.5 * h * boost * self.ds(e)
            e_next = e + h * boost * self.ds(mid)
            d_next = math.sqrt(float(e_next.dot(e_next)))
            if d_next < self.reach_radius:
                return t + h * (dist - self.reach_radius) / max(dist - d_next, 1e-12)
            e, dist, t = e_next, d_next, t + h
        return math.inf

    @torch.no_grad()
    def step(
        self,
        x: torch.Tensor,
        target: torch.Tensor,
        time_left: float,
        target_velocity: torch.Tensor | None = None,
    ) -> TimingStep:
        """One control tick: adapt the boost, then return the boosted velocity.

        Args:
            x: (d,) current hand position.
            target: (d,) current (predicted) target position; it may jump between ticks.
            time_left: ``t* - t`` in s.
            target_velocity: (d,) target velocity, added to the command as a feed-forward (the DS
                lives in the target's frame), or None for a static target.

        Returns:
            :class:`TimingStep` with ``x_dot = boost * f(x - target) (+ target_velocity)``.
        """
        x = self._vector(x, "x")
        target = self._vector(target, "target", x.shape[0])
        if target_velocity is not None:
            target_velocity = self._vector(target_velocity, "target_velocity", x.shape[0])
        if not math.isfinite(time_left):
            raise DataError(f"time_left must be finite, got {time_left!r}")
        e = x - target
        arrived = float(e.norm()) < self.reach_radius
        predicted = math.nan
        if not arrived and time_left > self.dt:
            predicted = self.predict_reach_time(x, target, self.boost, time_left)
            if math.isinf(predicted):  # too slow to arrive at all within the horizon: boost hard
                self.boost *= 1 + self.gain
            else:
                self.boost += self.gain * (self.boost / time_left) * (predicted - time_left)
            self.boost = min(max(self.boost, self.boost_min), self.boost_max)
        x_dot = self.boost * self.ds(e)
        if target_velocity is not None:
            x_dot = x_dot + target_velocity
        return TimingStep(x_dot, self.boost, predicted, float(time_left), arrived)
