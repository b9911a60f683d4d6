"""Floating-base systems, one import away: :class:`~torchdyn_arm.rigid_body.RigidBody` (a free rigid body,
:mod:`torchdyn_arm.rigid_body`), :class:`~torchdyn_arm.floating_base.FloatingBaseChain` (a free base body
carrying a spatial chain, :mod:`torchdyn_arm.floating_base`) and what they share,
:class:`~torchdyn_arm.floating_system.FloatingSystem` (:mod:`torchdyn_arm.floating_system`).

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

from .floating_base import FloatingBaseChain
from .floating_system import FloatingSystem
from .rigid_body import RigidBody

__all__ = ["FloatingSystem", "RigidBody", "FloatingBaseChain"]
