"""The reverse (and forward) mode of the DEL step: the implicit-function-theorem gradient of a solved step,
never differentiation through the Newton iterations.

- :class:`ImplicitStep`: the general path's correction term, ``dz/dθ = -J⁻¹ ∂r/∂θ`` through the residual's graph;
- :class:`FusedAdjoint` / :class:`FusedRollout`: a step's (a rollout's) backward on the fused adjoint kernel
  (:func:`torchdyn_arm.fused.del_adjoint`), one call per step;
- :class:`LazyVelocity`: a fused rollout's velocities, differentiated on the general code only when a loss uses
  them.

All are first order: a second derivative raises (``once_differentiable``) instead of silently missing
``∂J/∂θ``.
"""

from __future__ import annotations

import torch
from torch.autograd.function import once_differentiable

from ._batch import trusted

__all__ = ["ImplicitStep", "FusedAdjoint", "FusedRollout", "LazyVelocity"]


class ImplicitStep(torch.autograd.Function):
    """Identity-valued correction that carries the implicit-function-theorem gradient of a root.

    Forward returns zeros (the residual at the root is zero to tolerance); backward maps the gradient ``g`` of
    the root to ``-J⁻ᵀ g`` on the residual, whose graph then carries it to everything the residual depends on:
    ``dz/dθ = -J⁻¹ ∂r/∂θ``. One linear solve per step; no Newton iterate is kept. First order only: ``J``
    carries no graph, so a second derivative would miss ``∂J/∂θ`` (a wrong Hessian, not a rounding error);
    it raises instead (``once_differentiable``).
    """

    @staticmethod
    def forward(ctx, residual, jacobian):
        ctx.save_for_backward(jacobian)
        ctx.save_for_forward(jacobian)
        return torch.zeros_like(residual)

    @staticmethod
    def jvp(ctx, residual_tangent, jacobian_tangent):
        """Forward mode: the root's tangent ``dz = -J⁻¹ dr`` (``dr``: the residual's tangent at the fixed root)."""
        (J,) = ctx.saved_tensors
        return -torch.linalg.solve(J, residual_tangent.unsqueeze(-1)).squeeze(-1)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad):
        (J,) = ctx.saved_tensors
        return -torch.linalg.solve(J.transpose(-1, -2), grad.unsqueeze(-1)).squeeze(-1), None


def _split_params(flat, shapes):
    """The adjoint kernel's parameter cotangents ``(m,)`` (the scalars in kernel-parameter order) as one gradient
    per kernel-parameter tensor."""
    return [g.reshape(s) for g, s in zip(flat.split([s.numel() for s in shapes]), shapes, strict=True)]


class FusedAdjoint(torch.autograd.Function):
    """``(q1, p1)`` of a solved step with its reverse mode on the fused adjoint kernel
    (:func:`torchdyn_arm.fused.del_adjoint`): gradients for ``q0, p0, tau`` and, given the kernel parameters ``P``
    with their graph to the chain's tensors, for the chain's parameters, in one compiled call per step, with no
    graph of the residual kept (the general path rebuilds and differentiates the general residual instead).
    Not used when the wrenches need a gradient. First order only: a second derivative raises
    (``once_differentiable``)."""

    @staticmethod
    def forward(ctx, q0, p0, tau, q1, p1, adjoint, *P):
        ctx.save_for_backward(q0, p0, q1, tau)
        ctx.adjoint, ctx.shapes = adjoint, [t.shape for t in P]
        return q1.clone(), p1.clone()

    @staticmethod
    @once_differentiable
    def backward(ctx, gq1, gp1):
        q0, p0, q1, tau = ctx.saved_tensors
        gq0, gp0, gtau, *gP = ctx.adjoint(q0, p0, q1, tau, gq1, gp1)
        gP = _split_params(gP[0], ctx.shapes) if gP else []
        return (gq0, gp0, (gtau if ctx.needs_input_grad[2] else None), None, None, None, *gP)


class FusedRollout(torch.autograd.Function):
    """The trajectory ``(Q, P) (..., T + 1, n)`` of a fused rollout, differentiable w.r.t. the start state, the
    controls ``(..., T, n)`` and (``*P``: the kernel parameters with their graph) the chain's parameters: the
    backward walks the steps in reverse, one call of the adjoint kernel each (the cotangent of each state is
    its own plus what the next step sends back). First order only."""

    @staticmethod
    def forward(ctx, q0, p0, taus, Q, P, adjoint, *params):
        ctx.save_for_backward(Q, P, taus)
        ctx.adjoint, ctx.shapes = adjoint, [t.shape for t in params]
        return Q.clone(), P.clone()

    @staticmethod
    @once_differentiable
    def backward(ctx, gQ, gP):
        Q, P, taus = ctx.saved_tensors
        gq, gp = gQ[..., -1, :], gP[..., -1, :]
        gtaus, gpar = [], None
        for k in reversed(range(Q.shape[-2] - 1)):
            tau = None if taus is None else taus[..., k, :]
            gq0, gp0, gtau, *g = ctx.adjoint(Q[..., k, :], P[..., k, :], Q[..., k + 1, :], tau, gq, gp)
            gtaus.append(gtau)
            if g:
                gpar = g[0] if gpar is None else gpar + g[0]
            gq, gp = gQ[..., k, :] + gq0, gP[..., k, :] + gp0
        gtaus = torch.stack(gtaus[::-1], -2) if taus is not None and ctx.needs_input_grad[2] else None
        gpar = [] if gpar is None else _split_params(gpar, ctx.shapes)
        return (gq, gp, gtaus, None, None, None, *gpar)


class LazyVelocity(torch.autograd.Function):
    """A trajectory's velocities ``q̇ = M(q)⁻¹ p`` as the fused kernel computed them, differentiable: the backward
    (run only when ``q̇`` is in the loss) rebuilds them on the general code with their graph and pulls the
    cotangent back to ``Q``, ``P`` and the chain's tensors that need gradients (``leaves``). First order only."""

    @staticmethod
    def forward(ctx, Q, P, V, velocity, *leaves):
        ctx.save_for_backward(Q, P)
        ctx.velocity, ctx.leaves = velocity, leaves
        return V.clone()

    @staticmethod
    @once_differentiable
    def backward(ctx, gV):
        Q, P = ctx.saved_tensors
        with torch.enable_grad(), trusted():
            Qg, Pg = Q.detach().requires_grad_(True), P.detach().requires_grad_(True)
            grads = torch.autograd.grad(ctx.velocity(Qg, Pg), [Qg, Pg, *ctx.leaves], gV, allow_unused=True)
        return (grads[0], grads[1], None, None, *grads[2:])
