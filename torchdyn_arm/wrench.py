"""External wrenches on links (DESIGN.md §2)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch

from ._batch import as_tensor, check_last_dim

__all__ = ["Wrench", "check_wrenches", "spatial_wrench_row"]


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
    orientation (Lagrange–d'Alembert); see :meth:`torchdyn_arm.PlanarChain.generalized_force`.
    Leading batch dims broadcast against the state's.
    """

    link: int
    force: torch.Tensor
    torque: torch.Tensor | None = None
    point: torch.Tensor | None = None


def check_wrenches(wrenches: Sequence[Wrench], links: int, dim: int, base_note: str = "") -> None:
    """Raise ``ValueError`` unless ``wrenches`` is a sequence of :class:`Wrench` on links ``0 … links - 1`` with
    ``(..., dim)`` forces and points (and ``(..., 3)`` torques in 3D)."""
    if isinstance(wrenches, Wrench):
        raise ValueError("wrenches must be a sequence of Wrench, got a single Wrench (wrap it in a list)")
    for k, w in enumerate(wrenches):
        if not isinstance(w, Wrench):
            raise ValueError(f"wrenches[{k}] must be a Wrench, got {type(w).__name__}")
        if not (isinstance(w.link, int) and 0 <= w.link < links):
            raise ValueError(f"wrenches[{k}].link must be an int in [0, {links - 1}]{base_note}, got {w.link!r}")
        check_last_dim(w.force, dim, f"wrenches[{k}].force")
        if w.point is not None:
            check_last_dim(w.point, dim, f"wrenches[{k}].point")
        if w.torque is not None and dim == 3:
            check_last_dim(w.torque, 3, f"wrenches[{k}].torque")


def spatial_wrench_row(rot: torch.Tensor, w: Wrench, like: torch.Tensor) -> torch.Tensor:
    """``[f (world); R_lᵀ τ + point × R_lᵀ f (link frame)]``: the K-row form of a 3D wrench on a link with
    rotation ``rot`` (link → world), ``(..., 6)``."""
    f = as_tensor(w.force, like=like)
    rt = rot.transpose(-1, -2)
    tb = torch.zeros_like(f)
    if w.torque is not None:
        tb = tb + (rt @ as_tensor(w.torque, like=like).unsqueeze(-1)).squeeze(-1)
    if w.point is not None:
        fb = (rt @ f.unsqueeze(-1)).squeeze(-1)
        tb = tb + torch.linalg.cross(*torch.broadcast_tensors(as_tensor(w.point, like=like), fb))
    f, tb = torch.broadcast_tensors(f, tb)
    return torch.cat([f, tb], dim=-1)
