"""The DEL solver's shared definitions: its convergence measure, its default settings and the kernels' fixed
Newton iterations.

Every route that solves the DEL equations (the fused kernels, the general adaptive Newton of
:class:`~torchdyn_arm.VariationalIntegrator`, the environment's step and the fitting's rollouts) measures
convergence and picks its defaults here, so that they agree on what a converged step is.
"""

from __future__ import annotations

import torch

from .algebra import max_of, solve

__all__ = ["DEFAULT_ITERS", "CHORD_FACTOR", "default_tolerance", "scaled_error", "newton"]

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
