"""Discrete mechanics: the midpoint discrete Lagrangian, its Legendre transforms and the DEL residual.

This module holds the general form of the discrete Euler–Lagrange (DEL) equations (DESIGN.md §2), on any
system's tensors and differentiated by autograd (the general adaptive solve, constraints, the tests' oracles);
the kernels assemble the same residual on :mod:`torchdyn_arm.algebra` (:mod:`torchdyn_arm.residual`), and both
run the midpoint rules of :mod:`torchdyn_arm.residual` (a system's ``midpoint`` hook is one of them on tensors).
For a time step h, controls held constant over the step, and ``q̄ = (q_k + q_{k+1})/2``, ``v = (q_{k+1} - q_k)/h``:

- ``L_d(q_k, q_{k+1}) = h L(q̄, v)``;
- ``D₁L_d = (h/2) ∂L/∂q - ∂L/∂q̇``,  ``D₂L_d = (h/2) ∂L/∂q + ∂L/∂q̇``  (both at ``(q̄, v)``);
- forcing by the discrete Lagrange–d'Alembert principle with the midpoint rule: ``F_d⁻ = F_d⁺ = (h/2) F(q̄, v)``,
  ``F = τ + Σ Yᵀ F_ext + F_joint(v)`` (the joints' damping and friction, :mod:`torchdyn_arm.joints`);
- discrete Legendre transforms ``p_k = -D₁L_d - F_d⁻`` and ``p_{k+1} = D₂L_d + F_d⁺``;
- the step solves ``r(q_{k+1}) = p_k + D₁L_d(q_k, q_{k+1}) + F_d⁻ = 0`` (plus ``h Dc(q_k)ᵀ λ`` and
  ``c(q_{k+1}) = 0`` with holonomic constraints).

The functions take any system with ``midpoint(q0, q1, h)``, ``lagrangian_gradient(q, v)``,
``generalized_force(q, wrenches)`` and ``joint_force(v)``; every integrator, constraint and test uses them.

On a Lie group (the floating base's attitude, DESIGN.md §2) the same formulas hold in the tangent space:
``system.midpoint`` returns ``q̄``, the discrete velocity ``v`` (for a quaternion ``ω = (2/h) Hᵀ L(Q_k)ᵀ Q_{k+1}``)
and the pullback that maps the continuous covectors at ``(q̄, v)`` to the discrete ones of perturbations of
``q_k`` and ``q_{k+1}``, so

    ``(D₁L_d + F_d⁻, D₂L_d + F_d⁺) = pullback(∂L/∂q̄ + F, ∂L/∂v)``,

which is the formula above for the vector-space midpoint (``∂q̄/∂q_i = I/2``, ``∂v/∂q_{k+1} = -∂v/∂q_k = I/h``,
and ``L_d = h L``). The forcing is the virtual work of ``F`` at the midpoint, ``h F · δq̄``.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from .wrench import Wrench

__all__ = ["discrete_lagrangian", "forcing", "del_terms", "del_residual", "discrete_momenta"]


def discrete_lagrangian(system, q0: torch.Tensor, q1: torch.Tensor, h: float) -> torch.Tensor:
    """Midpoint discrete Lagrangian ``L_d(q0, q1) = h L((q0 + q1)/2, (q1 - q0)/h)``: ``(...)``, J·s."""
    qm, v, _ = system.midpoint(q0, q1, h)
    return h * system.lagrangian(qm, v)


def forcing(system, q: torch.Tensor, v: torch.Tensor, tau, wrenches: Sequence[Wrench]) -> torch.Tensor:
    """Generalized non-conservative force ``F = τ + Σ Yᵀ F_ext + F_joint(v)`` at ``(q, v)`` (``F_joint`` the
    joints' damping and friction, ``system.joint_force``): ``(..., n)``, N·m."""
    F = system.joint_force(v)
    if tau is not None:
        F = F + tau
    if wrenches:
        F = F + system.generalized_force(q, wrenches)
    return F


def del_terms(system, q0, q1, h: float, tau=None, wrenches: Sequence[Wrench] = ()):
    """``(D₁L_d + F_d⁻, D₂L_d + F_d⁺)`` of the step ``q0 → q1``, each ``(..., n)``.

    With the vector-space midpoint rule both share ``(h/2)(∂L/∂q + F)`` and differ in the sign of ``∂L/∂q̇``.
    """
    qm, v, pullback = system.midpoint(q0, q1, h)
    dL_dq, dL_dv = system.lagrangian_gradient(qm, v)
    return pullback(dL_dq + forcing(system, qm, v, tau, wrenches), dL_dv)


def del_residual(system, q0, p0, q1, h: float, tau=None, wrenches: Sequence[Wrench] = ()):
    """DEL residual in position–momentum form and the momentum it implies.

    Returns ``(r, p1)``: ``r = p0 + D₁L_d(q0, q1) + F_d⁻`` (zero when ``q1`` is the next configuration) and
    ``p1 = D₂L_d(q0, q1) + F_d⁺``, each ``(..., n)``.
    """
    minus, plus = del_terms(system, q0, q1, h, tau, wrenches)
    return p0 + minus, plus


def discrete_momenta(system, q0, q1, h: float, tau=None, wrenches: Sequence[Wrench] = ()):
    """Discrete Legendre transforms ``(p_k, p_{k+1}) = (-D₁L_d - F_d⁻, D₂L_d + F_d⁺)`` of ``q0 → q1``."""
    minus, plus = del_terms(system, q0, q1, h, tau, wrenches)
    return -minus, plus
