"""The variational integrator's steps on the kernels: one step, its exact Jacobian and adjoint, and whole
rollouts (plain and differentiable), in the kernels' column layout ``(n, B)`` through the dispatcher of
:mod:`torchdyn_arm.kernels`. Samples that miss the tolerance are handed back to the integrator's general
adaptive solve, so that the answer and the convergence flag are the same on every route.

:class:`~torchdyn_arm.VariationalIntegrator` validates its inputs and chooses the route; this module only steps.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import torch
import torch.autograd.forward_ad as fwAD

from . import aot, kernels, structure
from ._batch import module_requires_grad
from .adjoint import FusedRollout, LazyVelocity
from .algorithms.model import chain_params
from .chain import SerialChain
from .stepping import Trajectory, subset_wrench
from .wrench import Wrench

__all__ = ["KernelSteps"]


class KernelSteps(NamedTuple):
    """The kernel route of an integrator of ``chain`` with time step ``dt`` and ``iters`` fixed Newton
    iterations; ``general(q0, p0, tau, wrenches, tol, needs_grad)`` is its adaptive solve (the fallback of
    samples that miss ``tol``), ``resolve(q, p, tau, wrenches, return_info, general)`` its full step (the
    re-simulation of a rollout's failed samples), ``velocity(q, p)`` its ``M⁻¹ p``. ``mode`` is ``"compiled"``
    (the packages of :mod:`torchdyn_arm.aot`) or ``"eager"`` (the same kernels on tensors)."""

    chain: object
    dt: float
    iters: int
    general: Callable
    resolve: Callable
    velocity: Callable

    def args(self, q0, p0, tau, wrenches, batch):
        """Static structure, parameters and the column-layout ``(n, B)`` state of a flat batch."""
        st = structure.structure_of(self.chain, wrenches, tau)
        cols = lambda x: x.reshape(-1, x.shape[-1]).t()  # (n, B); made contiguous by the kernel call if needed
        return (st, kernels.kernel_params(self.chain, q0), cols(q0), cols(p0), None if tau is None else cols(tau),
                structure.wrench_values(wrenches, batch, q0))

    def solve(self, q0, p0, tau, wrenches, batch, tol, mode):
        """One fixed-iteration step ``(q1, p1, converged, err, iterations)``; samples that miss ``tol`` are
        re-solved alone by the general solve."""
        n, nv = self.chain.nq, self.chain.nv
        st, P, q0c, p0c, tauc, wv = self.args(q0, p0, tau, wrenches, batch)
        q1c, p1c, err, it = kernels.del_step_call(st, self.dt, self.iters, P, q0c, p0c, tauc, wv, tol,
                                                  compile=mode == "compiled", batch=q0c.shape[-1])
        z, p1 = q1c.t().reshape(*batch, n), p1c.t().reshape(*batch, nv)
        err = err.reshape(batch)
        converged = err <= tol  # NaN compares False
        if not bool(converged.all()):
            bad = (~converged).reshape(-1).nonzero().squeeze(-1)
            flat = lambda x: x.reshape(-1, x.shape[-1])[bad]
            wsub = [subset_wrench(w, batch, bad) for w in wrenches]
            zb, pb, cb, eb, it_b, _ = self.general(flat(q0), flat(p0), None if tau is None else flat(tau), wsub,
                                                   tol, False)
            z, p1 = z.reshape(-1, n).clone(), p1.reshape(-1, nv).clone()
            z[bad], p1[bad] = zb, pb
            z, p1 = z.reshape(*batch, n), p1.reshape(*batch, nv)
            err, converged = err.reshape(-1).clone(), converged.reshape(-1).clone()
            err[bad], converged[bad] = eb, cb
            err, converged = err.reshape(batch), converged.reshape(batch)
            it = max(it, it_b)
        return z, p1, converged, err, it

    def adjoint_serves(self, wrenches) -> bool:
        """Whether the adjoint kernel can carry a step's gradients: a fixed-base chain (not a rigid body), one
        kernel (not split), no wrench needing a gradient, outside a forward-mode level."""
        return (isinstance(self.chain, SerialChain) and fwAD._current_level < 0
                and not structure.split(structure.structure_of(self.chain, wrenches))
                and not any(getattr(w, f) is not None and getattr(w, f).requires_grad
                            for w in wrenches for f in ("force", "torque", "point")))

    def params_with_graph(self, like):
        """The chain's kernel parameters with their graph to its tensors when they need gradients, else ()."""
        return chain_params(self.chain, like, detach=False) if module_requires_grad(self.chain) else ()

    def adjoint_call(self, wrenches, batch, mode, params: bool):
        """The backward of a step: ``(q0, p0, q1, tau, gq1, gp1) -> (gq0, gp0, gtau[, gP (m,)])`` on the
        adjoint kernel (``params``: also the cotangents of the kernel parameters)."""
        n = self.chain.nq

        def adjoint(q0, p0, q1, tau, gq1, gp1):
            st, P, q0c, p0c, tauc, wv = self.args(q0, p0, tau, wrenches, batch)
            cols = lambda x: x.reshape(-1, n).t()
            out = aot.call(kernels.adjoint_kernel, ("del_adjoint", st, q0.dtype), st, self.dt, params, P, q0c,
                           p0c, cols(q1), tauc, wv, cols(gq1), cols(gp1), compile=mode == "compiled",
                           batch=q0c.shape[-1])
            return (*(g.t().reshape(*batch, n) for g in out[:3]), *out[3:])

        return adjoint

    def jacobian(self, q0, p0, q1, tau, wrenches, batch, mode):
        """Exact DEL Jacobian at the root, for the implicit gradient: ``(..., nv, nv)``."""
        n, nv = self.chain.nq, self.chain.nv
        st, P, q0c, p0c, tauc, wv = self.args(q0, p0, tau, wrenches, batch)
        q1c = q1.reshape(-1, n).t()
        J = kernels.del_jacobian_call(st, self.dt, P, q0c, p0c, q1c, tauc, wv, compile=mode == "compiled",
                                      batch=q1c.shape[-1])
        # a copy: the compiled output can be a view of a larger buffer, which the backward would keep alive
        return J.reshape(*batch, nv, nv).clone()

    def times(self, count, like):
        """``(count,)`` times of a trajectory's samples, s."""
        return self.dt * torch.arange(count, dtype=like.dtype, device=like.device)

    def rollout_adjoint(self, q0, p0, controls, wrenches, mode, tol):
        """A differentiable rollout: the steps as :meth:`rollout` (no per-step validation or autograd node), the
        backward one adjoint kernel call per step, in reverse (:class:`~torchdyn_arm.adjoint.FusedRollout`); the
        velocities are the kernel's, differentiated through the general code only when a loss uses them
        (:class:`~torchdyn_arm.adjoint.LazyVelocity`: building their graph up front would cost more than the
        rollout's backward at large batches)."""
        n = self.chain.nq
        batch = torch.broadcast_shapes(q0.shape[:-1], p0.shape[:-1], *(() if t is None else t.shape[:-1]
                                                                       for t in controls))
        q0, p0 = q0.expand(*batch, n), p0.expand(*batch, n)
        wd = [Wrench(w.link, w.force, w.torque, w.point) for w in wrenches]
        with torch.no_grad():
            plain = self.rollout(q0.detach(), p0.detach(), [None if t is None else t.detach() for t in controls],
                                 wd, mode, tol)
        taus = None if controls[0] is None else torch.stack([t.expand(*batch, n) for t in controls], -2)
        Pg = self.params_with_graph(q0)
        Q, P = FusedRollout.apply(q0, p0, taus, plain.q, plain.p, self.adjoint_call(wd, batch, mode, bool(Pg)), *Pg)
        leaves = [t for t in (*self.chain.parameters(), *self.chain.buffers()) if t.requires_grad]
        qd = LazyVelocity.apply(Q, P, plain.qd, self.velocity, *leaves)
        return Trajectory(q=Q, qd=qd, p=P, converged=plain.converged, t=plain.t)

    def rollout(self, q0, p0, controls, wrenches, mode, tol):
        """All steps on the kernels in column layout (no per-step validation, conversion or host sync);
        afterwards, samples with a step that missed the tolerance are re-simulated from that step by the
        integrator's full step (``resolve``: kernels, with the per-sample adaptive fallback)."""
        n, nv = self.chain.nq, self.chain.nv
        batch = torch.broadcast_shapes(q0.shape[:-1], p0.shape[:-1], *(() if t is None else t.shape[:-1]
                                                                       for t in controls))
        with torch.no_grad():
            q0, p0 = q0.expand(*batch, n), p0.expand(*batch, nv)
            wd = [Wrench(w.link, w.force, w.torque, w.point) for w in wrenches]
            st, P, q, p, _, wv = self.args(q0, p0, None, wd, batch)
            st = st._replace(has_tau=controls[0] is not None)
            cols = lambda t: None if t is None else t.expand(*batch, nv).reshape(-1, nv).t().contiguous()
            qs, ps, errs = [q], [p], []
            for tau in controls:
                q, p, err, _ = kernels.del_step_call(st, self.dt, self.iters, P, q, p, cols(tau), wv, tol,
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
                wb = [subset_wrench(w, batch, bad) for w in wd]
                for k in range(first, len(controls)):
                    tau = controls[k]
                    tb = None if tau is None else tau.expand(*batch, nv).reshape(-1, nv)[bad]
                    # one sample of a larger batch would need a batch-1 kernel of its own (a compile): the
                    # general solver; a batch-1 rollout's own kernel serves its sample
                    alone = len(bad) == 1 and Q.shape[-1] > 1
                    qb, pb, info = self.resolve(qb, pb, tb, wb, return_info=True, general=alone)
                    Q[:, k + 1, bad], Pm[:, k + 1, bad], C[k, bad] = qb.t(), pb.t(), info.converged
            T1 = Q.shape[1]
            sv = st._replace(wrenches=(), has_tau=False)
            V = aot.call(kernels.velocity_kernel, ("velocity", sv, q0.dtype), sv, P, Q.reshape(n, -1),
                         Pm.reshape(nv, -1), compile=mode == "compiled", batch=Q[0].numel())
            back = lambda X: X.reshape(X.shape[0], T1, -1).permute(2, 1, 0).reshape(*batch, T1, X.shape[0])
            return Trajectory(q=back(Q), qd=back(V), p=back(Pm), converged=C.t().reshape(*batch, T1 - 1),
                              t=self.times(T1, q0))
