"""External wrenches on links (DESIGN.md §2)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ["Wrench"]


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
