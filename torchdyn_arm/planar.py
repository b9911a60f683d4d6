"""Planar serial chains (:class:`PlanarChain`, DESIGN.md §2) and the double pendulum preset."""

from __future__ import annotations

import torch

from . import fused_core
from ._batch import as_tensor, check_number
from .parameters import Positive, check_positive, param, unit_axes
from .serial import SerialChain

__all__ = ["PlanarChain", "double_pendulum"]


class PlanarChain(SerialChain):
    """A planar serial chain of revolute joints about +z and prismatic joints in the plane (DESIGN.md §2).

    Args:
        a: ``(n, 2)`` joint i → COM of link i, in link i's frame (m).
        b: ``(n, 2)`` COM of link i → joint i+1 (the tip for the last link), in link i's frame (m).
        mass: ``(n,)`` link masses (kg), positive.
        inertia: ``(n,)`` link inertias about their COM (kg·m²), positive.
        gravity: ``(2,)`` world gravity (m/s²). base: ``(2,)`` world position of joint 1 (m).
        damping, friction, friction_velocity, armature, limits: the joint model (:class:`SerialChain`).
        joint_types: optional ``n`` of ``"revolute"`` (default) and ``"prismatic"``.
        axes: optional ``(n, 2)`` directions a prismatic joint slides along, in link i's frame (normalized;
            default +x; unused by revolute joints).

    ``θ_i = Σ_{j≤i, revolute} q_j`` and ``R(θ)`` is counter-clockwise; a prismatic joint i moves link i's frame
    by ``q_i R_i s_i`` (m) from where link i−1 holds it. Tensors keep their autograd graph.
    """

    kind = "planar"
    dim = 2
    width = 3

    def __init__(self, a, b, mass, inertia, gravity=(0.0, -9.81), base=(0.0, 0.0), damping=None, friction=None,
                 armature=None, friction_velocity=None, limits=None, joint_types=None, axes=None):
        super().__init__(a, b, mass, gravity, base, damping, friction, armature, friction_velocity, limits,
                         joint_types)
        self._store("inertia", param(inertia, "inertia", (self._n,)))
        check_positive(self.inertia, "inertia")
        n = self._n
        if axes is None:
            axes = torch.tensor([[1.0, 0.0]] * n, dtype=torch.float64)
        self._store("axes", unit_axes(param(axes, "axes", (n, 2)), self.prismatic))

    _CONSTRAINTS = {**SerialChain._CONSTRAINTS, "inertia": Positive}

    def _inertia_blocks(self, like):
        return self._like(like, self.inertia)[:, None, None]

    def forward_kinematics(self, q):
        return self._run(fused_core.fk_kernel, (self._check_state(q, "q"),))


def double_pendulum(masses=(1.0, 1.0), lengths=(1.0, 1.0), com=None, inertia=None, gravity=9.81,
                    damping=None, limits=None) -> PlanarChain:
    """The planar double pendulum preset: hangs straight down at ``q = 0``.

    Args:
        masses: (m1, m2), kg. lengths: (l1, l2), m.
        com: distances joint i → COM i along the link (m); default mid-link ``l_i / 2``.
        inertia: inertias about the COM (kg·m²); default the uniform rod ``m_i l_i² / 12``.
        gravity: magnitude g (m/s²), pointing along -y. damping: optional ``(2,)`` viscous joint damping.
        limits: optional joint limits (:class:`JointLimits` or a mapping of some of its fields): model data.

    Gymnasium's Acrobot-v1 is ``double_pendulum(com=(0.5, 0.5), inertia=(1.0, 1.0), gravity=9.8)``.

    Example:
        >>> chain = double_pendulum()
        >>> M = chain.mass_matrix(torch.zeros(2, dtype=torch.float64))  # kg·m², hanging straight down
        >>> [[round(a, 4) for a in row] for row in M.tolist()]
        [[2.6667, 0.8333], [0.8333, 0.3333]]
    """
    m = param(masses, "masses", (2,))
    ln = param(lengths, "lengths", (2,), dtype=m.dtype).to(m.dtype)
    check_positive(ln, "lengths")
    c = ln / 2 if com is None else param(com, "com", (2,)).to(m.dtype)
    J = m * ln**2 / 12 if inertia is None else param(inertia, "inertia", (2,)).to(m.dtype)
    check_number(gravity, "gravity")
    zero = torch.zeros_like(ln)
    a = torch.stack([zero, -c], dim=-1)
    b = torch.stack([zero, -(ln - c)], dim=-1)
    g = as_tensor(gravity, like=m)
    return PlanarChain(a, b, m, J, gravity=torch.stack([torch.zeros_like(g), -g]), damping=damping, limits=limits)
