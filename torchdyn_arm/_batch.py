"""Private shape and validation helpers shared by every module."""

from __future__ import annotations

import torch

__all__ = ["as_tensor", "check_last_dim", "check_shape", "spd_solve"]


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


def spd_solve(M: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``M⁻¹ b`` for symmetric positive-definite ``M (..., n, n)`` and ``b (..., n)``, batch dims broadcast.

    ``cholesky_ex``: a non-finite sample gives NaN in its own row instead of failing the whole batch.
    """
    shape = torch.broadcast_shapes(M.shape[:-1], b.shape)
    L = torch.linalg.cholesky_ex(M).L
    return torch.cholesky_solve(b.expand(shape).unsqueeze(-1), L.expand(*shape, M.shape[-1])).squeeze(-1)
