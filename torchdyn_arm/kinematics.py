"""Serial-chain kinematics as tensors: :class:`Kinematics` (what ``chain.kinematics(q, qd)`` returns: link poses,
the kinematic Jacobian K(q) and its time derivative K̇(q, q̇), computed by the forward recursion of
:mod:`torchdyn_arm.algorithms.kinematics`) and the Jacobian of a point on a link (:func:`point_jacobian`).

Row layout of K per link (DESIGN.md §2): planar ``[ṙ (2, world); θ̇ (1)]``, spatial ``[ṙ (3, world); ω (3, body)]``.
Blocks are kept as ``(..., n, w, n)`` (link, row, joint); ``kinematic_jacobian`` flattens them to ``(..., w n, n)``.
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import torch

from . import quaternion as quat

__all__ = ["Kinematics", "point_jacobian"]


class Kinematics(NamedTuple):
    """Kinematic quantities of a chain at one state (``n`` links, ``d`` space dims, ``w`` velocity rows).

    rot: ``(..., n, d, d)`` link rotation matrices (link → world).
    com: ``(..., n, d)`` COM positions ``r_i`` (world, m).
    joints: ``(..., n + 1, d)`` joint positions ``p_i``; the last row is the tip ``r_n + R_n b_n``.
    K: ``(..., n, w, n)`` kinematic Jacobian blocks, or None when only poses were asked for (``jacobian=False``).
    Kdot: ``(..., n, w, n)`` time derivative of K, or None when no velocity was given.
    V: ``(..., n, w)`` link velocities ``K q̇``, or None.
    omega: ``(..., n, 3)`` body-frame angular velocities (spatial only), or None.
    """

    rot: torch.Tensor
    com: torch.Tensor
    joints: torch.Tensor
    K: torch.Tensor
    Kdot: torch.Tensor | None
    V: torch.Tensor | None
    omega: torch.Tensor | None


def point_jacobian(K: torch.Tensor, orientation: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """The Jacobian ``[ẋ; ω]`` (world axes) of a point on one link: ``J_x = K_r + ω × (R p)``.

    ``K (..., w, n)``: the link's rows of the kinematic Jacobian (planar ``[ṙ; θ̇]``, spatial ``[ṙ; ω (body)]``);
    ``orientation``: the link's angle θ ``(...)`` (planar) or wxyz quaternion ``(..., 4)`` (spatial); ``p (..., d)``:
    the point's offset from the link's COM in the link frame (m). Returns ``(..., 3, n)`` rows ``[ẋ, ẏ, θ̇]``
    (planar) or ``(..., 6, n)`` rows ``[ẋ; ω]`` (spatial).
    """
    d, n = p.shape[-1], K.shape[-1]
    Kr, Kw = K[..., :d, :], K[..., d:, :]
    if d == 2:  # θ̇ e_z × (R p) = θ̇ (-y, x) with R p the world offset
        c, s = torch.cos(orientation), torch.sin(orientation)
        arm = torch.stack([c * p[..., 0] - s * p[..., 1], s * p[..., 0] + c * p[..., 1]], -1)
        Jr = Kr + torch.stack([-arm[..., 1], arm[..., 0]], -1).unsqueeze(-1) * Kw
        return torch.cat([Jr, Kw.expand(*Jr.shape[:-2], 1, n)], dim=-2)
    R = quat.to_matrix(orientation)
    arm = (R @ p.unsqueeze(-1)).squeeze(-1)  # world offset R p, (..., 3)
    Ww = R @ Kw  # ω in world axes, (..., 3, n)
    Kr, Ww = torch.broadcast_tensors(Kr, Ww)
    cross = torch.linalg.cross(Ww, arm.unsqueeze(-1).expand_as(Ww), dim=-2)
    return torch.cat([Kr + cross, Ww], dim=-2)



def __getattr__(name: str):
    """The functions of the earlier batched formulation, each now a chain's call, with a deprecation warning."""
    from . import chain

    if name not in chain.KINEMATICS_MOVED:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    fn, instead = chain.KINEMATICS_MOVED[name]
    warnings.warn(f"torchdyn_arm.kinematics.{name} is deprecated: use {instead}", DeprecationWarning, stacklevel=2)
    return fn
