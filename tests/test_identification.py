"""Inertial parameters: the regressor against the chain's dynamics and Pinocchio, base parameters against their
closed form, physical consistency of the log-Cholesky parametrization, least squares and its excitation warning."""

import warnings

import numpy as np
import pytest
import torch

import torchdyn_arm as tda
from torchdyn_arm import identification as I
from torchdyn_arm.fitting import hanging_chain

CHAINS = {"planar": lambda: tda.testing.random_planar_chain(3, seed=2),
          "spatial": lambda: tda.testing.random_spatial_chain(4, seed=1, damping=True)}


def states(n, batch=6, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(3, batch, n, generator=g, dtype=torch.float64).unbind(0)


@pytest.mark.parametrize("kind", CHAINS)
def test_regressor_times_parameters_is_inverse_dynamics(kind):
    chain = CHAINS[kind]().double()
    q, qd, qdd = states(chain.num_dof)
    Y = I.regressor(chain, q, qd, qdd)
    assert Y.shape == (6, chain.num_dof, len(I.parameter_names(chain)))
    pi = I.inertial_parameters(chain)
    torch.testing.assert_close(Y @ pi, chain.inverse_dynamics(q, qd, qdd), rtol=0, atol=1e-12)
    # π round-trips through a chain with the same kinematics
    back = I.chain_from_parameters(chain, pi)
    torch.testing.assert_close(back.inverse_dynamics(q, qd, qdd), chain.inverse_dynamics(q, qd, qdd), rtol=0,
                               atol=1e-12)


@pytest.mark.parametrize("kind", CHAINS)
def test_regressor_with_joint_models_is_inverse_dynamics(kind):
    """With rotor-inertia and friction columns, ``Y π`` is the inverse dynamics of a chain with those joint
    models; without them, of the same chain with them removed; ``π`` round-trips through a chain."""
    chain = CHAINS[kind]().double()
    n = chain.num_dof
    chain.friction.copy_(torch.linspace(0.1, 0.3, n))
    chain.friction_velocity.fill_(0.2)
    chain.armature.copy_(torch.linspace(0.01, 0.05, n))
    q, qd, qdd = states(n, seed=3)
    joints = ("armature", "friction")
    Y = I.regressor(chain, q, qd, qdd, joints)
    pi = I.inertial_parameters(chain, joints)
    assert Y.shape[-1] == pi.shape[-1] == len(I.parameter_names(chain, joints)) == n * (4 if kind == "planar"
                                                                                         else 10) + 3 * n
    torch.testing.assert_close(Y @ pi, chain.inverse_dynamics(q, qd, qdd), rtol=0, atol=1e-12)
    back = I.chain_from_parameters(chain, pi, joints)
    torch.testing.assert_close(back.armature, chain.armature)
    torch.testing.assert_close(back.inverse_dynamics(q, qd, qdd), chain.inverse_dynamics(q, qd, qdd), rtol=0,
                               atol=1e-12)
    bare = I.chain_from_parameters(chain, I.inertial_parameters(chain), friction=torch.zeros(n),
                                   armature=torch.zeros(n))
    torch.testing.assert_close(I.regressor(chain, q, qd, qdd) @ I.inertial_parameters(chain),
                               bare.inverse_dynamics(q, qd, qdd), rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="joints must be among"):
        I.regressor(chain, q, qd, qdd, ("backlash",))


def test_least_squares_identifies_friction_and_the_rotor_inertias_that_show():
    """Noise-free data of a double pendulum with friction and rotors: the base parameters are exact; the
    shoulder's rotor regroups with link 1's inertia about its joint, the elbow's stands alone."""
    truth = tda.PlanarChain([[0.0, -0.5], [0.0, -0.4]], [[0.0, -0.5], [0.0, -0.4]], [1.0, 0.8], [0.08, 0.04],
                            damping=[0.05, 0.02], friction=[0.12, 0.08], friction_velocity=[0.05, 0.05],
                            armature=[0.02, 0.01])
    joints = ("armature", "friction")
    base = I.base_parameters(truth, joints=joints)
    assert "a2" in base.names and "f1" in base.names and "f2" in base.names
    assert any(name.startswith("Izz1") and "a1" in name for name in base.names), base.names
    q, qd, qdd = states(2, batch=400, seed=5)
    tau = truth.inverse_dynamics(q, qd, qdd)
    ls = I.least_squares(truth, q, qd, qdd, tau, base=base, warn=False)
    torch.testing.assert_close(ls.beta, base.of(I.inertial_parameters(truth, joints)), rtol=1e-9, atol=1e-12)


def test_regressor_matches_pinocchio():
    pin = pytest.importorskip("pinocchio")
    from torchdyn_arm.export import to_pinocchio

    chain = tda.testing.random_spatial_chain(4, seed=3)
    model = to_pinocchio(chain)
    data = model.createData()
    q, qd, qdd = (x.numpy() for x in states(4, batch=1, seed=4))
    tau = pin.rnea(model, data, q[0], qd[0], qdd[0])
    Y = I.regressor(chain, *(torch.as_tensor(x) for x in (q, qd, qdd)))[0]
    np.testing.assert_allclose((Y @ I.inertial_parameters(chain)).numpy(), tau, atol=1e-11)


def test_base_parameters_of_the_double_pendulum_are_the_closed_form():
    ln = [1.0, 0.8]
    chain = hanging_chain(ln, torch.tensor([1.2, 0.7]), torch.tensor([[0.02, -0.45], [-0.03, -0.35]]),
                          torch.tensor([0.1, 0.05]), damping=torch.tensor([0.05, 0.03])).double()
    base = I.base_parameters(chain)
    m, a, J, l1 = chain.mass, chain.a, chain.inertia, ln[0]
    closed = {"hx1": m[0] * a[0, 0], "hy1 -1 m2": m[0] * a[0, 1] - m[1] * l1,
              "Izz1 +1 m2": J[0] + m[0] * a[0].dot(a[0]) + m[1] * l1**2, "hx2": m[1] * a[1, 0],
              "hy2": m[1] * a[1, 1], "Izz2": J[1] + m[1] * a[1].dot(a[1]), "d1": 0.05, "d2": 0.03}
    assert base.names == list(closed)
    torch.testing.assert_close(base.of(I.inertial_parameters(chain)),
                               torch.tensor([float(v) for v in closed.values()], dtype=torch.float64))
    # τ = Y_b β for any state
    q, qd, qdd = states(2)
    torch.testing.assert_close(base.columns(I.regressor(chain, q, qd, qdd)) @ base.of(I.inertial_parameters(chain)),
                               chain.inverse_dynamics(q, qd, qdd))


@pytest.mark.parametrize("kind", CHAINS)
def test_every_log_cholesky_value_is_a_physical_body(kind):
    chain = CHAINS[kind]().double()
    P = I.PhysicalParameters(chain)
    torch.testing.assert_close(P(), I.inertial_parameters(chain), atol=1e-4, rtol=0)  # damping floored at 1e-4
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for _ in range(20):  # far from the start: any unconstrained value must still give a valid chain
            for p in P.parameters():
                p.add_(2 * torch.randn(p.shape, generator=g, dtype=p.dtype))
            body = I.chain_from_parameters(chain, P())  # raises on mass <= 0, J not PD, triangle inequality
            assert bool((body.mass > 0).all()) and bool((body.damping >= 0).all())


def test_least_squares_recovers_base_parameters_and_warns_about_unexcited_ones():
    chain = tda.testing.random_spatial_chain(3, seed=5, damping=True)
    g = torch.Generator().manual_seed(1)
    q = 3 * torch.randn(400, 3, generator=g, dtype=torch.float64)
    qd, qdd = torch.randn(2, 400, 3, generator=g, dtype=torch.float64).unbind(0)
    ls = I.least_squares(chain, q, qd, qdd, chain.inverse_dynamics(q, qd, qdd))
    torch.testing.assert_close(ls.beta, ls.base.of(I.inertial_parameters(chain)), rtol=1e-8, atol=1e-10)
    assert ls.unexcited == []
    # the shoulder locked: its damping and the inertia about its axis never act
    qd[:, 0] = qdd[:, 0] = 0.0
    q[:, 0] = 0.3
    with pytest.warns(I.ExcitationWarning, match="d1"):
        ls = I.least_squares(chain, q, qd, qdd, chain.inverse_dynamics(q, qd, qdd))
    assert "d1" in ls.unexcited
    with pytest.raises(ValueError, match="too few samples"):
        I.least_squares(chain, q[:2], qd[:2], qdd[:2], q[:2])


def test_dynamics_errors_measure_relative_error():
    chain = tda.testing.random_planar_chain(2, seed=1).double()
    pi = I.inertial_parameters(chain)
    q, qd, _ = states(2, batch=50)
    err = I.dynamics_errors(chain, chain, pi, q, qd)
    assert max(err.values()) < 1e-12
    err = I.dynamics_errors(chain, 1.01 * pi, pi, q, qd)  # every quantity is linear in π: exactly 1 % where |X| >= 1
    assert all(0.005 < v <= 0.01 + 1e-12 for v in err.values()), err
    with pytest.raises(ValueError, match="pi must have 10 entries"):
        I.chain_from_parameters(chain, pi[:-1])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        bad = pi.clone()
        bad[0] = -1.0
        with pytest.raises(ValueError, match="masses must be positive"):
            I.chain_from_parameters(chain, bad)
