"""The DEL step of a serial chain as kernels: the one-kernel step with its exact Jacobian, the split step's
kernels (warm start, Newton, chord), the adjoint, energy, velocity and RK4, on the DEL residual of
:mod:`torchdyn_arm.residual` (the vector midpoint rule) and the algorithms of
:mod:`torchdyn_arm.algorithms` (kinematics, the Lagrangian gradient, CRBA, RNEA), written on
:mod:`torchdyn_arm.algebra` so that the traced graph is purely elementwise (compiled ahead of time by
:mod:`torchdyn_arm.aot`, or run eagerly on tensors).

The exact Newton Jacobian of the DEL residual comes from forward-mode differentiation of that code by
:class:`~torchdyn_arm.algebra.Dual` numbers carrying the ``n`` directional derivatives along ``q_{k+1}`` (no
finite differences, no second copy of the formulas): one pass gives the residual and its Jacobian.

Public entry points are internal to the library (``VariationalIntegrator``, the environments); every input is
validated before it reaches this module.
"""

from __future__ import annotations

import torch

from .algebra import Dual, dot, entries, seed, solve, sum_of
from .algorithms.crba import mass_kernel, mass_matrix
from .algorithms.kinematics import kinematics
from .algorithms.lagrangian import dynamics_terms
from .algorithms.model import unpack
from .algorithms.rnea import forward_dynamics
from .residual import del_residual, vector
from .solver import newton, scaled_error
from .structure import Structure

__all__ = ["del_step", "del_jacobian", "del_adjoint", "energy_and_tip", "velocity", "rk4_step", "warm_kernel",
           "newton_kernel", "chord_kernel", "dense_jacobian_kernel", "NEWTON", "warm_start"]


def _residual(st, P, Q0, Pk, z, tau, wv, h):
    """``(r, p1)`` (lists of Duals) of the chain's DEL step at ``q1 = z`` (Duals: tangents give ∂r/∂q1):
    :func:`torchdyn_arm.residual.del_residual` with the vector midpoint rule and the Lagrangian gradient of
    :func:`~torchdyn_arm.algorithms.lagrangian.dynamics_terms`."""
    return del_residual(vector(Q0, z, h), lambda qm, v: dynamics_terms(st, P, qm, v, tau, wv), Pk)


def del_step(st: Structure, P, q0, p0, tau, wv, h: float, iters: int, stack: bool = True):
    """One forced midpoint DEL step in column layout: ``q0, p0, tau (n, B)`` → ``(q1, p1 (n, B), scaled
    residual (B,))``. The state may also be lists of n ``(B,)`` rows, and ``stack=False`` returns lists (a
    caller chaining steps in one graph then materializes nothing between them).

    Warm start ``q0 + h q̇ + h²/2 q̈`` (``q̇ = M⁻¹ p0``), then ``iters`` Newton iterations with the exact
    Jacobian ``∂r/∂q1`` from one dual pass each; no data-dependent control flow.
    """
    n = st.n
    Q0, Pk = entries(q0, n), entries(p0, n)
    z = _taylor(st, P, Q0, [x.v for x in Pk], mass_matrix(st, P, Q0), tau, wv, h)
    z = newton(lambda Z: _residual(st, P, Q0, Pk, Z, tau, wv, h)[0], z, lambda x: seed(x, n),
               lambda x, d: [a + b for a, b in zip(x, d, strict=True)], iters)
    return _finish(st, P, Q0, Pk, z, tau, wv, h, stack)


def _finish(st, P, Q0, Pk, z, tau, wv, h, stack: bool = True):
    """``(q1, p1, scaled residual)`` of the step at ``q1 = z`` (n tensors): the last pass of a DEL step."""
    r, p1 = _residual(st, P, Q0, Pk, [Dual(x) for x in z], tau, wv, h)
    err = scaled_error([x.v for x in r], [x.v for x in Pk])
    p1 = [x.v for x in p1]
    return (torch.stack(z), torch.stack(p1), err) if stack else (z, p1, err)


def del_jacobian(st: Structure, P, q0, p0, q1, tau, wv, h: float) -> torch.Tensor:
    """Exact ``∂r/∂q1`` of the DEL residual at ``q1`` (column layout ``(n, B)`` inputs): ``(B, n, n)``."""
    n = st.n
    r, _ = _residual(st, P, entries(q0, n), entries(p0, n), seed(list(q1.unbind(0)), n), tau, wv, h)
    return torch.stack([torch.stack([x.tangent(j) for j in range(n)], -1) for x in r], -2)


# --------------------------------------------------------------------------------------------------------------
# the split DEL step: where one kernel would not compile (spatial chains, planar ones beyond 3 links, a floating
# base with an arm: fused_floating.py), the step runs as a few small kernels called in turn: the warm start, a
# Newton iteration with the exact Jacobian, chord iterations with it. The same root to the tolerance.


def _dense_residual(st, P, q0, p0, z, tau, wv, h):
    """The DEL residual at ``q1 = z`` and its exact Jacobian ``∂r/∂q1``: ``(r (n tensors (B,)), J (rows))``.

    One dual pass with a single tangent whose seed is a runtime one-hot ``(n, 1)`` per joint, so that a tangent
    is ``(n, B)`` and its row j the derivative along joint j: the trace is one residual with one tangent, n times
    smaller than the ``n`` separate tangents of :func:`del_jacobian`, which do not compile in reasonable time for
    spatial chains. Values stay ``(B,)`` (computed once), only
    tangents carry the joint dimension."""
    n = st.n
    eye = torch.eye(n, dtype=z.dtype, device=z.device)
    Z = [Dual(z[i], (eye[i].unsqueeze(-1),)) for i in range(n)]
    r, _ = _residual(st, P, entries(q0, n), entries(p0, n), Z, tau, wv, h)
    return [x.v for x in r], [[r[i].tangent(0)[j] for j in range(n)] for i in range(n)]


def warm_kernel(st: Structure, h: float, P, q0, p0, M, tau, wv):
    """The warm start ``q0 + h q̇ + h²/2 q̈`` ``(n, B)`` of :func:`del_step` from the mass matrix ``M (B, n, n)``
    (:func:`torchdyn_arm.algorithms.crba.mass_kernel`): ``q̇ = M⁻¹ p0``, ``q̈ = M⁻¹ (τ - b)`` with ``b`` the recursive
    Newton–Euler bias (damping and wrenches included)."""
    n = st.n
    Mr = [[M[:, i, j] for j in range(n)] for i in range(n)]
    return torch.stack(_taylor(st, P, entries(q0, n), list(p0.unbind(0)), Mr, tau, wv, h))


def _taylor(st, P, Q0, p0, M, tau, wv, h):
    """The chain's warm start ``q0 + h q̇ + h²/2 q̈`` (n tensors ``(B,)``) at ``Q0`` (Duals) from the momenta
    ``p0`` and the mass matrix ``M`` (rows of n): ``q̇ = M⁻¹ p0``, ``q̈`` from
    :func:`~torchdyn_arm.algorithms.rnea.forward_dynamics` (damping and wrenches included)."""
    v0 = solve(M, p0)
    acc = forward_dynamics(st, P, Q0, v0, tau, wv, M)
    return [Q0[i].v + h * v0[i] + (0.5 * h * h) * acc[i] for i in range(st.n)]


def newton_kernel(st: Structure, h: float, P, q0, p0, z, tau, wv):
    """One Newton iteration of the DEL step with the exact Jacobian (``_dense_residual``) at ``z``:
    ``(z - J⁻¹ r(z) (n, B), J (n, n, B))``."""
    r, J = _dense_residual(st, P, q0, p0, z, tau, wv, h)
    dz = solve(J, r)
    return torch.stack([z[i] - dz[i] for i in range(st.n)]), torch.stack([torch.stack(row) for row in J])


def chord_kernel(st: Structure, h: float, P, q0, p0, z, J, tau, wv):
    """A simplified-Newton (chord) iteration with the Jacobian ``J (n, n, B)`` of the first iteration, and the
    step's outputs at ``z``: ``(z - J⁻¹ r(z), p1(z), scaled residual at z)``. One value pass, no tangent (a
    tenth of a Newton iteration's work for 7 links)."""
    n = st.n
    Q0, Pk = entries(q0, n), entries(p0, n)
    r, p1 = _residual(st, P, Q0, Pk, entries(z, n), tau, wv, h)
    dz = solve([[J[i, j] for j in range(n)] for i in range(n)], [x.v for x in r])
    err = scaled_error([x.v for x in r], [x.v for x in Pk])
    return torch.stack([z[i] - dz[i] for i in range(n)]), torch.stack([x.v for x in p1]), err


def dense_jacobian_kernel(st: Structure, h: float, P, q0, p0, q1, tau, wv):
    """:func:`del_jacobian` of a split structure: ``(B, n, n)``."""
    _, J = _dense_residual(st, P, q0, p0, q1, tau, wv, h)
    return torch.stack([torch.stack(row, -1) for row in J], -2)


#: Newton iterations of a chain's split step before its chord iterations (its warm start is O(h³) off)
NEWTON = 1


def warm_start(run, st, h, P, q0, p0, tau, wv):
    """A chain's split-step warm start: the mass matrix (the package ``mass_matrix`` uses), then
    :func:`warm_kernel` (``run(kernel, *args)`` calls a kernel)."""
    M = run(mass_kernel, st._replace(wrenches=(), has_tau=False), P, (q0,), ())
    return run(warm_kernel, st, h, P, q0, p0, M, tau, wv)


def del_adjoint(st: Structure, P, q0, p0, q1, tau, wv, h: float, gq1, gp1, params: bool = False):
    """Reverse mode of one DEL step at its root (the implicit function theorem), column layout ``(n, B)``:
    cotangents ``gq1, gp1`` of ``(q1, p1)`` → ``(gq0, gp0, gtau)`` (each ``(n, B)``), and with ``params`` the
    cotangent of every scalar of ``P`` summed over the batch, ``(m,)`` in ``P``'s order.

    With ``r(q1; q0, p0, τ) = 0`` and ``p1 = p1(q0, q1, τ)``: ``λ = -J⁻ᵀ (gq1 + (∂p1/∂q1)ᵀ gp1)``, ``J = ∂r/∂q1``;
    then ``gθ = (∂r/∂θ)ᵀ λ + (∂p1/∂θ)ᵀ gp1``: ``gp0 = λ`` (``r = p0 + …``), ``gτ = (h/2)(λ + gp1)`` (the midpoint
    forcing adds ``(h/2) τ`` to both ``r`` and ``p1``), and ``gq0`` (``gP``) from the partials along ``q0``
    (``P``). One dual pass of ``_residual`` carries the ``2n`` tangents along ``q1`` and ``q0`` (plus one per
    parameter scalar); the wrenches get no cotangent here (the integrator takes the general path when they need
    one).
    """
    n = st.n
    m = sum(t.numel() for t in P) if params else 0
    k = 2 * n + m
    unit = lambda i: tuple(1.0 if j == i else None for j in range(k))
    Z = [Dual(q1[i], unit(i)) for i in range(n)]
    Q0 = [Dual(q0[i], unit(n + i)) for i in range(n)]
    K = unpack(st, P, (iter(range(2 * n, k)), k)) if params else P
    r, p1 = _residual(st, K, Q0, entries(p0, n), Z, tau, wv, h)
    gp = [gp1[i] for i in range(n)]
    gdot = lambda col, xs: sum_of([xs[i].tangent(col) * gp[i] for i in range(n)])
    a = [gq1[j] + gdot(j, p1) for j in range(n)]
    lam = solve([[r[j].tangent(i) for j in range(n)] for i in range(n)], a)  # Jᵀ λ' = a, λ = -λ'
    lam = [-x for x in lam]
    gq0 = [sum_of([r[i].tangent(n + j) * lam[i] for i in range(n)]) + gdot(n + j, p1) for j in range(n)]
    gtau = [(0.5 * h) * (lam[i] + gp[i]) for i in range(n)]
    out = (torch.stack(gq0), torch.stack(lam), torch.stack(gtau))
    if params:
        gP = [sum_of([r[i].tangent(s) * lam[i] for i in range(n)]) + gdot(s, p1) for s in range(2 * n, k)]
        out = out + (torch.stack(gP).sum(-1),)
    return out


def energy_and_tip(st: Structure, P, q, v):
    """Mechanical energy ``T + U`` ``(B,)`` and the tip point (world, ``d`` tensors) at column-layout ``q, v``."""
    n = st.n
    K = unpack(st, P)
    Q, V = entries(q, n), entries(v, n)
    _, B = dynamics_terms(st, P, Q, V, momentum_only=True)
    kin = kinematics(st, K, Q, V)
    E = 0.5 * dot(V, B)
    for i in range(n):
        E = E - K.mass[i] * dot(K.gravity, kin.r[i])
    return E.v, tuple(x.v for x in kin.tip)


def velocity(st: Structure, P, q, p, stack: bool = True):
    """``q̇ = M(q)⁻¹ p`` in column layout: ``(n, B)`` (``q``, ``p`` may be lists of rows; ``stack=False``
    returns a list)."""
    v = solve(mass_matrix(st, P, entries(q, st.n)), [p[i] for i in range(st.n)])
    return torch.stack(v) if stack else v


def rk4_step(st: Structure, P, q, v, tau, wv, h: float):
    """One classic RK4 step of ``forward_dynamics`` in column layout: ``(q, v) (n, B)`` → ``(q', v')``."""
    n = st.n

    def f(x, y):
        return torch.stack(forward_dynamics(st, P, entries(x, n), list(y.unbind(0)), tau, wv))

    a1 = f(q, v)
    v2 = v + 0.5 * h * a1
    a2 = f(q + 0.5 * h * v, v2)
    v3 = v + 0.5 * h * a2
    a3 = f(q + 0.5 * h * v2, v3)
    v4 = v + h * a3
    a4 = f(q + h * v3, v4)
    return q + h / 6 * (v + 2 * v2 + 2 * v3 + v4), v + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)

