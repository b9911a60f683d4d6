"""What every floating-base system shares: the configuration space, the input checks at the boundary and the
Hamel dynamics (:class:`FloatingSystem`); the systems are :class:`~torchdyn_arm.rigid_body.RigidBody` and
:class:`~torchdyn_arm.floating_base.FloatingBaseChain`.

Coordinates (DESIGN.md §2, MuJoCo's free-joint layout):

- configuration ``q = [r (3), Q (4), θ (n)]``: base position (world, m), base attitude (unit quaternion, wxyz,
  base → world), joint angles (rad);
- velocity ``ν = [v (3), ω (3), θ̇ (n)]``: base linear velocity (world, m/s), base angular velocity (**base
  frame**, rad/s), joint rates;
- tangent increments ``δ = [δr, δφ, δθ]`` act by ``retract(q, δ) = [r + δr, Q ⊗ exp(δφ), θ + δθ]``
  (``δφ`` a body-frame rotation vector, so ``δQ = ½ G(Q) δφ`` to first order), and covectors — momenta,
  generalized forces ``τ`` — are ``[force (world, N), torque (base frame, N·m), joint torques (N·m)]``.

Both systems plug into the library's one DEL residual (``torchdyn_arm.discrete``) through three hooks:
``retract`` (Newton's 3-parameter attitude update keeps ``|Q| = 1`` by construction), ``midpoint`` (the
geodesic midpoint attitude and ``ω_k = (2/h) Hᵀ L(Q_k)ᵀ Q_{k+1}``, with the exact pullback of covectors to
perturbations of ``Q_k`` and ``Q_{k+1}``) and ``lagrangian_gradient`` in tangent coordinates.
So :class:`~torchdyn_arm.VariationalIntegrator` steps them unchanged.

Continuous dynamics are the Hamel (Euler–Poincaré) equations in these quasi-velocities:
``M(q) ν̇ = τ + Σ Yᵀ F + ∂̃L/∂q - Ṁ ν + [0; p_ω × ω; 0]`` with ``p = ∂L/∂ν = M ν`` and ``∂̃`` the derivative
along tangent increments; for a rigid body this is Newton–Euler, ``m v̇ = f + m g``, ``J ω̇ + ω × J ω = τ``.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from . import quaternion as quat
from ._batch import check_finite, check_float_dtype, check_last_dim, spd_solve
from .boundary import Boundary
from .discrete import forcing
from .residual import floating_step, on_tensors
from .wrench import Wrench, check_wrenches

__all__ = ["FloatingSystem"]


def _cross(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return torch.linalg.cross(*torch.broadcast_tensors(a, b))


def _cat(*xs: torch.Tensor) -> torch.Tensor:
    """Concatenate along the last dim after broadcasting the batch dims."""
    batch = torch.broadcast_shapes(*(x.shape[:-1] for x in xs))
    return torch.cat([x.expand(*batch, x.shape[-1]) for x in xs], dim=-1)


class FloatingSystem(Boundary, nn.Module):
    """Shared configuration space, validation and dynamics of floating-base systems (not instantiated directly).

    Subclasses set ``num_joints`` and implement ``kinetic_energy``, ``potential_energy``, ``mass_matrix``,
    ``generalized_force`` and ``forward_kinematics``.
    """

    num_joints: int = 0

    # -- sizes and validation ---------------------------------------------------------------------------------

    @property
    def nq(self) -> int:
        """Configuration size ``7 + n``."""
        return 7 + self.num_joints

    @property
    def nv(self) -> int:
        """Velocity (tangent) size ``6 + n``."""
        return 6 + self.num_joints

    @property
    def num_dof(self) -> int:
        """Degrees of freedom ``6 + n`` (= ``nv``)."""
        return self.nv

    def _check_config(self, q: torch.Tensor, name: str, finite: bool = True) -> torch.Tensor:
        check_last_dim(q, self.nq, name)
        check_float_dtype(q, name)
        if torch.compiler.is_compiling():  # inside a compiled step the entry point has validated q (no host sync)
            return q
        if finite:
            check_finite(q, name)
        norm = torch.linalg.vector_norm(q[..., 3:7].detach(), dim=-1)
        tol = max(1e-6, 1e4 * torch.finfo(q.dtype).eps)  # 1e-6 in float64; float32 steps drift by ~eps each
        if not bool(((norm - 1).abs() <= tol).all()):  # written so that a NaN norm fails too
            raise ValueError(f"{name}[..., 3:7] must be a unit quaternion (wxyz), got norms from "
                             f"{float(norm.min()):.6g} to {float(norm.max()):.6g}")
        return q

    def _check_force(self, tau: torch.Tensor, name: str, finite: bool = True) -> torch.Tensor:
        """Generalized force ``(..., 6 + n)``; joint torques alone ``(..., n)`` are padded with a zero base wrench."""
        n = self.num_joints
        if n > 0 and isinstance(tau, torch.Tensor) and tau.dim() > 0 and tau.shape[-1] == n:
            tau = torch.cat([torch.zeros(*tau.shape[:-1], 6, dtype=tau.dtype, device=tau.device), tau], dim=-1)
        if isinstance(tau, torch.Tensor) and tau.dim() > 0 and tau.shape[-1] != self.nv:
            sizes = f"{self.nv} or {n}" if n > 0 else f"{self.nv}"
            raise ValueError(f"{name} must have shape (..., {sizes}), got {tuple(tau.shape)}")
        return self._check_state(tau, name, finite)

    dim = 3  # wrench fields are 3D

    def _check_wrenches(self, wrenches: Sequence[Wrench], like=None, finite: bool = True) -> list[Wrench]:
        return check_wrenches(wrenches, self.num_joints + 1, 3, base_note=" (0 is the base)", like=like,
                              finite=finite)

    # -- the configuration group (hooks of the DEL residual and of Newton) --------------------------------------

    def retract(self, q: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
        """``[r + δr, Q ⊗ exp(δφ), θ + δθ]``: ``(..., 7 + n), (..., 6 + n) -> (..., 7 + n)`` (broadcasting)."""
        r = q[..., :3] + d[..., :3]
        Q = quat.multiply(q[..., 3:7], quat.exp(d[..., 3:6]))
        return _cat(r, Q, q[..., 7:] + d[..., 6:])

    @staticmethod
    def tangent_magnitude(q: torch.Tensor) -> torch.Tensor:
        """Sizes of the tangent coordinates (finite-difference step scales): ``[|r|, 0, 0, 0, |θ|]``."""
        return torch.cat([q[..., :3].abs(), torch.zeros_like(q[..., :3]), q[..., 7:].abs()], dim=-1)

    def midpoint(self, q0: torch.Tensor, q1: torch.Tensor, h: float):
        """``(q̄, ν, pullback)`` of the step ``q0 → q1``: midpoints of r and θ, the geodesic midpoint attitude,
        ``v = (r1 - r0)/h``, ``ω = (2/h) Hᵀ L(Q0)ᵀ Q1``, ``θ̇ = (θ1 - θ0)/h``; ``pullback(A, B)`` maps the
        continuous covectors ``A`` (of q̄) and ``B`` (of ν) to the discrete ones of tangent perturbations of q0 and
        q1 (:func:`torchdyn_arm.residual.floating`, the kernels' midpoint rule, on tensors)."""
        return on_tensors(floating_step, q0, q1, h)

    # -- energies ---------------------------------------------------------------------------------------------

    def lagrangian(self, q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
        """``L = T - U``: ``(...)``, J."""
        return self.kinetic_energy(q, qd) - self.potential_energy(q)

    def energy(self, q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
        """Total mechanical energy ``T + U``: ``(...)``, J."""
        return self.kinetic_energy(q, qd) + self.potential_energy(q)

    @property
    def damping(self) -> torch.Tensor:
        """Viscous damping per velocity coordinate ``(6 + n,)``: zero on the base."""
        return self._damping

    def joint_force(self, qd: torch.Tensor) -> torch.Tensor:
        """The joints' dissipative force (the arm's :meth:`~torchdyn_arm.serial.SerialChain.joint_force`), zero on the
        base: ``(..., 6 + n)``, N and N·m."""
        return torch.zeros_like(qd)

    # -- momenta ----------------------------------------------------------------------------------------------

    def momentum_map(self, q: torch.Tensor, p: torch.Tensor):
        """Total linear and angular momentum (world frame, about the world origin) of the momentum ``p``:
        ``(P (..., 3), L (..., 3))`` with ``P = p_r`` and ``L = r × p_r + R(Q) p_ω``.

        With the integrator's discrete momentum this is the discrete Noether quantity that a step conserves
        exactly when no external force acts; with ``p = M(q) ν`` it is the continuous momentum.
        """
        (q, p), _ = self._validate([("q", q, "config"), ("p", p, "state")])
        P = p[..., :3]
        return P, _cross(q[..., :3], P) + quat.rotate(q[..., 3:7], p[..., 3:6])

    # -- dynamics ---------------------------------------------------------------------------------------------

    def _autograd_terms(self, q, v, bias: bool):
        """``(∂̃L/∂q, ∂L/∂ν)`` by autograd along tangent increments, and (bias) ``Ṁ ν`` by a double-vjp."""
        # keep the graph only when something upstream needs gradients (otherwise return plain tensors)
        outer = torch.is_grad_enabled() and (
            q.requires_grad or v.requires_grad
            or any(t.requires_grad for t in (*self.parameters(), *self.buffers())))
        batch = torch.broadcast_shapes(q.shape[:-1], v.shape[:-1])
        q, v = q.expand(*batch, self.nq), v.expand(*batch, self.nv)
        with torch.enable_grad():
            d = torch.zeros(*batch, self.nv, dtype=q.dtype, device=q.device, requires_grad=True)
            vv = v if v.requires_grad else v.detach().requires_grad_(True)
            L = self.lagrangian(self.retract(q if outer else q.detach(), d), vv).sum()
            gq, p = torch.autograd.grad(L, (d, vv), create_graph=outer or bias)
            if not bias:
                return (gq, p) if outer else (gq.detach(), p.detach())
            Mdv = torch.zeros_like(p)
            if p.requires_grad:
                u = torch.zeros_like(p, requires_grad=True)
                g = torch.autograd.grad(p, d, grad_outputs=u, create_graph=True, allow_unused=True)[0]
                if g is not None and g.requires_grad:
                    # the direction is ν itself: with outer gradients it must stay in the graph (Ṁν is quadratic
                    # in ν; a detached direction dropped half of ∂(Ṁν)/∂ν, caught against finite differences)
                    Mdv = torch.autograd.grad(g, u, grad_outputs=vv if outer else v.detach(), create_graph=outer)[0]
        out = gq, p, Mdv
        return out if outer else tuple(t.detach() for t in out)

    def lagrangian_gradient(self, q: torch.Tensor, qd: torch.Tensor):
        """``(∂̃L/∂q, ∂L/∂ν)``, each ``(..., 6 + n)``: the derivative along tangent increments and the momentum
        (autograd; differentiable when grad mode is on). Used by the DEL residual."""
        return self._autograd_terms(q, qd, bias=False)

    def _bias_terms(self, q, qd):
        """``(∂̃L/∂q, ∂L/∂ν, Ṁ ν)`` of the Hamel equations (generic: autograd of L and a double vjp)."""
        return self._autograd_terms(q, qd, bias=True)

    def _hamel_bias(self, q, qd):
        """``∂̃L/∂q - Ṁ ν + [0; p_ω × ω; 0]``: the velocity- and gravity-dependent side of the Hamel equations."""
        gq, p, Mdv = self._bias_terms(q, qd)
        gyro = _cross(p[..., 3:6], qd[..., 3:6].expand_as(p[..., 3:6]))
        return gq - Mdv + torch.cat([torch.zeros_like(gyro), gyro, torch.zeros_like(p[..., 6:])], dim=-1)

    def forward_dynamics(self, q, qd, tau=None, wrenches: Sequence[Wrench] = ()):
        """Accelerations ``ν̇ = [v̇ (world), ω̇ (base frame), θ̈]``: ``(..., 6 + n)``.

        Args: q ``(..., 7 + n)``; qd ``(..., 6 + n)``; tau ``(..., 6 + n)`` generalized forces (or ``(..., n)``
        joint torques) or None; wrenches: :class:`Wrench` es on link 0 (the base) … n.
        """
        (q, qd, tau), wrenches = self._validate([("q", q, "config"), ("qd", qd, "state"), ("tau", tau, "force")],
                                                wrenches)
        return spd_solve(self.mass_matrix(q), forcing(self, q, qd, tau, wrenches) + self._hamel_bias(q, qd))
