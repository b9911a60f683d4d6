"""Time steppers: the variational integrator (DEL + Newton + implicit gradients) and the classic RK4 baseline.

Both share one interface: ``step`` advances a batch by one step of ``dt`` with controls held constant, and
``rollout(q0, qd0, tau=None, steps=None, wrenches=())`` returns a :class:`Trajectory`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch
import torch.autograd.forward_ad as fwAD

from . import aot, fused, fused_core, kernels, newton, structure
from ._batch import check_number, module_requires_grad, spd_solve, trusted
from .adjoint import FusedAdjoint, FusedRollout, ImplicitStep, LazyVelocity
from .chain import SerialChain
from .floating import FloatingBaseChain, RigidBody
from .solver import DEFAULT_ITERS, default_tolerance
from .wrench import Wrench

__all__ = ["VariationalIntegrator", "RK4", "Trajectory", "StepInfo", "ConvergenceError"]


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


def _broadcast(*shapes):
    """``torch.broadcast_shapes``, with the common case of equal shapes answered without it (µs at batch 1)."""
    shapes = [s for s in shapes if len(s)] or [()]
    if all(s == shapes[0] for s in shapes[1:]):
        return shapes[0]
    return torch.broadcast_shapes(*shapes)


def _subset_wrench(w: Wrench, batch, idx) -> Wrench:
    """The wrench restricted to the samples ``idx`` of the flattened ``batch`` (unbatched fields stay)."""
    flat = structure.flat_wrench(w, batch)
    return Wrench(w.link, *(t if t is None or t is g else t[idx]
                            for t, g in zip((flat.force, flat.torque, flat.point), (w.force, w.torque, w.point),
                                            strict=True)))


def _check_dt(dt) -> float:
    return check_number(dt, "dt", minimum=0.0, strict=True)


class _Stepper:
    """Shared validation and the rollout loop."""

    def __init__(self, chain, dt):
        self.chain = chain
        self.dt = _check_dt(dt)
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


class VariationalIntegrator(_Stepper):
    """Batched variational integrator of a chain's midpoint discrete Lagrangian (DESIGN.md §2).

    The state is ``(q_k, p_k)``; each step solves the forced DEL equations (``torchdyn_arm.discrete``) for
    ``q_{k+1}`` by Newton's method on the whole batch at once (Jacobians: see ``newton_jacobian``),
    warm-started from ``q_k + h q̇_k + h²/2 q̈_k`` (``q̇_k = M⁻¹ p_k``).

    Args:
        chain: a :class:`~torchdyn_arm.PlanarChain`, :class:`~torchdyn_arm.SpatialChain`, or a floating system
            (:class:`~torchdyn_arm.RigidBody`, :class:`~torchdyn_arm.FloatingBaseChain`: q on the group, Newton on
            tangent increments through ``chain.retract``).
        dt: time step h, s (> 0).
        constraints: optional holonomic constraints ``c(q) -> (..., m)``; the step enforces ``c(q_{k+1}) = 0``
            with multipliers ``h Dc(q_k)ᵀ λ``. ``c`` must act per sample (batched).
        tol: convergence threshold on ``‖r‖∞ / (1 + ‖p_k‖∞)``; default ``1000 · eps`` of the state's dtype
            (2.2e-13 in float64). A sample whose Newton update has shrunk to the rounding level of ``q`` also
            counts as converged (large ``|q|`` after many revolutions limits the attainable residual).
        max_iters: Newton iteration cap.
        on_failure: ``"raise"`` (:class:`ConvergenceError`) or ``"flag"`` (return the best iterate and report
            ``converged=False`` through ``return_info``).
        newton_jacobian: how Newton gets ``∂r/∂q_{k+1}``: ``"autograd"`` (exact, one reverse pass per row),
            ``"differences"`` (central differences evaluated in the same batched call as the residual; the root
            is the same, fixed by the residual tolerance) or ``"auto"`` (differences up to 2048 samples, where
            they are faster; autograd above). The implicit gradient's Jacobian is exact: the fused
            kernel's dual numbers on the fused path, reverse-mode autograd otherwise.
        fast_iters: Newton iterations of the fused fast path (fixed count, no data-dependent control flow);
            default 3 (quadratic convergence from the O(h³) warm start meets ``tol`` at the step sizes of
            rollouts and environments). A split step (spatial chains, planar ones beyond 3 links; see
            ``compile``) does one Newton iteration and then chord iterations with its Jacobian until the batch
            meets ``tol``, at least ``fast_iters`` and at most ``3 · fast_iters`` iterations in all. Samples that
            miss ``tol`` after them are re-solved, alone, by the adaptive solver above, so the answer and the
            convergence flag are the same.
        compile: the fast path for :class:`~torchdyn_arm.PlanarChain` and :class:`~torchdyn_arm.SpatialChain`
            without constraints is a fused kernel generated from the chain's structure
            (:mod:`torchdyn_arm.fused`: kinematics, exact dual-number Newton Jacobian and unrolled solves in
            one elementwise graph), compiled ahead of time by AOTInductor (:mod:`torchdyn_arm.aot`) once per
            structure, dtype and device, for every batch size > 1 (batch 1 gets its own) and every ``dt``.
            Where one kernel would not compile in reasonable time (spatial chains from 2 links, planar ones
            from 4: :func:`torchdyn_arm.structure.split`), the step runs as a few small kernels called in turn
            (:func:`torchdyn_arm.kernels.split_step`: mass matrix, warm start, one Newton iteration with the exact
            Jacobian from a one-tangent dual pass, chord iterations).
            ``None`` (default): use it for structures whose largest kernel compiles in about a minute
            (:func:`torchdyn_arm.structure.step_size` within ``DEFAULT_TRACE_BUDGET``: planar chains up to 7
            links and more, spatial chains up to 4 links), the general code otherwise; ``True``: use it for
            any chain (a 7-link spatial chain's kernels take minutes to compile cold); ``False``: the
            general eager code, or the fused kernels run eagerly if ``fast_iters`` is given (for debugging and
            tests). The environment
            variable ``TORCHDYN_ARM_COMPILE=0`` turns compiling off everywhere. The first call of a new
            signature compiles (announced on stderr; times on the docs' Performance page) and stores the package in
            :func:`torchdyn_arm.aot.cache_dir`, from which any later process loads it in milliseconds; if
            compilation fails, a warning and the eager code.
            A free :class:`~torchdyn_arm.RigidBody` has a fused kernel of its own
            (:mod:`torchdyn_arm.fused_rigid`: Newton on the attitude with the exact Jacobian along the
            retraction) on the same terms, and so does a :class:`~torchdyn_arm.FloatingBaseChain`
            (:mod:`torchdyn_arm.fused_floating`: a split step on the group, ``6 + n`` unknowns).

    Gradients: with autograd enabled, ``step`` and ``rollout`` are differentiable w.r.t. the state, the controls
    and the chain's parameters by the implicit function theorem (one linear solve with the DEL Jacobian per
    step in the backward pass), never through the Newton iterations. On the fused path (unless the wrenches need
    gradients, or the step is split: then the split exact Jacobian and the general residual's graph serve it)
    each step's backward is one call of the fused adjoint kernel
    (:func:`torchdyn_arm.fused.del_adjoint`: the exact Jacobian and the partials along ``q_k`` and, when the
    chain's parameters need gradients, along each of them, from one dual pass; the transposed solve unrolled);
    it is first order only (a second derivative raises). Gradients w.r.t. a spatial chain's unit axes and joint
    quaternions equal the general code's along the unit sphere (off it the two formulations differ). Otherwise
    the general residual is rebuilt with its graph at the root and differentiated.

    Example:
        >>> chain = tda.double_pendulum()
        >>> vi = VariationalIntegrator(chain, dt=0.01, compile=False)
        >>> q, qd = torch.tensor([[1.0, 0.5]], dtype=torch.float64), torch.zeros(1, 2, dtype=torch.float64)
        >>> traj = vi.rollout(q, qd, steps=1000)  # 10 s
        >>> traj.q.shape
        torch.Size([1, 1001, 2])
        >>> drift = chain.energy(traj.q[:, -1], traj.qd[:, -1]) - chain.energy(q, qd)  # J
        >>> bool(drift.abs() < 1e-3)
        True
    """

    def __init__(self, chain, dt, constraints: Callable | None = None, tol: float | None = None,
                 max_iters: int = 20, on_failure: str = "raise", newton_jacobian: str = "auto",
                 fast_iters: int | None = None, compile: bool | None = None):
        super().__init__(chain, dt)
        if constraints is not None and not callable(constraints):
            raise ValueError(f"constraints must be a callable c(q) -> (..., m), got {type(constraints).__name__}")
        if tol is not None and not (isinstance(tol, (int, float)) and tol > 0):
            raise ValueError(f"tol must be a positive number, got {tol!r}")
        if not isinstance(max_iters, int) or max_iters < 1:
            raise ValueError(f"max_iters must be a positive int, got {max_iters!r}")
        if on_failure not in ("raise", "flag"):
            raise ValueError(f"on_failure must be 'raise' or 'flag', got {on_failure!r}")
        self.constraints = constraints
        self.tol = tol
        self.max_iters = max_iters
        self.on_failure = on_failure
        if newton_jacobian not in ("auto", "differences", "autograd"):
            raise ValueError(f"newton_jacobian must be 'auto', 'differences' or 'autograd', got {newton_jacobian!r}")
        # differences win below a few thousand samples, reverse passes above
        self.fd_max_batch = {"auto": 2048, "differences": float("inf"), "autograd": -1}[newton_jacobian]
        if fast_iters is not None and not (isinstance(fast_iters, int) and not isinstance(fast_iters, bool)
                                           and fast_iters >= 1):
            raise ValueError(f"fast_iters must be a positive int or None, got {fast_iters!r}")
        if compile not in (None, True, False):
            raise ValueError(f"compile must be None, True or False, got {compile!r}")
        if fast_iters is not None and constraints is not None:
            raise ValueError("fast_iters is for unconstrained systems; leave it None with constraints")
        self.compile = compile
        # fused kernels, unconstrained: fixed-base chains (fused.py), free rigid bodies (fused_rigid.py), floating
        # bases carrying a chain (fused_floating.py)
        self._fusable = isinstance(chain, (SerialChain, RigidBody, FloatingBaseChain)) and constraints is None
        self.fast_iters = fast_iters

    def _fused_mode(self, wrenches=()) -> str | None:
        """How this call steps: ``"compiled"`` / ``"eager"`` fused kernel, or None (the general code)."""
        if not self._fusable:
            return None
        if structure.worth_compiling(structure.structure_of(self.chain, wrenches), self.compile, structure.step_size):
            return "compiled"
        return "eager" if self.compile is False and self.fast_iters is not None else None

    # -- continuous Legendre transforms ---------------------------------------------------------------------

    def momentum(self, q, qd):
        """``p = ∂L/∂q̇ = M(q) q̇``: ``(..., n)``."""
        (q, qd), _ = self.chain._validate([("q", q, "config"), ("qd", qd, "state")])
        return (self.chain.mass_matrix(q) @ qd.unsqueeze(-1)).squeeze(-1)

    def velocity(self, q, p):
        """``q̇ = M(q)⁻¹ p``: ``(..., n)``."""
        (q, p), _ = self.chain._validate([("q", q, "config"), ("p", p, "state")])
        return spd_solve(self.chain.mass_matrix(q), p)

    # -- one step ---------------------------------------------------------------------------------------------

    def step(self, q, p, tau=None, wrenches: Sequence[Wrench] = (), return_info: bool = False):
        """Advance ``(q_k, p_k)`` by one step: returns ``(q_{k+1}, p_{k+1})`` (and a :class:`StepInfo`).

        Args:
            q, p: ``(..., nq)`` configuration (rad; a floating base adds [r, Q]) and ``(..., nv)`` discrete
                momentum (``nq = nv = n`` for a fixed-base chain).
            tau: ``(..., nv)`` generalized forces held over the step (joint torques, N·m), or None.
            wrenches: sequence of :class:`~torchdyn_arm.Wrench`, held over the step.
            return_info: also return the per-sample convergence report.

        A step whose signature (shapes, dtypes and devices of the inputs, the integrator's settings; no
        gradient, no wrench) was stepped before on the compiled fused path reuses that step's kernel call
        (skipping validation and dispatch); values are still checked (a non-finite one is reported by
        the full path).
        """
        key = None if wrenches or return_info else self._plan_key(q, p, tau)
        out = self._planned(key, q, p, tau)
        if out is not None:
            return out
        states = [("q", q, "config"), ("p", p, "state"), ("tau", tau, "force")]
        # finiteness is checked lazily, when a sample fails (a non-finite input always does): no host sync here
        (q, p, tau), ws = self.chain._validate(states, wrenches, finite=False)

        def recheck():  # the full check, run only when a sample failed: raises ValueError naming a bad input
            with trusted(False):
                self.chain._validate(states, wrenches)

        with trusted():
            out = self._step(q, p, tau, ws, return_info, on_failure=recheck)
        if (key is not None and key not in self._plans and self._fused_mode() == "compiled"
                and not structure.split(structure.structure_of(self.chain))):
            tol = self._tolerance(q.dtype)
            self._remember_plan(key, q, p, tau, kernels.step_kernel, "del_step", (self.fast_iters or DEFAULT_ITERS,),
                                lambda out, B: float(out[2]) <= tol if B == 1 else bool((out[2] <= tol).all()))
        return out

    def _tolerance(self, dtype) -> float:
        """The convergence threshold: ``tol``, default ``1000 · eps`` of the state's dtype."""
        return self.tol if self.tol is not None else default_tolerance(dtype)

    def _needs_grad(self, tensors, wrenches) -> bool:
        return fused_core.needs_grad(self.chain, tensors, wrenches)

    def _step(self, q, p, tau, wrenches, return_info=False, on_failure=None, general=False):
        batch = _broadcast(q.shape[:-1], p.shape[:-1], () if tau is None else tau.shape[:-1])
        q0, p0 = q.expand(*batch, q.shape[-1]), p.expand(*batch, p.shape[-1])
        tol = self._tolerance(q.dtype)
        needs_grad = self._needs_grad((q, p, tau), wrenches)
        mode = None if general else self._fused_mode(wrenches)
        adjoint = needs_grad and mode is not None and self._adjoint_serves(wrenches)
        with torch.no_grad():
            q0d, p0d = q0.detach(), p0.detach()
            taud = None if tau is None else tau.detach().expand(*batch, tau.shape[-1])
            wd = [Wrench(w.link, *(None if getattr(w, f) is None else getattr(w, f).detach()
                                   for f in ("force", "torque", "point"))) for w in wrenches]
            if mode is not None:
                z, p1, converged, err, it = self._fused_solve(q0d, p0d, taud, wd, batch, tol, mode)
                J = None
                if needs_grad and not adjoint:  # own copies: the graph keeps z; compiled outputs can view buffers
                    z = z.clone()
                    J = self._fused_jacobian(q0d, p0d, z, taud, wd, batch, mode)
            else:  # the oracle of the fused step: its building blocks stay on the general code too
                with fused_core.general_code():
                    z, p1, converged, err, it, J = self._general_solve(q0d, p0d, taud, wd, tol, needs_grad)
        all_ok = bool(converged.all())
        if not all_ok and on_failure is not None:
            on_failure()  # the caller's inputs, checked for finiteness only now
        if self.on_failure == "raise" and not all_ok:
            bad = (~converged).nonzero().tolist()[:5]
            raise ConvergenceError(
                f"DEL Newton solve did not converge in {self.max_iters} iterations for {int((~converged).sum())} "
                f"of {converged.numel()} samples (first: {bad}; max scaled residual {float(err.max()):.3g} > "
                f"tol {tol:.3g}); reduce dt, raise max_iters, or pass on_failure='flag'"
            )
        if adjoint:
            tau_b = None if tau is None else tau.expand(*batch, tau.shape[-1])
            Pg = self._params_with_graph(q0)
            z, p1 = FusedAdjoint.apply(q0, p0, tau_b, z, p1, self._adjoint_call(wd, batch, mode, bool(Pg)), *Pg)
        elif needs_grad:
            # rebuild the residual once with the graph, at the root, and attach the IFT correction
            dc0g = None if self.constraints is None else newton.constraint_jacobian(self.chain, self.constraints, q0)
            Rg = newton.residual_function(self.chain, self.dt, q0, p0, tau, wrenches, self.constraints, dc0g)
            z = newton.retract(self.chain, z, ImplicitStep.apply(Rg(z)[0], J))
            p1 = Rg(z)[1]
        q1 = z[..., : self.chain.nq]
        if return_info:
            return q1, p1, StepInfo(converged, err, it)
        return q1, p1

    # -- the fused fast path (fixed-base chains) --------------------------------------------------------------

    def _kernel_args(self, q0, p0, tau, wrenches, batch):
        """Static structure, parameters and the column-layout ``(n, B)`` state of a flat batch."""
        st = structure.structure_of(self.chain, wrenches, tau)
        cols = lambda x: x.reshape(-1, x.shape[-1]).t()  # (n, B); made contiguous by the kernel call if needed
        return (st, kernels.kernel_params(self.chain, q0), cols(q0), cols(p0), None if tau is None else cols(tau),
                structure.wrench_values(wrenches, batch, q0))

    def _fused_solve(self, q0, p0, tau, wrenches, batch, tol, mode):
        """The fused fixed-iteration step; samples that miss ``tol`` are re-solved alone by the general solver."""
        n, nv, iters = self.chain.nq, self.chain.nv, self.fast_iters or DEFAULT_ITERS
        st, P, q0c, p0c, tauc, wv = self._kernel_args(q0, p0, tau, wrenches, batch)
        q1c, p1c, err, it = kernels.del_step_call(st, self.dt, iters, P, q0c, p0c, tauc, wv, tol,
                                                compile=mode == "compiled", batch=q0c.shape[-1])
        z, p1 = q1c.t().reshape(*batch, n), p1c.t().reshape(*batch, nv)
        err = err.reshape(batch)
        converged = err <= tol  # NaN compares False
        if not bool(converged.all()):
            bad = (~converged).reshape(-1).nonzero().squeeze(-1)
            flat = lambda x: x.reshape(-1, x.shape[-1])[bad]
            wsub = [_subset_wrench(w, batch, bad) for w in wrenches]
            zb, pb, cb, eb, it_b, _ = self._general_solve(flat(q0), flat(p0), None if tau is None else flat(tau),
                                                          wsub, tol, False)
            z, p1 = z.reshape(-1, n).clone(), p1.reshape(-1, nv).clone()
            z[bad], p1[bad] = zb, pb
            z, p1 = z.reshape(*batch, n), p1.reshape(*batch, nv)
            err, converged = err.reshape(-1).clone(), converged.reshape(-1).clone()
            err[bad], converged[bad] = eb, cb
            err, converged = err.reshape(batch), converged.reshape(batch)
            it = max(it, it_b)
        return z, p1, converged, err, it

    def _adjoint_serves(self, wrenches) -> bool:
        """Whether the fused adjoint kernel can carry a fused step's gradients: a fixed-base chain (not a rigid
        body), no wrench needing a gradient, outside a forward-mode level."""
        return (isinstance(self.chain, SerialChain) and fwAD._current_level < 0
                and not structure.split(structure.structure_of(self.chain, wrenches))
                and not any(getattr(w, f) is not None and getattr(w, f).requires_grad
                            for w in wrenches for f in ("force", "torque", "point")))

    def _params_with_graph(self, like):
        """The chain's kernel parameters with their graph to its tensors when they need gradients, else ()."""
        return fused.chain_params(self.chain, like, detach=False) if module_requires_grad(self.chain) else ()

    def _adjoint_call(self, wrenches, batch, mode, params: bool):
        """The backward of a fused step: ``(q0, p0, q1, tau, gq1, gp1) -> (gq0, gp0, gtau[, gP (m,)])`` on the
        adjoint kernel (``params``: also the cotangents of the kernel parameters)."""
        n = self.chain.nq

        def adjoint(q0, p0, q1, tau, gq1, gp1):
            st, P, q0c, p0c, tauc, wv = self._kernel_args(q0, p0, tau, wrenches, batch)
            cols = lambda x: x.reshape(-1, n).t()
            out = aot.call(kernels.adjoint_kernel, ("del_adjoint", st, q0.dtype), st, self.dt, params, P, q0c,
                             p0c, cols(q1), tauc, wv, cols(gq1), cols(gp1), compile=mode == "compiled",
                             batch=q0c.shape[-1])
            return (*(g.t().reshape(*batch, n) for g in out[:3]), *out[3:])

        return adjoint

    def _fused_jacobian(self, q0, p0, q1, tau, wrenches, batch, mode):
        """Exact DEL Jacobian at the root from the fused kernel, for the implicit gradient: ``(..., n, n)``."""
        n, nv = self.chain.nq, self.chain.nv
        st, P, q0c, p0c, tauc, wv = self._kernel_args(q0, p0, tau, wrenches, batch)
        q1c = q1.reshape(-1, n).t()
        J = kernels.del_jacobian_call(st, self.dt, P, q0c, p0c, q1c, tauc, wv, compile=mode == "compiled",
                                    batch=q1c.shape[-1])
        # a copy: the compiled output can be a view of a larger buffer, which the backward would keep alive
        return J.reshape(*batch, nv, nv).clone()

    def _general_solve(self, q0, p0, tau, wrenches, tol, needs_grad):
        """The adaptive Newton solve of :mod:`torchdyn_arm.newton` with this integrator's settings."""
        return newton.solve(self.chain, self.dt, q0, p0, tau, wrenches, tol, constraints=self.constraints,
                            max_iters=self.max_iters, fd_max_batch=self.fd_max_batch, needs_grad=needs_grad)

    def _rollout(self, q0, qd0, controls, wrenches):
        p0 = self.momentum(q0, qd0)
        mode = self._fused_mode(wrenches)
        if mode is not None and controls:
            if not self._needs_grad((q0, qd0, *controls), wrenches):
                return self._fused_rollout(q0, p0, controls, wrenches, mode)
            if self._adjoint_serves(wrenches):
                return self._fused_rollout_adjoint(q0, p0, controls, wrenches, mode)
        q, p = q0, p0
        qs, ps, conv = [q], [p], []
        for tau in controls:
            q, p, info = self._step(q, p, tau, wrenches, return_info=True)
            qs.append(q)
            ps.append(p)
            conv.append(info.converged)
        Q = torch.stack(torch.broadcast_tensors(*qs), dim=-2)
        P = torch.stack(torch.broadcast_tensors(*ps), dim=-2)
        C = torch.stack(conv, dim=-1) if conv else torch.ones(*Q.shape[:-2], 0, dtype=torch.bool)
        return Trajectory(q=Q, qd=self.velocity(Q, P), p=P, converged=C, t=self._times(len(qs), q0))

    def _fused_rollout_adjoint(self, q0, p0, controls, wrenches, mode):
        """A differentiable fused rollout: the steps as :meth:`_fused_rollout` (no per-step validation or
        autograd node), the backward one adjoint kernel call per step, in reverse (:class:`FusedRollout`); the
        velocities are the fused kernel's, differentiated through the general code only when a loss uses them
        (:class:`LazyVelocity`: at batch 1024 × 1000 steps building their graph up front was most of the time)."""
        n = self.chain.nq
        batch = torch.broadcast_shapes(q0.shape[:-1], p0.shape[:-1], *(() if t is None else t.shape[:-1]
                                                                       for t in controls))
        q0, p0 = q0.expand(*batch, n), p0.expand(*batch, n)
        wd = [Wrench(w.link, w.force, w.torque, w.point) for w in wrenches]
        with torch.no_grad():
            plain = self._fused_rollout(q0.detach(), p0.detach(), [None if t is None else t.detach()
                                                                   for t in controls], wd, mode)
        taus = None if controls[0] is None else torch.stack([t.expand(*batch, n) for t in controls], -2)
        Pg = self._params_with_graph(q0)
        Q, P = FusedRollout.apply(q0, p0, taus, plain.q, plain.p, self._adjoint_call(wd, batch, mode, bool(Pg)),
                                   *Pg)
        leaves = [t for t in (*self.chain.parameters(), *self.chain.buffers()) if t.requires_grad]
        qd = LazyVelocity.apply(Q, P, plain.qd, self.velocity, *leaves)
        return Trajectory(q=Q, qd=qd, p=P, converged=plain.converged, t=plain.t)

    def _times(self, count, like):
        return self.dt * torch.arange(count, dtype=like.dtype, device=like.device)

    def _fused_rollout(self, q0, p0, controls, wrenches, mode):
        """All steps on the fused kernel in column layout (no per-step validation, conversion or host sync);
        afterwards, samples with a step that missed the tolerance are re-simulated from that step by
        :meth:`_step` (fused, with the per-sample adaptive fallback)."""
        n, nv = self.chain.nq, self.chain.nv
        batch = torch.broadcast_shapes(q0.shape[:-1], p0.shape[:-1], *(() if t is None else t.shape[:-1]
                                                                       for t in controls))
        with torch.no_grad():
            q0, p0 = q0.expand(*batch, n), p0.expand(*batch, nv)
            tol = self._tolerance(q0.dtype)
            wd = [Wrench(w.link, w.force, w.torque, w.point) for w in wrenches]
            st, P, q, p, _, wv = self._kernel_args(q0, p0, None, wd, batch)
            st = st._replace(has_tau=controls[0] is not None)
            cols = lambda t: None if t is None else t.expand(*batch, nv).reshape(-1, nv).t().contiguous()
            iters = self.fast_iters or DEFAULT_ITERS
            qs, ps, errs = [q], [p], []
            for tau in controls:
                q, p, err, _ = kernels.del_step_call(st, self.dt, iters, P, q, p, cols(tau), wv, tol,
                                                   compile=mode == "compiled", batch=q.shape[-1])
                qs.append(q)
                ps.append(p)
                errs.append(err)
            Q, Pm = torch.stack(qs, 1), torch.stack(ps, 1)  # (n, T + 1, B)
            C = torch.stack(errs, 0) <= tol  # (T, B)
            if not bool(C.all()):  # redo the samples that failed, together, from the first failed step
                bad = (~C.all(0)).nonzero().squeeze(-1)
                first = int((~C[:, bad]).any(1).nonzero()[0])
                qb, pb = Q[:, first, bad].t(), Pm[:, first, bad].t()
                wb = [_subset_wrench(w, batch, bad) for w in wd]
                for k in range(first, len(controls)):
                    tau = controls[k]
                    tb = None if tau is None else tau.expand(*batch, nv).reshape(-1, nv)[bad]
                    # one sample alone would need a batch-1 kernel of its own (a compile): the general solver
                    qb, pb, info = self._step(qb, pb, tb, wb, return_info=True, general=len(bad) == 1)
                    Q[:, k + 1, bad], Pm[:, k + 1, bad], C[k, bad] = qb.t(), pb.t(), info.converged
            T1 = Q.shape[1]
            sv = st._replace(wrenches=(), has_tau=False)
            V = aot.call(kernels.velocity_kernel, ("velocity", sv, q0.dtype), sv, P, Q.reshape(n, -1),
                           Pm.reshape(nv, -1), compile=mode == "compiled", batch=Q[0].numel())
            back = lambda X: X.reshape(X.shape[0], T1, -1).permute(2, 1, 0).reshape(*batch, T1, X.shape[0])
            return Trajectory(q=back(Q), qd=back(V), p=back(Pm), converged=C.t().reshape(*batch, T1 - 1),
                              t=self._times(T1, q0))


class RK4(_Stepper):
    """The classic explicit 4th-order Runge–Kutta integrator of ``forward_dynamics``; state ``(q, q̇)``.

    The baseline users know; it has no energy or momentum guarantees. Same ``step``/``rollout`` interface.
    Vector-space configurations only (``q + h q̇``); floating bases step with :class:`VariationalIntegrator`.
    ``compile``: as for :class:`VariationalIntegrator`: without gradients, fixed-base chains step on the fused
    compiled kernel by default (same numbers as the general code, to rounding).
    """

    def __init__(self, chain, dt, compile: bool | None = None):
        if chain.nq != chain.nv:
            raise ValueError(f"RK4 integrates vector-space configurations (nq == nv), got nq={chain.nq}, "
                             f"nv={chain.nv}; use VariationalIntegrator for a floating base")
        if compile not in (None, True, False):
            raise ValueError(f"compile must be None, True or False, got {compile!r}")
        super().__init__(chain, dt)
        self.compile = compile

    def _fused(self, tensors, wrenches) -> bool:
        return (isinstance(self.chain, SerialChain)
                and structure.worth_compiling(structure.structure_of(self.chain, wrenches), self.compile)
                and not VariationalIntegrator._needs_grad(self, tensors, wrenches))

    def step(self, q, qd, tau=None, wrenches: Sequence[Wrench] = ()):
        """Advance ``(q, qd)`` by one step of ``dt`` with ``tau`` and ``wrenches`` held: ``(q_next, qd_next)``.

        A repeated signature (no gradient, no wrench) on the compiled kernel reuses its kernel call, as
        :meth:`VariationalIntegrator.step` does (a non-finite result goes to the full path, which names a
        non-finite input)."""
        key = None if wrenches else self._plan_key(q, qd, tau)
        out = self._planned(key, q, qd, tau)
        if out is not None:
            return out
        (q, qd, tau), wrenches = self.chain._validate([("q", q, "state"), ("qd", qd, "state"), ("tau", tau, "force")],
                                                      wrenches)
        if not self._fused((q, qd, tau), wrenches):
            with trusted():
                return self._step(q, qd, tau, wrenches)
        batch = _broadcast(q.shape[:-1], qd.shape[:-1], () if tau is None else tau.shape[:-1])
        out = self._fused_steps(q, qd, [tau], wrenches, batch)
        if key is not None and key not in self._plans:
            finite = lambda out, B: bool(torch.isfinite(out[0]).all() & torch.isfinite(out[1]).all())
            self._remember_plan(key, q, qd, tau, kernels.rk4_kernel, "rk4", (), finite)
        return out[0][..., -1, :], out[1][..., -1, :]

    def _fused_steps(self, q, qd, controls, wrenches, batch):
        """Steps on the fused RK4 kernel in column layout: ``(Q, V)`` each ``(*batch, T + 1, n)``."""
        n = self.chain.nq
        with torch.no_grad():
            cols = lambda t: None if t is None else t.expand(*batch, n).reshape(-1, n).t().contiguous()
            st = structure.structure_of(self.chain, wrenches, controls[0] if controls else None)
            P, wv = kernels.kernel_params(self.chain, q), structure.wrench_values(wrenches, batch, q)
            x, v = cols(q), cols(qd)
            xs, vs = [x], [v]
            for tau in controls:
                x, v = aot.call(kernels.rk4_kernel, ("rk4", st, q.dtype), st, self.dt, P, x, v, cols(tau), wv,
                                  batch=x.shape[-1])
                xs.append(x)
                vs.append(v)
            back = lambda X: X.permute(2, 1, 0).reshape(*batch, len(xs), n)
            return back(torch.stack(xs, 1)), back(torch.stack(vs, 1))

    def _step(self, q, qd, tau, wrenches):
        with fused_core.general_code():  # the oracle of the fused RK4 step
            return self._general_step(q, qd, tau, wrenches)

    def _general_step(self, q, qd, tau, wrenches):
        h, f = self.dt, lambda q, v: self.chain.forward_dynamics(q, v, tau, wrenches)
        a1 = f(q, qd)
        a2 = f(q + 0.5 * h * qd, qd + 0.5 * h * a1)
        v2 = qd + 0.5 * h * a1
        a3 = f(q + 0.5 * h * v2, qd + 0.5 * h * a2)
        v3 = qd + 0.5 * h * a2
        a4 = f(q + h * v3, qd + h * a3)
        v4 = qd + h * a3
        return (q + h / 6 * (qd + 2 * v2 + 2 * v3 + v4),
                qd + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4))

    def _rollout(self, q0, qd0, controls, wrenches):
        if controls and self._fused((q0, qd0, *controls), wrenches):
            batch = torch.broadcast_shapes(q0.shape[:-1], qd0.shape[:-1],
                                           *(() if t is None else t.shape[:-1] for t in controls))
            Q, V = self._fused_steps(q0, qd0, controls, wrenches, batch)
        else:
            q, qd = q0, qd0
            qs, vs = [q], [qd]
            for tau in controls:
                q, qd = self._step(q, qd, tau, wrenches)
                qs.append(q)
                vs.append(qd)
            Q = torch.stack(torch.broadcast_tensors(*qs), dim=-2)
            V = torch.stack(torch.broadcast_tensors(*vs), dim=-2)
        ok = torch.isfinite(Q[..., 1:, :]).all(-1) & torch.isfinite(V[..., 1:, :]).all(-1)
        converged = torch.cumprod(ok.to(torch.uint8), -1).bool()  # a blown-up sample stays flagged from then on
        P = self.chain.mass_matrix(Q) @ V.unsqueeze(-1)  # (trusted: the states may be non-finite once blown up)
        t = self.dt * torch.arange(Q.shape[-2], dtype=q0.dtype, device=q0.device)
        return Trajectory(q=Q, qd=V, p=P.squeeze(-1), converged=converged, t=t)
