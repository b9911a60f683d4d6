"""The DEL residual, written once on :mod:`torchdyn_arm.algebra` over a configuration space: the kernels of a
chain (:mod:`torchdyn_arm.fused`), a rigid body (:mod:`torchdyn_arm.fused_rigid`) and a floating base
(:mod:`torchdyn_arm.fused_floating`) are configurations of it.

A step ``q_k → q_{k+1}`` of a configuration made of blocks has a midpoint ``q̄``, a discrete velocity ``v`` and
a covector pullback (:class:`Step`). With the continuous covectors ``A = ∂L/∂q + F`` and ``B = ∂L/∂q̇`` at
``(q̄, v)`` (:mod:`torchdyn_arm.algorithms.lagrangian`), the pullback gives the discrete ones,
``(D₁L_d + F_d⁻, D₂L_d + F_d⁺)``, and the step solves (DESIGN.md §2)

    ``r = p_k + D₁L_d + F_d⁻ = 0``,   ``p_{k+1} = D₂L_d + F_d⁺``.

Two kinds of block, each written once:

- :func:`vector` (a chain's joints, a base's position): ``q̄ = (q_k + q_{k+1})/2``, ``v = (q_{k+1} - q_k)/h``,
  pullback ``((h/2) A - B, (h/2) A + B)``;
- :func:`rotation` (a unit-quaternion attitude): the geodesic midpoint ``Q̄ = Q_k ⊗ m``, ``ω = (2/h) u`` and
  the pullback of :mod:`torchdyn_arm.attitude`, in the relative rotation ``Δ = Q_k† ⊗ Q_{k+1} = [s; u]`` (the
  attitude's unknown: Newton retracts it, ``Δ ⊗ exp(δφ)``).

A system's configuration is one of these: a chain's is :func:`vector`, a floating base's (and a rigid body's,
without joints) is :func:`floating`. The general adaptive solve (:mod:`torchdyn_arm.discrete`, batched tensors,
differentiated by autograd) runs the same midpoint rules through the systems' ``midpoint`` hooks, which are
:func:`on_tensors` of them.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import torch

from . import attitude
from .algebra import Dual, qconj, qmul, scale

__all__ = ["Step", "relative", "vector", "rotation", "joined", "floating", "floating_step", "on_tensors",
           "del_residual"]


class Step(NamedTuple):
    """The midpoint rule of a step: ``qm`` (entries of ``q̄``), ``v`` (entries of the discrete velocity, one per
    tangent direction) and ``pull(A, B) -> (c0, c1)``, the discrete covectors ``(D₁L_d + F_d⁻, D₂L_d + F_d⁺)``
    of the continuous ones ``A`` (None: zero) and ``B`` (lists, one entry per tangent direction)."""

    qm: list
    v: list
    pull: Callable


def vector(q0, q1, h: float) -> Step:
    """The midpoint rule of vector coordinates ``q0 → q1`` (entries; ``q1``'s may carry tangents)."""
    qm = [0.5 * (b + a) for a, b in zip(q0, q1, strict=True)]  # (the Dual on the left: see algebra.Dual)
    v = [(b - a) / h for a, b in zip(q0, q1, strict=True)]

    def pull(A, B):
        if A is None:
            return [-x for x in B], list(B)
        half = [(0.5 * h) * x for x in A]
        return [x - y for x, y in zip(half, B, strict=True)], [x + y for x, y in zip(half, B, strict=True)]

    return Step(qm, v, pull)


def relative(Q0, Q1):
    """The relative rotation ``Δ = Q0† ⊗ Q1`` of a step's attitudes (4 entries each): the attitude's unknown."""
    return qmul(qconj(Q0), Q1)


def rotation(Q0, D, h: float) -> Step:
    """The midpoint rule of an attitude ``Q0 → Q0 ⊗ D`` (4 entries each): ``q̄ = Q0 ⊗ m`` (4 entries),
    ``v = ω = (2/h) u`` (3) and the pullback to body rotation vectors applied to ``Q0`` and ``Q0 ⊗ D``."""
    inv, m = attitude.midpoint(D)

    def pull(A, B):
        c0, c1 = attitude.pullback(D, inv, m, None if A is None else scale(h, A), scale(h, B), h)
        return list(c0), list(c1)

    return Step(list(qmul(Q0, m)), list(scale(2.0 / h, D[1:])), pull)


def joined(*steps: Step) -> Step:
    """The midpoint rule of a product of blocks (a floating base: position, attitude, joints), in order."""

    def pull(A, B):
        c0, c1, k = [], [], 0
        for s in steps:
            d = len(s.v)
            a, b = s.pull(None if A is None else A[k:k + d], B[k:k + d])
            c0, c1, k = c0 + a, c1 + b, k + d
        return c0, c1

    return Step([x for s in steps for x in s.qm], [x for s in steps for x in s.v], pull)


def floating(q0, r1, D, th1, h: float) -> Step:
    """The midpoint rule of a floating configuration ``q = [r (3), Q (4), θ (n)]`` from ``q0`` (7 + n entries,
    the attitude's Duals) to ``[r1, Q0 ⊗ D, th1]``: position, attitude and joints (``n = 0``: a rigid body)."""
    return joined(vector(q0[:3], r1, h), rotation(q0[3:7], D, h), vector(q0[7:], th1, h))


def floating_step(q0, q1, h: float) -> Step:
    """:func:`floating` of the step ``q0 → q1`` (7 + n Dual entries each), ``Δ = Q0† ⊗ Q1``."""
    return floating(q0, q1[:3], relative(q0[3:7], q1[3:7]), q1[7:], h)


def on_tensors(step_of, q0: torch.Tensor, q1: torch.Tensor, h: float):
    """A configuration's midpoint rule on batched tensors: ``step_of(q0, q1, h) -> Step`` (:func:`vector`,
    :func:`floating_step`) run on the entries of ``q0, q1 (..., ·)`` → ``(q̄ (..., ·), v (..., d), pullback)``
    with ``pullback(A, B) -> (c0, c1)`` on ``(..., d)`` tensors (:class:`Step`'s ``pull``)."""
    wrap = lambda x: [Dual(c) for c in x.unbind(-1)]
    stack = lambda xs: torch.stack(torch.broadcast_tensors(*(x.v if isinstance(x, Dual) else x for x in xs)), -1)
    s = step_of(wrap(q0), wrap(q1), h)

    def pullback(A, B):
        c0, c1 = s.pull(wrap(A), wrap(B))
        return stack(c0), stack(c1)

    return stack(s.qm), stack(s.v), pullback


def del_residual(step: Step, terms, p0):
    """``(r, p1)`` (lists, one entry per tangent direction): the DEL residual ``r = p0 + D₁L_d + F_d⁻`` and the
    momentum ``p1 = D₂L_d + F_d⁺`` of a step, with ``terms(q̄, v) -> (A, B)`` the continuous covectors
    ``(∂L/∂q + F, ∂L/∂q̇)`` (``A`` None: zero) and ``p0`` the momentum at ``q_k``."""
    A, B = terms(step.qm, step.v)
    c0, c1 = step.pull(A, B)
    return [x + p for x, p in zip(c0, p0, strict=True)], c1
