"""Object flight: learned dynamics (paper eq. 1-3), RK4 forecasting, EKF tracking, physics baselines;
a shell with a sliding mass (the water bottle) with the mass as a hidden state."""

from torchcatch.flight.baselines import BallisticModel, RigidBodyModel, quat_accel
from torchcatch.flight.dynamics import (
    ACC_DIM,
    STATE_DIM,
    AccelerationModel,
    FunctionModel,
    ObjectDynamics,
    Regressor,
    register_regressor,
)
from torchcatch.flight.ekf import EKFConfig, PoseEKF, init_from_measurements
from torchcatch.flight.forecast import Forecast, forecast, rk4_step
from torchcatch.flight.sliding_mass import SlidingMassEKF, SlidingMassModel, SlidingMassNoise

__all__ = [
    "STATE_DIM",
    "ACC_DIM",
    "AccelerationModel",
    "Regressor",
    "FunctionModel",
    "ObjectDynamics",
    "register_regressor",
    "Forecast",
    "forecast",
    "rk4_step",
    "BallisticModel",
    "RigidBodyModel",
    "quat_accel",
    "EKFConfig",
    "PoseEKF",
    "init_from_measurements",
    "SlidingMassModel",
    "SlidingMassEKF",
    "SlidingMassNoise",
]
