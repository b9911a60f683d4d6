"""The fused DEL step of a free base carrying a spatial chain (:class:`~torchdyn_arm.FloatingBaseChain`): the
group step of :mod:`torchdyn_arm.floating` as straight-line elementwise code, split into small kernels like the
spatial chains' step (:func:`torchdyn_arm.kernels.split_step`).

The physics is the one of every other path (the general adaptive solve runs ``discrete.del_residual`` on
the same Lagrangian gradient, :meth:`~torchdyn_arm.floating_base.FloatingBaseChain.lagrangian_gradient`, which is
this module's :func:`lagrangian_kernel` run eagerly). ``q = [r, Q, θ]``, ``ν = [v (world), ω (base), θ̇]``,
``p = [p_r (world), p_ω (base), p_θ]``; the midpoint rule on the group: ``r̄, θ̄`` the midpoints,
``Q̄ = Q_k ⊗ m`` the geodesic midpoint attitude (``Δ = Q_k† Q_{k+1} = [s; u]``, ``m = (1 + Δ)/|1 + Δ|``),
``ω = (2/h) u``. The Lagrangian's gradient is the chain's recursion
(:func:`torchdyn_arm.algorithms.lagrangian.dynamics_terms`) in the base frame with the base's motion added to
every link: ``Ω_i = ω + Ω_i⁰``, ``ṙ_i = v_b + ω × c_i + ṙ_i⁰``, ``ṗ_j = v_b + ω × p_j + ṗ_j⁰``,
``ż_j = ω × z_j + ż_j⁰`` (``v_b = Rᵀ v``; ⁰: the chain's own rates with the base held), gravity ``g_b = Rᵀ g``.
Then

- ``∂̃L/∂δr = M_total g``, ``∂̃L/∂δφ = Rᵀ (P × v) + h × g_b`` (``h = Σ m_i c_i``), ``∂L/∂θ`` the chain's;
- ``p = [m_b v + R P⁰, J_b ω + Λ⁰ + p_1 × P⁰, p_θ]`` (``P⁰``, ``Λ⁰``: the chain's momentum and its angular
  momentum about its first joint ``p_1``).

Newton runs on tangent increments ``[δr, δφ, δθ]`` (``Q_{k+1} ← Q_{k+1} ⊗ exp(δφ)``) with the exact Jacobian
from one dual pass whose tangent is seeded along all ``6 + n`` increments at once (a runtime one-hot, as in
``torchdyn_arm.fused._dense_residual``). The warm start is first order, ``retract(q_k, h ν_k)`` with
``ν_k = M(q_k)⁻¹ p_k`` (``M``'s columns are the tangents of the momentum seeded along ν: no Hamel
accelerations, which would need ``Ṁ ν``); two Newton iterations then recover the O(h³) start's accuracy
before the chord iterations. Joint torques and base forces (``τ``, 6 + n) and wrenches on the base and the links
are supported; the system's public generalized force of wrenches is this recursion at rest
(:func:`force_kernel`).
"""

from __future__ import annotations

import torch

from . import attitude
from .algebra import (
    Dual,
    add,
    cross,
    entries,
    matvec,
    qconj,
    qexp,
    qmul,
    qrotate,
    scale,
    solve,
    stack_entries,
    tmatvec,
    tree,
)
from .algorithms.kinematics import kinematics, link_point
from .algorithms.lagrangian import dynamics_terms
from .algorithms.model import chain_params, unpack
from .residual import del_residual, floating, relative
from .solver import scaled_error
from .structure import Structure, wrench_entries

__all__ = ["floating_params", "lagrangian_kernel", "force_kernel", "kinematics_kernel", "mass_kernel", "warm_start",
           "warm_kernel", "newton_kernel", "chord_kernel", "dense_jacobian_kernel", "velocity", "NEWTON"]

#: Newton iterations (exact Jacobian) of a step before its chord iterations (the warm start is first order)
NEWTON = 2


def floating_params(system, like: torch.Tensor, detach: bool = True) -> tuple:
    """``(base mass (), base inertia (3, 3), gravity (3,), *the arm's kernel parameters)`` in ``like``'s
    dtype/device (:func:`torchdyn_arm.algorithms.model.chain_params` of the arm, whose geometry is in the base frame;
    ``detach=False``: with the autograd graph of the system's tensors)."""
    c = lambda t: (t.detach() if detach else t).to(dtype=like.dtype, device=like.device)
    b = system.base
    return (c(b.mass), c(b.inertia), c(b.gravity), *chain_params(system.arm, like, detach))


def _arm(st: Structure, wrenches=()) -> Structure:
    return Structure("spatial", st.n, wrenches, st.has_tau, st.prismatic, st.parents)


def _wrenches(st, wv, back):
    """The wrenches in the base frame: ``(world forces, [(link, base-frame force, torque or None, point or None)])``
    (``back``: the conjugate base attitude; links 0 = base … n; points in the link frame, from its COM)."""
    out, total = [], None
    for link, f, t, pt in wrench_entries(st, wv):
        total = f if total is None else add(total, f)
        out.append((link, qrotate(back, f), None if t is None else qrotate(back, t), pt))
    return total, out


def _moving(arm: Structure, K, th, vb, w, thd):
    """The arm's forward recursion in the base frame with the base's motion added to every link (the module
    docstring's ``Ω_i = ω + Ω_i⁰``, ``ṙ_i = v_b + ω × c_i + ṙ_i⁰``, ...): ``vb`` the base velocity in the base
    frame, ``w`` its angular velocity, ``thd`` the joint rates."""
    kin = kinematics(arm, K, th, thd)  # the chain's own rates, base held
    plus = lambda x, y: x if y is None else add(x, y)
    return kin._replace(
        w=[plus(w, x) for x in kin.w],
        rd=[plus(add(vb, cross(w, c)), x) for c, x in zip(kin.r, kin.rd, strict=True)],
        pd=[plus(add(vb, cross(w, p)), x) for p, x in zip(kin.p, kin.pd, strict=True)],
        zd=[plus(cross(w, z), x) for z, x in zip(kin.z, kin.zd, strict=True)])


def _terms(st, P, Qm, th, v, w, thd, tau, wv=(), momentum_only: bool = False, damping: bool = True):
    """``(A, B)`` (6 + n Duals each; A None with ``momentum_only``): ``A = ∂̃L/∂q + τ + Σ Yᵀ F + F_joint``
    (``damping=False``: without the joints' forces ``F_joint``),
    ``B = ∂L/∂ν`` at the attitude ``Qm`` (4 Duals), joint angles ``th``, and velocity ``v`` (world), ``w``
    (base), ``thd``; ``wv``: the wrenches' values (:func:`torchdyn_arm.fused.wrench_values`)."""
    mb, Jb, g = Dual(P[0]), tree(P[1], 2), tree(P[2], 1)
    back = qconj(Qm)
    f_world, loads = _wrenches(st, wv, back) if st.wrenches and not momentum_only else (None, [])
    on_arm = [x for x in loads if x[0] > 0]  # the arm's kernels see them in the base frame, links from 0
    arm = _arm(st, tuple((link - 1, t is not None, pt is not None) for link, _, t, pt in on_arm))
    arm_wv = [x for _, f, t, pt in on_arm for x in (f, t, pt) if x is not None]
    K = unpack(arm, P[3:])
    gb = qrotate(back, g)
    kin = _moving(arm, K, th, qrotate(back, v), w, thd)
    tau_th = None if tau is None else tau[6:]
    A_th, B_th, P0, L1 = dynamics_terms(arm, K._replace(gravity=gb), th, thd, tau_th, arm_wv, momentum_only,
                                        damping=damping, kin=kin, totals=True)
    p_r = add(scale(mb, v), qrotate(Qm, P0))
    p_w = add(add(matvec(Jb, w), L1), cross(K.base, P0))  # about the base COM
    B = [*p_r, *p_w, *B_th]
    if momentum_only:
        return None, B
    total = mb
    hs = None
    for i in range(st.n):
        total = total + K.mass[i]
        mc = scale(K.mass[i], kin.r[i])
        hs = mc if hs is None else add(hs, mc)
    d_r = scale(total, g)
    d_phi = add(qrotate(back, cross(p_r, v)), cross(hs, gb))
    if tau is not None:
        d_r = add(d_r, entries(tau[:3], 3))
        d_phi = add(d_phi, entries(tau[3:6], 3))
    if loads:  # on the base: the world force, and the moment about the base COM (base frame)
        d_r = add(d_r, f_world)
        for link, f, t, pt in loads:
            x = link_point(arm, kin, link - 1, pt) if link > 0 else pt  # from the base COM (None: at it)
            if x is not None:
                d_phi = add(d_phi, cross(x, f))
            if t is not None:
                d_phi = add(d_phi, t)
    return [*d_r, *d_phi, *A_th], B


def _residual(st, P, q0, p0, r1, D, th1, tau, wv, h):
    """``(r, p1)`` (6 + n Duals each) of the step from ``q0`` (7 + n tensors) with momentum ``p0`` to
    ``[r1, Q0 ⊗ D, th1]`` (Duals: their tangents give the Jacobian): :func:`torchdyn_arm.residual.del_residual`
    on :func:`~torchdyn_arm.residual.floating`'s midpoint rule."""
    step = floating([*q0[:3], *(Dual(x) for x in q0[3:7]), *q0[7:]], r1, D, th1, h)
    terms = lambda qm, v: _terms(st, P, tuple(qm[3:7]), qm[7:], v[:3], v[3:6], v[6:], tau, wv)
    return del_residual(step, terms, p0)


def _relative(q0, q1):
    """:func:`~torchdyn_arm.residual.relative` (4 tensors) of column-layout configurations."""
    return relative(tuple(q0[3:7].unbind(0)), tuple(q1[3:7].unbind(0)))


def _dense(st, P, q0, p0, q1, tau, wv, h):
    """The residual (6 + n tensors), its momentum ``p1`` and the exact Jacobian along ``[δr, δφ, δθ]`` (rows of
    ``(B,)`` tensors) at ``q1``: one dual pass with a single ``(6 + n, B)`` tangent."""
    n, N = st.n, st.n + 6
    E = torch.eye(N, dtype=q1.dtype, device=q1.device)
    e = lambda k: E[k].unsqueeze(-1)  # the seed of increment k, (N, 1)
    r1 = [Dual(q1[i], (e(i),)) for i in range(3)]
    D = _relative(q0, q1)
    dirs = attitude.directions(D)
    Dd = tuple(Dual(D[c], (sum(dirs[j][c] * e(3 + j) for j in range(3)),)) for c in range(4))
    th1 = [Dual(q1[7 + i], (e(6 + i),)) for i in range(n)]
    r, p1 = _residual(st, P, list(q0.unbind(0)), list(p0.unbind(0)), r1, Dd, th1, tau, wv, h)
    return [x.v for x in r], [x.v for x in p1], [[x.tangent(0)[j] for j in range(N)] for x in r]


def _retract(q, d):
    """``[r + δr, Q ⊗ exp(δφ), θ + δθ]`` (column layout in, stacked ``(7 + n, B)`` out)."""
    Q = qmul(tuple(q[3:7].unbind(0)), qexp(list(d[3:6])))
    return torch.stack([q[0] + d[0], q[1] + d[1], q[2] + d[2], *Q, *(q[7 + i] + d[6 + i] for i in range(len(d) - 6))])


def _momentum_matrix(st, P, q):
    """``M(q)`` (rows of ``(B,)`` tensors): the tangents of the momentum seeded along ν (its value is zero)."""
    n, N = st.n, st.n + 6
    E = torch.eye(N, dtype=q.dtype, device=q.device)
    zero = torch.zeros_like(q[0])
    nu = [Dual(zero, (E[k].unsqueeze(-1),)) for k in range(N)]
    _, B = _terms(st, P, tuple(Dual(x) for x in q[3:7].unbind(0)), entries(q[7:], n), nu[:3], nu[3:6], nu[6:],
                  None, momentum_only=True)
    return [[x.tangent(0)[j] for j in range(N)] for x in B]


def _rows(xs) -> torch.Tensor:
    """Duals or tensors (0-d entries broadcast) → ``(B, len(xs))``."""
    return torch.stack(torch.broadcast_tensors(*(x.v if isinstance(x, Dual) else x for x in xs)), -1)


def lagrangian_kernel(st: Structure, P, X, wv, momentum_only: bool = False):
    """``(∂̃L/∂q, ∂L/∂ν)`` ``(B, 2, 6 + n)``, or ``∂L/∂ν`` alone ``(B, 6 + n)``, without the joints' forces, at
    ``X = (q (7 + n, B), ν (6 + n, B))``."""
    q, nu = X
    n = st.n
    V = entries(nu, n + 6)
    A, B = _terms(st, P, tuple(Dual(x) for x in q[3:7].unbind(0)), entries(q[7:], n), V[:3], V[3:6], V[6:],
                  None, momentum_only=momentum_only, damping=False)
    return _rows(B) if momentum_only else torch.stack([_rows(A), _rows(B)], -2)


def force_kernel(st: Structure, P, X, wv):
    """``Σ Yᵀ F`` ``(B, 6 + n)``: the generalized force of the wrenches at ``X = (q,)`` — the DEL step's
    Lagrangian gradient with its loads (``_terms``) of the system at rest (ν = 0) with gravity off, so only the
    loads remain (the base's rows in its tangent coordinates: the world force, the moment about the base COM in
    the base frame)."""
    (q,) = X
    n = st.n
    rest = [Dual(torch.zeros_like(q[0]))] * (n + 6)
    A, _ = _terms(st, (P[0], P[1], torch.zeros_like(P[2]), *P[3:]), tuple(Dual(x) for x in q[3:7].unbind(0)),
                  entries(q[7:], n), rest[:3], rest[3:6], rest[6:], None, wv, damping=False)
    return _rows(A)


def kinematics_kernel(st: Structure, P, X, wv, jacobian: bool = True):
    """The links' poses, base first — rotations link → world ``(B, n + 1, 3, 3)``, COM positions
    ``(B, n + 1, 3)``, the arm's joint positions with its tip ``(B, n + 1, 3)`` — then (``jacobian``)
    ``K (B, n + 1, 6, 6 + n)``, per link ``[ṙ_i (world); ω_i (link frame)] = K ν``: the tangents of the step's
    link velocities (``_moving``) seeded along ν. ``X = (q,)``."""
    (q,) = X
    n, N = st.n, st.n + 6
    arm, K = _arm(st), unpack(_arm(st), P[3:])
    Qb = tuple(Dual(x) for x in q[3:7].unbind(0))
    th, zero = entries(q[7:], n), torch.zeros_like(q[0])
    if jacobian:
        E = torch.eye(N, dtype=q.dtype, device=q.device)
        nu = [Dual(zero, (E[k].unsqueeze(-1),)) for k in range(N)]
        kin = _moving(arm, K, th, qrotate(qconj(Qb), nu[:3]), nu[3:6], nu[6:])  # v in world, ω in the base
    else:
        kin = kinematics(arm, K, th)
    r = entries(q[:3], 3)
    world = lambda x: add(r, qrotate(Qb, x))
    columns = lambda R: zip(*R, strict=True)
    turn = lambda R: [list(row) for row in zip(*(qrotate(Qb, c) for c in columns(R)), strict=True)]  # R(Q) R
    eye = tuple(tuple(1.0 if i == j else 0.0 for j in range(3)) for i in range(3))
    rot = [turn(R) for R in (eye, *kin.rot)]
    out = tuple(stack_entries(x, zero) for x in (rot, [r, *map(world, kin.r)],
                                                           [*map(world, kin.p), world(kin.tip)]))
    if not jacobian:
        return out
    rows = lambda xs: [[x.tangent(0)[j] for j in range(N)] for x in xs]
    K0 = [[1.0 if j == i else 0.0 for j in range(N)] for i in range(6)]
    Ks = [K0] + [rows(qrotate(Qb, rd)) + rows(tmatvec(R, w)) for rd, R, w in zip(kin.rd, kin.rot, kin.w, strict=True)]
    return (*out, stack_entries(Ks, zero))


def mass_kernel(st: Structure, P, X, wv):
    """``M(q)`` ``(B, 6 + n, 6 + n)`` (the arm's rotor inertia included); ``X = (q,)``."""
    return torch.stack([_rows(row) for row in _momentum_matrix(st, P, X[0])], -2)


def velocity(st: Structure, P, q, p, stack: bool = True):
    """``ν = M(q)⁻¹ p`` in column layout: ``(6 + n, B)``."""
    v = solve(_momentum_matrix(st, P, q), list(p.unbind(0)))
    return torch.stack(v) if stack else v


def warm_kernel(st: Structure, h: float, P, q0, p0, tau, wv):
    """The first-order warm start ``retract(q0, h M(q0)⁻¹ p0)`` ``(7 + n, B)``."""
    return _retract(q0, [h * x for x in velocity(st, P, q0, p0, stack=False)])


def warm_start(run, st, h, P, q0, p0, tau, wv):
    """The split step's warm start (``run(kernel, *args)`` calls a kernel)."""
    return run(warm_kernel, st, h, P, q0, p0, tau, wv)


def newton_kernel(st: Structure, h: float, P, q0, p0, q1, tau, wv):
    """One Newton iteration ``(q1 ⊞ -J⁻¹ r (7 + n, B), J (6 + n, 6 + n, B))``."""
    r, _, J = _dense(st, P, q0, p0, q1, tau, wv, h)
    d = solve(J, r)
    return _retract(q1, [-x for x in d]), torch.stack([torch.stack(row) for row in J])


def chord_kernel(st: Structure, h: float, P, q0, p0, q1, J, tau, wv):
    """A chord iteration with ``J`` and the step's outputs at ``q1``: ``(q1 ⊞ -J⁻¹ r, p1, scaled residual)``."""
    N = st.n + 6
    Dd = tuple(Dual(x) for x in _relative(q0, q1))
    r, p1 = _residual(st, P, list(q0.unbind(0)), list(p0.unbind(0)), entries(q1[:3], 3), Dd,
                      entries(q1[7:], st.n), tau, wv, h)
    r = [x.v for x in r]
    d = solve([[J[i, j] for j in range(N)] for i in range(N)], r)
    err = scaled_error(r, p0.unbind(0))
    return _retract(q1, [-x for x in d]), torch.stack([x.v for x in p1]), err


def dense_jacobian_kernel(st: Structure, h: float, P, q0, p0, q1, tau, wv):
    """Exact ``∂r/∂δ`` at ``q1`` for ``q1 ← retract(q1, δ)``: ``(B, 6 + n, 6 + n)``."""
    _, _, J = _dense(st, P, q0, p0, q1, tau, wv, h)
    return torch.stack([torch.stack(row, -1) for row in J], -2)
