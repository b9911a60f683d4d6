"""The public core calls (the kernels of torchdyn_arm.fused_core, run by torchdyn_arm.calls) against the
Jacobian-form oracle (tests/oracles.py): kinematics, the kinematic Jacobian, mass matrix, Lagrangian gradient,
energies, bias, gravity and generalized forces, forward and inverse dynamics, on random planar and spatial
chains of 1-7 links with joint models, torques and wrenches, eagerly and through the compiled route; the
dispatch rules (gradients, empty batches, broadcasting); one compiled package end to end."""

import os

import pytest
import torch
from oracles import JacobianForm
from test_fused import CASES, make_case

import torchdyn_arm as tda
from torchdyn_arm import aot, calls, fused_core

TOL = dict(atol=1e-12, rtol=1e-12)


@pytest.fixture
def fused_eager(monkeypatch):
    """Route the public calls through the compiled route with the packages replaced by the kernels run eagerly:
    the dispatch and the kernels' code are what is tested; compiling them is tested once below."""
    calls_made = []

    def eager(fn, label, *args, compile=True, batch=2):
        calls_made.append(fn.__name__)
        return fn(*args)

    monkeypatch.setattr(calls, "compile_enabled", lambda: True)
    monkeypatch.setattr(calls, "call", eager)
    monkeypatch.setattr(calls, "COMPILE_AFTER_S", 0.0)
    return calls_made


def general(chain, name, *args, **kw):
    """The oracle's value of ``chain.<name>(*args, **kw)``."""
    return getattr(JacobianForm(chain), name)(*args, **kw)


def core_calls(q, v, a, tau, wrenches):
    """(name, args, kwargs) of every public core call a chain serves from its kernels."""
    return [("forward_kinematics", (q,), {}), ("joint_positions", (q,), {}), ("kinematic_jacobian", (q,), {}),
            ("kinematics", (q, v), {}), ("kinematics", (q,), {}), ("kinematics", (q, v), {"jacobian": False}),
            ("mass_matrix", (q,), {}), ("gravity_forces", (q,), {}), ("bias_forces", (q, v), {}),
            ("generalized_force", (q, wrenches), {}), ("lagrangian_gradient", (q, v), {}),
            ("kinetic_energy", (q, v), {}), ("potential_energy", (q,), {}), ("energy", (q, v), {}),
            ("forward_dynamics", (q, v, tau), {"wrenches": wrenches}), ("forward_dynamics", (q, v), {}),
            ("inverse_dynamics", (q, v, a), {"wrenches": wrenches}), ("inverse_dynamics", (q, v, a), {})]


@pytest.mark.parametrize("kind,n", CASES)
def test_core_calls_equal_the_jacobian_form(kind, n):
    """Eagerly (the suite's default: compiling off), the kernels on tensors."""
    chain, q, v, tau, wrenches = make_case(kind, n)
    a = torch.randn(q.shape, generator=torch.Generator().manual_seed(n))
    for name, args, kw in core_calls(q, v, a, tau, wrenches):
        torch.testing.assert_close(getattr(chain, name)(*args, **kw), general(chain, name, *args, **kw), **TOL,
                                   msg=lambda m, name=name: f"{name}: {m}")


@pytest.mark.parametrize("kind,n", [("planar", 2), ("spatial", 3), ("spatial-sliding", 3)])
def test_core_calls_on_the_compiled_route_equal_the_jacobian_form(kind, n, fused_eager):
    chain, q, v, tau, wrenches = make_case(kind, n)
    a = torch.randn(q.shape, generator=torch.Generator().manual_seed(n))
    for name, args, kw in core_calls(q, v, a, tau, wrenches):
        made = len(fused_eager)
        got, want = getattr(chain, name)(*args, **kw), general(chain, name, *args, **kw)
        assert len(fused_eager) > made, f"{name} did not take the compiled route"
        torch.testing.assert_close(got, want, **TOL, msg=lambda m, name=name: f"{name}: {m}")


@pytest.mark.parametrize("kind", ["planar", "spatial"])
def test_core_calls_broadcast_like_the_jacobian_form(kind, fused_eager):
    chain, q, v, tau, wrenches = make_case(kind, 3, B=4)
    q3 = q.reshape(2, 2, 3)  # batch (2, 2) broadcast against velocities of batch (2, 1)
    v3 = v[:2].reshape(2, 1, 3)
    torch.testing.assert_close(chain.forward_dynamics(q3, v3), general(chain, "forward_dynamics", q3, v3), **TOL)
    torch.testing.assert_close(chain.mass_matrix(q[0]), general(chain, "mass_matrix", q[0]), **TOL)  # no batch
    w = [tda.Wrench(1, torch.randn(5, 1, chain.dim))]  # wrench batch (5, 1) with q batch (4,)
    torch.testing.assert_close(chain.generalized_force(q, w), general(chain, "generalized_force", q, w), **TOL)
    assert chain.generalized_force(q, w).shape == (5, 4, 3)


def test_gradients_and_empty_batches_run_the_kernels_eagerly(fused_eager):
    chain, q, v, tau, _ = make_case("spatial", 2)
    qg = q.clone().requires_grad_()
    chain.mass_matrix(qg).sum().backward()
    assert fused_eager == [] and qg.grad is not None
    want = torch.func.grad(lambda x: general(chain, "mass_matrix", x).sum())(q)
    torch.testing.assert_close(qg.grad, want, **TOL)
    learn = tda.testing.random_planar_chain(2).make_learnable("mass", "inertia", "friction", "armature", "a")
    qdd = learn.forward_dynamics(torch.randn(3, 2), torch.randn(3, 2))
    assert fused_eager == []
    qdd.sum().backward()  # through the parametrizations into every learnable parameter
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in learn.parameters())
    assert chain.mass_matrix(torch.zeros(0, 2)).shape == (0, 2, 2) and fused_eager == []
    with torch.no_grad():
        chain.mass_matrix(qg)
    assert fused_eager == ["mass_kernel"]
    assert chain.mass_matrix(q) is not None and len(fused_eager) == 2  # COMPILE_AFTER_S = 0 here: compiled at once


def test_parameter_gradients_equal_the_jacobian_forms():
    """Reverse mode through the kernels' parameters (built with their graph) against the oracle's, and forward
    mode (dual tensors) against central differences."""
    chain, q, v, tau, wrenches = make_case("spatial", 3)
    learn = chain.make_learnable("mass", "inertia", "armature", "b")
    loss = lambda f: (f(q, v, tau, wrenches) ** 2).sum()
    grads = torch.autograd.grad(loss(learn.forward_dynamics), list(learn.parameters()))
    want = torch.autograd.grad(loss(JacobianForm(learn).forward_dynamics), list(learn.parameters()))
    for g, w in zip(grads, want, strict=True):
        torch.testing.assert_close(g, w, atol=1e-10, rtol=1e-10)
    import torch.autograd.forward_ad as fwAD

    dq = torch.randn_like(q)
    with fwAD.dual_level():
        tangent = fwAD.unpack_dual(chain.bias_forces(fwAD.make_dual(q, dq), v)).tangent
    e = 1e-6
    fd = (chain.bias_forces(q + e * dq, v) - chain.bias_forces(q - e * dq, v)) / (2 * e)
    torch.testing.assert_close(tangent, fd, atol=1e-7, rtol=1e-7)


def test_float32_follows_the_input(fused_eager):
    chain, q, v, tau, _ = make_case("spatial", 3)
    got = chain.forward_dynamics(q.float(), v.float(), tau.float())
    assert got.dtype == torch.float32
    torch.testing.assert_close(got, general(chain, "forward_dynamics", q, v, tau).float(), atol=1e-3, rtol=1e-3)


@pytest.mark.slow
def test_compiled_core_calls_match_the_general_code(monkeypatch):
    """The real AOT packages of a 2-link planar chain's forward dynamics (compiled on a fresh cache: ~1-2 min on
    2 cores; loaded from the shared cache afterwards): three packages (mass matrix, bias with the wrenches,
    solve), the first shared with ``mass_matrix``."""
    monkeypatch.setenv("TORCHDYN_ARM_COMPILE", "1")
    monkeypatch.setattr(calls, "COMPILE_AFTER_S", 0.0)
    monkeypatch.setattr(calls, "_SPENT", {})
    monkeypatch.setattr(aot, "_PACKAGES", {})
    monkeypatch.setattr(aot, "_RUNNERS", {})
    chain, q, v, tau, wrenches = make_case("planar", 2, B=7)
    torch.testing.assert_close(chain.forward_dynamics(q, v, tau, wrenches),
                               general(chain, "forward_dynamics", q, v, tau, wrenches), **TOL)
    torch.testing.assert_close(chain.mass_matrix(q[:3]), general(chain, "mass_matrix", q[:3]), **TOL)  # new B
    assert sorted(os.path.basename(p).split("-")[0] for p in aot._PACKAGES) == [
        "inverse_dynamics_kernel", "mass_kernel", "solve_kernel"]
    assert not aot._BROKEN, aot._BROKEN


def test_a_signature_runs_fused_once_hot_or_at_once_when_built(monkeypatch):
    made = []
    monkeypatch.setattr(calls, "compile_enabled", lambda: True)
    monkeypatch.setattr(calls, "call", lambda fn, label, *a, batch=2: made.append(fn.__name__) or fn(*a))
    monkeypatch.setattr(calls, "is_built", lambda *a, **k: False)
    monkeypatch.setattr(calls, "_SPENT", {})
    monkeypatch.setattr(calls, "COMPILE_AFTER_S", 1e9)
    chain, q, v, tau, _ = make_case("spatial", 2)
    for _ in range(5):
        chain.mass_matrix(q)
    assert made == []  # calls that have cost less than a compile never wait for a compiler
    spent = [t for k, t in calls._SPENT.items() if k[0] is fused_core.mass_kernel]
    assert len(spent) == 1 and 0 < spent[0] < 60  # the eager time is on the signature's account
    monkeypatch.setattr(calls, "COMPILE_AFTER_S", 1e-9)  # ... and once it exceeds the threshold: compiled
    torch.testing.assert_close(chain.mass_matrix(q), general(chain, "mass_matrix", q), **TOL)
    assert made == ["mass_kernel"]
    chain.mass_matrix(q[0])  # batch 1 is a signature of its own: its first call runs eagerly
    assert made == ["mass_kernel"]
    with calls.eager_code():  # the library's own one-off uses stay eager
        for _ in range(3):
            chain.gravity_forces(q)
    assert made == ["mass_kernel"]
    monkeypatch.setattr(calls, "COMPILE_AFTER_S", 1e9)
    monkeypatch.setattr(calls, "is_built", lambda *a, **k: True)  # a package on disk is used at once
    chain.forward_dynamics(q, v, tau)
    assert made == ["mass_kernel", "mass_kernel", "inverse_dynamics_kernel", "solve_kernel"]


def test_the_former_kinematics_functions_forward_to_the_chains_with_a_warning():
    """``torchdyn_arm.kinematics.planar_kinematics`` / ``spatial_kinematics`` / ``joint_quaternions`` (the batched
    formulation, now the oracle in tests/oracle_kinematics.py) still answer, from the chains' kernels."""
    import oracle_kinematics

    from torchdyn_arm import kinematics as kin_module

    for kind in ("planar", "spatial-sliding"):
        chain, q, v, _, _ = make_case(kind, 3)
        c = lambda t: t.to(q)
        name = "planar_kinematics" if kind == "planar" else "spatial_kinematics"
        with pytest.warns(DeprecationWarning, match=name):
            fn = getattr(kin_module, name)
        slides = chain._slides(q)
        if kind == "planar":
            got = fn(q, v, c(chain.a), c(chain.b), c(chain.base), True, slides, c(chain.axes))
        else:
            got = fn(q, v, c(chain.axes), c(chain.rotations), c(chain.a), c(chain.b), c(chain.base), slides=slides)
        torch.testing.assert_close(got, oracle_kinematics.kinematics(chain, q, v), **TOL)
    chain, q, _, _, _ = make_case("spatial", 4)
    with pytest.warns(DeprecationWarning, match="joint_quaternions"):
        old = kin_module.joint_quaternions(q, chain.axes.to(q), chain.rotations.to(q))
    torch.testing.assert_close(old, oracle_kinematics.joint_quaternions(q, chain.axes.to(q), chain.rotations.to(q)),
                               **TOL)
    with pytest.warns(DeprecationWarning, match="quats"):  # the spatial chain's former shortcut, now unused
        torch.testing.assert_close(chain.kinematics(q, quats=old), chain.kinematics(q), **TOL)
    with pytest.raises(AttributeError):
        _ = kin_module.no_such_function
