"""A chain's kernel parameters: the tensors the algorithms read (:func:`chain_params`, in the layout the kernels
index) and their unpacking into the algebra's scalars (:func:`unpack`)."""

from __future__ import annotations

from typing import NamedTuple

import torch

from .. import quaternion as quat
from ..algebra import (
    tree,
)
from ..structure import Structure

__all__ = ["chain_params", "Params", "unpack"]


def chain_params(chain, like: torch.Tensor, detach: bool = True) -> tuple:
    """The chain's parameters as tensors in ``like``'s dtype/device, in the layout the kernels index.

    Planar: ``(axes, a, b, mass, inertia, gravity, base, *joint)`` (``axes``: prismatic joints' directions).
    Spatial: the joint factor
    ``F_i S_i(q) = E0_i + sin q E1_i + cos q E2_i`` (``E0 = F (I + S²)``, ``E1 = F S``, ``E2 = -F S²`` with
    ``S = [s_i]×``), then ``(axes, a, b, mass, inertia, gravity, base, *joint)``. ``joint``: the joint models
    ``(damping, friction, friction_velocity, armature)`` (:mod:`torchdyn_arm.joints`).
    """
    c = lambda t: (t.detach() if detach else t).to(dtype=like.dtype, device=like.device)
    joint = (chain.damping, chain.friction, chain.friction_velocity, chain.armature)
    if chain.dim == 2:
        return tuple(c(t) for t in (chain.axes, chain.a, chain.b, chain.mass, chain.inertia, chain.gravity,
                                    chain.base, *joint))
    s = c(chain.axes)
    S = torch.zeros(*s.shape[:-1], 3, 3, dtype=s.dtype, device=s.device)
    S[..., 0, 1], S[..., 0, 2], S[..., 1, 2] = -s[..., 2], s[..., 1], -s[..., 0]
    S = S - S.transpose(-1, -2)
    F = quat.to_matrix(c(chain.rotations))
    S2 = S @ S
    E0 = F @ (torch.eye(3, dtype=s.dtype, device=s.device) + S2)
    return (E0, F @ S, -(F @ S2), s) + tuple(c(t) for t in (chain.a, chain.b, chain.mass, chain.inertia,
                                                            chain.gravity, chain.base, *joint))



class Params(NamedTuple):
    a: tuple  # (n, d)
    b: tuple  # (n, d)
    mass: tuple  # (n,)
    inertia: tuple  # planar (n,), spatial (n, 3, 3)
    gravity: tuple  # (d,)
    base: tuple  # (d,)
    damping: tuple  # (n,)
    friction: tuple  # (n,)
    friction_velocity: tuple  # (n,)
    armature: tuple  # (n,)
    E: tuple  # spatial joint factors (E0, E1, E2), each (n, 3, 3); planar ()
    axes: tuple  # (n, d): the joint axes (spatial), the prismatic joints' directions (both)


def unpack(st: Structure, P: tuple, slots=None) -> Params:
    """``P`` (:func:`torchdyn_arm.kernels.kernel_params`) as Duals; ``slots``: seed every scalar with a unit
    tangent, in the order of ``P``'s tensors and their entries (see :func:`torchdyn_arm.algebra.tree`). An
    already unpacked ``Params`` passes through."""
    if isinstance(P, Params):
        return P
    T = lambda t, d: tree(t, d, slots)
    if st.kind == "planar":
        axes, a, b, m, J, g, base, *joint = P
        axes = T(axes, 2)  # seeded first: the slots follow P's order
        return Params(T(a, 2), T(b, 2), T(m, 1), T(J, 1), T(g, 1), T(base, 1), *(T(x, 1) for x in joint), (),
                       axes)
    E0, E1, E2, axes, a, b, m, J, g, base, *joint = P
    E = (T(E0, 3), T(E1, 3), T(E2, 3))
    axes = T(axes, 2)
    a, b, m, J, g, base = T(a, 2), T(b, 2), T(m, 1), T(J, 3), T(g, 1), T(base, 1)
    return Params(a, b, m, J, g, base, *(T(x, 1) for x in joint), E, axes)
