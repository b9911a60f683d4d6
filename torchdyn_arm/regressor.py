"""Inertial parameters of a chain: the linear parametrization of its dynamics and its regressor.

Inverse dynamics is linear in each link's *inertial parameters* about its joint (link-frame origin):

- planar link, ``p = 4``: ``[m, h_x, h_y, I_zz]`` with ``h = m a`` (first moment) and ``I_zz = J + m |a|²``;
- spatial link, ``p = 10``: ``[m, h_x, h_y, h_z, I_xx, I_xy, I_xz, I_yy, I_yz, I_zz]`` with
  ``I = J + m (|a|² 1 - a aᵀ)`` (the inertia about the joint, link frame);

followed by the ``n`` joint dampings: ``π`` has ``n p + n`` entries and ``τ = Y(q, q̇, q̈) π``. With
``joints`` (a subset of :data:`JOINT_COLUMNS`, in that order) ``π`` also holds the ``n`` rotor inertias
(``armature``, columns ``q̈_j``) and the ``n`` Coulomb frictions (``friction``, columns ``tanh(q̇_j / v_j)``
with the chain's regularization velocity: the model's smoothed sign) of :mod:`torchdyn_arm.joints`; those it
does not hold are left out of ``Y π`` (the torque of a chain without them), and a chain built from ``π`` keeps
its template's. The regressor
``Y`` is built here from the kinematics of the chain with its COMs moved onto the joints (Newton–Euler
about each joint, projected by Kᵀ): an independent derivation of the dynamics that the tests hold against
``SerialChain.inverse_dynamics`` and Pinocchio's joint-torque regressor.
"""

from __future__ import annotations

import torch

from .chain import PlanarChain, SerialChain, SpatialChain

__all__ = ["JOINT_COLUMNS", "parameter_names", "inertial_parameters", "chain_from_parameters", "regressor",
           "chain_inertia_about_joint"]

#: the joint models ``π`` may hold after the dampings, in this order (``joints=`` of the functions here)
JOINT_COLUMNS = ("armature", "friction")
_JOINT_NAME = {"armature": "a", "friction": "f"}

_SPATIAL = ("m", "hx", "hy", "hz", "Ixx", "Ixy", "Ixz", "Iyy", "Iyz", "Izz")
_PLANAR = ("m", "hx", "hy", "Izz")
_UPPER = [0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]  # (Ixx, Ixy, Ixz, Iyy, Iyz, Izz) of a symmetric 3×3


def _per_link(chain: SerialChain) -> int:
    return 10 if isinstance(chain, SpatialChain) else 4


def _joints(joints) -> tuple:
    """``joints`` as the ordered tuple of :data:`JOINT_COLUMNS` it names; ``ValueError`` otherwise."""
    joints = tuple(joints)
    bad = [k for k in joints if k not in JOINT_COLUMNS]
    if bad:
        raise ValueError(f"joints must be among {list(JOINT_COLUMNS)}, got {bad}")
    return tuple(k for k in JOINT_COLUMNS if k in joints)


def parameter_names(chain: SerialChain, joints=()) -> list[str]:
    """Names of ``π``'s entries: ``m1, hx1, …, Izz1, m2, …, d1, …, dn`` (links and joints counted from 1), then
    ``a1 … an`` (rotor inertia) and ``f1 … fn`` (Coulomb friction) where ``joints`` names them."""
    names = _SPATIAL if isinstance(chain, SpatialChain) else _PLANAR
    n = chain.num_dof
    extra = [f"{_JOINT_NAME[k]}{i + 1}" for k in _joints(joints) for i in range(n)]
    return [f"{k}{i + 1}" for i in range(n) for k in names] + [f"d{i + 1}" for i in range(n)] + extra


def _skew(v: torch.Tensor) -> torch.Tensor:
    z = torch.zeros_like(v[..., 0])
    x, y, w = v.unbind(-1)
    return torch.stack([z, -w, y, w, z, -x, -y, x, z], -1).reshape(*v.shape, 3)


def inertial_parameters(chain: SerialChain, joints=()) -> torch.Tensor:
    """``π`` of a chain (module docstring): ``(n p + n,)`` plus ``n`` per joint model ``joints`` names, keeping
    the chain's autograd graph."""
    m, a, J = chain.mass, chain.a, chain.inertia
    h = m[:, None] * a
    if isinstance(chain, SpatialChain):
        Io = chain_inertia_about_joint(chain)
        per = torch.cat([m[:, None], h, Io[:, _UPPER[0], _UPPER[1]]], -1)
    else:
        per = torch.cat([m[:, None], h, (J + m * (a * a).sum(-1))[:, None]], -1)
    return torch.cat([per.reshape(-1), chain.damping, *(getattr(chain, k) for k in _joints(joints))])


def _split(chain: SerialChain, pi: torch.Tensor, joints=()):
    n, p = chain.num_dof, _per_link(chain)
    joints = _joints(joints)
    size = n * p + n * (1 + len(joints))
    if pi.shape[-1] != size:
        raise ValueError(f"pi must have {size} entries ({n} links × {p} + {n} dampings"
                         + "".join(f" + {n} {k}" for k in joints) + f"), got {pi.shape[-1]}")
    return pi[..., : n * p].reshape(*pi.shape[:-1], n, p), pi[..., n * p : n * p + n]


def chain_from_parameters(template: SerialChain, pi: torch.Tensor, joints=(), friction=None,
                          armature=None) -> SerialChain:
    """A chain with ``template``'s kinematics (joint offsets ``a + b``, axes, frames, base, gravity) and the
    inertial parameters ``π`` (``(n p + n,)`` plus the joint models ``joints`` names; the graph is kept).
    ``friction``, ``armature``: ``(n,)`` to use instead of the template's (or ``π``'s); the template's limits and
    friction velocity are kept. Raises ``ValueError`` where ``π`` is not a physical body (mass ≤ 0, COM inertia
    not positive definite, triangle inequality, negative damping, friction or rotor inertia)."""
    per, d = _split(template, pi, joints)
    n, held = template.num_dof, _joints(joints)
    given = {"friction": friction, "armature": armature}
    for k, name in enumerate(held):
        if given[name] is None:
            start = pi.shape[-1] - n * (len(held) - k)
            given[name] = pi[..., start : start + n]
    joints = {k: v for k, v in given.items() if v is not None}
    m, h = per[:, 0], per[:, 1 : template.dim + 1]
    if bool((m.detach() <= 0).any()):
        raise ValueError(f"pi: link masses must be positive, got {m.detach().tolist()}")
    a = h / m[:, None]
    offset = template.a + template.b
    if isinstance(template, SpatialChain):
        # the symmetric 3×3 from (Ixx, Ixy, Ixz, Iyy, Iyz, Izz), row by row
        Io = per[:, [4, 5, 6, 5, 7, 8, 6, 8, 9]].reshape(-1, 3, 3)
        J = Io - _parallel_axis(m, a)
        return SpatialChain(template.axes, a, offset - a, m, J, gravity=template.gravity, base=template.base,
                            rotations=template.rotations, damping=d, **_kept(template, joints))
    J = per[:, 3] - m * (a * a).sum(-1)
    return PlanarChain(a, offset - a, m, J, gravity=template.gravity, base=template.base, damping=d,
                       **_kept(template, joints))


def _kept(template: SerialChain, joints: dict) -> dict:
    """What a chain built from ``π`` takes from its template unless ``joints`` replaces it: the joint models
    that ``π`` does not hold (Coulomb friction, its regularization velocity, rotor inertia), the limits and
    the joint types (a planar chain's sliding directions too)."""
    kept = {"friction": template.friction, "armature": template.armature,
            "friction_velocity": template.friction_velocity, "limits": template.limits,
            "joint_types": template.joint_types}
    if isinstance(template, PlanarChain):
        kept["axes"] = template.axes
    return {**kept, **joints}


def _joint_frames(chain: SerialChain, like) -> SerialChain:
    """``chain``'s kinematics with every link's COM moved onto its joint (``a = 0``, ``b = a + b``): the frames the
    regressor's inertial parameters are expressed in. ``like`` moves (and detaches) a tensor."""
    offset = like(chain.a + chain.b)
    zero = torch.zeros_like(offset)
    kept = {"base": like(chain.base), "joint_types": chain.joint_types}
    if isinstance(chain, SpatialChain):
        return SpatialChain(like(chain.axes), zero, offset, like(chain.mass), like(chain.inertia),
                            rotations=like(chain.rotations), **kept)
    return PlanarChain(zero, offset, like(chain.mass), like(chain.inertia), axes=like(chain.axes), **kept)


def regressor(chain: SerialChain, q: torch.Tensor, qd: torch.Tensor, qdd: torch.Tensor, joints=()) -> torch.Tensor:
    """The joint-torque regressor ``Y (..., n, n p + n)`` with ``τ = Y π`` (module docstring), plus ``n`` columns
    per joint model ``joints`` names (``armature``: ``q̈_j``; ``friction``: ``tanh(q̇_j / v_j)``).

    Args: q, qd, qdd ``(..., n)`` rad, rad/s, rad/s² (batch dims broadcast). Only the chain's kinematics
    (joint offsets, axes, frames, base, gravity) and friction velocities enter; its inertial parameters do not.
    """
    (q, qd, qdd), _ = chain._validate([("q", q, "state"), ("qd", qd, "state"), ("qdd", qdd, "state")])
    q, qd, qdd = torch.broadcast_tensors(q, qd, qdd)
    like = lambda t: chain._like(q, t.detach())
    kin = _joint_frames(chain, like).kinematics(q, qd)
    acc = (kin.K @ qdd[..., None, :, None] + kin.Kdot @ qd[..., None, :, None]).squeeze(-1)  # (..., n, w)
    g = like(chain.gravity)
    rt = kin.rot.transpose(-1, -2)
    if isinstance(chain, SpatialChain):
        w, al = kin.omega, acc[..., 3:]  # body-frame angular velocity and acceleration
        u = (rt @ (acc[..., :3] - g).unsqueeze(-1)).squeeze(-1)  # origin acceleration minus gravity, body frame
        Sw = _skew(w)
        Z = torch.zeros_like(u[..., 0])

        def L(v):  # I v = L(v) [Ixx, Ixy, Ixz, Iyy, Iyz, Izz]
            x, y, z = v.unbind(-1)
            return torch.stack([x, y, z, Z, Z, Z, Z, x, Z, y, z, Z, Z, Z, x, Z, y, z], -1).reshape(*v.shape, 6)

        force = torch.cat([u.unsqueeze(-1), _skew(al) + Sw @ Sw, torch.zeros(*u.shape, 6, dtype=q.dtype,
                                                                            device=q.device)], -1)
        force = kin.rot @ force  # K's force rows are world-frame
        torque = torch.cat([torch.zeros_like(u).unsqueeze(-1), -_skew(u), L(al) + Sw @ L(w)], -1)
    else:
        th = acc[..., 2]  # angular acceleration
        w = kin.V[..., 2]  # angular velocity
        u = acc[..., :2] - g
        R = kin.rot  # world first moment R h: force = m u + α e_z × R h - ω² R h
        perp = torch.stack([-R[..., 1, :], R[..., 0, :]], -2)  # e_z × (R ·)
        force = torch.cat([u.unsqueeze(-1), th[..., None, None] * perp - (w**2)[..., None, None] * R,
                           torch.zeros_like(u).unsqueeze(-1)], -1)
        # torque about the joint: I α + (R h) × u = I α + hᵀ Rᵀ (u_y, -u_x)
        cu = torch.stack([u[..., 1], -u[..., 0]], -1)
        torque = torch.cat([torch.zeros_like(th)[..., None], (rt @ cu.unsqueeze(-1)).squeeze(-1),
                            th[..., None]], -1).unsqueeze(-2)
    A = torch.cat([force, torque], -2)  # (..., n, w, p): per-link wrench rows of K's layout
    Y = torch.einsum("...iwj,...iwk->...jik", kin.K, A)  # (..., n joints, n links, p)
    Y = Y.reshape(*Y.shape[:-2], -1)
    columns = {"armature": qdd, "friction": torch.tanh(qd / like(chain.friction_velocity))}
    return torch.cat([Y, torch.diag_embed(qd), *(torch.diag_embed(columns[k]) for k in _joints(joints))], -1)


def _parallel_axis(m: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    """``m (|a|² 1 - a aᵀ)`` per link, ``(n, 3, 3)``: a point mass's inertia about the joint."""
    eye = torch.eye(3, dtype=a.dtype, device=a.device)
    return m[:, None, None] * ((a * a).sum(-1)[:, None, None] * eye - a[:, :, None] * a[:, None, :])


def chain_inertia_about_joint(chain: SpatialChain) -> torch.Tensor:
    """``I = J + m (|a|² 1 - a aᵀ)``: each link's inertia about its joint, link frame, ``(n, 3, 3)``."""
    return chain.inertia + _parallel_axis(chain.mass, chain.a)
