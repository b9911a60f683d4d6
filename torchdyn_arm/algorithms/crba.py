"""The joint-space mass matrix of a chain or kinematic tree by the composite-rigid-body algorithm (world
frame)."""

from __future__ import annotations

import torch

from ..algebra import (
    add,
    cross,
    dot,
    entries,
    matmul,
    perp,
    scale,
    stack_entries,
    sub,
)
from ..structure import Structure
from .kinematics import kinematics
from .model import unpack

__all__ = ["mass_matrix", "mass_kernel", "batched"]


def mass_matrix(st: Structure, P, q):
    """``M(q)`` as a list of rows of tensors by the composite-rigid-body algorithm in the world frame, about
    the base point ``o`` (``q``: n tangent-free Duals).

    With the subtree of link i lumped into one body (mass ``m``, first moment ``h = Σ m_k (r_k - o)``,
    rotational inertia ``I = Σ R_k J_k R_kᵀ + m_k [r_k - o]×ᵀ[r_k - o]×`` about ``o``), the momentum it gets
    from joint i's unit twist (angular ``z_i``, velocity of the point ``o`` ``u_i = (p_i - o) × z_i``) is
    ``P = m u_i + z_i × h`` and ``L = I z_i + h × u_i``; ``M_ij = z_j · L + u_j · P`` for the joints ``j`` that
    support link i (:meth:`~torchdyn_arm.structure.Structure.supports`: ``j ≤ i`` in a serial chain), zero
    between the branches of a tree.
    Plus the rotor inertia on the diagonal. O(n²) dot products, with a smaller trace than n forward-mode
    tangents of ``B = M q̇``."""
    n, planar = st.n, st.kind == "planar"
    K = unpack(st, P)
    kin = kinematics(st, K, q)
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
    bodies = [None] * n  # per link, its subtree lumped into one body about o: (mass, first moment, inertia)
    for i in reversed(range(n)):
        body = None
        for c in st.children(i):
            body = _lump(body, bodies[c])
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
        bodies[i] = m, h, inertia = _lump(body, (mi, scale(mi, r), Ii))
        if st.slides(i):  # the subtree translating along z_i: P = m z_i, L = h × z_i
            Pm, L = scale(m, u[i]), cross(h, u[i])
        elif planar:
            Pm = add(scale(m, u[i]), perp(h))
            L = inertia + cross(h, u[i])
        else:
            Pm = add(scale(m, u[i]), cross(z[i], h))
            L = add(tuple(dot(inertia[a], z[i]) for a in range(3)), cross(h, u[i]))
        for j in st.supports(i):  # M_ij = ω_j · L + u_j · P (a prismatic joint's twist has no ω), j ≤ i
            Mij = dot(u[j], Pm) if st.slides(j) else (L if planar else dot(z[j], L)) + dot(u[j], Pm)
            if i == j:  # the rotor's inertia
                Mij = Mij + K.armature[i]
            M[i][j] = M[j][i] = batched(Mij.v, q)
    if st.parents:  # a tree: zero between joints on different branches
        zero = torch.zeros_like(q[0].v)
        M = [[zero if x is None else x for x in row] for row in M]
    return M


def mass_kernel(st: Structure, P, X, wv):
    """:func:`~torchdyn_arm.algorithms.crba.mass_matrix` as a kernel (:mod:`torchdyn_arm.fused_core`'s calling
    convention): ``M(q)`` ``(B, n, n)``; ``X = (q,)`` in column layout ``(n, B)``. The public ``mass_matrix`` call
    and the chain's DEL warm start run it (one package)."""
    return stack_entries(mass_matrix(st, P, entries(X[0], st.n)))


def batched(x: torch.Tensor, q) -> torch.Tensor:
    """``x`` broadcast to the batch of ``q`` (n Duals): an entry that only parameters fix (two sliding joints'
    coupling ``m z_i · z_j``) is a 0-d tensor otherwise."""
    return x if x.dim() > 0 else x + torch.zeros_like(q[0].v)


def _lump(x, y):
    """Two bodies ``(mass, first moment, inertia)`` about the same point as one (``x`` None: ``y``)."""
    if x is None:
        return y
    (m, h, I), (mi, hi, Ii) = x, y
    inertia = I + Ii if not isinstance(I, list) else [[I[a][b] + Ii[a][b] for b in range(3)] for a in range(3)]
    return m + mi, add(h, hi), inertia
