"""Motion generation (paper section II-C): SEDS, CDS hand-finger coupling, and the timing controller."""

from torchcatch.ds.cds import (
    CDS,
    CDSConfig,
    CDSRollout,
    CDSStep,
    CouplingModel,
    HandFingerDemos,
    distance_to_target,
    hand_finger_demonstrations,
)
from torchcatch.ds.gmr import ZeroBiasGMR
from torchcatch.ds.seds import SEDS, ALStepInfo, FitInfo, Objective, SEDSSolver, prepare_demonstrations
from torchcatch.ds.timing import TimingController, TimingStep

__all__ = [
    "SEDS",
    "ALStepInfo",
    "FitInfo",
    "Objective",
    "SEDSSolver",
    "ZeroBiasGMR",
    "prepare_demonstrations",
    "CDS",
    "CDSConfig",
    "CDSRollout",
    "CDSStep",
    "CouplingModel",
    "HandFingerDemos",
    "distance_to_target",
    "hand_finger_demonstrations",
    "TimingController",
    "TimingStep",
]
