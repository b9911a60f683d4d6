"""The DEL solvers of the kernels and their shared definitions: the convergence measure, the default settings,
the fixed Newton iterations of a one-kernel step and the Newton + chord solve of a split step (the general
adaptive Newton on tensors is :mod:`torchdyn_arm.newton`).

Every route that solves the DEL equations (the fused kernels, the general adaptive Newton of
:class:`~torchdyn_arm.VariationalIntegrator`, the environment's step and the fitting's rollouts) measures
convergence and picks its defaults here, so that they agree on what a converged step is.
"""

from __future__ import annotations

import torch

from .algebra import max_of, solve

__all__ = ["DEFAULT_ITERS", "CHORD_FACTOR", "default_tolerance", "scaled_error", "newton", "newton_chord",
           "chord_iterations"]

#: Newton iterations of a fused step (quadratic convergence from the O(h³) warm start meets the default
#: tolerance at the step sizes of rollouts and environments)
DEFAULT_ITERS = 3

#: the most chord iterations of a split step, per Newton iteration asked for
CHORD_FACTOR = 3


def default_tolerance(dtype: torch.dtype) -> float:
    """The default convergence threshold on :func:`scaled_error`: ``1000 · eps`` of ``dtype`` (2.2e-13 in
    float64, 1.2e-4 in float32)."""
    return 1e3 * torch.finfo(dtype).eps


def scaled_error(r, p0):
    """``‖r‖∞ / (1 + ‖p_k‖∞)`` per sample: the DEL residual relative to the momentum it balances.

    ``r``, ``p0``: the residual and the step's initial momentum, each either a sequence of ``(B,)`` rows (the
    kernels' layout) or one ``(..., n)`` tensor. Returns ``(B,)`` or ``(...)``.
    """
    if isinstance(r, torch.Tensor):
        return r.abs().amax(-1) / (1.0 + p0.abs().amax(-1))
    return max_of([x.abs() for x in r]) / (1.0 + max_of([x.abs() for x in p0]))


def newton(residual, z, seed, retract, iters: int):
    """``iters`` Newton iterations ``z ← retract(z, -J⁻¹ r(z))`` of a kernel, with the exact Jacobian ``J`` from
    one dual pass: ``residual(seed(z))`` returns the residual's entries as Duals whose ``k`` tangents are its
    derivatives along the ``k`` directions of ``retract(z, d)`` (a chain: ``z + d``; an attitude:
    ``Δ ⊗ exp(d)``). A fixed count, no data-dependent control flow (the traced graph stays one kernel)."""
    for _ in range(iters):
        r = residual(seed(z))
        d = solve([[x.tangent(j) for j in range(len(r))] for x in r], [x.v for x in r])
        z = retract(z, [-x for x in d])
    return z


def newton_chord(run, phys, st, h: float, iters: int, P, q0, p0, tau, wv, tol: float):
    """The DEL step of a split structure as small kernels called in turn (``run(kernel, *args)`` calls one;
    ``phys``: the module of the system's kernels, :func:`torchdyn_arm.kernels.physics`): the warm start (a
    chain's: the mass matrix, then ``warm_kernel``), ``phys.NEWTON`` Newton iterations with the exact Jacobian
    (``newton_kernel``; 1 for chains, 2 after the floating base's first-order warm start), then
    :func:`chord_iterations` with the last Jacobian. Returns ``(q1, p1, err, iterations)``; samples still above
    ``tol`` are the caller's to re-solve.

    Why chord iterations: a Newton iteration costs n dual passes' worth of tangent work (the Jacobian), a chord
    iteration one value pass; from the O(h³) warm start the first Newton iteration leaves an error whose chord
    contraction per iteration is of the same order, so a few chord iterations reach the tolerance that three
    Newton iterations reach."""
    z = phys.warm_start(run, st, h, P, q0, p0, tau, wv)
    for _ in range(phys.NEWTON):
        z, J = run(phys.newton_kernel, st, h, P, q0, p0, z, tau, wv)
    return chord_iterations(run, phys, st, h, P, q0, p0, z, J, tau, wv, tol, iters, phys.NEWTON)[:4]


def chord_iterations(run, phys, st, h: float, P, q0, p0, z, J, tau, wv, tol: float, iters: int, first: int):
    """Chord iterations ``z ← z - J⁻¹ r(z)`` (``phys.chord_kernel``) from ``z``, the ``first``-th iterate, until
    every sample is within ``tol`` — checked (one host sync each) from the ``iters``-th iterate on — at most to
    the ``max(CHORD_FACTOR · iters, first + 1)``-th. Returns ``(z, p1, err, iterations, converged)``."""
    last = max(CHORD_FACTOR * iters, first + 1)
    for k in range(first, last + 1):  # z is the k-th iterate
        nxt, p1, err = run(phys.chord_kernel, st, h, P, q0, p0, z, J, tau, wv)
        converged = k >= iters and bool((err <= tol).all())
        if converged or k == last:
            return z, p1, err, k, converged
        z = nxt
