"""The variational integrator: the DEL equations solved by Newton's method, with implicit gradients.

It shares :class:`~torchdyn_arm.stepping.Stepper`'s interface with :class:`~torchdyn_arm.RK4`: ``step`` advances a
batch by one step of ``dt`` with controls held constant, and ``rollout(q0, qd0, tau=None, steps=None,
wrenches=())`` returns a :class:`~torchdyn_arm.stepping.Trajectory`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch

from . import calls, kernels, newton, structure
from ._batch import spd_solve, trusted
from .adjoint import FusedAdjoint, ImplicitStep
from .chain import SerialChain
from .floating import FloatingBaseChain, RigidBody
from .kernel_steps import KernelSteps
from .rk4 import RK4  # noqa: F401  (integrators.RK4 stays importable)
from .solver import DEFAULT_ITERS, default_tolerance
from .stepping import ConvergenceError, StepInfo, Stepper, Trajectory, broadcast
from .wrench import Wrench

__all__ = ["VariationalIntegrator"]


def _check_options(constraints, tol, max_iters, on_failure, newton_jacobian, fast_iters, compile) -> float:
    """Validates :class:`VariationalIntegrator`'s options (``ValueError`` naming the argument); returns the
    largest batch that Newton differentiates by central differences (they win below a few thousand samples,
    reverse passes above)."""
    if constraints is not None and not callable(constraints):
        raise ValueError(f"constraints must be a callable c(q) -> (..., m), got {type(constraints).__name__}")
    if tol is not None and not (isinstance(tol, (int, float)) and tol > 0):
        raise ValueError(f"tol must be a positive number, got {tol!r}")
    if not isinstance(max_iters, int) or max_iters < 1:
        raise ValueError(f"max_iters must be a positive int, got {max_iters!r}")
    if on_failure not in ("raise", "flag"):
        raise ValueError(f"on_failure must be 'raise' or 'flag', got {on_failure!r}")
    if newton_jacobian not in ("auto", "differences", "autograd"):
        raise ValueError(f"newton_jacobian must be 'auto', 'differences' or 'autograd', got {newton_jacobian!r}")
    fd_max_batch = {"auto": 2048, "differences": float("inf"), "autograd": -1}[newton_jacobian]
    if fast_iters is not None and not (isinstance(fast_iters, int) and not isinstance(fast_iters, bool)
                                       and fast_iters >= 1):
        raise ValueError(f"fast_iters must be a positive int or None, got {fast_iters!r}")
    if compile not in (None, True, False):
        raise ValueError(f"compile must be None, True or False, got {compile!r}")
    if fast_iters is not None and constraints is not None:
        raise ValueError("fast_iters is for unconstrained systems; leave it None with constraints")
    return fd_max_batch


class VariationalIntegrator(Stepper):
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
        on_failure: ``"raise"`` (:class:`~torchdyn_arm.stepping.ConvergenceError`) or ``"flag"`` (return the best
            iterate and report ``converged=False`` through ``return_info``).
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
        self.fd_max_batch = _check_options(constraints, tol, max_iters, on_failure, newton_jacobian, fast_iters,
                                           compile)
        self.constraints = constraints
        self.tol = tol
        self.max_iters = max_iters
        self.on_failure = on_failure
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

    @property
    def _kernels(self) -> KernelSteps:
        """This integrator's route on the kernels (:mod:`torchdyn_arm.kernel_steps`)."""
        return KernelSteps(self.chain, self.dt, self.fast_iters or DEFAULT_ITERS, self._general_solve, self._step,
                           self.velocity)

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
        """Advance ``(q_k, p_k)`` by one step: returns ``(q_{k+1}, p_{k+1})`` (and a
        :class:`~torchdyn_arm.stepping.StepInfo`).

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

    def _step(self, q, p, tau, wrenches, return_info=False, on_failure=None, general=False):
        batch = broadcast(q.shape[:-1], p.shape[:-1], () if tau is None else tau.shape[:-1])
        q0, p0 = q.expand(*batch, q.shape[-1]), p.expand(*batch, p.shape[-1])
        tol = self._tolerance(q.dtype)
        needs_grad = self._needs_grad((q, p, tau), wrenches)
        mode = None if general else self._fused_mode(wrenches)
        route = self._kernels
        adjoint = needs_grad and mode is not None and route.adjoint_serves(wrenches)
        with torch.no_grad():
            q0d, p0d = q0.detach(), p0.detach()
            taud = None if tau is None else tau.detach().expand(*batch, tau.shape[-1])
            wd = [Wrench(w.link, *(None if getattr(w, f) is None else getattr(w, f).detach()
                                   for f in ("force", "torque", "point"))) for w in wrenches]
            if mode is not None:
                z, p1, converged, err, it = route.solve(q0d, p0d, taud, wd, batch, tol, mode)
                J = None
                if needs_grad and not adjoint:  # own copies: the graph keeps z; compiled outputs can view buffers
                    z = z.clone()
                    J = route.jacobian(q0d, p0d, z, taud, wd, batch, mode)
            else:  # the general adaptive solve: its building blocks run eagerly, no compile starts
                with calls.eager_code():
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
            Pg = route.params_with_graph(q0)
            z, p1 = FusedAdjoint.apply(q0, p0, tau_b, z, p1, route.adjoint_call(wd, batch, mode, bool(Pg)), *Pg)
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

    def _general_solve(self, q0, p0, tau, wrenches, tol, needs_grad):
        """The adaptive Newton solve of :mod:`torchdyn_arm.newton` with this integrator's settings."""
        return newton.solve(self.chain, self.dt, q0, p0, tau, wrenches, tol, constraints=self.constraints,
                            max_iters=self.max_iters, fd_max_batch=self.fd_max_batch, needs_grad=needs_grad)

    def _rollout(self, q0, qd0, controls, wrenches):
        p0 = self.momentum(q0, qd0)
        mode, route = self._fused_mode(wrenches), self._kernels
        if mode is not None and controls:
            if not self._needs_grad((q0, qd0, *controls), wrenches):
                return route.rollout(q0, p0, controls, wrenches, mode, self._tolerance(q0.dtype))
            if route.adjoint_serves(wrenches):
                return route.rollout_adjoint(q0, p0, controls, wrenches, mode, self._tolerance(q0.dtype))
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
        return Trajectory(q=Q, qd=self.velocity(Q, P), p=P, converged=C, t=route.times(len(qs), q0))
