"""An independent formulation of a serial chain's kinematics: the links' poses, ``K(q)`` and ``K̇(q, q̇)`` as
batched tensors vectorized over the links (planar: cumulative sums; spatial: one Hamilton product per link for
the orientations), the oracle of the library's forward recursion (``chain.kinematics``) and of the Jacobian-form
dynamics in ``oracles.py``.

Row layout of K per link: planar ``[ṙ (2, world); θ̇ (1)]``, spatial ``[ṙ (3, world); ω (3, body)]``; blocks
``(..., n, w, n)`` (link, row, joint).
"""

import torch

from torchdyn_arm import quaternion as quat
from torchdyn_arm.kinematics import Kinematics


def kinematics(chain, q, qd=None, jacobian: bool = True) -> Kinematics:
    """``chain.kinematics(q, qd, jacobian)`` by this module's formulation."""
    c = lambda t: t.to(dtype=q.dtype, device=q.device)
    slides = chain._slides(q)
    if chain.dim == 2:
        return planar_kinematics(q, qd, c(chain.a), c(chain.b), c(chain.base), jacobian, slides, c(chain.axes))
    return spatial_kinematics(q, qd, c(chain.axes), c(chain.rotations), c(chain.a), c(chain.b), c(chain.base),
                              jacobian, slides=slides)


def _lower_mask(n: int, like: torch.Tensor) -> torch.Tensor:
    # joint j moves link i iff j <= i
    return torch.ones(n, n, dtype=like.dtype, device=like.device).tril()


def _perp(x: torch.Tensor) -> torch.Tensor:
    """``e_z × x`` for planar vectors: (x, y) -> (-y, x)."""
    return torch.stack([-x[..., 1], x[..., 0]], dim=-1)


def _positions(base, rot, a, b, slide=None):
    """COM and joint positions from link rotations: ``p_{i+1} = p_i + R_i (a_i + b_i) + s_{i+1}``,
    ``r_i = p_i + R_i a_i`` (``p_i``: link i's frame origin), with ``slide (..., n, d)`` the prismatic joints'
    displacements ``q_i z_i`` (None: none; ``p_1 = base + s_1``)."""
    ca = (rot @ a.unsqueeze(-1)).squeeze(-1)
    cab = (rot @ (a + b).unsqueeze(-1)).squeeze(-1)
    if slide is not None:  # p_1 = base + s_1, p_{i+1} = p_i + (R_i (a_i + b_i) + s_{i+1})
        cab = cab + torch.cat([slide[..., 1:, :], torch.zeros_like(slide[..., :1, :])], -2)
        base = base + slide[..., :1, :]
    tips = base + torch.cumsum(cab, dim=-2)  # p_2 ... p_{n+1}
    joints = torch.cat([base.expand(*tips.shape[:-2], 1, tips.shape[-1]), tips], dim=-2)
    return joints[..., :-1, :] + ca, joints, ca


def turning(x, slides):
    """``x (..., n)`` with the prismatic joints' entries zeroed (what turns the links); ``slides`` None: ``x``."""
    return x if slides is None else x * (~slides).to(x.dtype)


def planar_kinematics(q, qd, a, b, base, jacobian: bool = True, slides=None, axes=None) -> Kinematics:
    """Kinematics of a planar chain (joint axes +z, ``θ_i = Σ_{j≤i, revolute} q_j``).

    Args: q, qd ``(..., n)`` rad (m for a prismatic joint), rad/s (m/s) (qd may be None); a, b ``(n, 2)``
    link-frame offsets (m); base ``(2,)``; jacobian: False computes the poses only (K and the rest are None);
    slides: ``(n,)`` bool, the prismatic joints (None: every joint revolute); axes ``(n, 2)``: their directions
    in their link's frame.
    """
    n = q.shape[-1]
    theta = torch.cumsum(turning(q, slides), dim=-1)
    c, s = torch.cos(theta), torch.sin(theta)
    rot = torch.stack([c, -s, s, c], dim=-1).reshape(*q.shape, 2, 2)
    z = None if slides is None else (rot @ axes.unsqueeze(-1)).squeeze(-1)  # world slide directions
    com, joints, ca = _positions(base, rot, a, b, None if z is None else (q * slides).unsqueeze(-1) * z)
    if not jacobian:
        return Kinematics(rot, com, joints, K=None, Kdot=None, V=None, omega=None)
    mask = _lower_mask(n, q)
    # K_v[i, j] = e_z × (r_i - p_j),  K_θ[i, j] = 1  for j <= i (revolute j); K_v[i, j] = z_j, K_θ = 0 (prismatic)
    kv = _perp(com.unsqueeze(-2) - joints[..., :-1, :].unsqueeze(-3))
    turns = turning(mask, slides)
    if slides is not None:
        kv = torch.where(slides[:, None], z.unsqueeze(-3).expand_as(kv), kv)
    kv = kv * mask.unsqueeze(-1)
    kth = turns.expand(*kv.shape[:-1]).unsqueeze(-1)
    K = torch.cat([kv, kth], dim=-1).transpose(-1, -2)
    if qd is None:
        return Kinematics(rot, com, joints, K, None, None, None)
    V = (K @ qd.unsqueeze(-2).unsqueeze(-1)).squeeze(-1)
    w = torch.cumsum(turning(qd, slides), dim=-1)
    rdot = V[..., :2]
    pdot = rdot - w.unsqueeze(-1) * _perp(ca)  # ṗ_j = ṙ_j - θ̇_j e_z × (R_j a_j)
    kvd = _perp(rdot.unsqueeze(-2) - pdot.unsqueeze(-3))
    if slides is not None:  # ż_j = θ̇_j e_z × z_j
        kvd = torch.where(slides[:, None], (w.unsqueeze(-1) * _perp(z)).unsqueeze(-3).expand_as(kvd), kvd)
    kvd = kvd * mask.unsqueeze(-1)
    Kdot = torch.cat([kvd, torch.zeros_like(kvd[..., :1])], dim=-1).transpose(-1, -2)
    return Kinematics(rot, com, joints, K, Kdot, V, None)


def joint_quaternions(q, axes, rotations) -> torch.Tensor:
    """World orientations ``Q_i = Q_{i-1} * F_i * exp(s_i q_i)`` of the links. ``(..., n) -> (..., n, 4)``.

    ``F_i * exp(s_i q_i) = cos(q_i/2) F_i + sin(q_i/2) (F_i * [0; s_i])`` is linear in (cos, sin), so the
    per-link factor is formed for all links at once and the recursion is one Hamilton product per link.
    """
    zero = torch.zeros_like(axes[..., :1])
    fs = quat.multiply(rotations, torch.cat([zero, axes], dim=-1))  # F_i * [0; s_i]
    half = 0.5 * q.unsqueeze(-1)
    local = torch.cos(half) * rotations + torch.sin(half) * fs  # (..., n, 4)
    out = [local[..., 0, :]]
    for i in range(1, q.shape[-1]):
        out.append(quat.multiply(out[-1], local[..., i, :]))
    return torch.stack(out, dim=-2)


def spatial_kinematics(q, qd, axes, rotations, a, b, base, jacobian: bool = True, quats=None,
                       slides=None) -> Kinematics:
    """Kinematics of a spatial chain of revolute and prismatic joints (DESIGN.md §2).

    Args: q, qd ``(..., n)`` rad (m for a prismatic joint), rad/s (m/s) (qd may be None); axes ``(n, 3)`` unit
    joint axes in link frames; rotations ``(n, 4)`` fixed joint-frame rotations F_i (wxyz); a, b ``(n, 3)``
    link-frame offsets (m); base ``(3,)`` world position of joint 1; jacobian: False computes the poses only;
    quats: the link quaternions if already computed; slides: ``(n,)`` bool, the prismatic joints (None: every
    joint revolute).
    """
    n = q.shape[-1]
    rot = quat.to_matrix(joint_quaternions(turning(q, slides), axes, rotations) if quats is None else quats)
    z = (rot @ axes.unsqueeze(-1)).squeeze(-1)  # world joint axes, (..., n, 3)
    com, joints, ca = _positions(base, rot, a, b, None if slides is None else (q * slides).unsqueeze(-1) * z)
    if not jacobian:
        return Kinematics(rot, com, joints, None, None, None, None)
    mask = _lower_mask(n, q).unsqueeze(-1)
    turns = mask if slides is None else mask * (~slides).to(q.dtype)[:, None]
    zj = z.unsqueeze(-3)  # indexed [..., i, j, :] by j
    arm = com.unsqueeze(-2) - joints[..., :-1, :].unsqueeze(-3)  # r_i - p_j
    kv = torch.linalg.cross(zj.expand_as(arm), arm)
    if slides is not None:  # a prismatic joint moves the links beyond it along z_j
        kv = torch.where(slides[:, None], zj.expand_as(arm), kv)
    kv = kv * mask
    rt = rot.transpose(-1, -2)
    kw = torch.einsum("...iab,...jb->...ija", rt, z) * turns  # R_iᵀ z_j (revolute j)
    K = torch.cat([kv, kw], dim=-1).transpose(-1, -2)
    if qd is None:
        return Kinematics(rot, com, joints, K, None, None, None)
    V = (K @ qd.unsqueeze(-2).unsqueeze(-1)).squeeze(-1)
    Om = torch.cumsum(z * turning(qd, slides).unsqueeze(-1), dim=-2)  # world angular velocities Ω_i
    rdot = V[..., :3]
    pdot = rdot - torch.linalg.cross(Om, ca)  # ṗ_j = ṙ_j - Ω_j × R_j a_j
    zdot = torch.linalg.cross(Om, z)  # z_j turns with link j
    dr = rdot.unsqueeze(-2) - pdot.unsqueeze(-3)
    kvd = (
        torch.linalg.cross(zdot.unsqueeze(-3).expand_as(arm), arm)
        + torch.linalg.cross(zj.expand_as(dr), dr)
    )
    if slides is not None:
        kvd = torch.where(slides[:, None], zdot.unsqueeze(-3).expand_as(arm), kvd)
    kvd = kvd * mask
    # d/dt (R_iᵀ z_j) = R_iᵀ ((Ω_j - Ω_i) × z_j)
    rel = torch.linalg.cross((Om.unsqueeze(-3) - Om.unsqueeze(-2)), zj.expand_as(arm))
    kwd = torch.einsum("...iab,...ijb->...ija", rt, rel) * turns
    Kdot = torch.cat([kvd, kwd], dim=-1).transpose(-1, -2)
    return Kinematics(rot, com, joints, K, Kdot, V, V[..., 3:])


