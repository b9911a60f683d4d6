"""The general DEL solve: adaptive Newton on any system's residual (:func:`torchdyn_arm.discrete.del_residual`),
with holonomic constraints, on the model's own tensors.

It serves what the fused kernels do not (constrained systems, wrenches with gradients on a floating base, the
samples a fixed-iteration kernel step leaves above the tolerance) and is the oracle the kernels are tested
against. The unknowns are ``z = q_{k+1}`` or ``[q_{k+1}, λ]``; Newton steps are tangent increments
(``system.retract``: the group step for a floating base's attitude). The Jacobian is central differences in
the residual's batched call up to ``fd_max_batch`` samples, reverse-mode rows above (reused as chord
iterations while the residual contracts); the implicit gradient always gets the exact reverse-mode Jacobian.
"""

from __future__ import annotations

import torch

from ._batch import spd_solve
from .discrete import del_residual
from .solver import scaled_error

__all__ = ["residual_function", "constraint_jacobian", "constraint_size", "retract", "magnitude", "warm_start",
           "solve"]


def residual_function(system, h: float, q0, p0, tau, wrenches, constraints=None, dc0=None):
    """The (augmented) residual ``R(z) -> (r, p1)`` of the step from ``(q0, p0)``, with ``z = q1`` or ``[q1, λ]``
    (constraints ``c(q) -> (..., m)`` with their Jacobian ``dc0 = Dc(q0)``: ``r + h Dc(q0)ᵀ λ`` and ``c(q1)``)."""
    n = system.nq

    def R(z):
        q1 = z[..., :n]
        r, p1 = del_residual(system, q0, p0, q1, h, tau, wrenches)
        if constraints is None:
            return r, p1
        lam = z[..., n:]
        r = r + h * (dc0.transpose(-1, -2) @ lam.unsqueeze(-1)).squeeze(-1)
        return torch.cat([r, constraints(q1)], dim=-1), p1

    return R


def constraint_jacobian(system, constraints, q):
    """``Dc(q)``: ``(..., m, nv)`` along tangent increments (``constraints`` acts per sample); with its graph
    when autograd is on."""
    g = torch.is_grad_enabled()
    x, c = _with_graph(constraints, q, system.retract, system.nv, create_graph=g)
    with torch.enable_grad():
        return rows(c, x, create_graph=g)


def constraint_size(constraints, q) -> int:
    """The number ``m`` of constraints, checking that ``constraints(q)`` returns ``(..., m)`` per sample."""
    out = constraints(q)
    if not isinstance(out, torch.Tensor) or out.dim() < 1 or out.shape[:-1] != q.shape[:-1]:
        got = tuple(out.shape) if isinstance(out, torch.Tensor) else type(out).__name__
        raise ValueError(f"constraints(q) must return shape {(*q.shape[:-1], 'm')} for q of shape "
                         f"{tuple(q.shape)}, got {got}")
    return out.shape[-1]


def retract(system, z, dz):
    """``z = [q, λ]`` moved by a tangent increment ``dz = [δq (nv), δλ]`` (the group step for q)."""
    nq, nv = system.nq, system.nv
    q = system.retract(z[..., :nq], dz[..., :nv])
    return q if z.shape[-1] == nq else torch.cat([q, z[..., nq:] + dz[..., nv:]], dim=-1)


def magnitude(system, z):
    """Sizes of the tangent coordinates of ``z`` (they set the finite-difference steps)."""
    nq = system.nq
    m = system.tangent_magnitude(z[..., :nq])
    return m if z.shape[-1] == nq else torch.cat([m, z[..., nq:].abs()], dim=-1)


def warm_start(system, h: float, q0, p0, tau, wrenches):
    """Second-order explicit guess ``q + h q̇ + h²/2 q̈`` (on the group: retracted): close enough to stay in the
    basin of the physical root (a first-order guess lets Newton jump to spurious DEL roots at large h q̇)."""
    v0 = spd_solve(system.mass_matrix(q0), p0)
    return system.retract(q0, h * v0 + 0.5 * h**2 * system.forward_dynamics(q0, v0, tau, wrenches))


def solve(system, h: float, q0, p0, tau, wrenches, tol: float, *, constraints=None, max_iters: int = 20,
          fd_max_batch: float = 2048, needs_grad: bool = False):
    """Adaptive Newton on the whole (detached, validated) batch ``q0 (..., nq)``, ``p0 (..., nv)``:
    ``(z, p1, converged, err, iterations, J or None)`` with ``J`` the exact Jacobian at the root when
    ``needs_grad``. A sample converges when its :func:`~torchdyn_arm.solver.scaled_error` is within ``tol``, or
    when Newton has stalled at the rounding level of ``z`` (after many revolutions ``|q|`` is large and
    ``eps |q| |M|/h`` bounds how small the residual can get); a non-finite sample stops iterating, unconverged."""
    batch = q0.shape[:-1]
    dc0 = None
    z = warm_start(system, h, q0, p0, tau, wrenches)
    if constraints is not None:
        m = constraint_size(constraints, q0)
        dc0 = constraint_jacobian(system, constraints, q0)
        z = torch.cat([z, torch.zeros(*batch, m, dtype=q0.dtype, device=q0.device)], dim=-1)
    R = residual_function(system, h, q0, p0, tau, wrenches, constraints, dc0)
    step = lambda z, dz: retract(system, z, dz)
    eps = torch.finfo(q0.dtype).eps
    last = torch.full_like(p0[..., 0], float("inf"))  # size of the last Newton update
    k = system.nv + z.shape[-1] - system.nq
    fd = z[..., 0].numel() <= fd_max_batch
    J = prev = None
    for it in range(max_iters + 1):
        if fd:  # the differences ride in the residual's batched call: a fresh Jacobian every iteration
            (r, p1), J = _residual_and_jacobian(R, z, step, magnitude(system, z))
        else:
            r, p1 = R(z)
        err = scaled_error(r, p0)
        stalled = (last <= 8 * eps * (1 + z.abs().amax(-1))) & (err <= 1e6 * tol)
        converged = (err <= tol) | stalled
        done = converged | ~torch.isfinite(err)
        if bool(done.all()) or it == max_iters:
            break
        # reverse-mode Jacobians (k backward passes) are reused as chord iterations while the residual
        # contracts at least 10x per iteration (the warm start is O(h³) off, so it nearly always does);
        # the root is the same, fixed by the tolerance
        if not fd:
            worst = float(err[~done].max())
            if J is None or not worst <= 0.1 * prev:
                zg, (rg, _) = _with_graph(R, z, step, k)
                with torch.enable_grad():
                    J = rows(rg, zg)
            prev = worst
        dz = torch.linalg.solve_ex(J, r.unsqueeze(-1))[0].squeeze(-1)  # per-sample failure -> NaN
        dz = torch.where(done.unsqueeze(-1), torch.zeros_like(dz), dz)
        last = dz.abs().amax(-1)
        z = step(z, -dz)
    converged = converged & torch.isfinite(z).all(-1)
    J = None
    if needs_grad:  # the implicit gradient gets the exact Jacobian at the root
        zg, (rg, _) = _with_graph(R, z, step, k)
        with torch.enable_grad():
            J = rows(rg, zg)
    return z, p1, converged, err, it, J


def rows(y, x, create_graph: bool = False):
    """Per-sample Jacobian ``∂y/∂x`` ``(..., k, d)`` of a batched, sample-wise ``y = f(x)`` already evaluated
    with its graph: one reverse pass per output row (samples are independent, so the gradient of a row
    summed over the batch is that row for every sample).

    Faster here than ``torch.func.jvp`` columns or stacked forward-mode duals; Newton uses it above
    ``fd_max_batch`` samples and for the implicit gradient.
    """
    k = y.shape[-1]
    rows = [torch.autograd.grad(y[..., i].sum(), x, retain_graph=create_graph or i < k - 1,
                                create_graph=create_graph)[0] for i in range(k)]
    return torch.stack(rows, dim=-2)


def _residual_and_jacobian(R, z, retract, magnitude):
    """``(R(z), ∂R/∂δ)`` for Newton: the residual and central differences of it along tangent increments
    ``z → retract(z, ±δ)``, all in one batched call (``magnitude``: ``(..., k)`` sizes that set the steps).

    The 2k perturbed copies of z ride along a leading batch dim, so a Newton iteration costs one residual
    evaluation of (2k + 1) times the batch instead of a forward and k reverse passes (faster at small and
    moderate batches). The Jacobian's
    relative error (~1e-10) only affects Newton's rate, not the root, which the residual tolerance fixes; the
    implicit gradient uses the exact reverse-mode Jacobian (:func:`rows`).
    """
    k = magnitude.shape[-1]
    step = torch.finfo(z.dtype).eps ** (1 / 3) * (1 + magnitude)  # (..., k)
    E = torch.diag_embed(step).movedim(-2, 0)  # (k, ..., k): row j perturbs coordinate j
    Z = torch.cat([z.unsqueeze(0), retract(z, E), retract(z, -E)], dim=0)
    out, aux = R(Z)
    J = ((out[1 : k + 1] - out[k + 1 :]) / (2 * step.movedim(-1, 0).unsqueeze(-1))).movedim(0, -1)
    return (out[0], aux[0]), J


def _with_graph(f, x, retract, k: int, create_graph: bool = False):
    """``(δ, f(retract(x, δ)))`` with ``δ = 0`` a ``(..., k)`` tangent leaf requiring grad; ``x`` keeps its
    graph if create_graph (otherwise it is detached)."""
    with torch.enable_grad():
        x = x if create_graph else x.detach()
        d = torch.zeros(*x.shape[:-1], k, dtype=x.dtype, device=x.device, requires_grad=True)
        return d, f(retract(x, d))
