"""Excitation trajectories for identification: finite Fourier series optimized for a well-conditioned regressor.

The classic of robot identification (Swevers, Ganseman, Tükel, De Schutter & Van Brussel 1997): each joint
follows a band-limited periodic trajectory

    q_j(t) = q0_j + Σ_{l=1..L} a_jl / (l ω_f) sin(l ω_f t) - b_jl / (l ω_f) cos(l ω_f t),

so that ``q̇``, ``q̈`` are analytic (no differentiation of measured data is needed to plan it), the motion is
periodic (data can be averaged over periods) and its bandwidth is ``L f_f``. The coefficients minimize the
condition number of the base-parameter regressor along the trajectory, each column scaled by the nominal size
of its base parameter (so that every parameter's torque contribution is seen), under joint, velocity and torque
limits (quadratic penalties, checked on the result). Users run the trajectory on their robot (feed-forward
``tau`` of the nominal model plus their own tracking loop) and fit the recording with ``train.fit_params``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from . import identification as ident
from ._batch import check_number
from .chain import SerialChain

__all__ = ["Excitation", "fourier_trajectory", "design_excitation"]


@dataclass
class Excitation:
    """A designed excitation: ``t (T,)`` s, ``q, qd, qdd (T, n)`` rad, rad/s, rad/s², ``tau (T, n)`` N·m (the
    nominal model's inverse dynamics along it), ``condition``: the scaled regressor's condition number, and the
    Fourier coefficients ``a, b (n, L)``, offsets ``q0 (n,)``, base frequency ``f`` Hz."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau: np.ndarray
    condition: float
    a: np.ndarray
    b: np.ndarray
    q0: np.ndarray
    f: float


def fourier_trajectory(t: torch.Tensor, a: torch.Tensor, b: torch.Tensor, q0: torch.Tensor, f: float):
    """``(q, qd, qdd)``, each ``(T, n)``, of the Fourier series (module docstring) at times ``t (T,)`` s for
    coefficients ``a, b (n, L)`` (rad/s) and offsets ``q0 (n,)`` rad, base frequency ``f`` Hz."""
    w = 2 * math.pi * f * torch.arange(1, a.shape[-1] + 1, dtype=a.dtype)  # (L,)
    wt = t[:, None, None] * w  # (T, 1, L)
    s, c = torch.sin(wt), torch.cos(wt)
    q = q0 + ((a * s - b * c) / w).sum(-1)
    qd = (a * c + b * s).sum(-1)
    qdd = ((-a * s + b * c) * w).sum(-1)
    return q, qd, qdd


def design_excitation(chain: SerialChain, seconds: float = 10.0, harmonics: int = 5, rate: float = 100.0,
                      q_range=None, qd_max=4.0, tau_max=None, iters: int = 300, seed: int = 0,
                      joints=(), log=None) -> Excitation:
    """Design a well-conditioned excitation trajectory for ``chain`` (its inertials are the nominal guess).

    Args:
        seconds: one period, s (base frequency ``1 / seconds``); harmonics: L; rate: sample rate of the result.
        q_range: ``|q_j - q0_j|`` limit, rad or m (number or ``(n,)``; default π for a revolute joint, and for
            a prismatic one its position limits' stroke: a prismatic joint without position limits needs a
            ``q_range``, or ``ValueError`` names it); qd_max: ``|q̇_j|`` limit, rad/s or m/s;
        tau_max: optional ``|τ_j|`` limit, N·m (nominal model); iters: Adam iterations; seed: initial guess.
            The chain's own :class:`~torchdyn_arm.JointLimits` bound the design as well: positions within
            ``[lower, upper]``, ``|q̇_j|`` within ``velocity``, ``|τ_j|`` within ``effort`` (where finite);
        joints: the joint models to identify as well (``identification.JOINT_COLUMNS``: ``"armature"``,
            ``"friction"``): their regressor columns join the conditioning, so that the design separates Coulomb
            friction (a column ``tanh(q̇ / v_s)``: the sign of the velocity) from damping (``q̇``) and inertia,
            which takes velocity reversals at several speeds.
    Returns: :class:`Excitation`. Raises ``ValueError`` if the optimized trajectory still violates a limit by
    more than 1 % (loosen the limits or give more harmonics).
    """
    seconds = check_number(seconds, "seconds", minimum=0, strict=True)
    harmonics = check_number(harmonics, "harmonics", integer=True, minimum=1)
    iters = check_number(iters, "iters", integer=True, minimum=0)
    chain = chain.double()
    n, f = chain.num_dof, 1.0 / seconds
    lim = lambda x: torch.as_tensor(x, dtype=torch.float64).expand(n).clone() if x is not None else None
    limits = chain.limits
    lower, upper = limits.lower.double(), limits.upper.double()
    if q_range is None:
        prismatic = torch.tensor([t == "prismatic" for t in chain.joint_types])
        for j in (prismatic & ~(torch.isfinite(lower) & torch.isfinite(upper))).nonzero().flatten().tolist():
            raise ValueError(f"joint {j + 1} is prismatic without position limits: give the chain its limits "
                             f"(limits.lower and limits.upper, m) or design_excitation a q_range (m)")
        q_range = torch.where(prismatic, math.inf, math.pi).double()
    q_range, qd_max, tau_max = lim(q_range), lim(qd_max), lim(tau_max)
    qd_max = torch.minimum(qd_max, limits.velocity.double())
    effort = limits.effort.double()
    if tau_max is not None or bool(torch.isfinite(effort).any()):
        tau_max = effort if tau_max is None else torch.minimum(tau_max, effort)
    g = torch.Generator().manual_seed(seed)
    a = (0.3 * qd_max[:, None] / harmonics * torch.randn(n, harmonics, generator=g, dtype=torch.float64))
    b = (0.3 * qd_max[:, None] / harmonics * torch.randn(n, harmonics, generator=g, dtype=torch.float64))
    # the centre starts at 0, or inside the position limits where 0 is outside them or close to one
    span = upper - lower
    inset = torch.where(torch.isfinite(span), 0.25 * span, torch.ones_like(span))
    q0 = torch.zeros(n, dtype=torch.float64).clamp(lower + inset, upper - inset)
    a, b, q0 = (x.requires_grad_() for x in (a, b, q0))
    base = ident.base_parameters(chain, joints=joints)
    beta = base.of(ident.inertial_parameters(chain, base.joints).detach())
    # each column scaled by its parameter's nominal size (its torque contribution), at least a tenth of the median
    # (of the nonzero ones where the median is 0: nominal guesses of 0, a friction not yet known, must not drop
    # their columns)
    size = beta.abs()
    middle = size.median()
    if not bool(middle > 0):
        middle = size[size > 0].median() if bool((size > 0).any()) else torch.ones((), dtype=size.dtype)
    scale = size.clamp_min(0.1 * middle)
    t_opt = torch.linspace(0, seconds, 400, dtype=torch.float64)[:-1]

    def objective():
        q, qd, qdd = fourier_trajectory(t_opt, a, b, q0, f)
        Y = base.columns(ident.regressor(chain, q, qd, qdd, base.joints)).reshape(-1, base.rank) * scale
        s = torch.linalg.svdvals(Y)
        pen = (torch.relu((q - q0).abs() - q_range) ** 2).sum() + (torch.relu(qd.abs() - qd_max) ** 2).sum()
        pen = pen + (torch.relu(lower - q) ** 2).sum() + (torch.relu(q - upper) ** 2).sum()
        if tau_max is not None:
            tau = chain.inverse_dynamics(q, qd, qdd)
            pen = pen + (torch.relu(tau.abs() / tau_max - 1) ** 2).sum()
        return torch.log(s[0] / s[-1]), torch.log(s[-1]), pen

    opt = torch.optim.Adam([a, b, q0], lr=0.05)
    for it in range(iters):
        opt.zero_grad()
        logcond, logmin, pen = objective()
        # a small condition number alone is met by slow, gentle motion; the smallest singular value rewards
        # the amplitude that every base parameter needs (E-optimal design), the limits cap it
        (logcond - logmin + 100 * pen).backward()
        opt.step()
        if log is not None and (it % 50 == 0 or it == iters - 1):
            log(f"  excitation iter {it:4d}: condition {math.exp(logcond.item()):.1f}, smallest singular value "
                f"{math.exp(logmin.item()):.3g}, penalty {pen.item():.2e}")
    with torch.no_grad():
        t = torch.arange(round(seconds * rate) + 1, dtype=torch.float64) / rate
        q, qd, qdd = fourier_trajectory(t, a, b, q0, f)
        tau = chain.inverse_dynamics(q, qd, qdd)
        checks = [("q_range", (q - q0).abs(), q_range), ("qd_max", qd.abs(), qd_max), ("tau_max", tau.abs(), tau_max)]
        for name, x, limit in checks:
            if limit is not None and bool((x > 1.01 * limit).any()):
                worst = (x / limit).amax(0)
                raise ValueError(f"the optimized trajectory exceeds {name} by up to {100 * (worst.max() - 1):.0f} % "
                                 f"(joint {int(worst.argmax()) + 1}); loosen the limits or raise harmonics")
        scale_q = torch.where(torch.isfinite(span), span, q_range)  # 1 % of the position range
        outside = torch.maximum(lower - q, q - upper).amax(0)
        if bool((outside > 0.01 * scale_q).any()):
            j = int((outside / scale_q).argmax())
            raise ValueError(f"the optimized trajectory leaves the position limits of joint {j + 1} by "
                             f"{float(outside[j]):.3g} rad; loosen the limits or raise harmonics")
        cond = math.exp(objective()[0].item())
    np_ = lambda x: x.detach().numpy()
    return Excitation(np_(t), np_(q), np_(qd), np_(qdd), np_(tau), cond, np_(a), np_(b), np_(q0), f)
