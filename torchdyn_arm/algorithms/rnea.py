"""Inverse dynamics of a chain or kinematic tree by the recursive Newton–Euler algorithm (world frame), and
forward dynamics on it with the composite-rigid-body mass matrix."""

from __future__ import annotations

from ..algebra import Dual, add, add_any, cross, dot, matvec, perp, scale, solve, sub, tmatvec
from ..structure import Structure
from .crba import batched, mass_matrix
from .kinematics import kinematics
from .lagrangian import joint_force, link_loads
from .model import unpack

__all__ = ["inverse_dynamics", "forward_dynamics"]


def inverse_dynamics(st: Structure, P, q, v, a=None, wv=(), damping: bool = True):
    """``τ = M q̈ + C q̇ + G - F_joint(q̇) - Σ Yᵀ F`` (n tensors) by the recursive Newton–Euler algorithm in the
    world frame (``M`` with the rotor inertia): ``q``, ``v``, ``a`` (None: zero) n tangent-free Duals / tensors;
    ``damping=False`` leaves the joints' forces out.

    Forward, each link from its parent k: angular velocities ``ω_i`` (from ``kinematics``), accelerations
    ``α_i = α_k + z_i q̈_i + ż_i q̇_i`` and point accelerations ``a(x) = a(p_i) + α_i × (x - p_i) + ω_i × (ẋ - ṗ_i)``
    from the base's ``a = -g`` (gravity as a fictitious base acceleration); per link ``f_i = m_i a(r_i)`` and the moment
    about its COM ``n_i = I_i α_i + ω_i × I_i ω_i`` (``I_i = R_i J_i R_iᵀ``). Backward: the subtree's force and
    moment about ``p_j`` (the external wrenches subtracted), ``τ_j = z_j · N_j``. About half the trace of a
    dual pass ``d/dt (M q̇) - ∂L/∂q`` of :func:`dynamics_terms`, so it compiles much faster."""
    n, planar = st.n, st.kind == "planar"
    K = unpack(st, P)
    q = [x if isinstance(x, Dual) else Dual(x) for x in q]
    v = [x if isinstance(x, Dual) else Dual(x) for x in v]
    a = None if a is None else [x if isinstance(x, Dual) else Dual(x) for x in a]
    kin = kinematics(st, K, q, v)
    gravity = scale(-1.0, K.gravity)
    f, nm, acc, alphas = [], [], [], []  # per link: inertial force and moment, a(p_i), α_i
    for i in range(n):
        w = kin.w[i]
        k = st.parent(i)
        if k < 0:
            acc_p, alpha = gravity, None
        else:  # a(p_i) of the point of the parent link k where p_i is
            acc_p, alpha, wk = acc[k], alphas[k], kin.w[k]
            arm = sub(kin.p[i], kin.p[k])
            if planar:
                if wk is not None:
                    acc_p = add(acc_p, scale(-(wk * wk), arm))
                if alpha is not None:
                    acc_p = add(acc_p, scale(alpha, perp(arm)))
            else:
                if wk is not None:
                    rel_v = kin.pd[i] if kin.pd[k] is None else sub(kin.pd[i], kin.pd[k])
                    acc_p = add(acc_p, cross(wk, rel_v))
                if alpha is not None:
                    acc_p = add(acc_p, cross(alpha, arm))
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
        acc.append(acc_p)
        alphas.append(alpha)
    loads = link_loads(st, K, kin, wv, gravity=False)
    tau = [None] * n
    sums = [None] * n  # per link, its subtree's force and moment about p_j
    for j in reversed(range(n)):
        pj = kin.p[j]
        F = N = None
        for c in st.children(j):
            Fc, Nc = sums[c]
            N = add_any(add_any(N, Nc), cross(sub(kin.p[c], pj), Fc))
            F = Fc if F is None else add(F, Fc)
        N = add_any(N, add_any(cross(sub(kin.r[j], pj), f[j]), nm[j]))
        F = f[j] if F is None else add(F, f[j])
        for x, fe, te in loads[j]:  # external wrenches act against the inertial forces
            ext = add_any(cross(sub(x, pj), fe), te)
            N = add_any(N, -ext if planar else scale(-1.0, ext))
            F = sub(F, fe)
        sums[j] = (F, N)
        if st.slides(j):  # the force along the sliding axis
            t = dot(kin.z[j], F)
        else:
            t = N if planar else dot(kin.z[j], N)
        if damping:
            t = t - joint_force(K, j, v[j])
        if a is not None:  # the rotor's inertia
            t = t + K.armature[j] * a[j]
        tau[j] = batched(t.v, q)
    return tau


def forward_dynamics(st: Structure, P, q, v, tau=None, wv=(), M=None):
    """``q̈ = M⁻¹ (τ - b)`` (n tensors) with ``b`` the bias of :func:`inverse_dynamics` at ``q̈ = 0`` (Coriolis,
    gravity, the joints' forces and the wrenches) and ``M`` the composite-rigid-body mass matrix
    (:func:`torchdyn_arm.algorithms.crba.mass_matrix`, or its rows given). ``q``: n Duals, ``v``: n tensors,
    ``tau``: n rows or None."""
    if M is None:
        M = mass_matrix(st, P, q)
    b = inverse_dynamics(st, P, q, v, None, wv)
    return solve(M, [-b[i] if tau is None else tau[i] - b[i] for i in range(st.n)])
