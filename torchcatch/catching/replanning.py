"""When to replan in the online loop (paper, section II-B3: a new plan at every new measurement).

Close to contact a new plan cannot be executed any more (the arm needs the remaining time to get
there) and a late change of target only disturbs the motion, so replanning stops once the
predicted time to contact falls under ``stop_before_contact`` (0.09 s by default) and the last
plan is kept until the catch is over.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from torchcatch.catching.planner import CatchPlanner, PlanResult
from torchcatch.exceptions import ConfigError, DataError

__all__ = ["ReplanConfig", "should_replan", "ReplanningPolicy"]


@dataclass
class ReplanConfig:
    """Options of the replanning policy."""

    stop_before_contact: float = 0.09  # s; no new plan once the predicted time to contact is below this

    def __post_init__(self) -> None:
        if isinstance(self.stop_before_contact, bool) or not 0.0 <= self.stop_before_contact < math.inf:
            raise ConfigError(
                f"key 'stop_before_contact': expected a finite time >= 0 (s), got {self.stop_before_contact!r}"
            )


def should_replan(predicted_time_to_contact: float, cfg: ReplanConfig | None = None) -> bool:
    """Whether a new measurement should trigger a new plan.

    Args:
        predicted_time_to_contact: time left until the planned catch (s); may be negative once it passed.
        cfg: options (default ``ReplanConfig()``).

    Returns:
        True while the time to contact is at least ``cfg.stop_before_contact``.

    Raises:
        DataError: the time is NaN.
    """
    cfg = cfg or ReplanConfig()
    ttc = float(predicted_time_to_contact)
    if math.isnan(ttc):
        raise DataError("predicted_time_to_contact is NaN")
    return ttc >= cfg.stop_before_contact


class ReplanningPolicy:
    """Plans at every measurement until contact is near, then keeps the last plan (frozen).

    Once frozen the policy stays frozen until :meth:`reset` (a new throw), so a forecast that
    suddenly predicts a later contact cannot restart planning in the last instants.

    Args:
        planner: the catch planner.
        cfg: options (default ``ReplanConfig()``).
    """

    def __init__(self, planner: CatchPlanner, cfg: ReplanConfig | None = None) -> None:
        self.planner = planner
        self.cfg = cfg or ReplanConfig()
        self.plan: PlanResult | None = None
        self.frozen = False
        self.n_plans = 0

    def reset(self) -> None:
        """Forget the last plan (call before a new throw)."""
        self.plan, self.frozen, self.n_plans = None, False, 0

    def time_to_contact(self, now: float) -> float:
        """Time from ``now`` to the last plan's catching time (s); +inf without a plan."""
        return math.inf if self.plan is None else self.plan.t - float(now)

    def update(
        self, now: float, forecast_t: Any, obj_p: Any, obj_R: Any, obj_v: Any, hand_eta: Any
    ) -> PlanResult:
        """The plan to follow after a measurement at time ``now`` (s).

        Args:
            now: the measurement time, on the clock of ``forecast_t``.
            forecast_t, obj_p, obj_R, obj_v, hand_eta: as for :meth:`CatchPlanner.plan`.

        Returns:
            A new plan, or the kept one once replanning has stopped.
        """
        if (
            self.plan is not None
            and not self.frozen
            and not should_replan(self.time_to_contact(now), self.cfg)
        ):
            self.frozen = True
        if self.frozen:
            return self.plan
        self.plan = self.planner.plan(forecast_t, obj_p, obj_R, obj_v, hand_eta)
        self.n_plans += 1
        return self.plan
