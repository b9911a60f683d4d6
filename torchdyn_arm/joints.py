"""Joint models: what a joint adds to the dynamics of the links it connects, written once for every system and
every path (the general code on tensors, the fused kernels on :class:`~torchdyn_arm.algebra.Dual` numbers).

Per joint ``j`` (all non-negative, per joint, like MuJoCo's joint attributes and Pinocchio's model vectors):

- **viscous damping** ``b_j`` (N·m·s/rad): the force ``-b_j q̇_j``;
- **Coulomb friction** ``f_j`` (N·m), smoothed: the force ``-f_j tanh(q̇_j / v_j)`` with the regularization
  velocity ``v_j`` (rad/s; :data:`FRICTION_VELOCITY` unless the model says otherwise). It is dissipative
  (``q̇ · F ≤ 0``), smooth (so Newton's method and autograd see a derivative everywhere) and tends to the
  dry-friction force ``-f_j sign(q̇_j)`` for ``|q̇_j| ≫ v_j``; near rest it acts as a damping ``f_j / v_j``, so a
  joint held by friction creeps at about ``v_j τ / f_j`` instead of sticking;
- **rotor inertia** (armature) ``a_j`` (kg·m²): the reflected inertia of the motor, a kinetic energy
  ``½ a_j q̇_j²`` added to the links' (MuJoCo's ``armature``, Pinocchio's ``model.armature``): ``M ← M + diag(a)``,
  ``∂L/∂q̇ ← ∂L/∂q̇ + a q̇``, ``τ ← τ + a q̈``.

The friction forces enter the DEL step as Lagrange–d'Alembert forces with the same midpoint rule as every
other force, ``F(q̄, (q_{k+1} - q_k)/h)`` (:mod:`torchdyn_arm.discrete`).
"""

from __future__ import annotations

from .algebra import recip, tanh

__all__ = ["FRICTION_VELOCITY", "friction_force", "rotor_momentum", "rotor_energy"]

#: default regularization velocity of the smoothed Coulomb friction (rad/s, m/s for a prismatic joint)
FRICTION_VELOCITY = 0.01


def friction_force(damping, friction, velocity, v):
    """The joints' dissipative force ``-b q̇ - f tanh(q̇ / v_s)``: N·m.

    Elementwise in every argument: tensors of broadcasting shapes (the general code: ``(n,)`` parameters and
    ``(..., n)`` velocities), or one joint's :class:`~torchdyn_arm.algebra.Dual` numbers (the kernels).
    ``damping`` b, ``friction`` f, ``velocity`` v_s (the regularization velocity), ``v`` the joint velocity.
    """
    return -(damping * v + friction * tanh(v * recip(velocity)))


def rotor_momentum(armature, v):
    """The momentum ``a q̇`` of the rotors (armature ``a``) at joint velocity ``v``, elementwise."""
    return armature * v


def rotor_energy(armature, v):
    """The rotors' kinetic energy per joint ``½ a q̇²``, elementwise (sum it over the joints)."""
    return 0.5 * (armature * v) * v
