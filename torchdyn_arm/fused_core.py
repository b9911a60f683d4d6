"""The chain's public core calls as kernels: kinematics, the kinematic Jacobian, the mass matrix, the Lagrangian
gradient and the dynamics as straight-line code built from :mod:`torchdyn_arm.algorithms` (the same recursions,
dual numbers and unrolled solves as the DEL step).

:mod:`torchdyn_arm.calls` runs them, from a package compiled ahead of time by :mod:`torchdyn_arm.aot` or as the
same code eagerly on tensors (which autograd differentiates); this module holds the kernels alone. The
Jacobian-form formulation (``M = Kᵀ M̄ K``, ``∂T/∂q`` from ``K̇``) is their oracle in ``tests/oracles.py``.

Layout: the kernels take the state in column layout, ``(n, B)`` per argument (one ``(B,)`` row per joint,
which is what the unrolled code indexes), and return the public shapes with the batch flattened to ``B``.
"""

from __future__ import annotations

import warnings

import torch

from .algebra import Dual, cos, cross, entries, qmul, sin, solve, stack_entries, sub, tmatvec, tree
from .algorithms.crba import mass_kernel
from .algorithms.kinematics import kinematics
from .algorithms.lagrangian import dynamics_terms
from .algorithms.model import unpack
from .algorithms.rnea import inverse_dynamics
from .joints import friction_force

__all__ = ["joints_kernel", "fk_kernel", "jacobian_kernel", "kinematics_kernel", "mass_kernel",
           "lagrangian_kernel", "solve_kernel", "forward_dynamics_plan", "inverse_dynamics_kernel", "force_kernel",
           "quaternion_factors"]


# --------------------------------------------------------------------------------------------------------------
# kernels: ``kernel(st, P, X, wv, *flags)`` with ``X`` the column-layout tensor arguments (``(n, B)``, or None),
# ``wv`` the wrench values and ``flags`` static bools; every static setting is baked into the package


def joints_kernel(st, P, X, wv):
    """Joint positions and the tip, ``(B, n + 1, d)``; ``X = (q,)``."""
    (q,) = X
    kin = kinematics(st, unpack(st, P), entries(q, st.n))
    return stack_entries([*kin.p, kin.tip], torch.zeros_like(q[0]))


def _partial_sums(st, xs):
    """Per link, the sum of ``xs`` over the joints that support it (its parent's sum plus its own)."""
    out = []
    for i, x in enumerate(xs):
        k = st.parent(i)
        out.append(x if k < 0 else out[k] + x)
    return out


def fk_kernel(st, P, X, wv):
    """COM positions ``(B, n, d)`` and orientations: planar absolute angles ``(B, n)``, spatial link quaternions
    ``(B, n, 4)`` by the recursion ``Q_i = Q_k (cos(q_i/2) F_i + sin(q_i/2) F_i [0; s_i])`` (``k`` the parent) as
    in the general code. ``X = (q,)`` planar, ``(q, QF)`` spatial (``QF``: :func:`quaternion_factors`)."""
    n, q = st.n, X[0]
    Q = entries(q, n)
    kin = kinematics(st, unpack(st, P), Q)
    com = stack_entries(kin.r)
    if st.kind == "planar":  # θ_i: the revolute joints' partial sums
        zero = torch.zeros_like(q[0])
        turns = [Dual(zero) if st.slides(i) else Q[i] for i in range(n)]
        return com, stack_entries([zero + x.v for x in _partial_sums(st, turns)])
    Fq = tree(X[1], 3)
    out = []
    for i in range(n):
        if st.slides(i):  # no turn: the joint frame's fixed rotation F_i
            local = tuple(Fq[i][0][k] for k in range(4))
        else:
            c, s = cos(0.5 * Q[i]), sin(0.5 * Q[i])
            local = tuple(c * Fq[i][0][k] + s * Fq[i][1][k] for k in range(4))
        parent = st.parent(i)
        out.append(local if parent < 0 else qmul(out[parent], local))
    return com, stack_entries(out)


def _screws(st, kin):
    """The kinematic Jacobian as rows of entries (Duals or numbers): per link i its ``w`` rows ``[ṙ_i (world);
    θ̇_i]`` (planar) or ``[ṙ_i (world); ω_i (body)]`` (spatial), column j joint j's screw at the COM — zero
    unless joint j supports link i (:meth:`~torchdyn_arm.structure.Structure.supports`: ``j <= i`` in a chain)."""
    n = st.n
    w = 3 if st.kind == "planar" else 6
    rows = []
    for i in range(n):
        cols, moved = [], st.supports(i)
        for j in range(n):
            if j not in moved:
                cols.append([0.0] * w)
                continue
            arm = sub(kin.r[i], kin.p[j])
            if st.slides(j):  # z_j, no turn
                cols.append([*kin.z[j]] + [0.0] * (w - len(kin.z[j])))
            elif st.kind == "planar":  # e_z × (r_i - p_j), 1
                cols.append([-arm[1], arm[0], 1.0])
            else:  # z_j × (r_i - p_j), R_iᵀ z_j
                z = kin.z[j]
                cols.append([*cross(z, arm), *tmatvec(kin.rot[i], z)])
        rows.extend([c[k] for c in cols] for k in range(w))
    return rows


def jacobian_kernel(st, P, X, wv):
    """All-link kinematic Jacobian ``(B, w n, n)``, rows per link ``[ṙ_i (world); θ̇_i]`` (planar) or
    ``[ṙ_i (world); ω_i (body)]`` (spatial), column j joint j's screw at the COM (zero unless joint j supports
    link i). ``X = (q,)``."""
    (q,) = X
    kin = kinematics(st, unpack(st, P), entries(q, st.n))
    return stack_entries(_screws(st, kin), torch.zeros_like(q[0]))


def kinematics_kernel(st, P, X, wv, jacobian: bool = True, rates: bool = False):
    """The links' poses from the forward recursion — rotations link → world ``(B, n, d, d)``, COM positions
    ``(B, n, d)``, the joint positions with the tip ``(B, n + 1, d)`` — then (``jacobian``) ``K`` ``(B, w n, n)``
    (as :func:`jacobian_kernel`) and (``rates``) its time derivative ``K̇`` along ``q̇``: the recursion runs at
    ``q + ε q̇`` in dual numbers and the ε parts of the Jacobian's entries are ``K̇``. ``X = (q, q̇ or None)``."""
    q, v = X
    Q = tuple(Dual(q[i], (v[i],)) for i in range(st.n)) if rates else entries(q, st.n)
    kin = kinematics(st, unpack(st, P), Q)
    zero = torch.zeros_like(q[0])
    rot = [[[c, -s], [s, c]] for c, s in kin.rot] if st.kind == "planar" else kin.rot
    out = tuple(stack_entries(x, zero) for x in (rot, kin.r, [*kin.p, kin.tip]))
    if not jacobian:
        return out
    rows = _screws(st, kin)
    out = (*out, stack_entries(rows, zero))
    if not rates:
        return out
    return (*out, stack_entries([[x.tangent(0) if isinstance(x, Dual) else 0.0 for x in row]
                                                for row in rows], zero))


def lagrangian_kernel(st, P, X, wv, momentum_only: bool = False):
    """``(∂L/∂q, ∂L/∂q̇)`` ``(B, 2, n)``, or ``∂L/∂q̇ = M q̇`` alone ``(B, n)`` (rotor inertia included; no joint
    forces): :func:`torchdyn_arm.algorithms.lagrangian.dynamics_terms`. ``X = (q, q̇)``."""
    q, v = X
    A, B = dynamics_terms(st, P, entries(q, st.n), entries(v, st.n), momentum_only=momentum_only, damping=False)
    return stack_entries(B) if momentum_only else stack_entries([A, B])


def solve_kernel(st, P, X, wv):
    """``q̈ = M⁻¹ (τ + F_joint(q̇) - b)`` ``(B, n)`` by the unrolled elimination; ``X = (M (B, n, n), b, q̇, τ or
    None)`` with ``b`` the bias forces (and wrenches) from :func:`inverse_dynamics_kernel` and ``F_joint`` the
    joints' damping and friction (:func:`torchdyn_arm.joints.friction_force`)."""
    M, b, v, tau = X
    K = unpack(st, P)
    n = st.n
    F = [friction_force(K.damping[i].v, K.friction[i].v, K.friction_velocity[i].v, v[i]) for i in range(n)]
    rhs = [F[i] - b[i] + (0.0 if tau is None else tau[i]) for i in range(n)]
    return stack_entries(solve([[M[:, i, j] for j in range(n)] for i in range(n)], rhs))


def inverse_dynamics_kernel(st, P, X, wv, damping: bool = True):
    """``M q̈ + C q̇ + G + D q̇ - Σ Yᵀ F`` ``(B, n)`` (:func:`torchdyn_arm.algorithms.rnea.inverse_dynamics`, recursive
    Newton–Euler). ``X = (q, q̇, q̈ or None)``; ``q̈`` None: zero (the bias forces ``C + G``, with
    ``damping=False`` and no wrenches)."""
    q, v, a = X
    n = st.n
    return stack_entries(inverse_dynamics(st, P, entries(q, n), list(v.unbind(0)),
                                         None if a is None else list(a.unbind(0)), wv, damping))


def force_kernel(st, P, X, wv, gravity: bool = False):
    """Generalized forces of a chain at rest ``(B, n)``: of the wrenches (``gravity=False``), or ``-G(q)``
    (``gravity=True``, no wrenches). ``X = (q,)``."""
    A, _ = dynamics_terms(st, P, entries(X[0], st.n), None, None, wv, gravity=gravity, damping=False)
    return stack_entries(A)


def quaternion_factors(chain, like: torch.Tensor, detach: bool = True) -> torch.Tensor:
    """``(n, 2, 4)``: per joint ``F_i`` and ``F_i [0; s_i]`` (wxyz), the two factors of the local rotation
    (``detach=False``: with the autograd graph of the chain's tensors)."""
    from . import quaternion as quat

    c = lambda t: (t.detach() if detach else t).to(dtype=like.dtype, device=like.device)
    F, s = c(chain.rotations), c(chain.axes)
    return torch.stack([F, quat.multiply(F, torch.cat([torch.zeros_like(s[:, :1]), s], -1))], -2)


def forward_dynamics_plan(invoke, st, P, X, wv):
    """``q̈`` ``(B, n)``: :func:`torchdyn_arm.algorithms.rnea.forward_dynamics` as three kernels,
    :func:`mass_kernel`, the bias forces with the wrenches (:func:`inverse_dynamics_kernel`) and
    :func:`solve_kernel`. Fused into one, the loop body is so large that the
    C++ compiler takes many times longer for long chains; apart they compile fast, and the mass and
    bias packages are those of ``mass_matrix`` and ``bias_forces``. ``invoke(kernel, out_shape, *args)``
    runs one kernel (:func:`torchdyn_arm.calls.run`)."""
    q, v, tau = X
    n = st.n
    plain = st._replace(wrenches=(), has_tau=False)
    M = invoke(mass_kernel, (n, n), plain, P, (q,), ())
    b = invoke(inverse_dynamics_kernel, (n,), st._replace(has_tau=False), P, (q, v, None), wv, False)
    return invoke(solve_kernel, (n,), plain._replace(has_tau=tau is not None), P, (M, b.t(), v, tau), ())


forward_dynamics_plan.plan = True


_MOVED = {"use_fused": "may_compile", "needs_grad": "needs_grad", "general_code": "eager_code",
          "COMPILE_AFTER_S": "COMPILE_AFTER_S"}


def __getattr__(name: str):
    """The dispatch names that moved to :mod:`torchdyn_arm.calls`, with a deprecation warning."""
    if name not in _MOVED:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    warnings.warn(f"torchdyn_arm.fused_core.{name} moved to torchdyn_arm.calls.{_MOVED[name]}", DeprecationWarning,
                  stacklevel=2)
    from . import calls

    return getattr(calls, _MOVED[name])
