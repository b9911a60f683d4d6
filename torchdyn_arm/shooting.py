"""Multiple shooting, the machinery of :mod:`torchdyn_arm.fitting`: windows of recorded motion simulated from
their own start states, many models at once on the fused DEL kernels, and the optimizers that fit them.

- :func:`windows` cuts recordings into shooting windows; :func:`choose_substeps` picks the integrator's steps per
  sample from the data;
- :class:`Physics` maps a flat parameter vector to a physically consistent chain;
- :class:`KernelRollout` simulates ``K`` models × ``W`` windows in one batch (Levenberg–Marquardt's residuals and
  Jacobian columns), :func:`held_rollout` one model with gradients (L-BFGS);
- :class:`Shooting` is one stage: residuals, the Jacobian by windows, the normal equations
  (:class:`ShootingNormal`, the windows' start states eliminated; :class:`DenseNormal` for tests);
- :func:`levenberg_marquardt` and :func:`lbfgs` (:mod:`torchdyn_arm.optimizers`) solve a stage;
  :func:`base_std` gives the base parameters' standard deviations from the Gauss–Newton covariance.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch.func import functional_call

from . import aot, calls, fused_core, kernels, structure
from . import identification as ident
from ._batch import spd_solve
from .chain import SerialChain
from .integrators import VariationalIntegrator
from .optimizers import DenseNormal, ShootingNormal, lbfgs, levenberg_marquardt
from .parameters import NonNegative
from .solver import DEFAULT_ITERS, default_tolerance

__all__ = ["windows", "fastest_windows", "choose_substeps", "NOISE_FLOOR", "held_rollout", "Physics",
           "KernelRollout", "Shooting", "DenseNormal", "ShootingNormal", "model_covariance", "base_std",
           "levenberg_marquardt", "lbfgs"]

#: the noise level (rad) below which the substep choice does not go, as noise-free data would ask for any accuracy
NOISE_FLOOR = 1e-4


def windows(lengths, train, L: int) -> torch.Tensor:
    """Start indices (into the recordings laid end to end) of the windows of ``L`` intervals that fit in each
    recording's training part (``train[r]`` samples of ``lengths[r]``): no window crosses from one recording to
    the next."""
    offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    return torch.as_tensor(np.concatenate([o + np.arange(0, tr - L, L) for o, tr in zip(offsets, train,
                                                                                         strict=True)]))


def fastest_windows(idx: torch.Tensor, qd: torch.Tensor, L: int, count: int) -> torch.Tensor:
    """The ``count`` windows (of ``idx``) with the largest recorded speeds."""
    speed = torch.stack([qd[int(i) : int(i) + L].abs().max() for i in idx])
    return idx[speed.argsort(descending=True)[:count]]


def choose_substeps(simulate, q, qd, tau, idx, L: int, noise: float, candidates=(2, 4, 8, 16),
                    tolerance: float = 0.3):
    """The fewest integrator substeps per sample (of ``candidates``) whose integration error over windows of ``L``
    samples stays within ``tolerance`` times the angle noise ``noise`` (rad, floored at :data:`NOISE_FLOOR`), and
    that error (rad RMS).

    The error of ``s`` substeps is estimated by Richardson extrapolation of the midpoint rule's second order,
    ``e = (4/3) (q_s − q_2s)``, over the windows starting at ``idx`` (rollouts ``simulate(s, q0, qd0, tau)`` of
    the template model from the recorded states, ``q0, qd0 (W, n)``, ``tau (W, L, n)``, returning ``(W, L+1, n)``).
    What counts is the part of ``e`` that the fit cannot absorb into the windows' start states (it fits them):
    ``e`` minus its least-squares projection on the trajectory's sensitivities to ``(q0, q̇0)`` (central
    differences). The last candidate is returned if none is within the tolerance."""
    seg = idx[:, None] + torch.arange(L)
    q0, qd0, taus = q[idx], qd[idx], tau[seg]
    W, n = q0.shape
    limit = tolerance * max(noise, NOISE_FLOOR)
    eps = 1e-6
    # every window from its start state and from each start-state component moved by ±eps (1 + 4n copies)
    moves = torch.cat([torch.zeros(1, 2 * n, dtype=q0.dtype), eps * torch.eye(2 * n, dtype=q0.dtype),
                       -eps * torch.eye(2 * n, dtype=q0.dtype)])
    q0s = (q0[None] + moves[:, None, :n]).reshape(-1, n)
    qd0s = (qd0[None] + moves[:, None, n:]).reshape(-1, n)
    batch = taus.repeat(len(moves), 1, 1)

    def run(s):
        x = simulate(s, q0s, qd0s, batch).reshape(len(moves), W, -1)
        return x[0], ((x[1 : 1 + 2 * n] - x[1 + 2 * n :]) / (2 * eps)).permute(1, 2, 0)  # (W, R), (W, R, 2n)

    coarse, sens = run(candidates[0])
    for s in candidates:
        fine, fine_sens = run(2 * s)
        e = (4 / 3 * (coarse - fine))[..., None]
        absorbed = sens @ torch.linalg.lstsq(sens, e).solution
        err = float(torch.sqrt(((e - absorbed) ** 2).mean()))
        if err <= limit or s == candidates[-1]:
            return s, err
        coarse, sens = fine, fine_sens


def held_rollout(chain: SerialChain, q0, qd0, tau, *, dt: float, substeps: int = 2, compile: bool | None = None):
    """``(q, q̇)`` at the data's samples ``(..., T + 1, n)`` of a DEL rollout from ``(q0, qd0)`` under the torques
    ``tau (..., T, n)`` held over each sample interval ``dt``, at ``substeps`` integrator steps per sample
    (``compile``: :class:`~torchdyn_arm.VariationalIntegrator`'s)."""
    vi = VariationalIntegrator(chain, dt / substeps, on_failure="flag", compile=compile)
    traj = vi.rollout(q0, qd0, tau.repeat_interleave(substeps, dim=-2))
    return traj.q[..., ::substeps, :], traj.qd[..., ::substeps, :]


class Physics:
    """The model of a flat vector ``θ_m``: the chain of :class:`~torchdyn_arm.identification.PhysicalParameters`'
    unconstrained values (every ``θ_m`` is a physical chain), followed by the unconstrained values (softplus) of
    the joint models named in ``joints`` (``"friction"``, ``"armature"``: ``n`` each, from the template's
    values), and with ``offsets`` by a constant torque offset per joint (N·m: the torque the joint receives is
    the recorded one plus it, a torque sensor's bias)."""

    JOINTS = ("friction", "armature")

    def __init__(self, template, model, offsets: bool = False, joints=()):
        bad = sorted(set(joints) - set(self.JOINTS))
        if bad:
            raise ValueError(f"joints must be among {list(self.JOINTS)}, got {bad}")
        self.template, self.model = template, model
        self.names, self.shapes = zip(*[(k, p.shape) for k, p in model.named_parameters()], strict=True)
        self.sizes = [math.prod(s) for s in self.shapes]
        self.joints = tuple(k for k in self.JOINTS if k in joints)
        self.n_offsets = template.num_dof if offsets else 0

    @property
    def size(self) -> int:
        """Length of ``θ_m``."""
        return self._offset_start + self.n_offsets

    @property
    def _offset_start(self) -> int:
        return sum(self.sizes) + self.template.num_dof * len(self.joints)

    def vector(self) -> torch.Tensor:
        """The current parameters as the flat vector ``θ_m`` (detached; offsets start at zero)."""
        params = [p.detach().reshape(-1) for p in self.model.parameters()]
        joints = [NonNegative().right_inverse(getattr(self.template, k).detach().double().clamp_min(1e-4))
                  for k in self.joints]
        return torch.cat(params + joints + [params[0].new_zeros(self.n_offsets)])

    def __call__(self, theta_m) -> SerialChain:
        k, n = sum(self.sizes), self.template.num_dof
        parts = {name: t.view(s) for name, t, s in zip(self.names, theta_m[:k].split(self.sizes), self.shapes,
                                                        strict=True)}
        joints = {name: NonNegative()(theta_m[k + n * i : k + n * (i + 1)]) for i, name in enumerate(self.joints)}
        return ident.chain_from_parameters(self.template, functional_call(self.model, parts, ()), **joints)

    def offsets(self, theta_m) -> torch.Tensor | None:
        """The torque offsets ``(n,)`` N·m of ``θ_m``, or None (no offsets fitted)."""
        return theta_m[self._offset_start :] if self.n_offsets else None


class KernelRollout:
    """Rollouts of many models at once on the fused DEL kernels (compiled or eager): the Levenberg–Marquardt
    fit's residuals and Jacobian columns, ``K`` models × ``W`` windows in one batch
    (:func:`torchdyn_arm.kernels.parameter_batch`).
    Only angles and momenta come back; a sample that misses the step tolerance after the kernels' iterations
    keeps its iterate (a non-finite one makes the residual non-finite: the trial step is rejected)."""

    ITERS = DEFAULT_ITERS

    def __init__(self, template: SerialChain, dt: float, substeps: int, compile: bool):
        self.st = structure.structure_of(template, (), tau=True)
        self.h, self.substeps, self.compile = dt / substeps, substeps, compile
        self.tol = default_tolerance(torch.float64)

    def __call__(self, chains, q0, qd0, tau, shared: bool = False, offsets=None):
        """Angles and momenta ``(K, W, L+1, n)`` at the data's samples of ``K`` chains from ``q0, qd0 (K, W, n)``
        under the held torques ``tau (W, L, n)``, plus each model's torque offsets ``offsets (K, n)`` if given.
        ``shared``: every model is a small perturbation of the first (a Jacobian's columns), so a split step's
        Newton iteration runs on the first model's ``W`` samples only and every sample iterates with their
        Jacobian (:func:`torchdyn_arm.kernels.shared_split_step`)."""
        # a fit is a long job: it waits for its packages (aot.foreground) rather than run ~100x slower eagerly
        with aot.foreground():
            return self._rollout(chains, q0, qd0, tau, shared, offsets)

    def _rollout(self, chains, q0, qd0, tau, shared: bool, offsets):
        K, W, n = q0.shape
        B = K * W
        P = kernels.parameter_batch(chains, q0, W)
        run = lambda fn, *a: aot.call(fn, (fn.__name__, a[0], q0.dtype), *a, compile=self.compile, batch=B)
        q = q0.reshape(B, n).t().contiguous()
        sm = self.st._replace(has_tau=False)
        M = run(fused_core.mass_kernel, sm, P, (q,), ())
        p = torch.einsum("bij,jb->ib", M, qd0.reshape(B, n).t()).contiguous()
        taus = tau.permute(2, 1, 0).repeat(1, 1, K)  # (n, L, K W): window w of every model
        if offsets is not None:
            taus = (taus.view(n, -1, K, W) + offsets.t()[:, None, :, None]).view(n, -1, K * W)
        shared = shared and K > 1 and structure.split(self.st)
        P0 = None
        if shared:  # the first model's parameters
            P0 = tuple(x[..., :W] if b else x for x, b in zip(P, kernels.batched_entries(P), strict=True))
        qs, ps = [q], [p]
        for k in range(tau.shape[1]):
            tk = taus[:, k].contiguous()
            for _ in range(self.substeps):
                if shared:
                    q, p = kernels.shared_split_step(self.st, self.h, self.ITERS, P, P0, q, p, tk, self.tol, K,
                                                     compile=self.compile)
                else:
                    q, p, _, _ = kernels.del_step_call(self.st, self.h, self.ITERS, P, q, p, tk, (), self.tol,
                                                     compile=self.compile, batch=B)
            qs.append(q)
            ps.append(p)
        back = lambda xs: torch.stack(xs, 1).reshape(n, -1, K, W).permute(2, 3, 1, 0)
        return back(qs), back(ps)


class Shooting:
    """One multiple-shooting stage: ``W`` windows of recorded angles ``q_seg (W, L+1, n)`` under held torques
    ``tau (W, L, n)``, each simulated from its own start state. The unknowns
    ``θ = [θ_m, q̇_0 (W n), q_0 (W n)]``: the model's parameters and every window's start velocity and angle (the
    start angles are fitted too: pinning them to noisy samples biases the parameters: docs, Model fitting). ``kernels``
    (:class:`KernelRollout`) simulates many models in one batch: the residuals and Jacobian of
    Levenberg–Marquardt; without it (L-BFGS) ``rollout`` simulates one, with gradients."""

    def __init__(self, physics: Physics, rollout, q_seg, tau, kernels: KernelRollout | None = None):
        self.physics, self.rollout, self.q_seg, self.tau, self.kernels = physics, rollout, q_seg, tau, kernels
        self.W, self.n, self.pm = q_seg.shape[0], q_seg.shape[-1], physics.size

    def split(self, theta):
        """``(θ_m, q̇_0 (W, n), q_0 (W, n))``."""
        pm, W, n = self.pm, self.W, self.n
        return theta[:pm], theta[pm : pm + W * n].view(W, n), theta[pm + W * n :].view(W, n)

    def _offsets(self, thetas):
        """``(K, n)`` torque offsets of the models ``thetas``, or None."""
        return None if not self.physics.n_offsets else torch.stack([self.physics.offsets(t) for t in thetas])

    def _torques(self, theta_m):
        """The held torques the model ``θ_m`` receives (recorded plus its offsets)."""
        b = self.physics.offsets(theta_m)
        return self.tau if b is None else self.tau + b

    def simulate(self, theta_m, q0, qd0):
        """``(W, L+1, n)``: the windows' angles at the data's samples."""
        if self.kernels is not None:
            return self.kernels([self.physics(theta_m)], q0[None], qd0[None], self.tau,
                                offsets=self._offsets([theta_m]))[0][0]
        return self.rollout(self.physics(theta_m), q0, qd0, self._torques(theta_m))[0]

    def states(self, theta_m, q0, qd0):
        """``(q, q̇)`` ``(W, L+1, n)`` at the data's samples (the next stage's start states)."""
        if self.kernels is None:
            return self.rollout(self.physics(theta_m), q0, qd0, self._torques(theta_m))
        chain = self.physics(theta_m)
        q, p = (x[0] for x in self.kernels([chain], q0[None], qd0[None], self.tau,
                                           offsets=self._offsets([theta_m])))
        with calls.eager_code():  # the chain's own mass-matrix package would be one more compile
            return q, spd_solve(chain.mass_matrix(q), p)

    def residual(self, theta):
        """Simulated minus recorded angles, flat ``(W (L+1) n,)`` (rad)."""
        tm, qd0, q0 = self.split(theta)
        return (self.simulate(tm, q0, qd0) - self.q_seg).reshape(-1)

    def blocks(self, theta):
        """The Jacobian ``∂r/∂θ`` by window: ``(J_m (W, R, pm), J_s (W, R, 2n))`` with ``R = (L+1) n`` rows per
        window, ``J_m`` along the model's parameters and ``J_s`` along the window's own start velocity and angle
        (the rest of its row is zero: a window depends only on its own start). Central differences, all in one
        batched rollout of ``1 + 2 pm + 4 n`` models (the unperturbed one, two per model parameter, four per
        start-state component: component j of every window at once; ``shared``: the perturbed ones iterate with
        the unperturbed one's Newton Jacobian), because a batched fused rollout costs about what one does and
        the Jacobian needs a column per unknown (tested against forward-mode AD through the integrator).
        Forward differences would halve the batch; tried on the 7-joint arm, the fit stalled above the noise
        floor."""
        tm, qd0, q0 = self.split(theta)
        pm, W, n = self.pm, self.W, self.n
        h = torch.finfo(theta.dtype).eps ** (1 / 3) * (1 + theta.abs())
        E = torch.diag(h[:pm])
        hv, hq = h[pm : pm + W * n].view(W, n), h[pm + W * n :].view(W, n)
        I = torch.eye(n, dtype=theta.dtype)[:, None, :]
        Ev, Eq, Z = I * hv, I * hq, torch.zeros_like(I * hq)  # (n, W, n): row j perturbs component j
        # the unperturbed model first: its samples give the split step's Jacobian for all (shared)
        none = torch.zeros(2 * pm + 1, W, n, dtype=theta.dtype)
        models = [tm, *(tm + E), *(tm - E)] + [tm] * (4 * n)
        chains = [self.physics(t) for t in models[: 2 * pm + 1]] + [self.physics(tm)] * (4 * n)
        out = self.kernels(chains, q0 + torch.cat([none, Z, Z, Eq, -Eq]), qd0 + torch.cat([none, Ev, -Ev, Z, Z]),
                           self.tau, shared=True, offsets=self._offsets(models))[0]
        out = out[1:].reshape(-1, W, self.q_seg[0].numel())  # (2 pm + 4 n, W, R)
        Jm = ((out[:pm] - out[pm : 2 * pm]) / (2 * h[:pm, None, None])).permute(1, 2, 0)
        s = out[2 * pm :]
        Jv = (s[:n] - s[n : 2 * n]) / (2 * hv.t()[:, :, None])
        Jq = (s[2 * n : 3 * n] - s[3 * n :]) / (2 * hq.t()[:, :, None])
        return Jm, torch.cat([Jv, Jq]).permute(1, 2, 0)

    def jacobian(self, theta):
        """The dense ``∂r/∂θ`` ``(W R, pm + 2 W n)`` of :meth:`blocks` (for small problems and tests)."""
        Jm, Js = self.blocks(theta)
        W, R, n = self.W, Jm.shape[1], self.n
        eye = torch.eye(W, dtype=theta.dtype)
        dense = lambda X: torch.einsum("wrj,wv->wrvj", X, eye).reshape(W * R, W * n)
        return torch.cat([Jm.reshape(W * R, -1), dense(Js[..., :n]), dense(Js[..., n:])], -1)

    def normal(self, theta, r):
        """The Gauss–Newton system at ``θ`` with residual ``r`` (:class:`ShootingNormal`)."""
        return ShootingNormal(*self.blocks(theta), r.view(self.W, -1))


def model_covariance(shoot: Shooting, theta) -> torch.Tensor:
    """The Gauss–Newton covariance ``σ̂² [(JᵀJ)⁻¹]_mm`` of the model's parameters ``θ_m`` at the fit ``θ`` (the
    angle noise ``σ̂²`` estimated from the residual)."""
    with torch.no_grad():
        r = shoot.residual(theta)
        return shoot.normal(theta, r).model_covariance() * float(r @ r) / max(r.numel() - theta.numel(), 1)


def base_std(shoot: Shooting, theta, base: ident.BaseParameters, cov=None) -> torch.Tensor:
    """Standard deviations of the base parameters at the fit ``θ`` from the Gauss–Newton covariance ``cov``
    (default :func:`model_covariance`), mapped through ``β(θ_m)`` to first order."""
    cov = model_covariance(shoot, theta) if cov is None else cov
    G = torch.autograd.functional.jacobian(lambda tm: base.of(ident.inertial_parameters(shoot.physics(tm),
                                                                                        base.joints)),
                                           theta[: shoot.pm].clone())
    return torch.sqrt(torch.diagonal(G @ cov @ G.t()).clamp_min(0))
