"""What a model's constructor checks and how its learnable parameters stay physical: the validation of
parameter tensors, the parametrizations and the :class:`Learnable` mixin behind ``make_learnable``, and the
joints' :class:`JointLimits` and types."""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn
from torch.nn.utils import parametrize

from ._batch import as_tensor

__all__ = ["Positive", "NonNegative", "PositiveDefinite", "Learnable", "JointLimits", "JOINT_TYPES", "param",
           "check_positive", "unit_axes", "check_inertia", "check_joint_types"]


# --------------------------------------------------------------------------------------------------------------
# parametrizations for learnable physical parameters (positive masses, positive-definite inertias)


class Positive(nn.Module):
    """``x = exp(u)``: a positive parameter (masses, planar inertias)."""

    def forward(self, u):
        return torch.exp(u)

    def right_inverse(self, x):
        """``u = log(x)``."""
        return torch.log(x)


class NonNegative(nn.Module):
    """``x = softplus(u)``: a non-negative parameter (damping); zero maps to a very small positive value."""

    def forward(self, u):
        return nn.functional.softplus(u)

    def right_inverse(self, x):
        """``u = softplus⁻¹(x)`` (``x`` clamped to at least 1e-8)."""
        x = x.clamp_min(1e-8)
        return x + torch.log(-torch.expm1(-x))


class PositiveDefinite(nn.Module):
    """``J = L Lᵀ`` with ``L`` lower-triangular with ``exp`` on the diagonal: a positive-definite 3×3 inertia."""

    def forward(self, u):
        L = torch.tril(u, -1) + torch.diag_embed(torch.exp(torch.diagonal(u, dim1=-2, dim2=-1)))
        return L @ L.transpose(-1, -2)

    def right_inverse(self, x):
        """``u`` from the Cholesky factor of ``x``, with ``log`` on its diagonal."""
        L = torch.linalg.cholesky(x)
        return torch.tril(L, -1) + torch.diag_embed(torch.log(torch.diagonal(L, dim1=-2, dim2=-1)))


class Learnable:
    """A model's tensors as ``nn.Module`` state, and :meth:`make_learnable` (a mixin of ``nn.Module`` models):
    ``_LEARNABLE`` names the tensors that may become parameters, ``_CONSTRAINTS`` the parametrization of each
    constrained one (a subclass extends it)."""

    _LEARNABLE: tuple = ()
    _CONSTRAINTS: dict = {}

    def _store(self, name: str, t: torch.Tensor) -> None:
        # nn.Parameters stay parameters; other tensors (with their autograd graph) become buffers so that
        # model.to(...) moves them.
        if isinstance(t, nn.Parameter):
            self.register_parameter(name, t)
        else:
            self.register_buffer(name, t)

    def make_learnable(self, *names: str):
        """Turn physical parameters into ``nn.Parameter`` objects, constrained by a parametrization (not clamping).

        ``mass`` stays positive (exp), ``inertia`` positive definite (Cholesky factor; planar: exp),
        ``damping``, ``friction`` and ``armature`` non-negative (softplus); ``a``, ``b``, ``base`` are free. The
        current values are kept.
        The unconstrained tensors are at ``model.parametrizations.<name>.original``; ``model.parameters()``
        yields them, so ``torch.optim.Adam(model.parameters())`` trains the physical model. Returns ``self``.
        """
        for name in names:
            if name not in self._LEARNABLE:
                raise ValueError(f"names must be among {sorted(self._LEARNABLE)}, got {name!r}")
            value = getattr(self, name).detach().clone()
            if parametrize.is_parametrized(self, name):
                continue
            delattr(self, name)
            self.register_parameter(name, nn.Parameter(value))
            constraint = self._CONSTRAINTS.get(name)
            if constraint is not None:
                parametrize.register_parametrization(self, name, constraint())
        return self


# --------------------------------------------------------------------------------------------------------------


def param(x, name: str, shape: tuple, dtype=torch.float64) -> torch.Tensor:
    """``x`` as a real, finite tensor of exactly ``shape`` (a tensor keeps its dtype and graph; numbers and
    lists become ``dtype``); ``ValueError`` naming ``name`` otherwise."""
    if isinstance(x, bool):
        raise ValueError(f"{name} must be a number or an array of shape {tuple(shape)}, got {x!r}")
    if isinstance(x, torch.Tensor) and (x.is_complex() or x.dtype == torch.bool):
        raise ValueError(f"{name} must be real, got dtype {x.dtype}")
    try:
        t = as_tensor(x, dtype=x.dtype if isinstance(x, torch.Tensor) else dtype)
    except (TypeError, ValueError, RuntimeError):
        raise ValueError(f"{name} must be a real array of shape {tuple(shape)}, got {x!r}") from None
    if not t.is_floating_point():
        t = t.to(dtype)
    if tuple(t.shape) != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}, got {tuple(t.shape)}")
    if not bool(torch.isfinite(t.detach()).all()):
        raise ValueError(f"{name} must be finite, got {t.detach().tolist()}")
    return t


def check_positive(t: torch.Tensor, name: str) -> None:
    """``ValueError`` naming ``name`` and the entries unless every entry of ``t`` is positive."""
    bad = (t.detach() <= 0).nonzero().flatten().tolist()
    if bad:
        raise ValueError(f"{name} must be positive, got {t.detach().tolist()} (entries {bad})")


def unit_axes(axes: torch.Tensor, needed) -> torch.Tensor:
    """``axes (n, d)`` normalized; a zero axis is an error where ``needed[i]`` (else it is left as it is)."""
    norms = torch.linalg.vector_norm(axes.detach(), dim=-1)
    for i in (norms < 1e-12).nonzero().flatten().tolist():
        if needed[i]:
            raise ValueError(f"axes[{i}] must be non-zero, got {axes[i].detach().tolist()}")
    return axes / torch.where(norms < 1e-12, torch.ones_like(norms), norms)[:, None]


def check_inertia(J: torch.Tensor, name: str = "inertia") -> None:
    """``ValueError`` unless every ``J[i]`` (``(n, 3, 3)``) is symmetric, positive definite and satisfies the
    triangle inequality of principal moments."""
    Jd = J.detach()
    asym = (Jd - Jd.transpose(-1, -2)).abs().amax(dim=(-1, -2))
    tol = 1e-9 * Jd.abs().amax(dim=(-1, -2)).clamp_min(1.0)
    for i in (asym > tol).nonzero().flatten().tolist():
        raise ValueError(f"{name}[{i}] must be symmetric, got {Jd[i].tolist()}")
    eig = torch.linalg.eigvalsh(Jd)
    for i in (eig[..., 0] <= 0).nonzero().flatten().tolist():
        raise ValueError(f"{name}[{i}] must be positive definite, got eigenvalues {eig[i].tolist()}")
    # a mass distribution's principal moments satisfy I1 + I2 >= I3 (MuJoCo rejects a model that breaks it)
    for i in (eig[..., 0] + eig[..., 1] < eig[..., 2] * (1 - 1e-9)).nonzero().flatten().tolist():
        raise ValueError(f"{name}[{i}] must satisfy the triangle inequality of principal moments (I1 + I2 >= I3), "
                         f"got principal moments {eig[i].tolist()}")


class JointLimits(NamedTuple):
    """Limits of the joints, each ``(n,)``: position ``lower`` ≤ ``upper`` (rad), ``velocity`` (rad/s) and
    ``effort`` (N·m), positive; ``±inf`` where a joint has none. Model data (read from and written to URDF
    ``<limit>`` and MJCF ``range`` / ``actuatorfrcrange``): the dynamics do not enforce them.
    """

    lower: torch.Tensor
    upper: torch.Tensor
    velocity: torch.Tensor
    effort: torch.Tensor

    @classmethod
    def of(cls, limits, n: int) -> JointLimits:
        """``limits`` (a :class:`JointLimits`, a mapping with any of its fields, or None: no limits) checked and
        completed for ``n`` joints (float64 tensors). ``ValueError`` naming the field otherwise."""
        given = {} if limits is None else dict(limits._asdict() if isinstance(limits, JointLimits) else limits)
        unknown = sorted(set(given) - set(cls._fields))
        if unknown:
            raise ValueError(f"limits must have fields among {list(cls._fields)}, got {unknown}")
        inf = float("inf")
        default = {"lower": -inf, "upper": inf, "velocity": inf, "effort": inf}
        out = {}
        for name in cls._fields:
            value = given.get(name)
            t = torch.full((n,), default[name], dtype=torch.float64) if value is None else \
                as_tensor(value, dtype=torch.float64).detach().clone()
            if t.dim() == 0:
                t = t.expand(n).clone()
            if t.shape != (n,):
                raise ValueError(f"limits.{name} must have shape ({n},), got {tuple(t.shape)}")
            if bool(t.isnan().any()):
                raise ValueError(f"limits.{name} must not be NaN, got {t.tolist()}")
            if name in ("velocity", "effort") and bool((t <= 0).any()):
                raise ValueError(f"limits.{name} must be positive (inf: none), got {t.tolist()}")
            out[name] = t
        if bool((out["lower"] > out["upper"]).any()):
            raise ValueError(f"limits.lower must not exceed limits.upper, got {out['lower'].tolist()} and "
                             f"{out['upper'].tolist()}")
        return cls(**out)


#: the joint types of a serial chain, by URDF's names; a joint turns about its axis or slides along it
JOINT_TYPES = ("revolute", "prismatic")


def check_joint_types(types, n: int) -> tuple:
    """``types`` (None: all revolute) checked as ``n`` of :data:`JOINT_TYPES`; ``ValueError`` naming it."""
    if types is None:
        return ("revolute",) * n
    if isinstance(types, str) or len(types) != n:
        raise ValueError(f"joint_types must be a sequence of {n} of {list(JOINT_TYPES)}, got {types!r}")
    for i, t in enumerate(types):
        if t not in JOINT_TYPES:
            raise ValueError(f"joint_types[{i}] must be one of {list(JOINT_TYPES)}, got {t!r}")
    return tuple(types)
