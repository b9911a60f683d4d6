"""Private shape and validation helpers shared by every module."""

from __future__ import annotations

import torch

__all__ = ["as_tensor", "check_last_dim", "check_shape"]


def as_tensor(x, *, like: torch.Tensor | None = None, dtype=None, device=None) -> torch.Tensor:
    """Convert ``x`` to a tensor without breaking its autograd graph.

    A tensor keeps its graph (``torch.as_tensor`` only copies when dtype/device change); a number or
    list becomes a tensor of ``like``'s dtype/device (or the given ones, or torch's default dtype).
    """
    if like is not None:
        dtype = like.dtype if dtype is None else dtype
        device = like.device if device is None else device
    if isinstance(x, torch.Tensor):
        return x.to(dtype=dtype or x.dtype, device=device or x.device)
    return torch.as_tensor(x, dtype=dtype or torch.get_default_dtype(), device=device)


def check_last_dim(x: torch.Tensor, size: int, name: str) -> torch.Tensor:
    """Raise ``ValueError`` unless ``x`` is a tensor of shape ``(..., size)``."""
    if not isinstance(x, torch.Tensor):
        raise ValueError(f"{name} must be a torch.Tensor of shape (..., {size}), got {type(x).__name__}")
    if x.dim() == 0 or x.shape[-1] != size:
        raise ValueError(f"{name} must have shape (..., {size}), got {tuple(x.shape)}")
    return x


def check_shape(x: torch.Tensor, shape: tuple, name: str) -> torch.Tensor:
    """Raise ``ValueError`` unless ``x.shape == shape`` exactly."""
    if tuple(x.shape) != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}, got {tuple(x.shape)}")
    return x
