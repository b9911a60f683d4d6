"""The fused DEL step of a free rigid body (:class:`~torchdyn_arm.RigidBody`): the group step of
:mod:`torchdyn_arm.floating` as straight-line elementwise code, compiled like the chain kernels of
:mod:`torchdyn_arm.fused`.

The rotation's residual is :func:`torchdyn_arm.residual.del_residual` with the attitude's midpoint rule
(:func:`torchdyn_arm.residual.rotation`, which the general code runs on tensors too; tests hold the two paths
equal to ~1e-12): ``q = [r, Q]``, ``p = [p_r (world), p_ω (body)]``, the
midpoint rule on the group with the geodesic midpoint attitude. With ``Δ = Q_k† Q_{k+1} = [s; u]``:

- translation is linear: ``r_{k+1} = r_k + (h/m) (p_r + (h/2)(m g + f))`` in closed form (``f``: the world
  forces, which do not depend on the attitude);
- rotation: ``r_ω(Δ) = p_ω + c_0(a, b) = 0`` with ``a = h τ_body(Q̄)`` (torques, and moments of forces applied at
  body points, at the midpoint attitude), ``b = 2 J u`` and ``c_0`` the pullback of :mod:`torchdyn_arm.attitude`.
  Three unknowns; Newton on ``Δ ← Δ ⊗ exp(δφ)`` (the integrator's retract) with the exact 3×3 Jacobian from
  dual numbers seeded along ``δφ`` (``∂Δ/∂δφ_j = ½ Δ ⊗ [0; e_j]``), a fixed number of iterations, no host
  syncs.
"""

from __future__ import annotations

import torch

from . import attitude
from .algebra import Dual, add, add_any, cross, entries, matvec, qconj, qexp, qmul, qrotate, recip, scale, sub, tree
from .residual import del_residual, relative, rotation
from .solver import newton, scaled_error
from .structure import wrench_entries

__all__ = ["rigid_params", "del_step", "del_jacobian", "velocity", "force_kernel"]


def rigid_params(body, like: torch.Tensor, detach: bool = True) -> tuple:
    """``(mass (), inertia (3, 3), inverse inertia (3, 3), gravity (3,))`` in ``like``'s dtype/device
    (``detach=False``: with the autograd graph of the body's tensors)."""
    c = lambda t: (t.detach() if detach else t).to(dtype=like.dtype, device=like.device)
    J = c(body.inertia)
    return c(body.mass), J, torch.linalg.inv(J), c(body.gravity)


def _body_torque(st, wv, Q):
    """The body-frame torque of the wrenches at attitude ``Q``: the generalized force's
    ``R(Q)ᵀ τ_w + c × R(Q)ᵀ f`` summed over them (None without torques or points)."""
    tb = None
    Qc = qconj(Q)
    for _link, fw, torque, point in wrench_entries(st, wv):
        for t in (None if torque is None else qrotate(Qc, torque),
                  None if point is None else cross(point, qrotate(Qc, fw))):
            tb = add_any(tb, t)
    return tb


def _attitude(st, P, Q0, pw0, D, tau, wv, h):
    """``(r_ω, p1_ω)`` (3 Duals each) of the relative rotation ``D`` (a 4-tuple of Duals):
    :func:`torchdyn_arm.residual.del_residual` with the attitude's midpoint rule, ``A`` the body torque at the
    midpoint attitude and ``B = J ω``."""
    _, J, _, _ = P

    def terms(Qm, w):
        torque = None if tau is None else tuple(Dual(tau[3 + i]) for i in range(3))
        if st.wrenches:
            torque = add_any(torque, _body_torque(st, wv, tuple(Qm)))
        return torque, matvec(J, w)

    return del_residual(rotation(Q0, D, h), terms, pw0)


def _translation(st, P, r0, pr0, tau, wv, h):
    """``(r1, p1_r)``: the translational step in closed form."""
    mass, _, _, g = P
    force = scale(mass, g)
    if tau is not None:
        force = add(force, tuple(Dual(tau[i]) for i in range(3)))
    if st.wrenches:
        force = add(force, _world_forces(st, wv))
    half = scale(0.5 * h, force)
    r1 = add(r0, scale(recip(mass) * h, add(pr0, half)))
    return r1, add(half, scale(mass * (1.0 / h), sub(r1, r0)))


def _world_forces(st, wv):
    f = None
    for _link, fw, _torque, _point in wrench_entries(st, wv):
        f = fw if f is None else add(f, fw)
    return f


def force_kernel(st, P, X, wv):
    """``Σ [f; Rᵀ τ + point × Rᵀ f]`` ``(B, 6)``: the generalized force of the wrenches at ``X = (q,)``, decoded
    as the step decodes them (the world force of the translation, the body torque of the attitude's residual)."""
    (q,) = X
    zero = torch.zeros_like(q[0])
    f, tb = _world_forces(st, wv), _body_torque(st, wv, entries(q, 7)[3:])
    rows = [*(f or (None,) * 3), *(tb or (None,) * 3)]
    return torch.stack([zero if x is None else x.v + zero for x in rows], -1)


def _seed(D):
    """``D`` with the tangents ``∂Δ/∂δφ_j`` of ``D ⊗ exp(δφ)`` at ``δφ = 0`` (:func:`torchdyn_arm.attitude.directions`),
    j = 1..3."""
    dirs = attitude.directions(D)
    return tuple(Dual(D[c], tuple(dirs[j][c] for j in range(3))) for c in range(4))


def _warm(st, P, Q0, pw0, tau, wv, h):
    """``exp(h ω + h²/2 ω̇)`` with ``ω = J⁻¹ p_ω``, ``ω̇ = J⁻¹ (τ - ω × J ω)`` at ``Q0`` (tensors)."""
    _, J, Jinv, _ = P
    w = matvec(Jinv, pw0)
    torque = scale(-1.0, cross(w, pw0))
    if tau is not None:
        torque = add(torque, tuple(Dual(tau[3 + i]) for i in range(3)))
    if st.wrenches:
        torque = add_any(torque, _body_torque(st, wv, Q0))
    wd = matvec(Jinv, torque)
    return qexp([(h * w[i] + (0.5 * h * h) * wd[i]).v for i in range(3)])


def _rows(P, q0, p0):
    mass, J, Jinv, g = (tree(t, t.dim()) for t in P)
    Pt = (mass, J, Jinv, g)
    r0, Q0 = entries(q0, 7)[:3], entries(q0, 7)[3:]
    pr0, pw0 = entries(p0, 6)[:3], entries(p0, 6)[3:]
    return Pt, r0, Q0, pr0, pw0


def del_step(st, P, q0, p0, tau, wv, h: float, iters: int, stack: bool = True):
    """One DEL step in column layout: ``q0 (7, B)``, ``p0 (6, B)``, ``tau (6, B)`` or None →
    ``(q1 (7, B), p1 (6, B), scaled residual (B,))``."""
    Pt, r0, Q0, pr0, pw0 = _rows(P, q0, p0)
    r1, pr1 = _translation(st, Pt, r0, pr0, tau, wv, h)
    D = newton(lambda Dd: _attitude(st, Pt, Q0, pw0, Dd, tau, wv, h)[0], _warm(st, Pt, Q0, pw0, tau, wv, h), _seed,
               lambda x, d: qmul(x, qexp(d)), iters)
    r, pw1 = _attitude(st, Pt, Q0, pw0, tuple(Dual(x) for x in D), tau, wv, h)
    Q1 = qmul(tuple(x.v for x in Q0), D)
    # the translational residual is zero by construction (closed form): the attitude's is the error
    err = scaled_error([x.v for x in r], [x.v for x in (*pr0, *pw0)])
    q1 = [x.v for x in r1] + list(Q1)
    p1 = [x.v for x in (*pr1, *pw1)]
    return (torch.stack(q1), torch.stack(p1), err) if stack else (q1, p1, err)


def del_jacobian(st, P, q0, p0, q1, tau, wv, h: float) -> torch.Tensor:
    """Exact ``∂r/∂δ`` at ``q1`` for ``q1 ← retract(q1, δ)``, ``δ = [δr, δφ]``: ``(B, 6, 6)``. The translational
    residual ``p_r + (h/2)(m g + f) - m (r1 - r0)/h`` has ``∂/∂δr = -(m/h) I`` and no attitude dependence; the
    attitude residual does not depend on ``r1``."""
    Pt, r0, Q0, pr0, pw0 = _rows(P, q0, p0)
    Q1 = entries(q1, 7)[3:]
    D = relative(tuple(x.v for x in Q0), tuple(x.v for x in Q1))
    r, _ = _attitude(st, Pt, Q0, pw0, _seed(D), tau, wv, h)
    zero = torch.zeros_like(q0[0])
    diag = zero - (Pt[0].v / h)
    rows = [[diag if j == i else zero for j in range(6)] for i in range(3)]
    rows += [[zero] * 3 + [x.tangent(j) for j in range(3)] for x in r]
    return torch.stack([torch.stack(row, -1) for row in rows], -2)


def velocity(st, P, q, p, stack: bool = True):
    """``ν = M⁻¹ p = [p_r / m; J⁻¹ p_ω]`` in column layout ``(6, B)``."""
    mass, _, Jinv, _ = (tree(t, t.dim()) for t in P)
    rows = entries(p, 6)
    inv = recip(mass)
    v = [(inv * x).v for x in rows[:3]] + [x.v for x in matvec(Jinv, rows[3:])]
    return torch.stack(v) if stack else v
