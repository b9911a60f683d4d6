"""Fused kernels: the chain's dynamics and the DEL step as straight-line elementwise code, generated from the
chain's structure at trace time, for inductor to fuse into a few loops over the batch (compiled ahead of time
by :mod:`torchdyn_arm.aot`).

Why a second formulation beside the Jacobian form of ``chain.py`` (``M = Kᵀ M̄ K``): that code works on
``(..., n, w, n)`` blocks, batched matmuls, cumsum and ``linalg`` solves, each a separate ATen call that inductor
cannot fuse. Here the recursions are written on :mod:`torchdyn_arm.algebra` (tuples of ``(B,)`` tensors, loops
unrolled while tracing, unrolled eliminations), so the traced graph is purely elementwise. The two formulations
are held equal by ``tests/test_fused.py`` (to ~1e-12 on random planar and spatial chains).

The formulation is O(n) recursive (screw theory, world frame). With ``ξ_j`` the screw of joint j (axis ``z_j``
through ``p_j``) and ``h_i`` the spatial momentum of link i (linear ``m_i ṙ_i``, angular ``R_i J_i ω_i`` about
its COM), summed over the subtree ``i ≥ j`` into the linear momentum ``P_j`` and the angular momentum ``Λ_j``
about ``p_j``:

- ``∂L/∂q̇_j = z_j · Λ_j`` (= (M q̇)_j);
- ``∂T/∂q_j = ż_j · Λ_j + (ṗ_j × z_j) · P_j`` (from ``∂T/∂q_j = Σ_{i≥j} h_iᵀ [V_j, ξ_j]``; planar: ``-ṗ_j × P_j``);
- generalized forces (gravity, external forces at points, pure torques): ``z_j · N_j`` with ``N_j`` the moment
  about ``p_j`` of all forces on the subtree.

The exact Newton Jacobian of the DEL residual comes from forward-mode differentiation of that code by
:class:`~torchdyn_arm.algebra.Dual` numbers carrying the ``n`` directional derivatives along ``q_{k+1}`` (no
finite differences, no second copy of the formulas): one pass gives the residual and its Jacobian.

Public entry points are internal to the library (``VariationalIntegrator``, the environments); nothing here is
part of the documented API, and every input is validated before it reaches this module.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from . import quaternion as quat
from .algebra import (
    Dual,
    add,
    add_any,
    cos,
    cross,
    dot,
    entries,
    matmul,
    matvec,
    perp,
    scale,
    seed,
    sin,
    solve,
    sub,
    sum_of,
    tmatvec,
    tree,
)
from .joints import friction_force, rotor_momentum
from .solver import scaled_error
from .structure import Structure, wrench_entries

__all__ = ["chain_params", "dynamics_terms", "mass_matrix", "inverse_dynamics", "forward_dynamics", "del_step",
           "del_jacobian", "del_adjoint", "energy_and_tip", "velocity", "rk4_step", "warm_kernel", "newton_kernel",
           "chord_kernel", "dense_jacobian_kernel", "NEWTON", "warm_start"]


# --------------------------------------------------------------------------------------------------------------
# structure and parameters


def chain_params(chain, like: torch.Tensor, detach: bool = True) -> tuple:
    """The chain's parameters as tensors in ``like``'s dtype/device, in the layout the kernels index.

    Planar: ``(axes, a, b, mass, inertia, gravity, base, *joint)`` (``axes``: prismatic joints' directions).
    Spatial: the joint factor
    ``F_i S_i(q) = E0_i + sin q E1_i + cos q E2_i`` (``E0 = F (I + S²)``, ``E1 = F S``, ``E2 = -F S²`` with
    ``S = [s_i]×``), then ``(axes, a, b, mass, inertia, gravity, base, *joint)``. ``joint``: the joint models
    ``(damping, friction, friction_velocity, armature)`` (:mod:`torchdyn_arm.joints`).
    """
    c = lambda t: (t.detach() if detach else t).to(dtype=like.dtype, device=like.device)
    joint = (chain.damping, chain.friction, chain.friction_velocity, chain.armature)
    if chain.dim == 2:
        return tuple(c(t) for t in (chain.axes, chain.a, chain.b, chain.mass, chain.inertia, chain.gravity,
                                    chain.base, *joint))
    s = c(chain.axes)
    S = torch.zeros(*s.shape[:-1], 3, 3, dtype=s.dtype, device=s.device)
    S[..., 0, 1], S[..., 0, 2], S[..., 1, 2] = -s[..., 2], s[..., 1], -s[..., 0]
    S = S - S.transpose(-1, -2)
    F = quat.to_matrix(c(chain.rotations))
    S2 = S @ S
    E0 = F @ (torch.eye(3, dtype=s.dtype, device=s.device) + S2)
    return (E0, F @ S, -(F @ S2), s) + tuple(c(t) for t in (chain.a, chain.b, chain.mass, chain.inertia,
                                                            chain.gravity, chain.base, *joint))


# --------------------------------------------------------------------------------------------------------------
# the physics


class _Params(NamedTuple):
    a: tuple  # (n, d)
    b: tuple  # (n, d)
    mass: tuple  # (n,)
    inertia: tuple  # planar (n,), spatial (n, 3, 3)
    gravity: tuple  # (d,)
    base: tuple  # (d,)
    damping: tuple  # (n,)
    friction: tuple  # (n,)
    friction_velocity: tuple  # (n,)
    armature: tuple  # (n,)
    E: tuple  # spatial joint factors (E0, E1, E2), each (n, 3, 3); planar ()
    axes: tuple  # (n, d): the joint axes (spatial), the prismatic joints' directions (both)


def _unpack(st: Structure, P: tuple, slots=None) -> _Params:
    """``P`` (:func:`torchdyn_arm.kernels.kernel_params`) as Duals; ``slots``: seed every scalar with a unit
    tangent, in the order of ``P``'s tensors and their entries (see :func:`torchdyn_arm.algebra.tree`). An
    already unpacked ``_Params`` passes through."""
    if isinstance(P, _Params):
        return P
    T = lambda t, d: tree(t, d, slots)
    if st.kind == "planar":
        axes, a, b, m, J, g, base, *joint = P
        axes = T(axes, 2)  # seeded first: the slots follow P's order
        return _Params(T(a, 2), T(b, 2), T(m, 1), T(J, 1), T(g, 1), T(base, 1), *(T(x, 1) for x in joint), (),
                       axes)
    E0, E1, E2, axes, a, b, m, J, g, base, *joint = P
    E = (T(E0, 3), T(E1, 3), T(E2, 3))
    axes = T(axes, 2)
    a, b, m, J, g, base = T(a, 2), T(b, 2), T(m, 1), T(J, 3), T(g, 1), T(base, 1)
    return _Params(a, b, m, J, g, base, *(T(x, 1) for x in joint), E, axes)


class _Kin(NamedTuple):
    """Per-link results of the forward recursion (world frame): joint points p_i (link i's frame origin) and
    their velocities ṗ_i (None for a fixed base joint), COMs r_i and ṙ_i, angular velocities (planar θ̇_i,
    spatial Ω_i; None before the first revolute joint), rotations (planar (cos θ, sin θ), spatial 3×3 rows),
    world joint axes z_i and ż_i (spatial, and planar prismatic joints' directions; None where zero or
    unused), and the tip point. Without velocities, pd, rd, w, zd are None entries."""

    p: list
    pd: list
    r: list
    rd: list
    w: list
    rot: list
    z: list
    zd: list
    tip: tuple


def _kinematics(st: Structure, K: _Params, q, v=None) -> _Kin:
    """The forward recursion at ``q`` (n Duals); without ``v`` the velocity entries are None."""
    n = st.n
    out = _Kin([], [], [], [], [], [], [], [], None)
    p, pd = K.base, None
    moving = lambda w, x: None if w is None else (scale(w, perp(x)) if st.kind == "planar" else cross(w, x))

    def slide(i, z, zd):  # a prismatic joint: its link's frame moves by q_i z_i, at q̇_i z_i + q_i ż_i
        nonlocal p, pd
        p = add(p, scale(q[i], z))
        if v is not None:
            rate = scale(v[i], z) if zd is None else add(scale(v[i], z), scale(q[i], zd))
            pd = add_any(pd, rate)

    if st.kind == "planar":
        th = w = None
        c, s = 1.0, 0.0
        for i in range(n):
            z = zd = None
            if st.slides(i):  # the link keeps its angle; slides along R s_i
                z = (c * K.axes[i][0] - s * K.axes[i][1], s * K.axes[i][0] + c * K.axes[i][1])
                zd = moving(w, z) if v is not None else None
                slide(i, z, zd)
            else:
                th = q[i] if th is None else th + q[i]
                c, s = cos(th), sin(th)
                if v is not None:
                    w = v[i] if w is None else w + v[i]
            ab = add(K.a[i], K.b[i])
            ra = (c * K.a[i][0] - s * K.a[i][1], s * K.a[i][0] + c * K.a[i][1])
            rab = (c * ab[0] - s * ab[1], s * ab[0] + c * ab[1])
            rd = None
            if v is not None:
                rd = add_any(pd, moving(w, ra))
            for lst, x in zip(out[:8], (p, pd, add(p, ra), rd, w, (c, s), z, zd), strict=True):
                lst.append(x)
            p = add(p, rab)
            if v is not None:
                pd = add_any(pd, moving(w, rab))
        return out._replace(tip=p)
    E0, E1, E2 = K.E
    R = Om = None
    for i in range(n):
        if st.slides(i):  # R_i = R_{i-1} F_i (= E0 + E2 at q = 0)
            E = tuple(tuple(E0[i][r][k] + E2[i][r][k] for k in range(3)) for r in range(3))
        else:
            c, s = cos(q[i]), sin(q[i])
            E = tuple(tuple(E0[i][r][k] + s * E1[i][r][k] + c * E2[i][r][k] for k in range(3)) for r in range(3))
        R = E if R is None else matmul(R, E)  # R_i = R_{i-1} F_i S_i(q_i)
        z = matvec(R, K.axes[i])
        ra, rab = matvec(R, K.a[i]), matvec(R, add(K.a[i], K.b[i]))
        zd = rd = None
        if v is not None:
            zd = moving(Om, z)  # z_i turns with link i-1
        if st.slides(i):
            slide(i, z, zd)
        elif v is not None:
            Om = scale(v[i], z) if Om is None else add(Om, scale(v[i], z))
        if v is not None:
            rd = add_any(pd, moving(Om, ra))
        for lst, x in zip(out[:8], (p, pd, add(p, ra), rd, Om, R, z, zd), strict=True):
            lst.append(x)
        p = add(p, rab)
        if v is not None:
            pd = add_any(pd, moving(Om, rab))
    return out._replace(tip=p)


def _link_point(st: Structure, kin: _Kin, link: int, point):
    """World position of ``point`` (link frame, offset from the COM; None: the COM) on ``link``."""
    r, R = kin.r[link], kin.rot[link]
    if point is None:
        return r
    if st.kind == "planar":
        c, s = R
        return (r[0] + c * point[0] - s * point[1], r[1] + s * point[0] + c * point[1])
    return add(r, matvec(R, point))


def _loads(st: Structure, K: _Params, kin: _Kin, wv, gravity: bool = True) -> list:
    """Per link, the forces acting on it: ``(world point, world force, world torque or None)``: gravity at the
    COM (unless ``gravity=False``), then the wrenches (:func:`torchdyn_arm.structure.wrench_entries` of ``wv``)."""
    loads = [[(kin.r[i], scale(K.mass[i], K.gravity), None)] if gravity else [] for i in range(st.n)]
    for link, f, t, pt in wrench_entries(st, wv):
        loads[link].append((_link_point(st, kin, link, pt), f, t))
    return loads


def _joint_force(K: _Params, j: int, v):
    """Joint j's damping and friction force at velocity ``v`` (:func:`torchdyn_arm.joints.friction_force`)."""
    return friction_force(K.damping[j], K.friction[j], K.friction_velocity[j], v)


def dynamics_terms(st: Structure, P, q, v, tau=None, wv=(), momentum_only: bool = False, gravity: bool = True,
                   damping: bool = True, kin=None, totals: bool = False):
    """``(A, B)`` with ``A = ∂L/∂q + F`` (``F = τ + Σ Yᵀ F_ext + F_joint(q̇)``, the joints' damping and friction)
    and ``B = ∂L/∂q̇ = M q̇`` (rotor inertia included), lists of n
    :class:`~torchdyn_arm.algebra.Dual`. ``P``: :func:`torchdyn_arm.kernels.kernel_params`; ``q``, ``v``:
    sequences of n Duals; ``tau``: ``(..., n)`` tensor or None; ``wv``:
    :func:`torchdyn_arm.structure.wrench_values`. ``momentum_only`` computes B alone (A is None);
    ``gravity=False`` / ``damping=False`` leave those terms (damping: the joints' forces) out of A; ``v`` None:
    a body at rest, A is the generalized force alone (no velocity terms; B is None). ``kin``: the kinematics to
    use instead of ``_kinematics`` (a moving base's, :mod:`torchdyn_arm.fused_floating`); ``totals``: also return the
    chain's whole linear momentum and its angular momentum about the first joint, ``(A, B, P, Λ)``."""
    n, planar = st.n, st.kind == "planar"
    K = _unpack(st, P)
    if kin is None:
        kin = _kinematics(st, K, q, v)
    still = v is None  # no velocity: A holds the generalized forces alone, B is None
    if still:
        mom = ang = None
    else:
        mom = [scale(K.mass[i], kin.rd[i]) for i in range(n)]  # linear momenta m_i ṙ_i
    if still or planar:  # J_i θ̇_i (None: a link that does not turn)
        ang = None if still else [None if kin.w[i] is None else K.inertia[i] * kin.w[i] for i in range(n)]
    else:  # R_i J_i R_iᵀ Ω_i
        ang = []
        for i in range(n):
            if kin.w[i] is None:
                ang.append(None)
                continue
            R, wb = kin.rot[i], tmatvec(kin.rot[i], kin.w[i])
            ang.append(matvec(R, tuple(dot(K.inertia[i][r], wb) for r in range(3))))
    loads = None if momentum_only else _loads(st, K, kin, wv, gravity)
    A, B = [None] * n, [None] * n
    Psum = Lam = Fsum = N = None  # subtree sums: momentum, angular momentum about p_j, force, moment about p_j
    for j in reversed(range(n)):
        pj = kin.p[j]
        if j < n - 1:  # move the moments of the subtree beyond joint j+1 from p_{j+1} to p_j
            arm = sub(kin.p[j + 1], pj)
            if not still:
                Lam = add_any(Lam, cross(arm, Psum))
            if not momentum_only and Fsum is not None:
                N = add_any(N, cross(arm, Fsum))
        slides = st.slides(j)
        if not still:
            Lam = add_any(Lam, add_any(cross(sub(kin.r[j], pj), mom[j]), ang[j]))
            Psum = mom[j] if Psum is None else add(Psum, mom[j])
            own = dot(kin.z[j], Psum) if slides else Lam if planar else dot(kin.z[j], Lam)  # z_j · P_j, z_j · Λ_j
            B[j] = add_any(own, rotor_momentum(K.armature[j], v[j]))
        if momentum_only:
            continue
        for x, f, t in loads[j]:
            N = add_any(N, add_any(cross(sub(x, pj), f), t))
            Fsum = f if Fsum is None else add(Fsum, f)
        pd = kin.pd[j]
        if slides:  # a prismatic joint: the subtree's force along z_j, ∂T/∂q_j = ż_j · P_j
            a = None if Fsum is None else dot(kin.z[j], Fsum)
            if kin.zd[j] is not None and not still:
                a = add_any(a, dot(kin.zd[j], Psum))
        elif planar:  # ∂T/∂q_j = -ṗ_j × P_j
            a = N if pd is None else add_any(N, -cross(pd, Psum))
        else:  # ∂T/∂q_j = ż_j · Λ_j + (ṗ_j × z_j) · P_j
            z = kin.z[j]
            a = None if N is None else dot(z, N)
            if pd is not None:
                a = add_any(a, dot(cross(pd, z), Psum))
            if kin.zd[j] is not None:
                a = add_any(a, dot(kin.zd[j], Lam))
        if damping and not still:
            a = add_any(a, _joint_force(K, j, v[j]))
        if tau is not None:
            a = add_any(a, Dual(tau[j]))
        A[j] = Dual(torch.zeros_like(kin.r[j][0].v)) if a is None else a
    out = (None if momentum_only else A), (None if still else B)
    return (*out, Psum, Lam) if totals else out


def mass_matrix(st: Structure, P, q):
    """``M(q)`` as a list of rows of tensors by the composite-rigid-body algorithm in the world frame, about
    the base point ``o`` (``q``: n tangent-free Duals).

    With the subtree of link i lumped into one body (mass ``m``, first moment ``h = Σ m_k (r_k - o)``,
    rotational inertia ``I = Σ R_k J_k R_kᵀ + m_k [r_k - o]×ᵀ[r_k - o]×`` about ``o``), the momentum it gets
    from joint i's unit twist (angular ``z_i``, velocity of the point ``o`` ``u_i = (p_i - o) × z_i``) is
    ``P = m u_i + z_i × h`` and ``L = I z_i + h × u_i``; ``M_ij = z_j · L + u_j · P`` for ``j ≤ i``.
    Plus the rotor inertia on the diagonal. O(n²) dot products, with a smaller trace than n forward-mode
    tangents of ``B = M q̇``."""
    n, planar = st.n, st.kind == "planar"
    K = _unpack(st, P)
    kin = _kinematics(st, K, q)
    rel = lambda x: sub(x, K.base)
    z, u = [], []  # per joint its unit twist at o: angular z (None: a prismatic joint), linear u
    for j in range(n):
        pj = rel(kin.p[j])
        if st.slides(j):  # a translation along z_j
            z.append(None)
            u.append(kin.z[j])
        elif planar:  # z = e_z (scalar 1), u = e_z × (o - p) = (p_y, -p_x)
            z.append(None)
            u.append((pj[1], -pj[0]))
        else:
            z.append(kin.z[j])
            u.append(cross(pj, kin.z[j]))
    M = [[None] * n for _ in range(n)]
    m = h = inertia = None
    for i in reversed(range(n)):
        r, mi = rel(kin.r[i]), K.mass[i]
        if planar:
            Ii = K.inertia[i] + mi * dot(r, r)
        else:
            R = kin.rot[i]
            RJ = matmul(R, K.inertia[i])
            Iw = [[dot(RJ[a], R[b]) for b in range(3)] for a in range(3)]  # R J Rᵀ
            rr = dot(r, r)
            Ii = [[Iw[a][b] + mi * ((rr if a == b else 0.0) - r[a] * r[b]) for b in range(3)]
                  for a in range(3)]
        hi = scale(mi, r)
        m = mi if m is None else m + mi
        h = hi if h is None else add(h, hi)
        if planar:
            inertia = Ii if inertia is None else inertia + Ii
        else:
            inertia = Ii if inertia is None else [[inertia[a][b] + Ii[a][b] for b in range(3)] for a in range(3)]
        if st.slides(i):  # the subtree translating along z_i: P = m z_i, L = h × z_i
            Pm, L = scale(m, u[i]), cross(h, u[i])
        elif planar:
            Pm = add(scale(m, u[i]), perp(h))
            L = inertia + cross(h, u[i])
        else:
            Pm = add(scale(m, u[i]), cross(z[i], h))
            L = add(tuple(dot(inertia[a], z[i]) for a in range(3)), cross(h, u[i]))
        for j in range(i + 1):  # M_ij = ω_j · L + u_j · P (a prismatic joint's twist has no ω)
            Mij = dot(u[j], Pm) if st.slides(j) else (L if planar else dot(z[j], L)) + dot(u[j], Pm)
            if i == j:  # the rotor's inertia
                Mij = Mij + K.armature[i]
            M[i][j] = M[j][i] = _batched(Mij.v, q)
    return M


def _batched(x: torch.Tensor, q) -> torch.Tensor:
    """``x`` broadcast to the batch of ``q`` (n Duals): an entry that only parameters fix (two sliding joints'
    coupling ``m z_i · z_j``) is a 0-d tensor otherwise."""
    return x if x.dim() > 0 else x + torch.zeros_like(q[0].v)


def inverse_dynamics(st: Structure, P, q, v, a=None, wv=(), damping: bool = True):
    """``τ = M q̈ + C q̇ + G - F_joint(q̇) - Σ Yᵀ F`` (n tensors) by the recursive Newton–Euler algorithm in the
    world frame (``M`` with the rotor inertia): ``q``, ``v``, ``a`` (None: zero) n tangent-free Duals / tensors;
    ``damping=False`` leaves the joints' forces out.

    Forward: angular velocities ``ω_i`` (from ``_kinematics``), accelerations ``α_i = α_{i-1} + z_i q̈_i +
    ż_i q̇_i`` and point accelerations ``a(x) = a(p_i) + α_i × (x - p_i) + ω_i × (ẋ - ṗ_i)`` from the base's
    ``a(p_1) = -g`` (gravity as a fictitious base acceleration); per link ``f_i = m_i a(r_i)`` and the moment
    about its COM ``n_i = I_i α_i + ω_i × I_i ω_i`` (``I_i = R_i J_i R_iᵀ``). Backward: the subtree's force and
    moment about ``p_j`` (the external wrenches subtracted), ``τ_j = z_j · N_j``. About half the trace of a
    dual pass ``d/dt (M q̇) - ∂L/∂q`` of :func:`dynamics_terms`, so it compiles much faster."""
    n, planar = st.n, st.kind == "planar"
    K = _unpack(st, P)
    q = [x if isinstance(x, Dual) else Dual(x) for x in q]
    v = [x if isinstance(x, Dual) else Dual(x) for x in v]
    a = None if a is None else [x if isinstance(x, Dual) else Dual(x) for x in a]
    kin = _kinematics(st, K, q, v)
    acc_p = scale(-1.0, K.gravity)
    f, nm = [], []
    alpha = None
    for i in range(n):
        w = kin.w[i]
        if st.slides(i):  # the frame slides: a(p_i) gains q̈_i z_i and the Coriolis term 2 q̇_i ω × z_i (in the
            # spatial recursion one of the two came with the velocity difference of the step to p_i)
            if a is not None:
                acc_p = add(acc_p, scale(a[i], kin.z[i]))
            if kin.zd[i] is not None:
                acc_p = add(acc_p, scale((2.0 if planar else 1.0) * v[i], kin.zd[i]))
        if planar:
            if a is not None and not st.slides(i):
                alpha = a[i] if alpha is None else alpha + a[i]
            arm = sub(kin.r[i], kin.p[i])
            acc_r = acc_p if w is None else add(acc_p, scale(-(w * w), arm))
            if alpha is not None:
                acc_r = add(acc_r, scale(alpha, perp(arm)))
            nm.append(None if alpha is None else K.inertia[i] * alpha)
        else:
            z, R = kin.z[i], kin.rot[i]
            if not st.slides(i):
                da = None if a is None else scale(a[i], z)
                if kin.zd[i] is not None:
                    da = add_any(da, scale(v[i], kin.zd[i]))
                alpha = add_any(alpha, da)
            acc_r = acc_p
            if w is not None:
                rel_v = kin.rd[i] if kin.pd[i] is None else sub(kin.rd[i], kin.pd[i])
                acc_r = add(acc_p, cross(w, rel_v))
            if alpha is not None:
                acc_r = add(acc_r, cross(alpha, sub(kin.r[i], kin.p[i])))
            inertia = lambda x, R=R, J=K.inertia[i]: matvec(R, tuple(dot(J[r], tmatvec(R, x)) for r in range(3)))
            mom = None if w is None else cross(w, inertia(w))
            nm.append(mom if alpha is None else add_any(inertia(alpha), mom))
        f.append(scale(K.mass[i], acc_r))
        if i < n - 1:  # a(p_{i+1}) of the point of link i where p_{i+1} is
            nxt = kin.p[i + 1]
            arm = sub(nxt, kin.p[i])
            if planar:
                if w is not None:
                    acc_p = add(acc_p, scale(-(w * w), arm))
                if alpha is not None:
                    acc_p = add(acc_p, scale(alpha, perp(arm)))
            else:
                if w is not None:
                    rel_v = kin.pd[i + 1] if kin.pd[i] is None else sub(kin.pd[i + 1], kin.pd[i])
                    acc_p = add(acc_p, cross(w, rel_v))
                if alpha is not None:
                    acc_p = add(acc_p, cross(alpha, arm))
    loads = _loads(st, K, kin, wv, gravity=False)
    tau = [None] * n
    F = N = None
    for j in reversed(range(n)):
        pj = kin.p[j]
        if j < n - 1:
            N = add_any(N, cross(sub(kin.p[j + 1], pj), F))
        N = add_any(N, add_any(cross(sub(kin.r[j], pj), f[j]), nm[j]))
        F = f[j] if F is None else add(F, f[j])
        for x, fe, te in loads[j]:  # external wrenches act against the inertial forces
            ext = add_any(cross(sub(x, pj), fe), te)
            N = add_any(N, -ext if planar else scale(-1.0, ext))
            F = sub(F, fe)
        if st.slides(j):  # the force along the sliding axis
            t = dot(kin.z[j], F)
        else:
            t = N if planar else dot(kin.z[j], N)
        if damping:
            t = t - _joint_force(K, j, v[j])
        if a is not None:  # the rotor's inertia
            t = t + K.armature[j] * a[j]
        tau[j] = _batched(t.v, q)
    return tau


def forward_dynamics(st: Structure, P, q, v, tau=None, wv=(), M=None):
    """``q̈ = M⁻¹ (A - (∂B/∂q) q̇)`` (Euler–Lagrange: ``d/dt ∂L/∂q̇ - ∂L/∂q = F``) as n tensors. ``q``: n Duals,
    ``v``: n tensors."""
    n = st.n
    if M is None:
        M = mass_matrix(st, P, q)
    qd = [Dual(q[i].v, (v[i],)) for i in range(n)]  # one tangent: the direction q̇
    A, B = dynamics_terms(st, P, qd, [Dual(x) for x in v], tau, wv)
    return solve(M, [A[i].v - B[i].tangent(0) for i in range(n)])


def _residual(st, P, Q0, Pk, z, tau, wv, h):
    """DEL residual ``r = p0 + (h/2) A(q̄, v) - B(q̄, v)`` and ``p1 = (h/2) A + B`` (lists of Duals) at ``q1 = z``
    (Duals: tangents give ∂r/∂q1); the general form is :func:`torchdyn_arm.discrete.del_residual`, which this
    equals (tested)."""
    qm = [0.5 * (Q0[i] + z[i]) for i in range(st.n)]
    v = [(z[i] - Q0[i]) / h for i in range(st.n)]
    A, B = dynamics_terms(st, P, qm, v, tau, wv)
    return [Pk[i] + (0.5 * h) * A[i] - B[i] for i in range(st.n)], [(0.5 * h) * A[i] + B[i] for i in range(st.n)]


def del_step(st: Structure, P, q0, p0, tau, wv, h: float, iters: int, stack: bool = True):
    """One forced midpoint DEL step in column layout: ``q0, p0, tau (n, B)`` → ``(q1, p1 (n, B), scaled
    residual (B,))``. The state may also be lists of n ``(B,)`` rows, and ``stack=False`` returns lists (a
    caller chaining steps in one graph then materializes nothing between them).

    Warm start ``q0 + h q̇ + h²/2 q̈`` (``q̇ = M⁻¹ p0``), then ``iters`` Newton iterations with the exact
    Jacobian ``∂r/∂q1`` from one dual pass each; no data-dependent control flow.
    """
    n = st.n
    Q0, Pk = entries(q0, n), entries(p0, n)
    M = mass_matrix(st, P, Q0)
    v0 = solve(M, [x.v for x in Pk])
    acc = forward_dynamics(st, P, Q0, v0, tau, wv, M)
    z = [Q0[i].v + h * v0[i] + (0.5 * h * h) * acc[i] for i in range(n)]
    for _ in range(iters):
        r, _ = _residual(st, P, Q0, Pk, seed(z, n), tau, wv, h)
        dz = solve([[r[i].tangent(j) for j in range(n)] for i in range(n)], [x.v for x in r])
        z = [z[i] - dz[i] for i in range(n)]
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
    (:func:`torchdyn_arm.fused_core.mass_kernel`): ``q̇ = M⁻¹ p0``, ``q̈ = M⁻¹ (τ - b)`` with ``b`` the recursive
    Newton–Euler bias (damping and wrenches included)."""
    n = st.n
    Mr = [[M[:, i, j] for j in range(n)] for i in range(n)]
    v0 = solve(Mr, list(p0.unbind(0)))
    b = inverse_dynamics(st, P, entries(q0, n), v0, None, wv)
    acc = solve(Mr, [-b[i] if tau is None else tau[i] - b[i] for i in range(n)])
    return torch.stack([q0[i] + h * v0[i] + (0.5 * h * h) * acc[i] for i in range(n)])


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
    from .fused_core import mass_kernel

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
    K = _unpack(st, P, (iter(range(2 * n, k)), k)) if params else P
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
    K = _unpack(st, P)
    Q, V = entries(q, n), entries(v, n)
    _, B = dynamics_terms(st, P, Q, V, momentum_only=True)
    kin = _kinematics(st, K, Q, V)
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
