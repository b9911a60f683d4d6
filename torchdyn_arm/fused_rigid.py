"""The fused DEL step of a free rigid body (:class:`~torchdyn_arm.RigidBody`): the group step of
:mod:`torchdyn_arm.floating` as straight-line elementwise code, compiled like the chain kernels of
:mod:`torchdyn_arm.fused`.

The physics is the general code's, written for one body (``discrete.del_residual`` with the hooks of
``floating.py``; tests hold them equal to ~1e-12): ``q = [r, Q]``, ``p = [p_r (world), p_ω (body)]``, the
midpoint rule on the group with the geodesic midpoint attitude. With ``Δ = Q_k† Q_{k+1} = [s; u]``:

- translation is linear: ``r_{k+1} = r_k + (h/m) (p_r + (h/2)(m g + f))`` in closed form (``f``: the world
  forces, which do not depend on the attitude);
- rotation: ``r_ω(Δ) = p_ω + c_0(a, b) = 0`` with ``a = h τ_body(Q̄)`` (torques, and moments of forces applied at
  body points, at the midpoint attitude), ``b = 2 J u`` and ``c_0`` the pullback of ``attitude_midpoint``.
  Three unknowns; Newton on ``Δ ← Δ ⊗ exp(δφ)`` (the integrator's retract) with the exact 3×3 Jacobian from
  dual numbers seeded along ``δφ`` (``∂Δ/∂δφ_j = ½ Δ ⊗ [0; e_j]``), a fixed number of iterations, no host
  syncs.
"""

from __future__ import annotations

import torch

from .fused import Dual, _add, _add_any, _amax, _cross, _entries, _matvec, _qmul, _scale, _sub, _tree, solve

__all__ = ["rigid_params", "del_step", "del_jacobian", "velocity"]


def rigid_params(body, like: torch.Tensor) -> tuple:
    """``(mass (), inertia (3, 3), inverse inertia (3, 3), gravity (3,))`` in ``like``'s dtype/device."""
    c = lambda t: t.detach().to(dtype=like.dtype, device=like.device)
    J = c(body.inertia)
    return c(body.mass), J, torch.linalg.inv(J), c(body.gravity)


def _conj(a):
    return (a[0], -a[1], -a[2], -a[3])


def _rotate(Q, x):
    """``R(Q) x`` (``Q`` a unit quaternion as a 4-tuple)."""
    w, v = Q[0], Q[1:]
    t = _scale(2.0, _cross(v, x))
    return _add(_add(x, _scale(w, t)), _cross(v, t))


def _sqrt(x: Dual) -> Dual:
    y = torch.sqrt(x.v)
    return Dual(y, None if x.t is None else tuple(None if t is None else t * (0.5 / y) for t in x.t))


def _recip(x: Dual) -> Dual:
    y = 1.0 / x.v
    return Dual(y, None if x.t is None else tuple(None if t is None else -t * (y * y) for t in x.t))


def _exp(phi):
    """Unit quaternion of the rotation vector ``phi`` (3 tensors), as :func:`torchdyn_arm.quaternion.exp`."""
    theta2 = phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2]
    small = theta2 < 1e-12
    theta = torch.sqrt(torch.where(small, torch.ones_like(theta2), theta2))
    sinc = torch.where(small, 0.5 - theta2 / 48.0, torch.sin(0.5 * theta) / theta)
    cos = torch.where(small, 1.0 - theta2 / 8.0, torch.cos(0.5 * theta))
    return (cos, sinc * phi[0], sinc * phi[1], sinc * phi[2])


def _body_torque(st, wv, Q):
    """The body-frame torque of the wrenches at attitude ``Q``: the generalized force's
    ``R(Q)ᵀ τ_w + c × R(Q)ᵀ f`` summed over them (None without torques or points)."""
    tb = None
    k = 0
    Qc = _conj(Q)
    for _link, has_torque, has_point in st.wrenches:
        fw = _entries(wv[k], 3)
        k += 1
        if has_torque:
            t = _rotate(Qc, _entries(wv[k], 3))
            tb = t if tb is None else _add(tb, t)
            k += 1
        if has_point:
            t = _cross(_entries(wv[k], 3), _rotate(Qc, fw))
            tb = t if tb is None else _add(tb, t)
            k += 1
    return tb


def _midpoint(D):
    """``(1/|1 + Δ|, m = (1 + Δ)/|1 + Δ|)`` of the relative rotation ``Δ = [s; u]`` (4 Duals): ``Q_k ⊗ m`` is the
    geodesic midpoint attitude (``floating.attitude_midpoint``)."""
    s, u = D[0], D[1:]
    inv = _recip(_sqrt(2.0 * (1.0 + s)))
    return inv, ((1.0 + s) * inv, u[0] * inv, u[1] * inv, u[2] * inv)


def _pullback(D, inv, m, a, b, h):
    """``(c0, c1)``: covectors ``a`` (of the midpoint attitude's body perturbation; None: zero) and ``b`` (of ω)
    mapped to those of body rotation vectors applied to ``Q_k`` and ``Q_{k+1}``, as
    ``floating.attitude_midpoint``'s pullback (``inv``, ``m``: :func:`_midpoint`)."""
    s, u = D[0], D[1:]
    ub = _cross(u, b)
    c0 = _scale(-1.0 / h, _add(_scale(s, b), ub))
    c1 = _scale(1.0 / h, _sub(_scale(s, b), ub))
    if a is not None:
        ma = _qmul(m, (0.0, *a))
        Dc = _conj(D)
        c0 = _add(c0, _sub(_rotate(m, a), _scale(inv, _qmul(ma, Dc)[1:])))
        c1 = _add(c1, _scale(inv, _qmul(Dc, ma)[1:]))
    return c0, c1


def _attitude(st, P, Q0, pw0, D, tau, wv, h):
    """``(r_ω, p1_ω)`` (3-tuples of Duals) of the relative rotation ``D`` (a 4-tuple of Duals)."""
    _, J, _, _ = P
    inv, m = _midpoint(D)
    torque = None if tau is None else tuple(Dual(tau[3 + i]) for i in range(3))
    if st.wrenches:
        torque = _add_any(torque, _body_torque(st, wv, _qmul(Q0, m)))
    b = _scale(2.0, _matvec(J, D[1:]))  # h J ω with ω = (2/h) u
    c0, c1 = _pullback(D, inv, m, None if torque is None else _scale(h, torque), b, h)
    return _add(pw0, c0), c1


def _translation(st, P, r0, pr0, tau, wv, h):
    """``(r1, p1_r)``: the translational step in closed form."""
    mass, _, _, g = P
    force = _scale(mass, g)
    if tau is not None:
        force = _add(force, tuple(Dual(tau[i]) for i in range(3)))
    if st.wrenches:
        force = _add(force, _world_forces(st, wv))
    half = _scale(0.5 * h, force)
    r1 = _add(r0, _scale(_recip(mass) * h, _add(pr0, half)))
    return r1, _add(half, _scale(mass * (1.0 / h), _sub(r1, r0)))


def _world_forces(st, wv):
    f, k = None, 0
    for _link, has_torque, has_point in st.wrenches:
        fw = _entries(wv[k], 3)
        f = fw if f is None else _add(f, fw)
        k += 1 + has_torque + has_point
    return f


def _seed(D):
    """``D`` with the tangents ``½ D ⊗ [0; e_j]`` of ``D ⊗ exp(δφ)`` at ``δφ = 0``, j = 1..3."""
    w, x, y, z = D
    cols = ((-x, w, z, -y), (-y, -z, w, x), (-z, y, -x, w))  # D ⊗ [0; e_j]
    return tuple(Dual(D[c], tuple(0.5 * cols[j][c] for j in range(3))) for c in range(4))


def _warm(st, P, Q0, pw0, tau, wv, h):
    """``exp(h ω + h²/2 ω̇)`` with ``ω = J⁻¹ p_ω``, ``ω̇ = J⁻¹ (τ - ω × J ω)`` at ``Q0`` (tensors)."""
    _, J, Jinv, _ = P
    w = _matvec(Jinv, pw0)
    torque = _scale(-1.0, _cross(w, pw0))
    if tau is not None:
        torque = _add(torque, tuple(Dual(tau[3 + i]) for i in range(3)))
    if st.wrenches:
        torque = _add_any(torque, _body_torque(st, wv, Q0))
    wd = _matvec(Jinv, torque)
    return _exp([(h * w[i] + (0.5 * h * h) * wd[i]).v for i in range(3)])


def _rows(P, q0, p0):
    mass, J, Jinv, g = (_tree(t, t.dim()) for t in P)
    Pt = (mass, J, Jinv, g)
    r0, Q0 = _entries(q0, 7)[:3], _entries(q0, 7)[3:]
    pr0, pw0 = _entries(p0, 6)[:3], _entries(p0, 6)[3:]
    return Pt, r0, Q0, pr0, pw0


def del_step(st, P, q0, p0, tau, wv, h: float, iters: int, stack: bool = True):
    """One DEL step in column layout: ``q0 (7, B)``, ``p0 (6, B)``, ``tau (6, B)`` or None →
    ``(q1 (7, B), p1 (6, B), scaled residual (B,))``."""
    Pt, r0, Q0, pr0, pw0 = _rows(P, q0, p0)
    r1, pr1 = _translation(st, Pt, r0, pr0, tau, wv, h)
    D = _warm(st, Pt, Q0, pw0, tau, wv, h)
    for _ in range(iters):
        r, _ = _attitude(st, Pt, Q0, pw0, _seed(D), tau, wv, h)
        d = solve([[x.tangent(j) for j in range(3)] for x in r], [x.v for x in r])
        D = _qmul(D, _exp([-x for x in d]))
    r, pw1 = _attitude(st, Pt, Q0, pw0, tuple(Dual(x) for x in D), tau, wv, h)
    Q1 = _qmul(tuple(x.v for x in Q0), D)
    # the translational residual is zero by construction (closed form): the attitude's is the error
    err = _amax([x.v.abs() for x in r]) / (1.0 + _amax([x.v.abs() for x in (*pr0, *pw0)]))
    q1 = [x.v for x in r1] + list(Q1)
    p1 = [x.v for x in (*pr1, *pw1)]
    return (torch.stack(q1), torch.stack(p1), err) if stack else (q1, p1, err)


def del_jacobian(st, P, q0, p0, q1, tau, wv, h: float) -> torch.Tensor:
    """Exact ``∂r/∂δ`` at ``q1`` for ``q1 ← retract(q1, δ)``, ``δ = [δr, δφ]``: ``(B, 6, 6)``. The translational
    residual ``p_r + (h/2)(m g + f) - m (r1 - r0)/h`` has ``∂/∂δr = -(m/h) I`` and no attitude dependence; the
    attitude residual does not depend on ``r1``."""
    Pt, r0, Q0, pr0, pw0 = _rows(P, q0, p0)
    Q1 = _entries(q1, 7)[3:]
    D = _qmul(_conj(tuple(x.v for x in Q0)), tuple(x.v for x in Q1))
    r, _ = _attitude(st, Pt, Q0, pw0, _seed(D), tau, wv, h)
    zero = torch.zeros_like(q0[0])
    diag = zero - (Pt[0].v / h)
    rows = [[diag if j == i else zero for j in range(6)] for i in range(3)]
    rows += [[zero] * 3 + [x.tangent(j) for j in range(3)] for x in r]
    return torch.stack([torch.stack(row, -1) for row in rows], -2)


def velocity(st, P, q, p, stack: bool = True):
    """``ν = M⁻¹ p = [p_r / m; J⁻¹ p_ω]`` in column layout ``(6, B)``."""
    mass, _, Jinv, _ = (_tree(t, t.dim()) for t in P)
    rows = _entries(p, 6)
    inv = _recip(mass)
    v = [(inv * x).v for x in rows[:3]] + [x.v for x in _matvec(Jinv, rows[3:])]
    return torch.stack(v) if stack else v
