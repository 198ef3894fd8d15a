"""Input checks shared by the geometry functions; cheap enough for hot online paths."""

from __future__ import annotations

import torch

from torchcatch.exceptions import DataError, ShapeError


def check_last(x: torch.Tensor, size: int, name: str, what: str) -> None:
    """Raise unless ``x`` is a floating-point tensor of shape ``(..., size)``."""
    if not isinstance(x, torch.Tensor):
        raise ShapeError(
            f"{name} must be a torch.Tensor of shape (..., {size}) ({what}); got {type(x).__name__}"
        )
    if x.dim() == 0 or x.shape[-1] != size:
        raise ShapeError(f"{name} must have shape (..., {size}) ({what}); got {tuple(x.shape)}")
    if not x.is_floating_point():
        raise DataError(f"{name} must be a floating-point tensor (float32 or float64); got {x.dtype}")


def check_matrix(R: torch.Tensor, name: str) -> None:
    """Raise unless ``R`` is a floating-point tensor of shape ``(..., 3, 3)``."""
    if not isinstance(R, torch.Tensor):
        raise ShapeError(f"{name} must be a torch.Tensor of shape (..., 3, 3); got {type(R).__name__}")
    if R.dim() < 2 or tuple(R.shape[-2:]) != (3, 3):
        raise ShapeError(f"{name} must have shape (..., 3, 3) (rotation matrix); got {tuple(R.shape)}")
    if not R.is_floating_point():
        raise DataError(f"{name} must be a floating-point tensor (float32 or float64); got {R.dtype}")


def check_broadcast(a: torch.Size, b: torch.Size, names: str) -> torch.Size:
    """Return the broadcast of two batch shapes, or raise a ShapeError naming both."""
    if a == b:  # the common case; torch.broadcast_shapes costs ~1 s on its first call (it loads torch._refs)
        return a
    try:
        return torch.broadcast_shapes(a, b)
    except RuntimeError:
        raise ShapeError(f"batch shapes of {names} do not broadcast: {tuple(a)} and {tuple(b)}") from None
