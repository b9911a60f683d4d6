"""Inertial parameters of a chain: the linear parametrization of its dynamics, base parameters, least squares.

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

Only the *base parameters* (independent combinations of the columns of ``Y``) are determined by joint-space
data; :func:`base_parameters` finds them numerically (QR of the regressor at random states).

Physical consistency: a link's parameters come from a mass distribution iff its *pseudo-inertia*
``P = [[Σ, h], [hᵀ, m]] ≻ 0`` with ``Σ = ½ tr(I) 1 - I`` (spatial; planar: ``Σ`` is 2×2 with ``tr Σ = I_zz``)
(Wensing, Kim & Slotine 2017). :class:`PhysicalParameters` keeps every iterate consistent by the log-Cholesky
factorization ``P = U Uᵀ`` (Rucker & Wensing 2022).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from .chain import PlanarChain, SerialChain, SpatialChain
from .kinematics import planar_kinematics, spatial_kinematics
from .parameters import NonNegative

__all__ = ["JOINT_COLUMNS", "parameter_names", "inertial_parameters", "chain_from_parameters", "regressor",
           "BaseParameters", "base_parameters", "LeastSquares", "least_squares", "PhysicalParameters",
           "dynamics_errors", "ExcitationWarning"]

#: the joint models ``π`` may hold after the dampings, in this order (``joints=`` of the functions here)
JOINT_COLUMNS = ("armature", "friction")
_JOINT_NAME = {"armature": "a", "friction": "f"}

_SPATIAL = ("m", "hx", "hy", "hz", "Ixx", "Ixy", "Ixz", "Iyy", "Iyz", "Izz")
_PLANAR = ("m", "hx", "hy", "Izz")
_UPPER = [0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]  # (Ixx, Ixy, Ixz, Iyy, Iyz, Izz) of a symmetric 3×3


class ExcitationWarning(UserWarning):
    """The data do not (or barely) excite some base parameters: their estimates are unreliable."""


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


def regressor(chain: SerialChain, q: torch.Tensor, qd: torch.Tensor, qdd: torch.Tensor, joints=()) -> torch.Tensor:
    """The joint-torque regressor ``Y (..., n, n p + n)`` with ``τ = Y π`` (module docstring), plus ``n`` columns
    per joint model ``joints`` names (``armature``: ``q̈_j``; ``friction``: ``tanh(q̇_j / v_j)``).

    Args: q, qd, qdd ``(..., n)`` rad, rad/s, rad/s² (batch dims broadcast). Only the chain's kinematics
    (joint offsets, axes, frames, base, gravity) and friction velocities enter; its inertial parameters do not.
    """
    (q, qd, qdd), _ = chain._validate([("q", q, "state"), ("qd", qd, "state"), ("qdd", qdd, "state")])
    q, qd, qdd = torch.broadcast_tensors(q, qd, qdd)
    like = lambda t: chain._like(q, t.detach())
    offset = like(chain.a + chain.b)
    zero = torch.zeros_like(offset)
    slides = chain._slides(q)
    if isinstance(chain, SpatialChain):
        kin = spatial_kinematics(q, qd, like(chain.axes), like(chain.rotations), zero, offset, like(chain.base),
                                 slides=slides)
    else:
        kin = planar_kinematics(q, qd, zero, offset, like(chain.base), slides=slides, axes=like(chain.axes))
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


@dataclass
class BaseParameters:
    """The identifiable combinations ``β = π[independent] + C π[dependent]`` of a chain's parameters.

    independent, dependent: index lists into ``π``; combination: ``(r, P - r)`` matrix ``C``; names: readable
    expressions of each ``β_k``; joints: the joint models ``π`` holds (:data:`JOINT_COLUMNS`);
    :meth:`BaseParameters.of` maps ``π (..., P)`` to ``β (..., r)``; :meth:`BaseParameters.columns` selects
    ``Y``'s base columns, so that ``τ = Y[..., independent] β``.
    """

    independent: list
    dependent: list
    combination: torch.Tensor
    names: list
    joints: tuple = ()

    @property
    def rank(self) -> int:
        """Number of base parameters r."""
        return len(self.independent)

    def of(self, pi: torch.Tensor) -> torch.Tensor:
        """Base parameters ``β (..., r)`` of full parameters ``π (..., P)``."""
        C = self.combination.to(pi)
        return pi[..., self.independent] + pi[..., self.dependent] @ C.T

    def columns(self, Y: torch.Tensor) -> torch.Tensor:
        """The regressor's base columns ``Y[..., independent]``, so that ``τ = columns(Y) β``."""
        return Y[..., self.independent]


def base_parameters(chain: SerialChain, samples: int = 500, seed: int = 0, tol: float = 1e-9,
                    joints=()) -> BaseParameters:
    """The chain's base parameters (:class:`BaseParameters`), found numerically from the regressor at
    ``samples`` random states (q uniform in [-π, π], q̇ and q̈ standard normal): a QR of the stacked, column-scaled
    regressor in a fixed column order picks the independent columns, and ``C`` solves ``Y_dep = Y_ind C``.
    ``joints``: the joint models ``π`` holds besides the dampings (:data:`JOINT_COLUMNS`). A rotor on the first
    joint of a planar chain (or on a joint whose axis stays fixed) regroups with the inertia about that joint."""
    joints = _joints(joints)
    gen = torch.Generator().manual_seed(seed)
    n = chain.num_dof
    r = lambda: torch.randn(samples, n, generator=gen, dtype=torch.float64)
    q = math.pi * (2 * torch.rand(samples, n, generator=gen, dtype=torch.float64) - 1)
    Y = regressor(chain.double(), q, r(), r(), joints).reshape(samples * n, -1).numpy()
    # a greedy choice of independent columns in a fixed order (per link: inertia, first moment, mass; links
    # from the base out; dampings and joint models last) keeps the names readable: a child's mass then regroups
    # into its parent's parameters (β = I_zz1 + l1² m2, …), as in the classic symbolic regrouping
    p = _per_link(chain)
    order = [i * p + k for i in range(n) for k in reversed(range(p))] + list(range(n * p, Y.shape[1]))
    scale = np.linalg.norm(Y, axis=0)
    Ys = Y[:, order] / np.where(scale[order] > 0, scale[order], 1.0)
    R = np.linalg.qr(Ys, mode="r")
    keep = (np.abs(np.diag(R)) > tol) & (scale[order] > tol * scale.max())
    ind = sorted(o for o, k in zip(order, keep, strict=True) if k)
    dep = sorted(o for o, k in zip(order, keep, strict=True) if not k)
    rank = len(ind)
    # β = π_ind + C π_dep with Y_dep = Y_ind C (least squares; exact up to round-off)
    C = np.linalg.lstsq(Y[:, ind], Y[:, dep], rcond=None)[0] if dep else np.zeros((rank, 0))
    C[np.abs(C) < 1e-10] = 0.0
    names_pi = parameter_names(chain, joints)
    names = []
    for k, i in enumerate(ind):
        terms = [names_pi[i]] + [f"{c:+.4g} {names_pi[j]}" for c, j in zip(C[k], dep, strict=True) if c != 0]
        names.append(" ".join(terms))
    return BaseParameters(ind, dep, torch.as_tensor(C), names, joints)


@dataclass
class LeastSquares:
    """A least-squares identification: ``beta (r,)`` base-parameter estimate, ``std (r,)`` its standard
    deviations (``σ² (Y_bᵀ Y_b)⁻¹`` from the residual), ``base``, and ``unexcited``: the names of the base
    parameters the data leave undetermined (no excitation, or relative standard deviation above the limit)."""

    beta: torch.Tensor
    std: torch.Tensor
    base: BaseParameters
    unexcited: list


def least_squares(chain: SerialChain, q, qd, qdd, tau, base: BaseParameters | None = None, warn: bool = True,
                  rel_std_warn: float = 0.2, joints=()) -> LeastSquares:
    """Classical linear least-squares identification: ``β̂ = argmin Σ |Y_b(q, q̇, q̈) β - τ|²``.

    Args: q, qd, qdd, tau ``(T, n)`` (estimated velocities and accelerations, measured torques);
    base: from :func:`base_parameters` (computed if None); warn: emit an :class:`ExcitationWarning` naming
    each base parameter in ``LeastSquares.unexcited``; rel_std_warn: the relative standard deviation
    above which a base parameter counts as poorly excited; joints: the joint models to identify besides the
    dampings (:data:`JOINT_COLUMNS`; with ``base`` given, its own are used).
    """
    base = base_parameters(chain, joints=joints) if base is None else base
    Y = base.columns(regressor(chain, q, qd, qdd, base.joints)).reshape(-1, base.rank).double()
    y = torch.as_tensor(tau, dtype=torch.float64).reshape(-1)
    if Y.shape[0] < base.rank:
        raise ValueError(f"too few samples: {Y.shape[0]} torque values for {base.rank} base parameters")
    scale = torch.linalg.vector_norm(Y, dim=0).clamp_min(1e-300)
    U, S, Vh = torch.linalg.svd(Y / scale, full_matrices=False)
    ok = S > 1e-8 * S[0]
    beta = (Vh.T[:, ok] @ ((U[:, ok].T @ y) / S[ok])) / scale
    sigma2 = float(((Y @ beta - y) ** 2).sum()) / max(Y.shape[0] - base.rank, 1)
    cov = (Vh.T[:, ok] / S[ok] ** 2) @ Vh[ok] / scale[:, None] / scale[None, :] * sigma2
    std = torch.sqrt(torch.diagonal(cov).clamp_min(0))
    # a direction the data do not see at all has no estimate: name it by its largest component
    for k in torch.nonzero(~ok).flatten().tolist():
        std[int(Vh[k].abs().argmax())] = float("inf")
    rel = std / beta.abs().clamp_min(1e-12)
    bad = [base.names[k] for k in torch.nonzero(rel > rel_std_warn).flatten().tolist()]
    if bad and warn:
        warnings.warn(f"the data do not excite these base parameters well (unexcited, or relative standard "
                      f"deviation > {rel_std_warn:.0%}), their estimates are unreliable: {bad}; record richer "
                      "motion (every joint, faster, through more of its range: excitation.design_excitation)",
                      ExcitationWarning,
                      stacklevel=2)
    return LeastSquares(beta, std, base, bad)


class PhysicalParameters(nn.Module):
    """Physically consistent inertial parameters by the log-Cholesky pseudo-inertia (module docstring).

    ``forward()`` returns ``π (n p + n,)``; every value it can produce is a physical mass distribution with
    non-negative damping (softplus). Initialized at ``template``'s parameters.
    """

    def __init__(self, template: SerialChain):
        super().__init__()
        self.spatial = isinstance(template, SpatialChain)
        n, d = template.num_dof, template.dim
        pi = inertial_parameters(template).detach().double()
        per, damp = _split(template, pi)
        m, h = per[:, 0], per[:, 1 : d + 1]
        if self.spatial:
            Io = chain_inertia_about_joint(template).detach().double()
            Sigma = 0.5 * torch.diagonal(Io, dim1=-2, dim2=-1).sum(-1)[:, None, None] * torch.eye(3) - Io
        else:
            # planar: only tr Σ = I_zz enters the dynamics; Σ = h hᵀ/m + (J/2) 1 is the disc-like body with the
            # COM inertia J = I_zz - |h|²/m, well inside the cone
            hh = h[:, :, None] * h[:, None, :] / m[:, None, None]
            J = per[:, 3] - torch.diagonal(hh, dim1=-2, dim2=-1).sum(-1)
            Sigma = hh + 0.5 * J[:, None, None] * torch.eye(2, dtype=pi.dtype)
        P = torch.cat([torch.cat([Sigma, h[:, :, None]], -1), torch.cat([h[:, None, :], m[:, None, None]], -1)], -2)
        # P = U Uᵀ with U upper triangular: flip, Cholesky, flip back
        flip = lambda X: X.flip(-1).flip(-2)
        U = flip(torch.linalg.cholesky(flip(P)))
        self.log_diag = nn.Parameter(torch.log(torch.diagonal(U, dim1=-2, dim2=-1)))
        iu = torch.triu_indices(d + 1, d + 1, 1)
        self.register_buffer("iu", iu)
        self.off = nn.Parameter(U[:, iu[0], iu[1]])
        self.d_raw = nn.Parameter(NonNegative().right_inverse(damp.clamp_min(1e-4)))
        self.n, self.d = n, d

    def pseudo_inertia(self) -> torch.Tensor:
        """``P (n, d+1, d+1)``, positive definite."""
        n = self.n
        U = torch.diag_embed(torch.exp(self.log_diag))
        U = U.index_put((torch.arange(n, device=U.device)[:, None], self.iu[0], self.iu[1]), self.off)
        return U @ U.transpose(-1, -2)

    def forward(self) -> torch.Tensor:
        P = self.pseudo_inertia()
        d = self.d
        Sigma, h, m = P[:, :d, :d], P[:, :d, d], P[:, d, d]
        tr = torch.diagonal(Sigma, dim1=-2, dim2=-1).sum(-1)
        if self.spatial:
            Io = tr[:, None, None] * torch.eye(3, dtype=P.dtype, device=P.device) - Sigma
            per = torch.cat([m[:, None], h, Io[:, _UPPER[0], _UPPER[1]]], -1)
        else:
            per = torch.cat([m[:, None], h, tr[:, None]], -1)
        return torch.cat([per.reshape(-1), NonNegative()(self.d_raw)])


def _parallel_axis(m: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    """``m (|a|² 1 - a aᵀ)`` per link, ``(n, 3, 3)``: a point mass's inertia about the joint."""
    eye = torch.eye(3, dtype=a.dtype, device=a.device)
    return m[:, None, None] * ((a * a).sum(-1)[:, None, None] * eye - a[:, :, None] * a[:, None, :])


def chain_inertia_about_joint(chain: SpatialChain) -> torch.Tensor:
    """``I = J + m (|a|² 1 - a aᵀ)``: each link's inertia about its joint, link frame, ``(n, 3, 3)``."""
    return chain.inertia + _parallel_axis(chain.mass, chain.a)


def dynamics_errors(template: SerialChain, pi_fit, pi_true, q: torch.Tensor, qd: torch.Tensor | None = None,
                    joints=None) -> dict:
    """Worst-case relative errors of a fitted model over the states ``q (N, n)`` (and ``qd (N, n)``).

    Each error is ``max_q |X_fit(q) - X_true(q)| / max(|X_true(q)|, 1)`` — Frobenius norm for ``M``, Euclidean
    for ``G = ∂U/∂q`` and the bias forces ``C(q, q̇) + G(q)`` — in the units of ``X`` (kg·m², N·m): the floor
    of 1 keeps a vanishing reference (G near the upright or hanging poses) from dividing by ~0. ``pi_fit``,
    ``pi_true``: parameter vectors or chains (least-squares estimates need not be physical). ``joints``: the
    joint models the vectors hold (:data:`JOINT_COLUMNS`); None: the rotor inertia where both are chains (``M``
    is the links' and the rotors'), none otherwise.
    """
    both = isinstance(pi_fit, SerialChain) and isinstance(pi_true, SerialChain)
    joints = _joints(("armature",) if both else ()) if joints is None else _joints(joints)
    as_pi = lambda p: inertial_parameters(p, joints).detach() if isinstance(p, SerialChain) else torch.as_tensor(p)
    pf, pt = as_pi(pi_fit).double(), as_pi(pi_true).double()
    n = template.num_dof
    z = torch.zeros_like(q)
    eye = torch.eye(n, dtype=q.dtype, device=q.device).expand(q.shape[0], n, n)
    Yg = regressor(template, q, z, z, joints)
    Ym = regressor(template, q.unsqueeze(-2), torch.zeros_like(eye), eye, joints) - Yg.unsqueeze(-3)  # row j: M e_j
    forces = n * _per_link(template)  # the joints' dissipative forces (dampings, friction) are not C + G
    keep = torch.ones(pf.shape[-1], dtype=pf.dtype)
    keep[forces : forces + n] = 0
    if "friction" in joints:
        keep[-n:] = 0
    nodamp = lambda p: p * keep
    rel = lambda a, b, dims: (torch.linalg.vector_norm(a - b, dim=dims)
                              / torch.linalg.vector_norm(b, dim=dims).clamp_min(1.0)).max().item()
    out = {"mass_matrix": rel(Ym @ pf, Ym @ pt, (-2, -1)), "gravity": rel(Yg @ pf, Yg @ pt, -1)}
    if qd is not None:
        Yb = regressor(template, q, qd, z, joints)
        out["bias"] = rel(Yb @ nodamp(pf), Yb @ nodamp(pt), -1)
    return out
