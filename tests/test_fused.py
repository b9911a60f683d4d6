"""The fused kernels (torchdyn_arm.fused) against the Jacobian-form oracle (tests/oracles.py) and the general
adaptive solver: dynamics terms, mass matrix, forward dynamics, the DEL step and its exact Jacobian, the
integrators' fast paths (eager and compiled), the per-sample fallback, implicit gradients, and the
compile-failure fallback."""

import os
import pickle
import subprocess
import sys

import pytest
import torch
from oracles import JacobianForm

import torchdyn_arm as tda
from torchdyn_arm import algebra, aot, fused, kernels, structure
from torchdyn_arm.algorithms.crba import mass_matrix
from torchdyn_arm.algorithms.lagrangian import dynamics_terms
from torchdyn_arm.algorithms.rnea import forward_dynamics
from torchdyn_arm.discrete import del_residual, forcing
from torchdyn_arm.solver import CHORD_FACTOR

CASES = ([("planar", n) for n in (1, 2, 3, 7)] + [("spatial", n) for n in (1, 2, 3, 7)]
         + [("planar-sliding", 3), ("spatial-sliding", 3)])


def make_case(kind, n, B=5, seed=0):
    """A random chain with joint models (damping, Coulomb friction, rotor inertia), joint torques and two wrenches
    (batched force at a point on the last link; unbatched force plus pure torque on the first). ``kind``
    ``"planar"`` or ``"spatial"``, with ``-sliding`` every other joint from the first prismatic."""
    g = torch.Generator().manual_seed(100 * n + seed)
    kind, _, sliding = kind.partition("-")
    if kind == "planar":
        chain = tda.testing.random_planar_chain(n, seed=n)
        chain.damping.copy_(0.1 * torch.rand(n, generator=g))
    else:
        chain = tda.testing.random_spatial_chain(n, seed=n, damping=True)
    if sliding:
        types = ["prismatic" if i % 2 == 0 else "revolute" for i in range(n)]
        extra = {"axes": torch.randn(n, 2, generator=g)} if kind == "planar" else {"rotations": chain.rotations}
        keep = {k: getattr(chain, k) for k in ("a", "b", "mass", "inertia", "base", "damping")}
        chain = (tda.PlanarChain(**keep, joint_types=types, **extra) if kind == "planar" else
                 tda.SpatialChain(chain.axes, **keep, joint_types=types, **extra))
    chain.friction.copy_(0.2 * torch.rand(n, generator=g))
    chain.friction_velocity.copy_(0.2 + torch.rand(n, generator=g))
    chain.armature.copy_(0.05 * torch.rand(n, generator=g))
    d = chain.dim
    r = lambda *s: torch.randn(*s, generator=g)
    q, v, tau = r(B, n), r(B, n), r(B, n)
    wrenches = [tda.Wrench(n - 1, r(B, d), point=r(d)),
                tda.Wrench(0, r(d), torque=r(B) if d == 2 else r(3))]
    return chain, q, v, tau, wrenches


def kernel_inputs(chain, q, tau, wrenches):
    cols = lambda x: x.t().contiguous()
    st = structure.structure_of(chain, wrenches, tau)
    return st, kernels.kernel_params(chain, q), cols, structure.wrench_values(wrenches, q.shape[:-1], q)


@pytest.mark.parametrize("kind,n", CASES)
def test_dynamics_terms_mass_matrix_forward_dynamics_energy(kind, n):
    chain, q, v, tau, wrenches = make_case(kind, n)
    st, P, cols, wv = kernel_inputs(chain, q, tau, wrenches)
    Q, V = algebra.entries(cols(q), n), algebra.entries(cols(v), n)
    A, B = dynamics_terms(st, P, Q, V, cols(tau), wv)
    stack = lambda xs: torch.stack([x.v if isinstance(x, algebra.Dual) else x for x in xs], -1)
    oracle = JacobianForm(chain)
    dL_dq, dL_dv = oracle.lagrangian_gradient(q, v)
    tol = dict(atol=1e-12, rtol=1e-12)
    torch.testing.assert_close(stack(A), dL_dq + forcing(oracle, q, v, tau, wrenches), **tol)
    torch.testing.assert_close(stack(B), dL_dv, **tol)
    M = torch.stack([torch.stack(row, -1) for row in mass_matrix(st, P, Q)], -2)
    torch.testing.assert_close(M, oracle.mass_matrix(q), **tol)
    acc = stack(forward_dynamics(st, P, Q, list(cols(v).unbind(0)), cols(tau), wv))
    torch.testing.assert_close(acc, oracle.forward_dynamics(q, v, tau, wrenches), **tol)
    E, tip = fused.energy_and_tip(st, P, cols(q), cols(v))
    torch.testing.assert_close(E, oracle.energy(q, v), **tol)
    torch.testing.assert_close(torch.stack(tip, -1), chain.joint_positions(q)[..., -1, :], **tol)


@pytest.mark.parametrize("kind,n", CASES)
def test_del_step_and_exact_jacobian(kind, n):
    chain, q, v, tau, wrenches = make_case(kind, n)
    h = 0.01
    st, P, cols, wv = kernel_inputs(chain, q, tau, wrenches)
    vi = tda.VariationalIntegrator(chain, h, compile=False)
    p = vi.momentum(q, v)
    q1, p1 = vi.step(q, p, tau, wrenches)
    z, pz, err = fused.del_step(st, P, cols(q), cols(p), cols(tau), wv, h, 3)
    assert float(err.max()) < 1e3 * torch.finfo(torch.float64).eps  # the integrator's default tol
    torch.testing.assert_close(z.t(), q1, atol=1e-12, rtol=0)
    torch.testing.assert_close(pz.t(), p1, atol=1e-12, rtol=1e-12)
    # the step solves the DEL equations of the Jacobian-form oracle, and the dual-number Jacobian is their exact
    # derivative (autograd reference)
    oracle = JacobianForm(chain)
    r, p_next = del_residual(oracle, q, p, q1, h, tau, wrenches)
    assert float(r.abs().max()) < 1e-11 * (1 + float(p.abs().max()))  # the tolerance, scaled like the solver's
    torch.testing.assert_close(p_next, p1, atol=1e-12, rtol=1e-12)
    J = fused.del_jacobian(st, P, cols(q), cols(p), cols(q1), cols(tau), wv, h)
    ref = torch.autograd.functional.jacobian(lambda x: del_residual(oracle, q, p, x, h, tau, wrenches)[0].sum(0), q1)
    torch.testing.assert_close(J, ref.movedim(1, 0), atol=1e-10, rtol=1e-12)
    # the split step's kernels (mass matrix, warm start, Newton iterations with the one-tangent Jacobian, last
    # residual; run eagerly) give the same step and Jacobian as the one-kernel formulation
    args = (st, h, P, cols(q), cols(p), cols(tau), wv)
    tol = 1e3 * torch.finfo(torch.float64).eps
    zs, ps, es, its = kernels.split_step(*args[:2], 3, *args[2:], tol, compile=False)
    assert float(es.max()) < tol and 3 <= its <= 3 * CHORD_FACTOR
    torch.testing.assert_close(zs, z, atol=1e-12, rtol=0)
    torch.testing.assert_close(ps, pz, atol=1e-12, rtol=1e-12)
    Js = fused.dense_jacobian_kernel(st, h, P, cols(q), cols(p), cols(q1), cols(tau), wv)
    torch.testing.assert_close(Js, J, atol=1e-12, rtol=1e-12)
    assert structure.split(st) == (kind.startswith("spatial") and n > 1 or n > 3)


def test_quadratic_convergence_of_the_fused_newton():
    chain, q, v, tau, wrenches = make_case("spatial", 3)
    st, P, cols, wv = kernel_inputs(chain, q, tau, wrenches)
    p = tda.VariationalIntegrator(chain, 0.05, compile=False).momentum(q, v)
    errs = [float(fused.del_step(st, P, cols(q), cols(p), cols(tau), wv, 0.05, k)[2].max()) for k in range(4)]
    # each iteration roughly squares the error until rounding: e1 < 1e-4, e2 <~ e1², e3 at the rounding level
    assert errs[1] < 1e-3 * errs[0] and errs[2] < max(100 * errs[1] ** 2, 1e-14) and errs[3] < 1e-13, errs


@pytest.mark.parametrize("kind,n", [("planar", 2), ("spatial", 3), ("spatial-sliding", 3)])
def test_integrator_fused_path_equals_general_code(kind, n):
    """VariationalIntegrator's fused path (run eagerly here) = its general adaptive solver: steps with batch
    dims, rollouts, implicit gradients with the fused exact Jacobian, and the per-sample fallback."""
    chain, q, v, tau, wrenches = make_case(kind, n, B=6)
    ref = tda.VariationalIntegrator(chain, 0.01, compile=False)
    fast = tda.VariationalIntegrator(chain, 0.01, compile=False, fast_iters=3)
    p = ref.momentum(q, v)
    qb, pb, taub = q.reshape(2, 3, n), p.reshape(2, 3, n), tau.reshape(2, 3, n)
    batched = lambda t, d: t.reshape(2, 3, *t.shape[1:]) if t is not None and t.dim() > d else t
    wb = [tda.Wrench(w.link, batched(w.force, 1), batched(w.torque, 0 if chain.dim == 2 else 1), w.point)
          for w in wrenches]
    a = ref.step(qb, pb, taub, wb)
    b = fast.step(qb, pb, taub, wb, return_info=True)
    assert b[0].shape == (2, 3, n) and b[2].iterations == 3 and bool(b[2].converged.all())
    torch.testing.assert_close(b[0], a[0], atol=1e-12, rtol=0)
    torch.testing.assert_close(b[1], a[1], atol=1e-12, rtol=1e-12)
    ra = ref.rollout(q, v, tau, steps=15, wrenches=wrenches)
    rb = fast.rollout(q, v, tau, steps=15, wrenches=wrenches)
    for x, y in ((ra.q, rb.q), (ra.qd, rb.qd), (ra.p, rb.p)):
        torch.testing.assert_close(y, x, atol=1e-11, rtol=1e-11)
    assert bool(rb.converged.all()) and rb.converged.shape == (6, 15)
    tg = tau.clone().requires_grad_(True)
    (g_ref,) = torch.autograd.grad(ref.step(q, p, tg, wrenches)[0].sum(), tg)
    (g_fast,) = torch.autograd.grad(fast.step(q, p, tg, wrenches)[0].sum(), tg)
    torch.testing.assert_close(g_fast, g_ref, atol=1e-13, rtol=1e-10)
    # one iteration at h = 0.2 misses the tolerance: those samples are re-solved by the adaptive solver
    coarse = tda.VariationalIntegrator(chain, 0.2, compile=False, fast_iters=1)
    c = coarse.step(q, p, tau, wrenches, return_info=True)
    assert c[2].iterations > 1 and bool(c[2].converged.all())
    torch.testing.assert_close(c[0], tda.VariationalIntegrator(chain, 0.2, compile=False).step(q, p, tau, wrenches)[0],
                               atol=1e-12, rtol=0)
    # a batch-1 rollout that misses at its steps: each is re-solved, the later ones from the kernel route again
    one, want = (integ.rollout(q[0], v[0], tau[0], steps=4, wrenches=[]) for integ in
                 (coarse, tda.VariationalIntegrator(chain, 0.2, compile=False)))
    assert bool(one.converged.all())
    torch.testing.assert_close(one.q, want.q, atol=1e-12, rtol=0)


def adjoint_case(integ, q, p, tau, wrenches, steps=3):
    """Gradients of a loss on (q, p) after a few steps w.r.t. the start state and the torques."""
    q, p, tau = (x.clone().requires_grad_(True) for x in (q, p, tau))
    w1, w2 = torch.linspace(-1, 1, q.shape[-1]), torch.linspace(2, 0.5, p.shape[-1])
    qk, pk = q, p
    for _ in range(steps):
        qk, pk = integ.step(qk, pk, tau, wrenches)
    loss = (torch.sin(qk) * w1).sum() + (pk * pk * w2).sum()
    return torch.autograd.grad(loss, (q, p, tau))


@pytest.mark.parametrize("kind,n", [("planar", 2), ("planar", 3), ("spatial", 1), ("spatial", 3),
                                    ("planar-sliding", 2), ("spatial-sliding", 3)])
def test_fused_adjoint_gradients_equal_the_general_code(kind, n):
    """The fused reverse mode (adjoint kernel, run eagerly here) = the general path's implicit gradients for the
    start state and the torques (batch dims, torques broadcast over them) and for every parameter of the chain;
    a second derivative raises instead of being wrong. A split structure (spatial, 3 links) gets its gradients
    from the fused step's exact Jacobian and the general residual's graph instead: the same numbers."""
    chain, q, v, tau, wrenches = make_case(kind, n, B=6)
    ref = tda.VariationalIntegrator(chain, 0.01, compile=False)
    fast = tda.VariationalIntegrator(chain, 0.01, compile=False, fast_iters=3)
    p = ref.momentum(q, v)
    qb, pb = q.reshape(2, 3, n), p.reshape(2, 3, n)
    batched = lambda t, d: t.reshape(2, 3, *t.shape[1:]) if t is not None and t.dim() > d else t
    wb = [tda.Wrench(w.link, batched(w.force, 1), batched(w.torque, 0 if chain.dim == 2 else 1), w.point)
          for w in wrenches]
    for taux in (tau.reshape(2, 3, n), tau[0]):
        for a, b in zip(adjoint_case(ref, qb, pb, taux, wb), adjoint_case(fast, qb, pb, taux, wb), strict=True):
            assert b.shape == a.shape
            torch.testing.assert_close(b, a, atol=1e-10, rtol=1e-9)
    names = ["a", "b", "mass", "inertia", "gravity", "base", "damping"] + (["axes", "rotations"] if chain.dim == 3
                                                                          else [])
    params = [getattr(chain, k) for k in names]
    for t in params:
        t.requires_grad_(True)
    try:
        grads = []
        for integ in (ref, fast):
            qk, pk = q, p
            for _ in range(3):
                qk, pk = integ.step(qk, pk, tau, wrenches)
            grads.append(torch.autograd.grad((torch.sin(qk) + pk * pk).sum(), params, allow_unused=True))
    finally:
        for t in params:
            t.requires_grad_(False)
    for name, t, a, b in zip(names, params, *grads, strict=True):
        a = torch.zeros_like(b) if a is None else a
        if name in ("axes", "rotations"):  # unit vectors: the two formulations agree along the sphere only
            tangent = lambda g, t=t: g - (g * t).sum(-1, keepdim=True) * t.detach()
            a, b = tangent(a), tangent(b)
        torch.testing.assert_close(b, a, atol=1e-10, rtol=1e-9, msg=lambda m, name=name: f"{name}: {m}")
    if structure.split(structure.structure_of(chain)):
        return
    qg = q.clone().requires_grad_(True)
    (g,) = torch.autograd.grad(fast.step(qg, p, tau, wrenches)[0].sum(), qg, create_graph=True)
    with pytest.raises(RuntimeError):
        g.sum().backward()


@pytest.mark.parametrize("kind,n", [("planar", 2), ("spatial", 2)])
def test_fused_rollout_gradients_equal_the_general_code(kind, n):
    """A differentiable rollout on the fused path (steps as one fused loop, backward by the adjoint kernel in
    reverse) = the general path's, for the start state, a torque sequence or a held torque, and the chain's
    masses, with a loss on q, q̇ and p of the whole trajectory."""
    chain, q, v, tau, wrenches = make_case(kind, n, B=4)
    ref = tda.VariationalIntegrator(chain, 0.01, compile=False)
    fast = tda.VariationalIntegrator(chain, 0.01, compile=False, fast_iters=3)
    seq = 0.5 * torch.randn(4, 6, n, generator=torch.Generator().manual_seed(1))
    w = torch.linspace(-1.0, 2.0, n)
    for controls in (dict(tau=seq), dict(tau=tau, steps=6)):
        grads = []
        for integ in (ref, fast):
            x = [t.clone().requires_grad_(True) for t in (q, v, controls["tau"])]
            chain.mass.requires_grad_(True)
            try:
                tr = integ.rollout(x[0], x[1], x[2], steps=controls.get("steps"), wrenches=wrenches)
                loss = (torch.sin(tr.q) * w).sum() + (tr.qd ** 2).sum() + (tr.p * w).sum()
                grads.append(torch.autograd.grad(loss, [*x, chain.mass]))
            finally:
                chain.mass.requires_grad_(False)
        assert tr.q.shape == (4, 7, n)
        for a, b in zip(*grads, strict=True):
            torch.testing.assert_close(b, a, atol=1e-9, rtol=1e-9)


def test_compiled_kernels_equal_the_general_code(monkeypatch):
    """The compiled path (the default outside this test suite): one graph serves several batch sizes."""
    monkeypatch.setenv("TORCHDYN_ARM_COMPILE", "1")
    chain, q, v, tau, wrenches = make_case("planar", 2, B=7)
    ref = tda.VariationalIntegrator(chain, 0.0125, compile=False)
    fast = tda.VariationalIntegrator(chain, 0.0125)
    for B in (7, 5):
        wb = [tda.Wrench(w.link, w.force[:B] if w.force.dim() > 1 else w.force,
                         None if w.torque is None else w.torque[:B], w.point) for w in wrenches]
        p = ref.momentum(q[:B], v[:B])
        a, b = ref.step(q[:B], p, tau[:B], wb), fast.step(q[:B], p, tau[:B], wb)
        torch.testing.assert_close(b[0], a[0], atol=1e-12, rtol=0)
        torch.testing.assert_close(b[1], a[1], atol=1e-12, rtol=1e-12)
        # the reverse mode on the compiled adjoint kernel
        for ga, gb in zip(adjoint_case(ref, q[:B], p, tau[:B], wb), adjoint_case(fast, q[:B], p, tau[:B], wb),
                          strict=True):
            torch.testing.assert_close(gb, ga, atol=1e-10, rtol=1e-9)
    # and its variant with the chain's parameters (another package)
    chain.mass.requires_grad_(True)
    try:
        g = [torch.autograd.grad(integ.step(q, ref.momentum(q, v), tau, wrenches)[1].sum(), chain.mass)[0]
             for integ in (ref, fast)]
    finally:
        chain.mass.requires_grad_(False)
    torch.testing.assert_close(g[1], g[0], atol=1e-10, rtol=1e-9)
    assert not aot._BROKEN, aot._BROKEN  # compiled, not the eager fallback


@pytest.mark.slow
def test_compiled_split_step_equals_the_general_code(monkeypatch):
    """A spatial chain's DEL step runs split into small compiled kernels by default (mass matrix, warm start,
    Newton, chord iterations): the general code's step, rollout and implicit gradients (with the split exact
    Jacobian) to ~1e-12, at two batch sizes on one set of packages."""
    monkeypatch.setenv("TORCHDYN_ARM_COMPILE", "1")
    chain, q, v, tau, _ = make_case("spatial", 2, B=7)
    st = structure.structure_of(chain, (), tau)
    assert structure.split(st) and structure.worth_compiling(st, None, structure.step_size)
    ref = tda.VariationalIntegrator(chain, 0.01, compile=False)
    fast = tda.VariationalIntegrator(chain, 0.01)
    for B in (7, 5):
        p = ref.momentum(q[:B], v[:B])
        a, b = ref.step(q[:B], p, tau[:B]), fast.step(q[:B], p, tau[:B], return_info=True)
        assert bool(b[2].converged.all()) and b[2].iterations >= 3
        torch.testing.assert_close(b[0], a[0], atol=1e-12, rtol=0)
        torch.testing.assert_close(b[1], a[1], atol=1e-12, rtol=1e-12)
        for ga, gb in zip(adjoint_case(ref, q[:B], p, tau[:B], ()), adjoint_case(fast, q[:B], p, tau[:B], ()),
                          strict=True):
            torch.testing.assert_close(gb, ga, atol=1e-10, rtol=1e-9)
    ra, rb = ref.rollout(q, v, tau, steps=10), fast.rollout(q, v, tau, steps=10)
    for x, y in ((ra.q, rb.q), (ra.qd, rb.qd), (ra.p, rb.p)):
        torch.testing.assert_close(y, x, atol=1e-11, rtol=1e-11)
    assert not aot._BROKEN, aot._BROKEN


def test_a_repeated_step_runs_its_plan_and_keeps_every_promise(monkeypatch):
    """A step of a known signature (no gradient, no wrench) skips validation and dispatch: its memoized kernel
    call (VariationalIntegrator._plans) gives the full path's numbers, follows in-place changes of the chain,
    and hands anything it does not serve (bad inputs, a sample missing the tolerance, gradients) to the full
    path. Batch 1 (its own package and layout) and batch > 1."""
    monkeypatch.setenv("TORCHDYN_ARM_COMPILE", "1")
    chain = tda.double_pendulum()
    fast, ref = tda.VariationalIntegrator(chain, 0.01), tda.VariationalIntegrator(chain, 0.01, compile=False)
    rk, rk_ref = tda.RK4(chain, 0.01), tda.RK4(chain, 0.01, compile=False)
    g = torch.Generator().manual_seed(3)
    for shape in ((4, 2), (1, 2), (2,)):
        q, v, tau = (torch.randn(*shape, generator=g, dtype=torch.float64) for _ in range(3))
        p = ref.momentum(q, v)
        first = fast.step(q, p, tau)  # the full path, which keeps the plan
        assert fast._plans.get(fast._plan_key(q, p, tau)) is not None
        for _ in range(2):  # the plan, twice: equal to the oracle and to the full path
            b = fast.step(q, p, tau)
            a = ref.step(q, p, tau)
            assert b[0].shape == q.shape and b[1].shape == p.shape
            torch.testing.assert_close(b[0], a[0], atol=1e-12, rtol=0)
            torch.testing.assert_close(b[1], a[1], atol=1e-12, rtol=1e-12)
            torch.testing.assert_close(b[0], first[0], atol=0, rtol=0)
        with torch.no_grad():  # in place: the plan reads the new parameters
            chain.mass.mul_(1.5)
        try:
            torch.testing.assert_close(fast.step(q, p, tau)[1], ref.step(q, p, tau)[1], atol=1e-12, rtol=1e-12)
        finally:
            with torch.no_grad():
                chain.mass.div_(1.5)
        bad = q.clone()
        bad[..., 0] = float("nan")
        with pytest.raises(ValueError, match="q must be finite"):
            fast.step(bad, p, tau)
        fast_p = p + 60.0  # |q̇| ~ 1e2 rad/s: 3 iterations miss the tolerance, the adaptive solver finishes
        info = fast.step(q, fast_p, tau, return_info=True)[2]
        assert info.iterations > 3 and bool(info.converged.all())  # the fused kernel's 3 did not do
        a, b = ref.step(q, fast_p, tau), fast.step(q, fast_p, tau)
        torch.testing.assert_close(b[0], a[0], atol=1e-10, rtol=0)
        qg = q.clone().requires_grad_()  # a gradient takes the full path
        ga = torch.autograd.grad(ref.step(qg, p, tau)[1].sum(), qg)[0]
        gb = torch.autograd.grad(fast.step(qg, p, tau)[1].sum(), qg)[0]
        torch.testing.assert_close(gb, ga, atol=1e-10, rtol=1e-9)
        # RK4's plan: the same machinery, accepting finite results
        a, first = rk_ref.step(q, v, tau), rk.step(q, v, tau)  # the full path keeps the plan
        assert rk._plans.get(rk._plan_key(q, v, tau)) is not None
        for out in (first, rk.step(q, v, tau)):
            for x, y in zip(out, a, strict=True):
                assert x.shape == y.shape
                torch.testing.assert_close(x, y, atol=1e-12, rtol=1e-12)
        with pytest.raises(ValueError, match="qd must be finite"):
            rk.step(q, torch.full_like(v, float("inf")), tau)
    with pytest.raises(ValueError, match="tau"):  # a known shape's sibling with a wrong tau
        fast.step(q, p, torch.zeros(3))
    qb, pb = torch.randn(4, 2, dtype=torch.float64), torch.zeros(4, 2, dtype=torch.float64)
    tb = torch.ones(2, dtype=torch.float64)  # broadcast against the batch: no plan, the full path each time
    for _ in range(2):
        torch.testing.assert_close(fast.step(qb, pb, tb)[0], ref.step(qb, pb, tb)[0], atol=1e-12, rtol=0)
    assert fast._plans[fast._plan_key(qb, pb, tb)] is None
    again = pickle.loads(pickle.dumps(fast))  # plans are not pickled; the copy plans anew
    assert again._plans == {} and len(fast._plans) > 0
    torch.testing.assert_close(again.step(q, p, tau)[0], fast.step(q, p, tau)[0], atol=0, rtol=0)
    assert not aot._BROKEN, aot._BROKEN


@pytest.mark.slow
def test_a_second_process_loads_the_package_instead_of_compiling(tmp_path):
    """The persistent cache: the first process builds the package (announced on stderr), a second one only
    loads it, and a new batch size and step size reuse it."""
    code = ("import torch, torchdyn_arm as tda; from torchdyn_arm import aot; c = tda.double_pendulum(); "
            "B, dt = {}; vi = tda.VariationalIntegrator(c, dt); q = torch.rand(B, 2, dtype=torch.float64); "
            "vi.step(q, torch.zeros_like(q)); assert not aot._BROKEN, aot._BROKEN")
    env = {**os.environ, "TORCHDYN_ARM_COMPILE": "1", "TORCHDYN_ARM_CACHE_DIR": str(tmp_path)}
    run = lambda args: subprocess.run([sys.executable, "-c", code.format(args)], env=env, capture_output=True,
                                      text=True, check=True).stderr
    assert "compiling step_kernel" in run("5, 0.01")
    assert "compiling" not in run("33, 0.02")
    assert len(list(tmp_path.glob("step_kernel-*.pt2"))) == 1


def test_compile_failure_warns_and_falls_back_to_eager(monkeypatch, tmp_path):
    chain, q, v, tau, wrenches = make_case("planar", 2)
    vi = tda.VariationalIntegrator(chain, 0.01)
    p = vi.momentum(q, v)  # before compiling is on: the mass matrix would be the first compile
    monkeypatch.setenv("TORCHDYN_ARM_COMPILE", "1")
    monkeypatch.setenv("TORCHDYN_ARM_CACHE_DIR", str(tmp_path))  # no package to load: it must be built
    monkeypatch.setattr(aot, "_RUNNERS", {})
    monkeypatch.setattr(aot, "_PACKAGES", {})
    monkeypatch.setattr(aot, "_BROKEN", [])

    def broken(*args):
        raise RuntimeError("no C++ compiler")

    monkeypatch.setattr(aot, "build", broken)
    with pytest.warns(RuntimeWarning, match="no C\\+\\+ compiler"):
        q1, _ = vi.step(q, p, tau, wrenches)
    assert not aot.compile_enabled()
    torch.testing.assert_close(q1, tda.VariationalIntegrator(chain, 0.01, compile=False).step(q, p, tau, wrenches)[0],
                               atol=1e-12, rtol=0)


def rigid_case(B=5, seed=0):
    """A tumbling rigid body with full inertia, generalized forces and a wrench at a body point."""
    body = tda.RigidBody(2.0, [[2.0, 0.1, 0.0], [0.1, 2.5, 0.2], [0.0, 0.2, 3.0]])
    g = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.randn(*s, generator=g)
    q = torch.cat([r(B, 3), tda.quaternion.normalize(r(B, 4))], -1)
    v = torch.cat([r(B, 3), 3 * r(B, 3)], -1)
    wrenches = [tda.Wrench(0, r(B, 3), torque=r(3), point=r(B, 3))]
    return body, q, v, r(B, 6), wrenches


def test_rigid_body_fused_step_rollout_and_gradient_equal_the_general_code():
    body, q, v, tau, wrenches = rigid_case()
    ref = tda.VariationalIntegrator(body, 0.01, compile=False)
    fast = tda.VariationalIntegrator(body, 0.01, compile=False, fast_iters=3)  # the fused kernel, eagerly
    p = ref.momentum(q, v)
    for t, w in ((tau, wrenches), (None, ())):
        a, b = ref.step(q, p, t, w), fast.step(q, p, t, w, return_info=True)
        torch.testing.assert_close(b[0], a[0], atol=1e-12, rtol=0)
        torch.testing.assert_close(b[1], a[1], atol=1e-12, rtol=1e-12)
        assert b[2].iterations == 3 and bool(b[2].converged.all())  # no sample needed the general solver
    ta, tb = ref.rollout(q, v, tau, steps=20, wrenches=wrenches), fast.rollout(q, v, tau, steps=20, wrenches=wrenches)
    torch.testing.assert_close(tb.q, ta.q, atol=1e-11, rtol=0)
    torch.testing.assert_close(tb.qd, ta.qd, atol=1e-10, rtol=0)
    qg = q.clone().requires_grad_()  # implicit gradient through the fused kernel's exact Jacobian
    ga = torch.autograd.grad(ref.step(qg, p, tau, wrenches)[0].sum(), qg)[0]
    gb = torch.autograd.grad(fast.step(qg, p, tau, wrenches)[0].sum(), qg)[0]
    torch.testing.assert_close(gb, ga, atol=1e-10, rtol=1e-10)


def test_rigid_body_jacobian_is_the_derivative_along_the_retraction():
    from torchdyn_arm import fused_rigid

    body, q, v, tau, wrenches = rigid_case()
    vi = tda.VariationalIntegrator(body, 0.01, compile=False)
    p = vi.momentum(q, v)
    q1, _ = vi.step(q, p, tau, wrenches)
    st, P = structure.structure_of(body, wrenches, tau), kernels.kernel_params(body, q)
    cols = lambda x: x.t().contiguous()
    J = fused_rigid.del_jacobian(st, P, cols(q), cols(p), cols(q1), cols(tau),
                                 structure.wrench_values(wrenches, (5,), q), 0.01)
    eps, fd = 1e-6, []
    for j in range(6):
        d = torch.zeros(5, 6)
        d[:, j] = eps
        r = lambda s: del_residual(body, q, p, body.retract(q1, s * d), 0.01, tau, wrenches)[0]
        fd.append((r(1.0) - r(-1.0)) / (2 * eps))
    torch.testing.assert_close(J, torch.stack(fd, -1), atol=1e-6, rtol=1e-7)


@pytest.mark.slow
def test_rigid_body_compiled_step_equals_the_general_code(monkeypatch):
    monkeypatch.setenv("TORCHDYN_ARM_COMPILE", "1")
    body, q, v, tau, _ = rigid_case(B=7)  # no wrench: that kernel compiles in ~3 min (tested eagerly above)
    ref = tda.VariationalIntegrator(body, 0.01, compile=False)
    p = ref.momentum(q, v)
    fast = tda.VariationalIntegrator(body, 0.01)
    a = ref.step(q, p, tau)
    for _ in range(2):  # the full path, then the step's plan
        b = fast.step(q, p, tau)
        torch.testing.assert_close(b[0], a[0], atol=1e-12, rtol=0)
        torch.testing.assert_close(b[1], a[1], atol=1e-12, rtol=1e-12)
    assert fast._plans.get(fast._plan_key(q, p, tau)) is not None
    with pytest.raises(ValueError, match="unit quaternion"):  # a value the plan checks too
        fast.step(torch.cat([q[:, :3], 2 * q[:, 3:]], -1), p, tau)
    assert not aot._BROKEN, aot._BROKEN


def floating_case(n=2, B=5, seed=0):
    """A free base with full inertia carrying a random n-link arm with joint models (damping, friction, rotor
    inertia), generalized forces on base and joints, and wrenches: on the base (batched force at a point, pure
    torque), on the last link (force at a point)."""
    arm = tda.testing.random_spatial_chain(n, seed=3, damping=True)
    arm.friction.copy_(torch.linspace(0.05, 0.2, n))
    arm.friction_velocity.fill_(0.5)
    arm.armature.copy_(torch.linspace(0.01, 0.03, n))
    system = tda.FloatingBaseChain(tda.RigidBody(3.0, [[0.2, 0.01, 0.0], [0.01, 0.3, 0.0], [0.0, 0.0, 0.4]]), arm)
    g = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.randn(*s, generator=g)
    q = torch.cat([r(B, 3), tda.quaternion.normalize(r(B, 4)), r(B, n)], -1)
    v = torch.cat([r(B, 3), 3 * r(B, 3), r(B, n)], -1)
    wrenches = [tda.Wrench(0, r(B, 3), torque=r(3), point=r(3)), tda.Wrench(n, r(3), point=r(B, 3))]
    return system, q, v, r(B, 6 + n), wrenches


@pytest.mark.parametrize("n", [1, 2, 4])
def test_floating_base_split_step_equals_the_general_code(n):
    """The floating base's fused kernels (fused_floating, run eagerly): the momentum's inverse, the DEL residual
    and its momentum off the root, the exact Jacobian along the retraction (autograd of the general residual),
    and through the integrator its step, rollout and implicit gradients, all equal to the general code."""
    from torchdyn_arm import fused_floating

    system, q, v, tau, w = floating_case(n)
    h = 0.01
    ref = tda.VariationalIntegrator(system, h, compile=False)
    fast = tda.VariationalIntegrator(system, h, compile=False, fast_iters=3)
    p = ref.momentum(q, v)
    st, P = structure.structure_of(system, w, tau), kernels.kernel_params(system, q)
    assert st.kind == "floating" and structure.split(st)
    assert (structure.step_size(st._replace(wrenches=())) <= structure.DEFAULT_TRACE_BUDGET) == (n <= 2)
    cols = lambda x: x.t().contiguous()
    wv = structure.wrench_values(w, (5,), q)
    torch.testing.assert_close(fused_floating.velocity(st, P, cols(q), cols(p)).t(), v, atol=1e-12, rtol=1e-12)
    q1 = system.retract(ref.step(q, p, tau, w)[0],
                        0.01 * torch.randn(5, 6 + n, generator=torch.Generator().manual_seed(1), dtype=q.dtype))
    r_ref, p_ref = del_residual(system, q, p, q1, h, tau, w)
    r, p1, _ = fused_floating._dense(st, P, cols(q), cols(p), cols(q1), cols(tau), wv, h)
    torch.testing.assert_close(torch.stack(r, -1), r_ref, atol=1e-12, rtol=1e-12)
    torch.testing.assert_close(torch.stack(p1, -1), p_ref, atol=1e-12, rtol=1e-12)
    J = kernels.del_jacobian_call(st, h, P, cols(q), cols(p), cols(q1), cols(tau), wv, compile=False)
    J_ref = torch.autograd.functional.jacobian(
        lambda d: del_residual(system, q, p, system.retract(q1, d), h, tau, w)[0].sum(0), torch.zeros(5, 6 + n))
    torch.testing.assert_close(J, J_ref.movedim(1, 0), atol=1e-10, rtol=1e-12)
    for ws in (w, ()):
        a, b = ref.step(q, p, tau, ws), fast.step(q, p, tau, ws, return_info=True)
        assert bool(b[2].converged.all()) and b[2].iterations >= 3
        torch.testing.assert_close(b[0], a[0], atol=1e-12, rtol=0)
        torch.testing.assert_close(b[1], a[1], atol=1e-12, rtol=1e-12)
    ra, rb = ref.rollout(q, v, tau, steps=8, wrenches=w), fast.rollout(q, v, tau, steps=8, wrenches=w)
    for x, y in ((ra.q, rb.q), (ra.qd, rb.qd), (ra.p, rb.p)):
        torch.testing.assert_close(y, x, atol=1e-11, rtol=1e-11)
    for ga, gb in zip(adjoint_case(ref, q, p, tau, w), adjoint_case(fast, q, p, tau, w), strict=True):
        torch.testing.assert_close(gb, ga, atol=1e-9, rtol=1e-9)
    with pytest.raises(ValueError, match="unit quaternion"):  # validated before the kernels
        fast.step(torch.cat([q[:, :3], 2 * q[:, 3:]], -1), p, tau)


@pytest.mark.slow
def test_floating_base_compiled_step_equals_the_general_code(monkeypatch):
    """The floating base + 2-link arm steps on its compiled split kernels by default: the general code's step
    and rollout to ~1e-12, two batch sizes on one set of packages."""
    monkeypatch.setenv("TORCHDYN_ARM_COMPILE", "1")
    system, q, v, tau, _ = floating_case(2, B=7)
    ref = tda.VariationalIntegrator(system, 0.01, compile=False)
    fast = tda.VariationalIntegrator(system, 0.01)
    assert fast._fused_mode() == "compiled"
    for B in (7, 5):
        p = ref.momentum(q[:B], v[:B])
        a, b = ref.step(q[:B], p, tau[:B]), fast.step(q[:B], p, tau[:B], return_info=True)
        assert bool(b[2].converged.all())
        torch.testing.assert_close(b[0], a[0], atol=1e-12, rtol=0)
        torch.testing.assert_close(b[1], a[1], atol=1e-12, rtol=1e-12)
    ra, rb = ref.rollout(q, v, tau, steps=10), fast.rollout(q, v, tau, steps=10)
    for x, y in ((ra.q, rb.q), (ra.qd, rb.qd), (ra.p, rb.p)):
        torch.testing.assert_close(y, x, atol=1e-11, rtol=1e-11)
    assert not aot._BROKEN, aot._BROKEN
