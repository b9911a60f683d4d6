"""External wrenches on links (DESIGN.md §2)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch

from ._batch import as_tensor, check_finite, check_float_dtype, check_last_dim

__all__ = ["Wrench", "check_wrenches", "wrench_fields"]


@dataclass(frozen=True)
class Wrench:
    """A force and an optional pure torque acting on one link of a chain.

    Args:
        link: index of the link it acts on, ``0 <= link < chain.num_dof`` (0 is the link of joint 1).
        force: ``(..., d)`` force in the **world** frame, N (``d = 2`` planar, ``3`` spatial).
        torque: optional pure torque in the **world** frame, N·m: ``(..., 3)`` spatial, ``(...,)`` planar (about +z).
        point: optional ``(..., d)`` point of application, an offset from the link's COM in the **link** frame, m.
            Default: the COM itself.

    Its generalized force is ``Y(q)ᵀ F`` with ``Y`` the Jacobian of the point's position and of the link's
    orientation (Lagrange–d'Alembert); see :meth:`torchdyn_arm.serial.SerialChain.generalized_force`.
    Leading batch dims broadcast against the state's.
    """

    link: int
    force: torch.Tensor
    torque: torch.Tensor | None = None
    point: torch.Tensor | None = None


def check_wrenches(wrenches: Sequence[Wrench], links: int, dim: int, base_note: str = "",
                   like: torch.Tensor | None = None, finite: bool = True) -> list[Wrench]:
    """Validate ``wrenches``: a sequence of :class:`Wrench` on links ``0 … links - 1`` (an int, not a bool) with
    ``(..., dim)`` forces and points, ``(..., 3)`` torques in 3D (``(...)`` planar), real and (with ``finite``)
    finite values. Numbers, lists and arrays become tensors; with ``like`` every field is cast to its dtype and
    device (the documented promotion: wrenches follow the state). Returns the normalized list; raises
    ``ValueError`` naming the field otherwise."""
    if isinstance(wrenches, Wrench):
        raise ValueError("wrenches must be a sequence of Wrench, got a single Wrench (wrap it in a list)")
    if isinstance(wrenches, (str, bytes, dict)) or not isinstance(wrenches, Sequence):
        raise ValueError(f"wrenches must be a sequence of Wrench, got {type(wrenches).__name__}")
    out = []
    for k, w in enumerate(wrenches):
        if not isinstance(w, Wrench):
            raise ValueError(f"wrenches[{k}] must be a Wrench, got {type(w).__name__}")
        if isinstance(w.link, bool) or not (isinstance(w.link, int) and 0 <= w.link < links):
            raise ValueError(f"wrenches[{k}].link must be an int in [0, {links - 1}]{base_note}, got {w.link!r}")
        fields = []
        for field, size in (("force", dim), ("torque", 3 if dim == 3 else None), ("point", dim)):
            x, name = getattr(w, field), f"wrenches[{k}].{field}"
            if x is None:
                if field == "force":
                    raise ValueError(f"{name} must be a tensor of shape (..., {dim}), got None")
                fields.append(None)
                continue
            fields.append(_field(x, name, size, like, finite))
        out.append(Wrench(w.link, *fields))
    return out


def _field(x, name: str, size: int | None, like, finite: bool) -> torch.Tensor:
    if not isinstance(x, torch.Tensor):
        try:
            x = torch.as_tensor(x)
        except (TypeError, ValueError, RuntimeError):
            raise ValueError(f"{name} must be a real tensor, got {type(x).__name__}") from None
    if x.is_complex() or x.dtype == torch.bool:
        raise ValueError(f"{name} must be a real tensor, got dtype {x.dtype}")
    if size is not None:
        check_last_dim(x, size, name)
    x = as_tensor(x, like=like) if like is not None else (x if x.is_floating_point() else x.to(torch.float64))
    check_float_dtype(x, name)
    return check_finite(x, name) if finite else x


def wrench_fields(wrenches: Sequence[Wrench], dim: int) -> list:
    """``(name, tensor, non-batch dims)`` of each field, for ``torchdyn_arm._batch.check_compatible``."""
    out = []
    for k, w in enumerate(wrenches):
        out.append((f"wrenches[{k}].force", w.force, 1))
        if w.torque is not None:
            out.append((f"wrenches[{k}].torque", w.torque, 1 if dim == 3 else 0))
        if w.point is not None:
            out.append((f"wrenches[{k}].point", w.point, 1))
    return out


def __getattr__(name: str):
    """The former ``spatial_wrench_row`` (the K-row form of a 3D wrench), with a deprecation warning: the systems
    decode their wrenches in their kernels."""
    if name != "spatial_wrench_row":
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    import warnings

    from .rigid_body import wrench_row

    warnings.warn("torchdyn_arm.wrench.spatial_wrench_row is deprecated: use a system's generalized_force",
                  DeprecationWarning, stacklevel=2)
    return wrench_row
