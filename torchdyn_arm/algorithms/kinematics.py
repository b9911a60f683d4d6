"""The forward kinematic recursion in the world frame: joint points, COMs, rotations, joint axes and, with
velocities, their rates (:func:`kinematics`); a link point's position (:func:`link_point`).

Over the parent array of the structure (:meth:`~torchdyn_arm.structure.Structure.parent`: ``k = i - 1`` for a
serial chain, any ``k < i`` for a kinematic tree, -1 for a link on the base): ``R_i = R_k F_i S_i(q_i)`` for a
revolute joint (``R_k F_i`` for a prismatic one, whose frame moves by ``q_i z_i``), ``p_i = p_k + R_k (a_k + b_k)``
(the base point for a root), ``r_i = p_i + R_i a_i``; velocities by ``ω_i = ω_k + q̇_i z_i`` and
``ẋ = ṗ_i + ω_i × (x - p_i)``. Planar chains: angles add up, ``e_z ×`` is :func:`~torchdyn_arm.algebra.perp`."""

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
    """The forward recursion at ``q`` (n Duals) over the links in their order, each from its parent's frame
    (:meth:`~torchdyn_arm.structure.Structure.parent`; a root from the base); without ``v`` the velocity
    entries are None. ``tip``: the last link's distal point."""
    n = st.n
    out = Kin([], [], [], [], [], [], [], [], None)
    ends = []  # per link: its distal point p_i + R_i (a_i + b_i), where its children's joints are, and its rate
    moving = lambda w, x: None if w is None else (scale(w, perp(x)) if st.kind == "planar" else cross(w, x))

    def slide(i, p, pd, z, zd):  # a prismatic joint: its link's frame moves by q_i z_i, at q̇_i z_i + q_i ż_i
        p = add(p, scale(q[i], z))
        if v is not None:
            rate = scale(v[i], z) if zd is None else add(scale(v[i], z), scale(q[i], zd))
            pd = add_any(pd, rate)
        return p, pd

    if st.kind == "planar":
        angles = []  # per link its angle θ_i (None: no revolute joint up to it)
        for i in range(n):
            k = st.parent(i)
            p, pd = (K.base, None) if k < 0 else ends[k]
            th, w = (None, None) if k < 0 else (angles[k], out.w[k])
            c, s = (1.0, 0.0) if k < 0 else out.rot[k]
            z = zd = None
            if st.slides(i):  # the link keeps its angle; slides along R s_i
                z = (c * K.axes[i][0] - s * K.axes[i][1], s * K.axes[i][0] + c * K.axes[i][1])
                zd = moving(w, z) if v is not None else None
                p, pd = slide(i, p, pd, z, zd)
            else:
                th = q[i] if th is None else th + q[i]
                c, s = cos(th), sin(th)
                if v is not None:
                    w = v[i] if w is None else w + v[i]
            angles.append(th)
            ab = add(K.a[i], K.b[i])
            ra = (c * K.a[i][0] - s * K.a[i][1], s * K.a[i][0] + c * K.a[i][1])
            rab = (c * ab[0] - s * ab[1], s * ab[0] + c * ab[1])
            rd = None
            if v is not None:
                rd = add_any(pd, moving(w, ra))
            for lst, x in zip(out[:8], (p, pd, add(p, ra), rd, w, (c, s), z, zd), strict=True):
                lst.append(x)
            ends.append((add(p, rab), add_any(pd, moving(w, rab)) if v is not None else None))
        return out._replace(tip=ends[-1][0])
    E0, E1, E2 = K.E
    for i in range(n):
        k = st.parent(i)
        p, pd = (K.base, None) if k < 0 else ends[k]
        R, Om = (None, None) if k < 0 else (out.rot[k], out.w[k])
        if st.slides(i):  # R_i = R_k F_i (= E0 + E2 at q = 0)
            E = tuple(tuple(E0[i][r][j] + E2[i][r][j] for j in range(3)) for r in range(3))
        else:
            c, s = cos(q[i]), sin(q[i])
            E = tuple(tuple(E0[i][r][j] + s * E1[i][r][j] + c * E2[i][r][j] for j in range(3)) for r in range(3))
        R = E if R is None else matmul(R, E)  # R_i = R_k F_i S_i(q_i), k the parent
        z = matvec(R, K.axes[i])
        ra, rab = matvec(R, K.a[i]), matvec(R, add(K.a[i], K.b[i]))
        zd = rd = None
        if v is not None:
            zd = moving(Om, z)  # z_i turns with the parent link
        if st.slides(i):
            p, pd = slide(i, p, pd, z, zd)
        elif v is not None:
            Om = scale(v[i], z) if Om is None else add(Om, scale(v[i], z))
        if v is not None:
            rd = add_any(pd, moving(Om, ra))
        for lst, x in zip(out[:8], (p, pd, add(p, ra), rd, Om, R, z, zd), strict=True):
            lst.append(x)
        ends.append((add(p, rab), add_any(pd, moving(Om, rab)) if v is not None else None))
    return out._replace(tip=ends[-1][0])


def link_point(st: Structure, kin: Kin, link: int, point):
    """World position of ``point`` (link frame, offset from the COM; None: the COM) on ``link``."""
    r, R = kin.r[link], kin.rot[link]
    if point is None:
        return r
    if st.kind == "planar":
        c, s = R
        return (r[0] + c * point[0] - s * point[1], r[1] + s * point[0] + c * point[1])
    return add(r, matvec(R, point))
