"""Variational integrator and RK4: invariants, convergence order, constraints, gradients, bad input."""

import math

import pytest
import torch

import torchdyn_arm as tda
from torchdyn_arm.discrete import del_residual, discrete_lagrangian, discrete_momenta


def energy_error(chain, traj):
    E = chain.energy(traj.q, traj.qd)
    return (E - E[..., :1]).abs()


def test_del_terms_are_derivatives_of_the_discrete_lagrangian():
    chain = tda.testing.random_planar_chain(3, seed=1)
    q0, q1, h = torch.randn(3), torch.randn(3), 0.1
    a, b = q0.clone().requires_grad_(True), q1.clone().requires_grad_(True)
    D1, D2 = torch.autograd.grad(discrete_lagrangian(chain, a, b, h), (a, b))
    p0, p1 = discrete_momenta(chain, q0, q1, h)
    torch.testing.assert_close(p0, -D1)
    torch.testing.assert_close(p1, D2)
    r, _ = del_residual(chain, q0, p0, q1, h)
    torch.testing.assert_close(r, torch.zeros(3), atol=1e-12, rtol=0)


def test_the_midpoint_hooks_pull_back_the_continuous_covectors():
    """A chain's midpoint hook: ``((h/2) A - B, (h/2) A + B)`` by hand; the deprecated ``euclidean_midpoint``
    keeps its old convention (covectors times h) with a warning."""
    (q0, q1, A, B), h = (torch.randn(4, 3) for _ in range(4)), 0.1
    qm, v, pull = tda.PlanarChain.midpoint(q0, q1, h)
    torch.testing.assert_close(qm, (q0 + q1) / 2, atol=1e-15, rtol=0)
    torch.testing.assert_close(v, (q1 - q0) / h, atol=1e-13, rtol=0)
    c0, c1 = pull(A, B)
    torch.testing.assert_close(c0, h / 2 * A - B, atol=1e-15, rtol=0)
    torch.testing.assert_close(c1, h / 2 * A + B, atol=1e-15, rtol=0)
    from torchdyn_arm import chain as chain_module

    with pytest.warns(DeprecationWarning, match="euclidean_midpoint"):
        old = chain_module.euclidean_midpoint
    c0_old, _ = old(q0, q1, h)[2](h * A, h * B)
    torch.testing.assert_close(c0_old, c0, atol=1e-14, rtol=0)


def acrobot_chain():
    """Gymnasium Acrobot-v1's double pendulum (m = l = 1, COM at mid-link, I = 1 about the COM, g = 9.8)."""
    return tda.double_pendulum(com=(0.5, 0.5), inertia=(1.0, 1.0), gravity=9.8)


@pytest.mark.slow
def test_energy_bounded_chaotic_double_pendulum_20k_steps(monkeypatch):
    monkeypatch.setenv("TORCHDYN_ARM_COMPILE", "1")  # the default path: eagerly, 40k steps would take minutes
    chain = acrobot_chain()
    dt, steps = 0.05, 20_000
    q0, qd0 = torch.tensor([2.0, 1.0]), torch.zeros(2)
    integrator = tda.VariationalIntegrator(chain, dt)
    general = integrator._general_solve
    solved = []
    monkeypatch.setattr(integrator, "_general_solve", lambda *a, **k: solved.append(1) or general(*a, **k))
    vi = integrator.rollout(q0, qd0, steps=steps)
    # the kernel's fixed iterations miss the tolerance at a few fast steps (~1 in 170 here); only those go to the
    # general adaptive solve, the rest of the rollout stays on the batch-1 kernel
    assert 0 < len(solved) < steps // 50, len(solved)
    rk = tda.RK4(chain, dt).rollout(q0, qd0, steps=steps)
    assert vi.converged.all()
    scale = chain.energy(q0, qd0) - chain.potential_energy(torch.zeros(2))  # energy above the rest state
    tenth = steps // 10
    signed = (chain.energy(vi.q, vi.qd) - chain.energy(q0, qd0)) / scale
    e_vi, e_rk = signed.abs(), energy_error(chain, rk) / scale
    # bounded: the error is a stationary oscillation. The maxima of two windows of a chaotic trajectory agree
    # only up to sampling noise (measured 1.35x either way), so "last tenth <= first tenth" would be a coin
    # flip; checked instead: no growth beyond 2x, no drift of the mean, a small global bound, and RK4's
    # monotone loss (its last window several times its first).
    assert e_vi[-tenth:].max() <= 2 * e_vi[:tenth].max(), (e_vi[:tenth].max(), e_vi[-tenth:].max())
    assert (signed[-tenth:].mean() - signed[:tenth].mean()).abs() < 0.25 * e_vi.max()
    assert e_vi.max() < 0.01
    assert e_rk[-tenth:].max() > 3 * e_rk[:tenth].max()
    assert e_rk[-tenth:].max() > e_vi[-tenth:].max()
    # chaotic: a 1e-8 perturbation grows to order one within 100 s
    pert = tda.VariationalIntegrator(chain, dt).rollout(q0 + 1e-8, qd0, steps=2000)
    assert (pert.q[-1] - vi.q[2000]).abs().max() > 1e-2


def test_discrete_noether_momentum_conserved_without_gravity():
    chain = tda.double_pendulum(gravity=0.0)
    vi = tda.VariationalIntegrator(chain, 0.05)
    traj = vi.rollout(torch.tensor([0.3, 1.0]), torch.tensor([2.0, -3.0]), steps=1000)
    p1 = traj.p[..., 0]  # conjugate to the cyclic coordinate q1: total angular momentum
    # (D₁ + D₂)L_d vanishes along q1 exactly, so each step changes p1 by at most the DEL residual
    tol = 1e3 * torch.finfo(torch.float64).eps * (1 + traj.p.abs().max())
    assert (p1[1:] - p1[:-1]).abs().max() <= tol
    assert (p1 - p1[0]).abs().max() < 1e-10


def _forced_case():
    chain = tda.double_pendulum(damping=(0.05, 0.02))
    tau = torch.tensor([0.4, -0.3])
    wrench = [tda.Wrench(1, torch.tensor([0.5, 0.8]), point=torch.tensor([0.0, -0.5]))]
    return chain, torch.tensor([0.8, -0.4]), torch.tensor([0.5, 1.0]), tau, wrench


def _trajectory_errors(make, dts, T=1.0, dt_ref=1e-3):
    """Max error over the whole trajectory against a fine RK4 reference, for each step size."""
    chain, q0, qd0, tau, wr = _forced_case()
    ref = tda.RK4(chain, dt_ref).rollout(q0, qd0, tau, steps=round(T / dt_ref), wrenches=wr).q
    errs = []
    for dt in dts:
        q = make(chain, dt).rollout(q0, qd0, tau, steps=round(T / dt), wrenches=wr).q
        errs.append((q - ref[:: round(dt / dt_ref)]).abs().max().item())
    return errs, [math.log2(errs[i] / errs[i + 1]) for i in range(len(dts) - 1)]


def test_second_order_convergence_with_torques_and_wrench():
    errs, orders = _trajectory_errors(tda.VariationalIntegrator, (0.04, 0.02, 0.01))
    assert all(1.9 < o < 2.1 for o in orders), (errs, orders)


def test_rk4_is_fourth_order():
    errs, orders = _trajectory_errors(tda.RK4, (0.04, 0.02, 0.01))
    assert all(3.8 < o < 4.2 for o in orders), (errs, orders)


def test_energy_change_matches_work_done_to_second_order():
    chain = tda.double_pendulum()
    q0, qd0, tau = torch.tensor([0.5, 0.2]), torch.zeros(2), torch.tensor([0.6, -0.2])
    errs = []
    for dt in (0.02, 0.01):
        traj = tda.VariationalIntegrator(chain, dt).rollout(q0, qd0, tau, steps=round(1.0 / dt))
        dE = chain.energy(traj.q[-1], traj.qd[-1]) - chain.energy(q0, qd0)
        work = tau @ (traj.q[-1] - q0)  # constant torques: W = τ·Δq exactly
        errs.append(abs(dE - work).item())
    assert errs[1] < 1e-2
    assert math.log2(errs[0] / errs[1]) > 1.7, errs


def four_bar():
    """A parallelogram four-bar: 3-link planar chain (1, 1.5, 1 m) whose tip is pinned at (1.5, 0)."""
    L = torch.tensor([1.0, 1.5, 1.0])
    a = torch.stack([L / 2, torch.zeros(3)], -1)
    chain = tda.PlanarChain(a, a.clone(), mass=torch.tensor([1.0, 1.5, 1.0]), inertia=L**3 / 12)
    pin = torch.tensor([1.5, 0.0])
    c = lambda q: chain.joint_positions(q)[..., -1, :] - pin
    q0 = torch.tensor([math.pi / 2 - 0.3, -math.pi / 2 + 0.3, -math.pi / 2 - 0.3])
    return chain, c, q0


def test_four_bar_constraint_stays_satisfied():
    chain, c, q0 = four_bar()
    torch.testing.assert_close(c(q0), torch.zeros(2), atol=1e-12, rtol=0)
    Dc = torch.autograd.functional.jacobian(c, q0)
    null = torch.linalg.svd(Dc).Vh[-1]  # the one-dimensional admissible velocity
    qd0 = 2.0 * null
    vi = tda.VariationalIntegrator(chain, 0.01, constraints=c)
    traj = vi.rollout(q0, qd0, steps=300)
    assert traj.converged.all()
    assert c(traj.q).abs().max() < 1e-10
    assert (traj.q[-1] - q0).abs().max() > 0.1  # it actually moved
    E = chain.energy(traj.q[1:], (traj.q[1:] - traj.q[:-1]) / 0.01)
    assert (E - E[0]).abs().max() < 0.05 * E.abs().max()


def unrolled_step(chain, q, p, h, tau, iters=8):
    """Oracle: Newton iterations kept in the autograd graph (what implicit gradients avoid)."""
    z = q + h * torch.linalg.solve(chain.mass_matrix(q), p)
    for _ in range(iters):
        f = lambda x: del_residual(chain, q, p, x, h, tau)[0]
        J = torch.autograd.functional.jacobian(f, z, create_graph=True)
        z = z - torch.linalg.solve(J, f(z))
    return z, del_residual(chain, q, p, z, h, tau)[1]


def test_a_second_derivative_through_a_step_raises():
    """The implicit gradient is first order (its Jacobian has no graph): differentiating it again raises
    instead of returning a Hessian without ∂J/∂θ (it was 60 % off before)."""
    vi = tda.VariationalIntegrator(tda.double_pendulum(), 0.05, compile=False)
    tau = torch.tensor([0.5, -0.4], requires_grad=True)
    q1, p1 = vi.step(torch.tensor([0.3, -0.2]), torch.tensor([0.1, 0.2]), tau)
    (g,) = torch.autograd.grad(torch.sin(q1).sum() + (p1 ** 2).sum(), tau, create_graph=True)
    with pytest.raises(RuntimeError, match="once_differentiable|twice"):
        g.sum().backward()


def test_implicit_gradients_match_unrolled_autograd_and_finite_differences():
    q0, qd0 = torch.tensor([0.7, -0.3]), torch.tensor([0.2, 0.5])
    tau = torch.tensor([[0.3, -0.1]]).repeat(15, 1)
    h = 0.05

    def loss(q0, qd0, tau, masses, implicit=True):
        chain = tda.double_pendulum(masses=masses)
        vi = tda.VariationalIntegrator(chain, h)
        if implicit:
            traj = vi.rollout(q0, qd0, tau)
            qT, pT = traj.q[-1], traj.p[-1]
        else:
            q, p = q0, chain.mass_matrix(q0) @ qd0
            for u in tau:
                q, p = unrolled_step(chain, q, p, h, u)
            qT, pT = q, p
        return (qT**2).sum() + 0.1 * (pT**2).sum()

    args = [x.clone().requires_grad_(True) for x in (q0, qd0, tau, torch.tensor([1.0, 0.8]))]
    g_imp = torch.autograd.grad(loss(*args), args)
    g_unr = torch.autograd.grad(loss(*args, implicit=False), args)
    for a, b in zip(g_imp, g_unr, strict=True):
        torch.testing.assert_close(a, b, atol=1e-9, rtol=1e-7)
    # central finite differences on a few coordinates of each argument
    eps = 1e-6
    for k, x in enumerate(args):
        flat = x.detach().reshape(-1)
        for i in range(min(3, flat.numel())):
            plus, minus = [a.detach().clone() for a in args], [a.detach().clone() for a in args]
            plus[k].view(-1)[i] += eps
            minus[k].view(-1)[i] -= eps
            with torch.no_grad():
                fd = (loss(*plus) - loss(*minus)) / (2 * eps)
            assert abs(fd - g_imp[k].reshape(-1)[i]) < 1e-6 * max(1.0, abs(fd)), (k, i, fd, g_imp[k])


def test_forward_mode_tangents_match_reverse_mode_and_finite_differences():
    """Forward-mode AD (``torch.autograd.forward_ad``) through a rollout: the root's tangent ``-J⁻¹ dr`` at every
    step; checked against the implicit reverse-mode gradient (vᵀ (J u) = (Jᵀ v)ᵀ u) and central differences."""
    import torch.autograd.forward_ad as fwAD

    q0, qd0, tau = torch.tensor([0.7, -0.3]), torch.tensor([0.2, 0.5]), torch.tensor([[0.3, -0.1]]).repeat(15, 1)

    def final(x):  # x = (q0, qd0, masses): the rollout's last angles and momenta
        chain = tda.double_pendulum(masses=x[4:])
        traj = tda.VariationalIntegrator(chain, 0.05).rollout(x[:2], x[2:4], tau)
        return torch.cat([traj.q[-1], traj.p[-1]])

    x = torch.cat([q0, qd0, torch.tensor([1.0, 0.8])])
    u = torch.tensor([0.3, -0.2, 0.5, 0.1, -0.4, 0.7])
    with fwAD.dual_level():
        jvp = fwAD.unpack_dual(final(fwAD.make_dual(x, u))).tangent
    v = torch.tensor([1.0, -2.0, 0.5, 0.3])
    xg = x.clone().requires_grad_(True)
    (vjp,) = torch.autograd.grad(final(xg) @ v, xg)
    torch.testing.assert_close(jvp @ v, vjp @ u, atol=1e-10, rtol=1e-9)
    with torch.no_grad():
        fd = (final(x + 1e-6 * u) - final(x - 1e-6 * u)) / 2e-6
    torch.testing.assert_close(jvp, fd, atol=1e-6, rtol=1e-6)
    assert jvp.abs().max() > 0.1


def test_gradients_reach_learnable_chain_parameters():
    chain = tda.double_pendulum().make_learnable("mass", "inertia", "damping", "a")
    traj = tda.VariationalIntegrator(chain, 0.05).rollout(torch.tensor([0.5, 0.5]), torch.zeros(2), steps=10)
    traj.q[-1].sum().backward()
    grads = {k: p.grad for k, p in chain.named_parameters()}
    assert all(g is not None and torch.isfinite(g).all() for g in grads.values()), grads
    assert grads["parametrizations.mass.original"].abs().sum() > 0


def test_constrained_gradients_match_finite_differences():
    chain, c, q0 = four_bar()
    Dc = torch.autograd.functional.jacobian(c, q0)
    qd0 = torch.linalg.svd(Dc).Vh[-1]
    tau = torch.tensor([0.5, 0.0, 0.0])

    def loss(tau):
        traj = tda.VariationalIntegrator(chain, 0.02, constraints=c).rollout(q0, qd0, tau, steps=10)
        return traj.q[-1, 0]

    t = tau.clone().requires_grad_(True)
    (g,) = torch.autograd.grad(loss(t), t)
    eps = 1e-6
    e = torch.tensor([eps, 0.0, 0.0])
    with torch.no_grad():
        fd = (loss(tau + e) - loss(tau - e)) / (2 * eps)
    assert abs(fd - g[0]) < 1e-6


@pytest.mark.parametrize("jac", ["differences", "autograd"])
@pytest.mark.parametrize("shape", [(), (1,), (5,), (3, 4)])
def test_batched_step_equals_per_sample_loop(shape, jac):
    chain = tda.testing.random_planar_chain(3, seed=2)
    vi = tda.VariationalIntegrator(chain, 0.02, newton_jacobian=jac)
    g = torch.Generator().manual_seed(0)
    q, qd, tau = (torch.randn(*shape, 3, generator=g) for _ in range(3))
    p = vi.momentum(q, qd)
    q1, p1 = vi.step(q, p, tau)
    assert q1.shape == p1.shape == (*shape, 3)
    ref = [vi.step(a, b, c) for a, b, c in zip(q.reshape(-1, 3), p.reshape(-1, 3), tau.reshape(-1, 3), strict=True)]
    torch.testing.assert_close(q1.reshape(-1, 3), torch.stack([r[0] for r in ref]))
    torch.testing.assert_close(p1.reshape(-1, 3), torch.stack([r[1] for r in ref]))


def test_rollout_shapes_and_control_sequences():
    chain = tda.double_pendulum()
    vi = tda.VariationalIntegrator(chain, 0.05)
    q0, qd0 = torch.zeros(4, 2), torch.ones(4, 2)
    traj = vi.rollout(q0, qd0, torch.zeros(4, 7, 2))
    assert traj.q.shape == traj.qd.shape == traj.p.shape == (4, 8, 2)
    assert traj.converged.shape == (4, 7) and traj.t.shape == (8,)
    held = vi.rollout(q0, qd0, torch.full((4, 2), 0.3), steps=5)
    seq = vi.rollout(q0, qd0, torch.full((4, 5, 2), 0.3))
    torch.testing.assert_close(held.q, seq.q)
    torch.testing.assert_close(traj.qd[:, 0], qd0)
    rk = tda.RK4(chain, 0.05).rollout(q0, qd0, steps=3)
    assert rk.q.shape == (4, 4, 2)


def test_non_convergence_raises_or_flags():
    chain = tda.double_pendulum()
    q, p = torch.tensor([1.0, -1.0]), torch.tensor([3.0, 1.0])
    with pytest.raises(tda.ConvergenceError, match="did not converge"):
        tda.VariationalIntegrator(chain, 0.05, max_iters=1, tol=1e-15).step(q, p)
    _, _, info = tda.VariationalIntegrator(chain, 0.05, max_iters=1, tol=1e-15, on_failure="flag").step(
        q, p, return_info=True)
    assert not bool(info.converged)
    _, _, info = tda.VariationalIntegrator(chain, 0.05).step(q, p, return_info=True)
    assert bool(info.converged) and info.residual < 1e-12


def test_bad_input_raises_value_error():
    chain = tda.double_pendulum()
    for dt in (0.0, -0.1, float("nan"), "0.1"):
        with pytest.raises(ValueError, match="dt must be"):
            tda.VariationalIntegrator(chain, dt)
        with pytest.raises(ValueError, match="dt must be"):
            tda.RK4(chain, dt)
    vi = tda.VariationalIntegrator(chain, 0.05)
    with pytest.raises(ValueError, match=r"q must have shape \(\.\.\., 2\)"):
        vi.step(torch.zeros(3), torch.zeros(2))
    with pytest.raises(ValueError, match="tau must have shape"):
        vi.step(torch.zeros(2), torch.zeros(2), tau=torch.zeros(3))
    with pytest.raises(ValueError, match="qd0 must have shape"):
        vi.rollout(torch.zeros(2), torch.zeros(1), steps=3)
    with pytest.raises(ValueError, match="steps"):
        vi.rollout(torch.zeros(2), torch.zeros(2), steps=-1)
    with pytest.raises(ValueError, match=r"tau must have shape \(\.\.\., T, n\)"):
        vi.rollout(torch.zeros(2), torch.zeros(2), tau=torch.zeros(2))
    bad = tda.VariationalIntegrator(chain, 0.05, constraints=lambda q: q.sum())
    with pytest.raises(ValueError, match="constraints"):
        bad.step(torch.zeros(2), torch.zeros(2))
    with pytest.raises(ValueError, match="constraints"):
        tda.VariationalIntegrator(chain, 0.05, constraints=3)
    with pytest.raises(ValueError, match="newton_jacobian"):
        tda.VariationalIntegrator(chain, 0.05, newton_jacobian="exact")
    with pytest.raises(ValueError, match="on_failure"):
        tda.VariationalIntegrator(chain, 0.05, on_failure="ignore")
    with pytest.raises(ValueError, match="fast_iters"):
        tda.VariationalIntegrator(chain, 0.05, fast_iters=0)
    with pytest.raises(ValueError, match="compile"):
        tda.VariationalIntegrator(chain, 0.05, compile="yes")


def fast_case():
    chain = tda.double_pendulum()
    g = torch.Generator().manual_seed(11)
    q, qd = torch.randn(32, 2, generator=g), 2 * torch.randn(32, 2, generator=g)
    tau = torch.randn(32, 2, generator=g)
    push = [tda.Wrench(1, torch.randn(32, 2, generator=g), point=chain.b[1])]
    return chain, q, qd, tau, push


def test_fixed_iteration_fast_path_equals_the_adaptive_solve():
    """The sync-free fixed-iteration step gives the adaptive solver's root, and a batch it cannot finish within
    its iterations is redone adaptively (same answer, converged flag honest)."""
    chain, q, qd, tau, push = fast_case()
    h = 0.0125
    ref = tda.VariationalIntegrator(chain, h)
    p = ref.momentum(q, qd)
    q1, p1 = ref.step(q, p, tau, push)
    fast = tda.VariationalIntegrator(chain, h, fast_iters=3, compile=False)  # the fused kernel, eager
    q2, p2, info = fast.step(q, p, tau, push, return_info=True)
    assert bool(info.converged.all()) and info.iterations == 3
    torch.testing.assert_close(q2, q1, atol=1e-13, rtol=0)
    torch.testing.assert_close(p2, p1, atol=1e-12, rtol=0)
    # one iteration is not enough at h = 0.05: the step falls back to the adaptive solver
    coarse = tda.VariationalIntegrator(chain, 0.05, fast_iters=1, compile=False)
    q3, _, info = coarse.step(q, p, tau, push, return_info=True)
    assert bool(info.converged.all()) and info.iterations > 1
    torch.testing.assert_close(q3, tda.VariationalIntegrator(chain, 0.05).step(q, p, tau, push)[0], atol=1e-13,
                               rtol=0)
    # with gradients requested the adaptive solve and the implicit gradient are used
    tg = tau.clone().requires_grad_(True)
    (g_fast,) = torch.autograd.grad(fast.step(q, p, tg, push)[0].sum(), tg)
    (g_ref,) = torch.autograd.grad(ref.step(q, p, tg, push)[0].sum(), tg)
    torch.testing.assert_close(g_fast, g_ref)
