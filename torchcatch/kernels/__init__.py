"""Kernel machines: :class:`KernelSVR`, epsilon-SVR with an RBF kernel and support-vector selection."""

from torchcatch.kernels.grid import GridResult, GridSearch, grid_search_cv, group_folds
from torchcatch.kernels.solver import SolverInfo, SVRSolver, rbf_kernel
from torchcatch.kernels.svr import KernelSVR

__all__ = [
    "KernelSVR",
    "SVRSolver",
    "SolverInfo",
    "rbf_kernel",
    "GridResult",
    "GridSearch",
    "grid_search_cv",
    "group_folds",
]
