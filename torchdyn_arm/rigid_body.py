"""A free rigid body (a satellite, a thrown object) as a :class:`~torchdyn_arm.floating_system.FloatingSystem`:
``q = [r, Q]``, ``ν = [v (world), ω (body)]``, Newton–Euler dynamics."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from . import calls, fused_rigid
from . import quaternion as quat
from ._batch import as_tensor
from .floating_system import FloatingSystem, _cross
from .parameters import check_inertia, check_positive, param
from .wrench import Wrench

__all__ = ["RigidBody", "wrench_row"]


class RigidBody(FloatingSystem):
    """One free rigid body (a satellite, a thrown object): ``q = [r, Q]`` (7), ``ν = [v (world), ω (body)]`` (6).

    Args:
        mass: kg, positive.
        inertia: ``(3, 3)`` about the COM in the body frame (kg·m²), symmetric positive definite, or ``(3,)``
            principal moments.
        gravity: ``(3,)`` world gravity (m/s²).

    ``r`` is the COM. Forward dynamics are Newton–Euler; tensors keep their autograd graph.

    Example:
        >>> body = RigidBody(2.0, [1.0, 2.0, 3.0], gravity=(0.0, 0.0, 0.0))
        >>> q = torch.tensor([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], dtype=torch.float64)  # [r, Q (wxyz)]
        >>> nu = torch.tensor([0.0, 0.0, 0.0, 1.0, 1.0, 1.0], dtype=torch.float64)     # [v, ω (body)]
        >>> [round(a, 4) for a in body.forward_dynamics(q, nu)[3:].tolist()]  # ω̇ = J⁻¹ (Jω × ω), rad/s²
        [-1.0, 1.0, -0.3333]
    """

    kind = "rigid"
    num_joints = 0

    def __init__(self, mass, inertia, gravity=(0.0, 0.0, -9.81)):
        super().__init__()
        m = param(mass, "mass", ())
        check_positive(m.reshape(1), "mass")
        J = as_tensor(inertia, dtype=m.dtype)
        if J.shape == (3,):
            J = torch.diag_embed(J)
        J = param(J, "inertia", (3, 3))
        check_inertia(J.unsqueeze(0))
        for name, t in (("mass", m), ("inertia", J), ("gravity", param(gravity, "gravity", (3,))),
                        ("_damping", torch.zeros(6, dtype=m.dtype))):
            self.register_buffer(name, t)

    def _mass_blocks(self, like):
        return self.mass.to(like).reshape(1), self.inertia.to(like).unsqueeze(0)

    def mass_matrix(self, q: torch.Tensor) -> torch.Tensor:
        """``blockdiag(m I₃, J)``: ``(..., 6, 6)`` (constant in these coordinates)."""
        q = self._check_config(q, "q")
        M = torch.block_diag(self.mass.to(q) * torch.eye(3, dtype=q.dtype, device=q.device), self.inertia.to(q))
        return M.expand(*q.shape[:-1], 6, 6)

    def kinetic_energy(self, q, qd):
        """``½ m |v|² + ½ ωᵀ J ω``: ``(...)``, J."""
        v, w = qd[..., :3], qd[..., 3:]
        Jw = w @ self.inertia.to(qd).transpose(-1, -2)
        return 0.5 * self.mass.to(qd) * (v * v).sum(-1) + 0.5 * (w * Jw).sum(-1)

    def potential_energy(self, q):
        """``-m gᵀ r``: ``(...)``, J."""
        return -self.mass.to(q) * (q[..., :3] @ self.gravity.to(q))

    def lagrangian_gradient(self, q, qd):
        """Analytic ``(∂̃L/∂q, ∂L/∂ν) = ([m g; 0], [m v; J ω])``."""
        m, g = self.mass.to(qd), self.gravity.to(qd)
        mg = (m * g).expand(*torch.broadcast_shapes(q.shape[:-1], qd.shape[:-1]), 3)
        p = torch.cat([m * qd[..., :3], qd[..., 3:] @ self.inertia.to(qd).transpose(-1, -2)], dim=-1)
        return torch.cat([mg, torch.zeros_like(mg)], dim=-1), p

    def _hamel_bias(self, q, qd):
        # Newton–Euler: [m g; -ω × J ω] (the generic autograd version is tested against this)
        gq, p = self.lagrangian_gradient(q, qd)
        return gq + torch.cat([torch.zeros_like(p[..., :3]), _cross(p[..., 3:], qd[..., 3:])], dim=-1)

    def generalized_force(self, q, wrenches: Sequence[Wrench]) -> torch.Tensor:
        """``Σ [f (world); Rᵀ τ + point × Rᵀ f (body)]`` of the wrenches (all on link 0): ``(..., 6)``, decoded as
        the DEL step's kernel decodes them (:func:`torchdyn_arm.fused_rigid.force_kernel`)."""
        (q,), wrenches = self._validate([("q", q, "config")], wrenches)
        if not wrenches:
            return torch.zeros(*q.shape[:-1], 6, dtype=q.dtype, device=q.device)
        return calls.run(self, fused_rigid.force_kernel, (q,), wrenches)

    def forward_kinematics(self, q):
        """``(r (..., 1, 3), Q (..., 1, 4))``: COM position (world) and attitude, as a one-link chain."""
        q = self._check_config(q, "q")
        return q[..., None, :3], q[..., None, 3:7]

    def extra_repr(self) -> str:
        return f"mass={float(self.mass):.4g}"


def wrench_row(rot: torch.Tensor, w: Wrench, like: torch.Tensor) -> torch.Tensor:
    """``[f (world); R_lᵀ τ + point × R_lᵀ f (link frame)]``, the K-row form of a 3D wrench on a link with rotation
    ``rot`` (link → world), ``(..., 6)``: a unit rigid body's :meth:`RigidBody.generalized_force` at the attitude
    of ``rot`` (what the deprecated ``torchdyn_arm.wrench.spatial_wrench_row`` returns)."""
    rot = as_tensor(rot, like=like)
    Q = quat.from_matrix(rot)
    q = torch.cat([torch.zeros_like(Q[..., :3]), Q], dim=-1)
    body = RigidBody(torch.ones((), dtype=like.dtype), torch.ones(3, dtype=like.dtype)).to(like.device)
    return body.generalized_force(q, [Wrench(0, w.force, w.torque, w.point)])
