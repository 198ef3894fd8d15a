"""Joint limits of the arm: conservative position ranges, velocity and acceleration limits.

The paper limits the joint ranges conservatively so that neither the reachable-space model nor the
IK ever asks for a self-colliding posture (Sec. II-B2, Sec. III-B), and the arm moves within the
LWR 4+ joint speeds, 112.5-180 deg/s (Sec. II). :class:`JointLimits` is the config that carries these
figures; :meth:`JointLimits.check_within` refuses a limit that lies outside the model's own joint range.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import torch

from torchcatch.exceptions import ConfigError, unknown

__all__ = ["JointLimits", "VELOCITY_PRESETS", "IIWA_MODEL_RANGE", "IIWA_HOME", "N_JOINTS"]

N_JOINTS = 7

# Joint ranges of robosuite's IIWA model (robots/iiwa/robot.xml), rad: +-170, 120, 170, 120, 170, 120, 175 deg.
IIWA_MODEL_RANGE: tuple[tuple[float, ...], tuple[float, ...]] = (
    (-2.96706, -2.0944, -2.96706, -2.0944, -2.96706, -2.0944, -3.05433),
    (2.96706, 2.0944, 2.96706, 2.0944, 2.96706, 2.0944, 3.05433),
)

# Ready-to-catch posture, the start of every catch: the arm in its x-z plane leaning towards the
# thrower (objects come from x < 0), palm at about (-0.52, 0, 0.80) m with its normal (-0.92, 0, -0.39)
# facing the thrower and the fingers up (joint 2 + joint 4 + joint 6 sets the hand's tilt). One
# definition for the simulator, the kinematics and the configs.
IIWA_HOME: tuple[float, ...] = (0.0, -0.2, 0.0, 1.7, 0.0, 1.5, 0.0)

# Maximum joint speeds in deg/s. "lwr4": KUKA LWR 4+ as in the paper (112.5 deg/s on joints 1-4,
# 180 deg/s on joints 5-7); "lbr_iiwa14": the slower KUKA LBR iiwa 14 R820 data-sheet figures.
VELOCITY_PRESETS: dict[str, tuple[float, ...]] = {
    "lwr4": (112.5, 112.5, 112.5, 112.5, 180.0, 180.0, 180.0),
    "lbr_iiwa14": (85.0, 85.0, 100.0, 75.0, 130.0, 135.0, 135.0),
}

# 5 deg inside the model's range on every joint: the hand and wrist links then stay clear of the
# forearm at the extreme wrist angles, and the IK never sits on the simulator's hard joint stop.
_MARGIN = math.radians(5.0)


def _default_lower() -> list[float]:
    return [round(lo + _MARGIN, 5) for lo in IIWA_MODEL_RANGE[0]]


def _default_upper() -> list[float]:
    return [round(hi - _MARGIN, 5) for hi in IIWA_MODEL_RANGE[1]]


def _check_seven(name: str, values: Sequence[float] | None) -> None:
    if values is None:
        return
    if len(values) != N_JOINTS:
        raise ConfigError(
            f"joint limits: '{name}' needs {N_JOINTS} values (one per joint), got {len(values)}"
        )
    if not all(math.isfinite(v) for v in values):
        raise ConfigError(f"joint limits: '{name}' must be finite, got {list(values)}")


@dataclass
class JointLimits:
    """Position, velocity and acceleration limits of the 7 arm joints (SI units: rad, rad/s, rad/s^2).

    Attributes:
        lower: lower position limit per joint, rad; default 5 deg inside the IIWA model's range.
        upper: upper position limit per joint, rad.
        velocity_preset: which data-sheet speeds to use when ``velocity`` is not given:
            ``"lwr4"`` (KUKA LWR 4+, the paper's robot) or ``"lbr_iiwa14"`` (KUKA LBR iiwa 14).
        velocity: maximum joint speed per joint, rad/s; ``None`` takes ``velocity_preset``.
        acceleration: maximum joint acceleration per joint, rad/s^2; ``None`` means unlimited.
    """

    lower: list[float] = field(default_factory=_default_lower)
    upper: list[float] = field(default_factory=_default_upper)
    velocity_preset: Literal["lwr4", "lbr_iiwa14"] = "lwr4"
    velocity: list[float] | None = None
    acceleration: list[float] | None = None

    def __post_init__(self) -> None:
        if self.velocity_preset not in VELOCITY_PRESETS:
            raise unknown("velocity preset", self.velocity_preset, VELOCITY_PRESETS)
        for name in ("lower", "upper", "velocity", "acceleration"):
            _check_seven(name, getattr(self, name))
        for i, (lo, hi) in enumerate(zip(self.lower, self.upper, strict=True)):
            if not lo < hi:
                raise ConfigError(
                    f"joint limits: joint {i + 1} lower limit {lo} must be below upper limit {hi}"
                )
        for name in ("velocity", "acceleration"):
            values = getattr(self, name)
            if values is not None and not all(v > 0 for v in values):
                raise ConfigError(
                    f"joint limits: '{name}' must be positive on every joint, got {list(values)}"
                )

    @classmethod
    def preset(cls, name: str, **overrides: object) -> JointLimits:
        """Default position limits with the named velocity preset (``"lwr4"`` or ``"lbr_iiwa14"``)."""
        if name not in VELOCITY_PRESETS:
            raise unknown("velocity preset", name, VELOCITY_PRESETS)
        return cls(velocity_preset=name, **overrides)  # type: ignore[arg-type]

    @property
    def velocity_rad_s(self) -> list[float]:
        """Maximum joint speeds in rad/s: ``velocity`` if given, else the preset's figures."""
        if self.velocity is not None:
            return list(self.velocity)
        return [math.radians(v) for v in VELOCITY_PRESETS[self.velocity_preset]]

    def tensors(
        self, dtype: torch.dtype = torch.float64, device: torch.device | str = "cpu"
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(lower (7,), upper (7,))`` as tensors."""
        lower = torch.tensor(self.lower, dtype=dtype, device=device)
        upper = torch.tensor(self.upper, dtype=dtype, device=device)
        return lower, upper

    def velocity_tensor(
        self, dtype: torch.dtype = torch.float64, device: torch.device | str = "cpu"
    ) -> torch.Tensor:
        """Maximum joint speeds ``(7,)`` in rad/s."""
        return torch.tensor(self.velocity_rad_s, dtype=dtype, device=device)

    def acceleration_tensor(
        self, dtype: torch.dtype = torch.float64, device: torch.device | str = "cpu"
    ) -> torch.Tensor | None:
        """Maximum joint accelerations ``(7,)`` in rad/s^2, or ``None`` when unlimited."""
        if self.acceleration is None:
            return None
        return torch.tensor(self.acceleration, dtype=dtype, device=device)

    def check_within(
        self,
        model_lower: Sequence[float],
        model_upper: Sequence[float],
        joint_names: Sequence[str] | None = None,
    ) -> None:
        """Raise unless every position limit lies inside the model's joint range.

        Args:
            model_lower: the model's lower joint range, 7 values in rad (MuJoCo ``jnt_range[:, 0]``).
            model_upper: the model's upper joint range, 7 values in rad.
            joint_names: names used in the message; default ``joint_1`` ... ``joint_7``.

        Raises:
            ConfigError: naming the joint, the offending value and the model's range.
        """
        names = list(joint_names) if joint_names is not None else [f"joint_{i + 1}" for i in range(N_JOINTS)]
        if not (len(model_lower) == len(model_upper) == len(names) == N_JOINTS):
            raise ConfigError(
                f"joint limits: the model has {len(model_lower)} joint ranges and {len(names)} names; "
                f"expected {N_JOINTS}"
            )
        # A rounding slack of 1e-9 rad, so limits equal to the model's range (as printed) are accepted.
        for name, lo, hi, mlo, mhi in zip(
            names, self.lower, self.upper, model_lower, model_upper, strict=True
        ):
            for which, value in (("lower", lo), ("upper", hi)):
                if not (mlo - 1e-9 <= value <= mhi + 1e-9):
                    raise ConfigError(
                        f"joint '{name}': {which} limit {value:.5f} rad is outside the model's range "
                        f"[{mlo:.5f}, {mhi:.5f}] rad"
                    )
