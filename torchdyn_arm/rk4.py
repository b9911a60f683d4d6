"""The classic explicit 4th-order Runge–Kutta integrator: the baseline users know."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from . import aot, calls, kernels, structure
from ._batch import trusted
from .chain import SerialChain
from .stepping import Stepper, Trajectory, broadcast
from .wrench import Wrench

__all__ = ["RK4"]


class RK4(Stepper):
    """The classic explicit 4th-order Runge–Kutta integrator of ``forward_dynamics``; state ``(q, q̇)``.

    The baseline users know; it has no energy or momentum guarantees. Same ``step``/``rollout`` interface.
    Vector-space configurations only (``q + h q̇``); floating bases step with
    :class:`~torchdyn_arm.integrators.VariationalIntegrator`. ``compile``: as there: without gradients,
    fixed-base chains step on the fused compiled kernel by default (same numbers as the general code, to
    rounding).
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
                and not self._needs_grad(tensors, wrenches))

    def step(self, q, qd, tau=None, wrenches: Sequence[Wrench] = ()):
        """Advance ``(q, qd)`` by one step of ``dt`` with ``tau`` and ``wrenches`` held: ``(q_next, qd_next)``.

        A repeated signature (no gradient, no wrench) on the compiled kernel reuses its kernel call, as
        :meth:`~torchdyn_arm.integrators.VariationalIntegrator.step` does (a non-finite result goes to the full
        path, which names a non-finite input)."""
        key = None if wrenches else self._plan_key(q, qd, tau)
        out = self._planned(key, q, qd, tau)
        if out is not None:
            return out
        (q, qd, tau), wrenches = self.chain._validate([("q", q, "state"), ("qd", qd, "state"), ("tau", tau, "force")],
                                                      wrenches)
        if not self._fused((q, qd, tau), wrenches):
            with trusted():
                return self._step(q, qd, tau, wrenches)
        batch = broadcast(q.shape[:-1], qd.shape[:-1], () if tau is None else tau.shape[:-1])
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
        with calls.eager_code():  # the step on the chain's calls (gradients, compiling off): no compile starts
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
