"""How a chain's public core call runs: the kernels of :mod:`torchdyn_arm.fused_core`, from their compiled
package or as the same code eagerly on tensors.

:class:`~torchdyn_arm.SerialChain` validates every input at its boundary and then calls :func:`run`. There is
one formulation of the physics, so the two ways give the same numbers (to rounding):

- **compiled** (:func:`torchdyn_arm.aot.call`) when compiling is enabled, no gradient is needed (the packages
  take none), the chain allows it (``chain.fused``), the call is not inside :func:`eager_code` or someone else's
  ``torch.compile`` trace, the batch is not empty, and the call's signature is hot (:data:`COMPILE_AFTER_S`) or
  its package is already built;
- **eager** otherwise: the kernels run on the call's tensors, with the chain's parameters and their autograd
  graph (forward- and reverse-mode autograd differentiate them; any device).
"""

from __future__ import annotations

import contextlib
import contextvars
import math
import time

import torch

from . import kernels, structure
from ._batch import differentiated, fwAD, module_requires_grad
from .aot import call, compile_enabled, is_built

__all__ = ["run", "needs_grad", "may_compile", "eager_code", "COMPILE_AFTER_S"]

#: a signature (kernel, chain structure, dtype, device, batch 1 or more) moves to its compiled package once its
#: eager calls have spent this many seconds, or at once when the package is already built (by this or an earlier
#: process): compiling one takes seconds to minutes, so one-off calls never wait for a compiler and a loop pays
#: it once per machine. 0: compile at the first call.
COMPILE_AFTER_S = 10.0
_SPENT: dict = {}  # signature -> seconds spent eagerly so far (inf: hot)
_EAGER = contextvars.ContextVar("torchdyn_arm_eager_code", default=False)


@contextlib.contextmanager
def eager_code():
    """Run the core calls eagerly inside this block, never from a compiled package: for the library's own one-off
    uses (a solver already on its eager path must not compile kernels for its building blocks)."""
    token = _EAGER.set(True)
    try:
        yield
    finally:
        _EAGER.reset(token)


def needs_grad(chain, tensors, wrenches) -> bool:
    """Whether autograd needs the graph of a call on ``chain`` with these tensors and wrenches."""
    if not torch.is_grad_enabled():
        return False
    fields = ("force", "torque", "point")
    if fwAD._current_level >= 0:  # forward-mode tangents count too
        return (any(differentiated(t) for t in tensors) or module_requires_grad(chain)
                or any(differentiated(getattr(w, f)) for w in wrenches for f in fields))
    return (any(t is not None and t.requires_grad for t in tensors) or module_requires_grad(chain)
            or any(getattr(w, f) is not None and getattr(w, f).requires_grad for w in wrenches for f in fields))


def may_compile(chain, tensors, wrenches=()) -> bool:
    """Whether a validated call may run from a compiled package: compiling enabled, ``chain.fused``, no gradient
    needed, not inside :func:`eager_code` or someone else's ``torch.compile`` trace, a non-empty batch."""
    return not needs_grad(chain, tensors, wrenches) and _compilable(chain, tensors)


def _compilable(chain, tensors) -> bool:
    """:func:`may_compile` but for the gradient."""
    return (getattr(chain, "fused", True) and compile_enabled() and not _EAGER.get()
            and not torch.compiler.is_compiling() and all(t is None or t.numel() > 0 for t in tensors))


def _batch_shape(states, wrenches, dim: int) -> tuple:
    shapes = [x.shape[:-1] for x in states if x is not None]
    for w in wrenches:
        shapes.append(w.force.shape[:-1])
        if w.point is not None:
            shapes.append(w.point.shape[:-1])
        if w.torque is not None:
            shapes.append(w.torque.shape if dim == 2 else w.torque.shape[:-1])
    return tuple(torch.broadcast_shapes(*shapes))


def _eagerly(fn, shape, *args):
    return fn(*args)


def run(chain, kernel, states, wrenches=(), extra=(), tau=None, static=()):
    """``kernel`` on validated ``(..., k)`` ``states`` (a chain's ``(..., n)``; a floating base's configurations
    ``(..., 7 + n)`` and velocities ``(..., 6 + n)``) (None passes through; batch dims broadcast with each other
    and the wrenches'), compiled or eagerly (see the module), its ``(B, ...)`` outputs reshaped to the batch.
    ``kernel`` may be a plan of several kernels (:func:`torchdyn_arm.fused_core.forward_dynamics_plan`). ``extra``:
    builders ``(chain, like, detach)`` of further (unbatched) tensors appended to ``X``; ``tau``: the joint
    torques when the kernel's structure has them; ``static``: the kernel's trailing settings (bools), baked into
    a package."""
    like = next(x for x in states if x is not None)
    batch = _batch_shape(states, wrenches, getattr(chain, "dim", 3))
    B = math.prod(batch)
    st = structure.structure_of(chain, wrenches, tau)
    grad = needs_grad(chain, states, wrenches)
    compiled = not grad and _compilable(chain, states)
    if grad:  # the parameters with their graph: the eager code is differentiated through them
        P = kernels.SYSTEMS[chain.kind][1](chain, like, detach=False)
    else:
        P = kernels.kernel_params(chain, like)
    X = tuple(None if x is None else x.expand(*batch, x.shape[-1]).reshape(B, x.shape[-1]).t() for x in states)
    X = X + tuple(b(chain, like, not grad) for b in extra)
    args = (st, P, X, structure.wrench_values(wrenches, batch, like), *static)
    plan = getattr(kernel, "plan", False)
    key = (kernel, st, static, like.dtype, like.device, B == 1)
    if compiled and _hot(key, kernel, args, plan, B):
        label = f"of a {st.n}-link {st.kind} chain ({like.dtype})"

        def invoke(fn, shape, *a):
            return call(fn, f"{fn.__name__.removesuffix('_kernel')} {label}", *a, batch=B)

        out = kernel(invoke, *args) if plan else invoke(kernel, None, *args)
    else:
        t0 = time.perf_counter()
        out = kernel(_eagerly, *args) if plan else kernel(*args)
        if compiled:  # the eager time is on the signature's account
            _SPENT[key] = _SPENT.get(key, 0.0) + time.perf_counter() - t0
    shape = lambda t: t.reshape(*batch, *t.shape[1:])
    return tuple(shape(t) for t in out) if isinstance(out, tuple) else shape(out)


def _hot(key, kernel, args, plan: bool, B: int) -> bool:
    """Whether the signature runs compiled: it has spent :data:`COMPILE_AFTER_S` eagerly, or (checked at its first
    call) its packages are on disk already."""
    spent = _SPENT.get(key)
    if spent is not None and spent >= COMPILE_AFTER_S:
        _SPENT[key] = math.inf
        return True
    if spent is not None:
        return False
    built = []

    def check(fn, shape, *a):  # records whether the package exists; a placeholder stands for the output
        built.append(is_built(fn, *a, batch=B))
        return args[2][0].new_zeros(()).expand(B, *shape)

    _ = kernel(check, *args) if plan else check(kernel, (), *args)
    if all(built) or COMPILE_AFTER_S <= 0:
        _SPENT[key] = math.inf
        return True
    _SPENT[key] = 0.0
    return False

