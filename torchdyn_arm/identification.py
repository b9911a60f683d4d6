"""Identification of a chain's inertial parameters: base parameters, least squares, physical consistency.

The parameter vector ``π`` and the regressor ``Y`` with ``τ = Y(q, q̇, q̈) π`` are
:mod:`torchdyn_arm.regressor`'s (its names are re-exported here).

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

from .chain import SerialChain, SpatialChain
from .parameters import NonNegative
from .regressor import (
    _UPPER,
    JOINT_COLUMNS,
    _joints,
    _per_link,
    _split,
    chain_from_parameters,
    chain_inertia_about_joint,
    inertial_parameters,
    parameter_names,
    regressor,
)

__all__ = ["JOINT_COLUMNS", "parameter_names", "inertial_parameters", "chain_from_parameters", "regressor",
           "BaseParameters", "base_parameters", "LeastSquares", "least_squares", "PhysicalParameters",
           "dynamics_errors", "ExcitationWarning", "chain_inertia_about_joint"]


class ExcitationWarning(UserWarning):
    """The data do not (or barely) excite some base parameters: their estimates are unreliable."""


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
