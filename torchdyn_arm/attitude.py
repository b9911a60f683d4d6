"""The discrete attitude of a step on the unit quaternions, written once on :mod:`torchdyn_arm.algebra`: the
geodesic midpoint, the discrete body angular velocity and the covector pullback of the midpoint rule.

For a step ``Q_k → Q_{k+1}`` with relative rotation ``Δ = Q_k† ⊗ Q_{k+1} = [s; u]``: the midpoint attitude is
``Q̄ = Q_k ⊗ m`` with ``m = (1 + Δ)/|1 + Δ|`` (``|1 + Δ| = √(2 (1 + s))`` for a unit Δ), the discrete body
angular velocity is ``ω = (2/h) u = (2/h) Hᵀ L(Q_k)ᵀ Q_{k+1}``, and :func:`pullback` maps covectors ``a`` of
the midpoint's body perturbation and ``b`` of ``ω`` to those of body rotation vectors applied to ``Q_k`` and
``Q_{k+1}``: ``c_i = A_iᵀ a + B_iᵀ b`` with

    ``A1 = Hᵀ L(m)ᵀ L(Δ) H / |1 + Δ|``,  ``A0 = R(m)ᵀ - Hᵀ L(m)ᵀ R(Δ) H / |1 + Δ|``,
    ``B1 = (s I + [u]×)/h``,  ``B0 = -(s I - [u]×)/h``,

applied as quaternion products. The entries are :class:`~torchdyn_arm.algebra.Dual` numbers, so the same code
serves the eager model (the systems' ``midpoint`` hooks, on tensors, differentiated by autograd) and the kernels
(``fused_rigid``, ``fused_floating``, with exact Newton Jacobians).
"""

from __future__ import annotations

from .algebra import add, cross, qconj, qmul, qrotate, recip, scale, sqrt, sub

__all__ = ["midpoint", "pullback", "directions"]


def midpoint(D):
    """``(1/|1 + Δ|, m = (1 + Δ)/|1 + Δ|)`` of the relative rotation ``Δ = [s; u]`` (4 Duals): ``Q_k ⊗ m`` is
    the geodesic midpoint attitude."""
    s, u = D[0], D[1:]
    inv = recip(sqrt(2.0 * (1.0 + s)))
    return inv, ((1.0 + s) * inv, u[0] * inv, u[1] * inv, u[2] * inv)


def pullback(D, inv, m, a, b, h):
    """``(c0, c1)`` (3-tuples): covectors ``a`` (of the midpoint attitude's body perturbation; None: zero) and
    ``b`` (of ω) mapped to those of body rotation vectors applied to ``Q_k`` and ``Q_{k+1}`` (``inv``, ``m``:
    :func:`midpoint`)."""
    s, u = D[0], D[1:]
    ub = cross(u, b)
    c0 = scale(-1.0 / h, add(scale(s, b), ub))
    c1 = scale(1.0 / h, sub(scale(s, b), ub))
    if a is not None:
        ma = qmul(m, (0.0, *a))
        Dc = qconj(D)
        c0 = add(c0, sub(qrotate(m, a), scale(inv, qmul(ma, Dc)[1:])))
        c1 = add(c1, scale(inv, qmul(Dc, ma)[1:]))
    return c0, c1


def directions(D):
    """``∂Δ/∂δφ_j = ½ Δ ⊗ [0; e_j]`` (three 4-tuples, j = 1..3): the directions of ``Δ ⊗ exp(δφ)`` at ``δφ = 0``,
    which seed the dual numbers of Newton's exact Jacobian along the attitude's retraction."""
    w, x, y, z = D
    return tuple(tuple(0.5 * c for c in col) for col in ((-x, w, z, -y), (-y, -z, w, x), (-z, y, -x, w)))
