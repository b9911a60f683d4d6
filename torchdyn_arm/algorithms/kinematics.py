"""The forward kinematic recursion of a serial chain in the world frame: joint points, COMs, rotations, joint
axes and, with velocities, their rates (:func:`kinematics`); a link point's position (:func:`link_point`).

``R_i = R_{i-1} F_i S_i(q_i)`` for a revolute joint (``R_{i-1} F_i`` for a prismatic one, whose frame moves by
``q_i z_i``), ``p_{i+1} = p_i + R_i (a_i + b_i)``, ``r_i = p_i + R_i a_i``; velocities by ``ω_i = ω_{i-1} + q̇_i z_i``
and ``ẋ = ṗ_i + ω_i × (x - p_i)``. Planar chains: angles add up, ``e_z ×`` is :func:`~torchdyn_arm.algebra.perp`."""

from __future__ import annotations

from typing import NamedTuple

from ..algebra import (
    add,
    add_any,
    cos,
    cross,
    matmul,
    matvec,
    perp,
    scale,
    sin,
)
from ..structure import Structure
from .model import Params

__all__ = ["Kin", "kinematics", "link_point"]


class Kin(NamedTuple):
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


def kinematics(st: Structure, K: Params, q, v=None) -> Kin:
    """The forward recursion at ``q`` (n Duals); without ``v`` the velocity entries are None."""
    n = st.n
    out = Kin([], [], [], [], [], [], [], [], None)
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


def link_point(st: Structure, kin: Kin, link: int, point):
    """World position of ``point`` (link frame, offset from the COM; None: the COM) on ``link``."""
    r, R = kin.r[link], kin.rot[link]
    if point is None:
        return r
    if st.kind == "planar":
        c, s = R
        return (r[0] + c * point[0] - s * point[1], r[1] + s * point[0] + c * point[1])
    return add(r, matvec(R, point))
