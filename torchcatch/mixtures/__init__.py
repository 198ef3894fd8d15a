"""Gaussian mixtures for the graspable and reachable spaces (the paper's section II-B, eq. 4-11).

- :class:`GaussianMixture`: one mixture as an ``nn.Module``, fitted by EM (k-means++ start,
  log-space responsibilities, ``reg_covar`` regularization), with BIC, sampling, a likelihood
  threshold, marginals, GMR, the rigid transform of eq. 5-7 and the product of eq. 8-10.
- :class:`MixtureParams`: a batch of mixtures as plain tensors, for the catch planner (move the
  grasp mixture to T predicted poses and multiply with the reach mixture in one call).
"""

from torchcatch.mixtures.gmm import EMState, EMStepInfo, FitInfo, GaussianMixture, Init
from torchcatch.mixtures.params import ORTHONORMAL_TOL, MixtureParams, Product, Regression, tril_from_factor

__all__ = [
    "GaussianMixture",
    "MixtureParams",
    "Product",
    "Regression",
    "EMState",
    "EMStepInfo",
    "FitInfo",
    "Init",
    "ORTHONORMAL_TOL",
    "tril_from_factor",
]
