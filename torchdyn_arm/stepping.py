"""What the time steppers share: their reports (:class:`Trajectory`, :class:`StepInfo`,
:class:`ConvergenceError`) and :class:`Stepper`, the base of :class:`~torchdyn_arm.VariationalIntegrator` and
:class:`~torchdyn_arm.RK4`: ``step`` advances a batch by one step of ``dt`` with controls held constant,
``rollout(q0, qd0, tau=None, steps=None, wrenches=())`` returns a :class:`Trajectory`, and a repeated step's
validated dispatch is memoized (its *plan*).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.autograd.forward_ad as fwAD

from . import aot, calls, kernels, structure
from ._batch import check_number, module_requires_grad, trusted
from .chain import SerialChain
from .wrench import Wrench

__all__ = ["Stepper", "Trajectory", "StepInfo", "ConvergenceError", "broadcast", "subset_wrench", "check_dt"]


class ConvergenceError(RuntimeError):
    """Newton's method on the DEL equations did not converge for some samples of the batch."""


@dataclass
class StepInfo:
    """Per-sample solver report of one step: ``converged (...)`` bool, ``residual (...)`` final ‖r‖∞,
    ``iterations`` (int, Newton iterations used by the slowest sample)."""

    converged: torch.Tensor
    residual: torch.Tensor
    iterations: int


@dataclass
class Trajectory:
    """A rollout: ``q``, ``qd``, ``p`` each ``(..., T + 1, n)``; ``converged (..., T)`` per step (all True for RK4).

    ``t`` is ``(T + 1,)`` times from 0, s.
    """

    q: torch.Tensor
    qd: torch.Tensor
    p: torch.Tensor
    converged: torch.Tensor
    t: torch.Tensor


def broadcast(*shapes):
    """``torch.broadcast_shapes``, with the common case of equal shapes answered without it (the hot path at
    batch 1)."""
    shapes = [s for s in shapes if len(s)] or [()]
    if all(s == shapes[0] for s in shapes[1:]):
        return shapes[0]
    return torch.broadcast_shapes(*shapes)


def subset_wrench(w: Wrench, batch, idx) -> Wrench:
    """The wrench restricted to the samples ``idx`` of the flattened ``batch`` (unbatched fields stay)."""
    flat = structure.flat_wrench(w, batch)
    return Wrench(w.link, *(t if t is None or t is g else t[idx]
                            for t, g in zip((flat.force, flat.torque, flat.point), (w.force, w.torque, w.point),
                                            strict=True)))


def check_dt(dt) -> float:
    """The time step ``dt`` (s) as a float, ``ValueError`` unless it is a finite positive number."""
    return check_number(dt, "dt", minimum=0.0, strict=True)


class Stepper:
    """The base of the time steppers: validation, the memoized plan of a repeated step, and the rollout loop."""

    def __init__(self, chain, dt):
        self.chain = chain
        self.dt = check_dt(dt)
        self._plans: dict = {}  # step signature -> its memoized kernel call (see _plan_key)

    # -- the planned step: a signature's validated dispatch, memoized -----------------------------------------

    _MAX_PLANS = 8

    def __getstate__(self):  # plans are closures over loaded packages: rebuilt after unpickling, not pickled
        return {**self.__dict__, "_plans": {}}

    def _plan_key(self, q, x, tau):
        """The signature of a no-gradient step on plain tensors (None when a gradient, a forward-mode level or
        a tensor subclass rules the plan out): everything the validation and the dispatch of ``step`` depend
        on — the inputs' types, shapes, dtypes and devices and the integrator's settings — so that a step with
        a known key can skip them (values are checked by the plan's acceptance test instead)."""
        if type(q) is not torch.Tensor or type(x) is not torch.Tensor or not (tau is None or type(tau) is torch.Tensor):
            return None
        if fwAD._current_level >= 0 or (torch.is_grad_enabled() and (
                q.requires_grad or x.requires_grad or (tau is not None and tau.requires_grad)
                or module_requires_grad(self.chain))):
            return None
        tk = None if tau is None else (tau.shape, tau.dtype, tau.device)
        settings = tuple(getattr(self, k, None) for k in ("dt", "compile", "fast_iters", "tol"))
        return (q.shape, q.dtype, q.device, x.shape, x.dtype, x.device, tk, settings)

    def _planned(self, key, q, x, tau):
        """The step from the plan of ``key``, or None (no plan, or the plan hands this call to the full path)."""
        plan = None if key is None else self._plans.get(key)
        return None if plan is None else plan(q, x, tau)

    def _remember_plan(self, key, q, x, tau, kernel, label, static: tuple, accept):
        """After a full step of signature ``key`` on a compiled fused kernel ``kernel(st, dt, *static, P, q, x,
        tau, wv)`` (column layout; outputs ``q'``, ``x'``, ...): keep its kernel call, so that the next step of
        that signature is the kernel parameters' cache check, the runner and ``accept(outputs, B)`` (at batch 1
        the validation and dispatch around the runner took ~75 % of the step). A step whose outputs fail
        ``accept`` (a sample missing the tolerance, a non-finite value) goes to the full path, which solves,
        reports or raises as always. Inputs whose batch shapes differ (a broadcast) keep the full path (their
        key maps to None, so that it is not tried again; with compiling off nothing is kept)."""
        if not aot.compile_enabled():
            return
        if len(self._plans) >= self._MAX_PLANS:
            self._plans.clear()
        self._plans[key] = None
        if x.shape[:-1] != q.shape[:-1] or (tau is not None and tau.shape[:-1] != q.shape[:-1]):
            return
        chain = self.chain
        nq, nv, B = chain.nq, chain.nv, math.prod(q.shape[:-1])
        cols = lambda t, k: None if t is None else t.reshape(B, k).t().contiguous()
        st, P = structure.structure_of(chain, (), tau), kernels.kernel_params(chain, q)
        run = aot.compiled(kernel, (label, st, q.dtype), st, self.dt, *static, P, cols(q, nq), cols(x, nv),
                           cols(tau, nv), (), batch=B)
        if run is None:
            return
        dt = torch.tensor(self.dt, dtype=torch.float64, device=q.device)  # as aot.call passes a Python float
        shapes = [t.shape for t in P]
        qs, xs = tuple(q.shape), tuple(x.shape)  # ints: reshape(torch.Size) costs twice reshape(*ints)
        # a fixed-base chain's q is valid by its signature; a rigid body's also needs a unit quaternion (a value)
        check_q = None if isinstance(chain, SerialChain) else chain._check_config

        if B == 1:  # (1, k) and (k, 1) share their layout: reshapes only, cheaper than the transposes
            into, back = (lambda t, k: t.reshape(k, 1).contiguous()), (lambda y, s: y.reshape(*s))
        else:
            into, back = cols, (lambda y, s: y.t().reshape(*s))

        def plan(q, x, tau):
            nonlocal P
            P_now = kernels.kernel_params(chain, q)  # cached while the chain's tensors are unchanged
            if not aot.compile_enabled() or (P_now is not P and [t.shape for t in P_now] != shapes):
                return None  # compiling was turned off, or the parameters changed shape: the full path
            P = P_now
            if check_q is not None:
                check_q(q, "q", finite=False)
            out = run([dt, *P, into(q, nq), into(x, nv)] + ([] if tau is None else [into(tau, nv)]))
            return (back(out[0], qs), back(out[1], xs)) if accept(out, B) else None

        self._plans[key] = plan

    def _needs_grad(self, tensors, wrenches) -> bool:
        return calls.needs_grad(self.chain, tensors, wrenches)

    @property
    def n(self) -> int:
        """Velocity (tangent) size ``nv`` of the system (= number of joints for a fixed-base chain)."""
        return self.chain.nv

    def _controls(self, tau):
        """The per-step list of controls of a sequence ``tau`` (..., T, n) (rollout with steps None)."""
        if tau is None:
            raise ValueError("rollout needs steps, or a control sequence tau of shape (..., T, n)")
        if not isinstance(tau, torch.Tensor) or tau.dim() < 2:
            got = tuple(tau.shape) if isinstance(tau, torch.Tensor) else type(tau).__name__
            raise ValueError(f"tau must have shape (..., T, n) when steps is None, got {got}")
        return list(self.chain._check_force(tau, "tau").unbind(-2))

    def rollout(self, q0, qd0, tau=None, steps: int | None = None, wrenches: Sequence[Wrench] = ()):
        """Simulate from ``(q0, qd0)``.

        Args:
            q0, qd0: ``(..., n)`` initial configuration (rad) and velocity (rad/s).
            tau: with ``steps`` given, ``(..., n)`` torques held over every step (or None); with ``steps``
                None, ``(..., T, n)``, one torque per step.
            steps: number of steps T, or None (then T = tau.shape[-2]).
            wrenches: external wrenches held constant over the rollout.
        Returns: :class:`Trajectory` with ``q``, ``qd``, ``p`` ``(..., T + 1, n)``.
        """
        steps = None if steps is None else check_number(steps, "steps", integer=True, minimum=0)
        tau_n = tau  # the first control stands for a sequence in the dtype/device/broadcast check
        if steps is None and isinstance(tau, torch.Tensor) and tau.dim() >= 2:
            tau_n = tau.select(-2, 0) if tau.shape[-2] > 0 else None
        (q0, qd0, tau_n), wrenches = self.chain._validate([("q0", q0, "config"), ("qd0", qd0, "state"),
                                                           ("tau", tau_n, "force")], wrenches)
        controls = [tau_n] * steps if steps is not None else self._controls(tau)  # held tau: validated above
        with trusted():  # validated above; a sample that blows up is flagged in ``converged``
            return self._rollout(q0, qd0, controls, wrenches)
