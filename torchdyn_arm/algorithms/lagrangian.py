"""The Lagrangian gradient of a chain or kinematic tree by subtree sums, O(n), in the world frame.

With ``ξ_j`` the screw of joint j (axis ``z_j`` through ``p_j``) and ``h_i`` the spatial momentum of link i
(linear ``m_i ṙ_i``, angular ``R_i J_i ω_i`` about its COM), summed over the subtree ``i ≥ j`` into the linear
momentum ``P_j`` and the angular momentum ``Λ_j`` about ``p_j`` (a link's subtree: itself and its children's
subtrees, :meth:`~torchdyn_arm.structure.Structure.children`):

- ``∂L/∂q̇_j = z_j · Λ_j`` (= (M q̇)_j; a prismatic joint: ``z_j · P_j``), plus the rotor's ``a_j q̇_j``;
- ``∂T/∂q_j = ż_j · Λ_j + (ṗ_j × z_j) · P_j`` (from ``∂T/∂q_j = Σ_{i≥j} h_iᵀ [V_j, ξ_j]``; planar:
  ``-ṗ_j × P_j``; prismatic: ``ż_j · P_j``);
- generalized forces (gravity, external forces at points, pure torques): ``z_j · N_j`` with ``N_j`` the moment
  about ``p_j`` of all forces on the subtree (prismatic: the force along ``z_j``), and the joints' own forces
  (:mod:`torchdyn_arm.joints`).

The DEL residual's exact Jacobian comes from forward-mode differentiation of this code by
:class:`~torchdyn_arm.algebra.Dual` numbers."""

from __future__ import annotations

import torch

from ..algebra import Dual, add, add_any, cross, dot, matvec, scale, sub, tmatvec
from ..joints import friction_force, rotor_momentum
from ..structure import Structure, wrench_entries
from .kinematics import Kin, kinematics, link_point
from .model import Params, unpack

__all__ = ["link_loads", "joint_force", "dynamics_terms"]


def link_loads(st: Structure, K: Params, kin: Kin, wv, gravity: bool = True) -> list:
    """Per link, the forces acting on it: ``(world point, world force, world torque or None)``: gravity at the
    COM (unless ``gravity=False``), then the wrenches (:func:`torchdyn_arm.structure.wrench_entries` of ``wv``)."""
    loads = [[(kin.r[i], scale(K.mass[i], K.gravity), None)] if gravity else [] for i in range(st.n)]
    for link, f, t, pt in wrench_entries(st, wv):
        loads[link].append((link_point(st, kin, link, pt), f, t))
    return loads


def joint_force(K: Params, j: int, v):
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
    use instead of ``kinematics`` (a moving base's, :mod:`torchdyn_arm.fused_floating`); ``totals``: also return the
    chain's whole linear momentum and its angular momentum about the base point, ``(A, B, P, Λ)``."""
    n, planar = st.n, st.kind == "planar"
    K = unpack(st, P)
    if kin is None:
        kin = kinematics(st, K, q, v)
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
    loads = None if momentum_only else link_loads(st, K, kin, wv, gravity)
    A, B = [None] * n, [None] * n
    sums = [None] * n  # per link, its subtree's momentum, angular momentum about p_j, force, moment about p_j
    for j in reversed(range(n)):
        pj = kin.p[j]
        Psum = Lam = Fsum = N = None
        for c in st.children(j):  # the subtrees beyond joint j's children, their moments moved from p_c to p_j
            Pc, Lc, Fc, Nc = sums[c]
            arm = sub(kin.p[c], pj)
            if not still:
                Lam = add_any(add_any(Lam, Lc), cross(arm, Pc))
                Psum = Pc if Psum is None else add(Psum, Pc)
            if not momentum_only:
                N = add_any(N, Nc)
                if Fc is not None:
                    N = add_any(N, cross(arm, Fc))
                    Fsum = Fc if Fsum is None else add(Fsum, Fc)
        slides = st.slides(j)
        if not still:
            Lam = add_any(Lam, add_any(cross(sub(kin.r[j], pj), mom[j]), ang[j]))
            Psum = mom[j] if Psum is None else add(Psum, mom[j])
            own = dot(kin.z[j], Psum) if slides else Lam if planar else dot(kin.z[j], Lam)  # z_j · P_j, z_j · Λ_j
            B[j] = add_any(own, rotor_momentum(K.armature[j], v[j]))
        if momentum_only:
            sums[j] = (Psum, Lam, None, None)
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
            a = add_any(a, joint_force(K, j, v[j]))
        if tau is not None:
            a = add_any(a, Dual(tau[j]))
        A[j] = Dual(torch.zeros_like(kin.r[j][0].v)) if a is None else a
        sums[j] = (Psum, Lam, Fsum, N)
    out = (None if momentum_only else A), (None if still else B)
    if not totals:
        return out
    Psum = Lam = None  # the roots' subtrees, about the base point
    for c in st.children(-1):
        Pc, Lc = sums[c][:2]
        Lam = add_any(Lam, Lc)
        if st.slides(c):  # a revolute root's joint is the base point; a sliding one has moved off it
            Lam = add_any(Lam, cross(sub(kin.p[c], K.base), Pc))
        Psum = Pc if Psum is None else add(Psum, Pc)
    return (*out, Psum, Lam)
