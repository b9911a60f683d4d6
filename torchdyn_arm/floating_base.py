"""A free base body carrying a spatial chain (a satellite with an arm, a legged or flying robot's trunk and one
limb), as a :class:`~torchdyn_arm.floating_system.FloatingSystem`: ``q = [r, Q, θ]``, ``ν = [v, ω, θ̇]``."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from . import calls, fused_floating
from . import quaternion as quat
from .floating_system import FloatingSystem
from .kinematics import Kinematics
from .rigid_body import RigidBody
from .spatial import SpatialChain
from .wrench import Wrench

__all__ = ["FloatingBaseChain"]


class FloatingBaseChain(FloatingSystem):
    """A free base body carrying a :class:`~torchdyn_arm.SpatialChain` (a satellite with an arm, a legged or
    flying robot's trunk and one limb): ``q = [r, Q, θ]`` (7 + n), ``ν = [v (world), ω (base), θ̇]`` (6 + n).

    Args:
        base: the base :class:`RigidBody` (its frame is at its COM; its ``gravity`` is used for every link).
        arm: a :class:`~torchdyn_arm.SpatialChain` whose geometry is in the base frame: ``arm.base`` is the
            position of joint 1 relative to the base COM, ``arm.rotations[0]`` the mount rotation; its
            ``gravity`` is ignored.

    Links are numbered 0 (the base) … n (the arm's links), for :class:`Wrench` and the kinematics.
    Kinematics: per link ``[ṙ_i (world); ω_i (link frame)] = K(q) ν`` with ``ṙ_i = v - R [c_i]× ω + R K_v,i θ̇``
    and ``ω_i = R_iᵀ ω + K_ω,i θ̇`` (``c_i``, ``R_i``, ``K_i`` the arm's, in the base frame), i.e. the lecture
    notes' ``Ḡᵀ(q) K(q) q̇``; ``M(q) = Kᵀ M̄ K``. ``∂̃L/∂q`` (which the DEL step needs) is analytic
    (:meth:`lagrangian_gradient`); ``Ṁ ν`` of the continuous forward dynamics comes from autograd.
    """

    kind = "floating"

    def __init__(self, base: RigidBody, arm: SpatialChain):
        super().__init__()
        if not isinstance(base, RigidBody):
            raise ValueError(f"base must be a RigidBody, got {type(base).__name__}")
        if not isinstance(arm, SpatialChain):
            raise ValueError(f"arm must be a SpatialChain, got {type(arm).__name__}")
        self.base, self.arm = base, arm
        self.num_joints = arm.num_dof

    def joint_force(self, qd):
        base = torch.zeros_like(qd[..., :6])
        return torch.cat([base, self.arm.joint_force(qd[..., 6:])], dim=-1)

    @property
    def _damping(self):
        return torch.cat([torch.zeros(6, dtype=self.arm.damping.dtype, device=self.arm.damping.device),
                          self.arm.damping])

    @property
    def gravity(self) -> torch.Tensor:
        """``(3,)`` world gravity (m/s²): the base's, used for every link."""
        return self.base.gravity

    def kinematics(self, q: torch.Tensor, qd: torch.Tensor | None = None, jacobian: bool = True) -> Kinematics:
        """Link poses and ``K (..., n + 1, 6, 6 + n)`` (link 0 = base; ``jacobian=False``: the poses alone),
        ``V = K ν`` if ``qd`` is given: the step's forward recursion with the base's motion
        (:func:`torchdyn_arm.fused_floating.kinematics_kernel`)."""
        (q, qd), _ = self._validate([("q", q, "config"), ("qd", qd, "state")])
        out = calls.run(self, fused_floating.kinematics_kernel, (q,), static=(jacobian,))
        if not jacobian:
            return Kinematics(*out, None, None, None, None)
        K = out[3]
        if qd is None:
            return Kinematics(*out, None, None, None)
        V = (K @ qd.unsqueeze(-2).unsqueeze(-1)).squeeze(-1)
        return Kinematics(*out, None, V, V[..., 3:])

    #: the core calls run their kernels eagerly (:mod:`torchdyn_arm.calls`); the DEL step has compiled ones
    fused = False

    def lagrangian_gradient(self, q, qd):
        """``(∂̃L/∂q, ∂L/∂ν)``, each ``(..., 6 + n)`` (no joint forces), by the chain kernels' recursion with the
        base's motion added to every link (:func:`torchdyn_arm.fused_floating.lagrangian_kernel`; the generic
        autograd version is the oracle in the tests). With ``P`` the total linear momentum (world), ``R`` the
        base attitude, ``h = Σ m_i c_i`` (``c_i`` the arm's COMs in the base frame) and ``g_b = Rᵀ g``:
        ``∂̃L/∂δr = Σ m_i g``, ``∂̃L/∂δφ = Rᵀ (P × v) + h × g_b``, ``∂L/∂θ`` the screw identity of the chain's
        recursion (:func:`torchdyn_arm.algorithms.lagrangian.dynamics_terms`) in base coordinates."""
        out = calls.run(self, fused_floating.lagrangian_kernel, (q, qd), static=(False,))
        return out[..., 0, :], out[..., 1, :]

    def _bias_terms(self, q, qd):
        """``(∂̃L/∂q, ∂L/∂ν, Ṁ ν)`` from :meth:`lagrangian_gradient`; ``Ṁ ν`` (the momentum's rate
        along ``δ = ν``, ν held) by a double vjp of the analytic momentum instead of the generic third derivative
        pass over L (faster, and equal to rounding; forward mode would be one pass, but torch's forward-mode AD
        was slower than both here)."""
        batch = torch.broadcast_shapes(q.shape[:-1], qd.shape[:-1])
        q, qd = q.expand(*batch, self.nq), qd.expand(*batch, self.nv)
        gq, p = self.lagrangian_gradient(q, qd)
        keep = torch.is_grad_enabled() and (q.requires_grad or qd.requires_grad or any(
            t.requires_grad for t in (*self.parameters(), *self.buffers())))
        with torch.enable_grad():
            d = torch.zeros_like(qd, requires_grad=True)
            pd = self.lagrangian_gradient(self.retract(q if keep else q.detach(), d), qd if keep else qd.detach())[1]
            u = torch.zeros_like(pd, requires_grad=True)
            g = torch.autograd.grad(pd, d, grad_outputs=u, create_graph=True)[0]
            Mdv = torch.autograd.grad(g, u, grad_outputs=qd if keep else qd.detach(), create_graph=keep)[0]
        return gq, p, Mdv

    def _mass_blocks(self, like):
        m = torch.cat([self.base.mass.to(like).reshape(1), self.arm.mass.to(like)])
        J = torch.cat([self.base.inertia.to(like).unsqueeze(0), self.arm.inertia.to(like)])
        return m, J

    def apply_mbar(self, X: torch.Tensor) -> torch.Tensor:
        """``M̄ X`` per link (base first) for ``X (..., n + 1, 6, c)``."""
        m, J = self._mass_blocks(X)
        return torch.cat([m[:, None, None] * X[..., :3, :], J @ X[..., 3:, :]], dim=-2)

    def mass_matrix(self, q: torch.Tensor) -> torch.Tensor:
        """``M(q)`` (``= Kᵀ M̄ K`` plus the arm's rotor inertia on its joints' diagonal), as the derivative of
        the momentum along ν (:func:`torchdyn_arm.fused_floating.mass_kernel`): ``(..., 6 + n, 6 + n)``."""
        return calls.run(self, fused_floating.mass_kernel, (self._check_config(q, "q"),))

    def kinetic_energy(self, q, qd):
        """``T = ½ νᵀ M ν = ½ νᵀ ∂L/∂ν`` (links and the arm's rotors): ``(...)``, J."""
        p = calls.run(self, fused_floating.lagrangian_kernel, (q, qd), static=(True,))
        return 0.5 * (p * qd).sum(-1)

    def potential_energy(self, q):
        """``-Σ m_i gᵀ r_i`` over the base and the links: ``(...)``, J."""
        com = self.kinematics(q, jacobian=False).com
        m, _ = self._mass_blocks(q)
        return -(m * (com @ self.gravity.to(q))).sum(-1)

    def generalized_force(self, q, wrenches: Sequence[Wrench]) -> torch.Tensor:
        """``Σ K_lᵀ [f; R_lᵀ τ + point × R_lᵀ f]`` (Lagrange–d'Alembert): ``(..., 6 + n)``, from the recursion of
        the DEL step's kernels (:func:`torchdyn_arm.fused_floating.force_kernel`)."""
        (q,), wrenches = self._validate([("q", q, "config")], wrenches)
        if not wrenches:
            return torch.zeros(*q.shape[:-1], self.nv, dtype=q.dtype, device=q.device)
        return calls.run(self, fused_floating.force_kernel, (q,), wrenches)

    def forward_kinematics(self, q):
        """``(COM positions (..., n + 1, 3), link quaternions (..., n + 1, 4))`` in the world frame, base first."""
        com = self.kinematics(q, jacobian=False).com  # validates q
        Q = q[..., 3:7]
        with calls.eager_code():
            arm = self.arm.link_quaternions(q[..., 7:])
        return com, torch.cat([Q.unsqueeze(-2), quat.multiply(Q.unsqueeze(-2), arm)], dim=-2)

    def extra_repr(self) -> str:
        return f"num_joints={self.num_joints}"
