"""Private shape and validation helpers shared by every module."""

from __future__ import annotations

import contextlib
import contextvars

import torch
import torch.autograd.forward_ad as fwAD

__all__ = ["as_tensor", "check_last_dim", "check_shape", "spd_solve", "check_finite", "check_float_dtype",
           "check_compatible", "check_number", "trusted", "module_requires_grad", "SUPPORTED_DTYPES"]

# the dtypes the solvers are built for: half precision cannot reach the Newton tolerances or keep M(q) SPD
SUPPORTED_DTYPES = (torch.float32, torch.float64)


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


def check_float_dtype(x: torch.Tensor, name: str) -> torch.Tensor:
    """Raise ``ValueError`` unless ``x`` is float32 or float64 (half precision and complex are refused)."""
    if x.dtype not in SUPPORTED_DTYPES:
        why = " (half precision is not supported)" if x.is_floating_point() else ""
        raise ValueError(f"{name} must be a float32 or float64 tensor{why}, got dtype {x.dtype}")
    return x


_TRUSTED = contextvars.ContextVar("torchdyn_arm_trusted", default=False)


@contextlib.contextmanager
def trusted(on: bool = True):
    """Within: :func:`check_finite` passes everything (``on=False``: checks again). For the library's own
    intermediate states (Newton iterates, rollout states): a sample that blows up there is flagged
    (``converged`` False), not raised on."""
    token = _TRUSTED.set(on)
    try:
        yield
    finally:
        _TRUSTED.reset(token)


def check_finite(x: torch.Tensor, name: str) -> torch.Tensor:
    """Raise ``ValueError`` naming the first non-finite entry of ``x`` (one host sync)."""
    if _TRUSTED.get() or torch.compiler.is_compiling():  # compiled code: the entry point checked (no sync)
        return x
    ok = torch.isfinite(x.detach())
    if not bool(ok.all()):
        bad = (~ok).nonzero()
        idx = tuple(bad[0].tolist())
        raise ValueError(f"{name} must be finite, got {x.detach()[idx].item()} at index {list(idx)} "
                         f"({bad.shape[0]} non-finite entries)")
    return x


def check_compatible(*named) -> torch.Size:
    """``named``: ``(name, tensor or None, trailing)`` triples, ``trailing`` the number of non-batch dims. Raise
    ``ValueError`` unless the tensors share one dtype and device and their batch shapes broadcast; returns the
    broadcast batch shape."""
    given = [(n, t, k) for n, t, k in named if isinstance(t, torch.Tensor)]
    if not given:
        return torch.Size()
    n0, t0, _ = given[0]
    for n, t, _ in given[1:]:
        if t.dtype != t0.dtype:
            raise ValueError(f"{n} must have the dtype of {n0} ({t0.dtype}), got {t.dtype}")
        if t.device != t0.device:
            raise ValueError(f"{n} must be on the device of {n0} ({t0.device}), got {t.device}")
    shapes = [t.shape[: t.dim() - k] for _, t, k in given]
    if all(s == shapes[0] for s in shapes[1:]):  # the common case, without torch.broadcast_shapes (slow)
        return shapes[0]
    try:
        return torch.broadcast_shapes(*shapes)
    except RuntimeError:
        desc = ", ".join(f"{n} {tuple(s)}" for (n, _, _), s in zip(given, shapes, strict=True))
        raise ValueError(f"batch shapes must broadcast, got {desc}") from None


def check_number(x, name: str, *, integer: bool = False, minimum=None, strict: bool = False):
    """``x`` as a Python float (or int with ``integer``): a real, finite number, not a bool, ``>= minimum``
    (``> minimum`` with ``strict``); otherwise ``ValueError`` naming ``name``."""
    import numbers

    if isinstance(x, torch.Tensor) and x.numel() == 1 and not x.is_complex():
        x = x.item()
    kind = "an int" if integer else "a real number"
    if isinstance(x, bool) or not isinstance(x, numbers.Integral if integer else numbers.Real):
        raise ValueError(f"{name} must be {kind}, got {x!r}")
    x = int(x) if integer else float(x)
    if x != x or x in (float("inf"), float("-inf")):
        raise ValueError(f"{name} must be finite, got {x!r}")
    if minimum is not None and (x <= minimum if strict else x < minimum):
        raise ValueError(f"{name} must be {'>' if strict else '>='} {minimum}, got {x!r}")
    return x


def differentiated(t) -> bool:
    """Whether ``t`` takes part in a derivative: it requires grad, or carries a forward-mode tangent
    (``torch.autograd.forward_ad``; looked up only inside a dual level)."""
    return t is not None and (t.requires_grad or (fwAD._current_level >= 0 and fwAD.unpack_dual(t).tangent is not None))


def module_requires_grad(m: torch.nn.Module) -> bool:
    """Whether a parameter or buffer of ``m`` (or its submodules) is :func:`differentiated`: a direct walk of the
    module's dicts (``parameters()``/``buffers()`` cost a sizeable share of a batch-1 step); outside a dual level
    only ``requires_grad`` is read, inline (this runs in every batch-1 step)."""
    if fwAD._current_level >= 0:
        return (any(differentiated(t) for t in m._parameters.values())
                or any(differentiated(t) for t in m._buffers.values())
                or any(module_requires_grad(c) for c in m._modules.values()))
    return (any(t is not None and t.requires_grad for t in m._parameters.values())
            or any(t is not None and t.requires_grad for t in m._buffers.values())
            or any(module_requires_grad(c) for c in m._modules.values()))
