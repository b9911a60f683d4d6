"""Planar chains: closed-form double pendulum, Gymnasium's Acrobot, identities of Lagrangian mechanics."""

import math

import numpy as np
import pytest
import torch
from conftest import random_planar_chain

import torchdyn_arm as tda


def closed_form_double_pendulum(q, qd, m1, m2, l1, lc1, lc2, I1, I2, g):
    """M, C (Coriolis/centrifugal vector) and G of the double pendulum with q measured from hanging down."""
    c2, s2 = math.cos(q[1]), math.sin(q[1])
    M = np.array([
        [m1 * lc1**2 + I1 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * c2) + I2, m2 * (lc2**2 + l1 * lc2 * c2) + I2],
        [m2 * (lc2**2 + l1 * lc2 * c2) + I2, m2 * lc2**2 + I2],
    ])
    h = -m2 * l1 * lc2 * s2
    C = np.array([h * (2 * qd[0] * qd[1] + qd[1] ** 2), -h * qd[0] ** 2])
    G = np.array([(m1 * lc1 + m2 * l1) * g * math.sin(q[0]) + m2 * lc2 * g * math.sin(q[0] + q[1]),
                  m2 * lc2 * g * math.sin(q[0] + q[1])])
    return M, C, G


def test_double_pendulum_matches_closed_form():
    m1, m2, l1, l2, g = 1.3, 0.7, 1.1, 0.8, 9.81
    chain = tda.double_pendulum(masses=(m1, m2), lengths=(l1, l2), com=(0.4, 0.3), inertia=(0.05, 0.02), gravity=g)
    rng = np.random.default_rng(1)
    for _ in range(10):
        q, qd = rng.normal(size=2) * 2, rng.normal(size=2) * 3
        M, C, G = closed_form_double_pendulum(q, qd, m1, m2, l1, 0.4, 0.3, 0.05, 0.02, g)
        qt, qdt = torch.tensor(q), torch.tensor(qd)
        np.testing.assert_allclose(chain.mass_matrix(qt).numpy(), M, atol=1e-12)
        np.testing.assert_allclose(chain.gravity_forces(qt).numpy(), G, atol=1e-12)
        np.testing.assert_allclose(chain.bias_forces(qt, qdt).numpy(), C + G, atol=1e-12)


def test_double_pendulum_defaults_hang_down_with_rod_inertia():
    chain = tda.double_pendulum(masses=(2.0, 1.0), lengths=(1.0, 0.5))
    pos, theta = chain.forward_kinematics(torch.zeros(2))
    torch.testing.assert_close(pos, torch.tensor([[0.0, -0.5], [0.0, -1.25]]))
    torch.testing.assert_close(chain.joint_positions(torch.zeros(2))[-1], torch.tensor([0.0, -1.5]))
    torch.testing.assert_close(chain.inertia, torch.tensor([2.0 / 12, 0.25 / 12]))
    # hanging down is the minimum of U: zero gravity torque
    torch.testing.assert_close(chain.gravity_forces(torch.zeros(2)), torch.zeros(2))


def test_reproduces_gymnasium_acrobot_equations_of_motion():
    from gymnasium.envs.classic_control.acrobot import AcrobotEnv

    env = AcrobotEnv()
    chain = tda.double_pendulum(masses=(env.LINK_MASS_1, env.LINK_MASS_2),
                                lengths=(env.LINK_LENGTH_1, env.LINK_LENGTH_2),
                                com=(env.LINK_COM_POS_1, env.LINK_COM_POS_2),
                                inertia=(env.LINK_MOI, env.LINK_MOI), gravity=9.8)
    rng = np.random.default_rng(2)
    for _ in range(20):
        s = np.concatenate([rng.uniform(-np.pi, np.pi, 2), rng.uniform(-4, 4, 2), rng.uniform(-1, 1, 1)])
        ref = np.array(env._dsdt(s))
        qdd = chain.forward_dynamics(torch.tensor(s[:2]), torch.tensor(s[2:4]), torch.tensor([0.0, s[4]]))
        np.testing.assert_allclose(qdd.numpy(), ref[2:4], rtol=1e-10, atol=1e-10)


def test_kinematic_jacobian_matches_autograd():
    chain = random_planar_chain(4, seed=3)
    q = torch.randn(4)

    def k(q):
        pos, theta = chain.forward_kinematics(q)
        return torch.cat([pos, theta.unsqueeze(-1)], dim=-1).reshape(-1)

    torch.testing.assert_close(chain.kinematic_jacobian(q), torch.autograd.functional.jacobian(k, q))


def test_kdot_matches_directional_derivative_of_K():
    chain = random_planar_chain(3, seed=4)
    q, qd = torch.randn(3), torch.randn(3)
    _, Kd_ref = torch.func.jvp(lambda x: chain.kinematics(x).K, (q,), (qd,))
    torch.testing.assert_close(chain.kinematics(q, qd).Kdot, Kd_ref)


def test_mass_matrix_is_symmetric_positive_definite():
    chain = random_planar_chain(5, seed=5)
    M = chain.mass_matrix(torch.randn(10, 5))
    torch.testing.assert_close(M, M.transpose(-1, -2))
    assert (torch.linalg.eigvalsh(M) > 0).all()


def test_kinetic_energy_is_half_qd_M_qd():
    chain = random_planar_chain(3, seed=6)
    q, qd = torch.randn(7, 3), torch.randn(7, 3)
    T = 0.5 * torch.einsum("...i,...ij,...j->...", qd, chain.mass_matrix(q), qd)
    torch.testing.assert_close(chain.kinetic_energy(q, qd), T)
    torch.testing.assert_close(chain.lagrangian(q, qd), T - chain.potential_energy(q))
    torch.testing.assert_close(chain.energy(q, qd), T + chain.potential_energy(q))


def test_generalized_force_of_tip_force_is_jacobian_transpose():
    chain = tda.double_pendulum()
    q = torch.tensor([0.3, -0.7])
    f = torch.tensor([1.5, -0.4])
    w = tda.Wrench(link=1, force=f, point=torch.tensor([0.0, -0.5]))
    tip = lambda q: chain.joint_positions(q)[-1]
    J = torch.autograd.functional.jacobian(tip, q)
    torch.testing.assert_close(chain.generalized_force(q, [w]), J.T @ f)
    # a pure torque on link 2 acts on both θ1 and θ2 rows: Yᵀτ = [τ, τ]
    torch.testing.assert_close(chain.generalized_force(q, [tda.Wrench(1, torch.zeros(2), torque=torch.tensor(2.0))]),
                               torch.tensor([2.0, 2.0]))


def test_damping_enters_forward_and_inverse_dynamics():
    chain = tda.double_pendulum(damping=(0.3, 0.1))
    q, qd = torch.tensor([0.2, 0.1]), torch.tensor([1.0, -2.0])
    qdd = chain.forward_dynamics(q, qd)
    torch.testing.assert_close(chain.inverse_dynamics(q, qd, qdd), torch.zeros(2), atol=1e-12, rtol=0)
    undamped = tda.double_pendulum()
    torch.testing.assert_close(chain.forward_dynamics(q, qd, tau=torch.tensor([0.3, -0.2])),
                               undamped.forward_dynamics(q, qd))


@pytest.mark.parametrize("shape", [(), (1,), (5,), (3, 4)])
def test_batched_equals_per_sample_loop(shape):
    chain = random_planar_chain(3, seed=7)
    q, qd, tau = torch.randn(*shape, 3), torch.randn(*shape, 3), torch.randn(*shape, 3)
    force = torch.randn(*shape, 2)
    wr = lambda f: [tda.Wrench(2, f, point=torch.tensor([0.1, 0.2]))]
    out = chain.forward_dynamics(q, qd, tau, wr(force))
    assert out.shape == (*shape, 3)
    flat = [chain.forward_dynamics(a, b, c, wr(f)) for a, b, c, f in
            zip(q.reshape(-1, 3), qd.reshape(-1, 3), tau.reshape(-1, 3), force.reshape(-1, 2), strict=True)]
    torch.testing.assert_close(out.reshape(-1, 3), torch.stack(flat))
    assert chain.mass_matrix(q).shape == (*shape, 3, 3)
    assert chain.energy(q, qd).shape == shape


def test_parameters_broadcast_against_state_and_follow_dtype():
    chain = tda.double_pendulum()
    q32 = torch.zeros(4, 2, dtype=torch.float32)
    assert chain.forward_dynamics(q32, q32).dtype == torch.float32
    chain32 = chain.to(torch.float32)
    assert chain32.mass.dtype == torch.float32


def test_structured_mbar_product_matches_dense_blocks():
    for chain in (random_planar_chain(3, seed=8), tda.testing.random_spatial_chain(3, seed=8)):
        K = chain.kinematics(torch.randn(4, 3)).K
        torch.testing.assert_close(chain.apply_mbar(K), chain.mbar(K) @ K)


def test_frame_jacobian_is_the_derivative_of_the_point_and_the_link_angle():
    chain = tda.testing.random_planar_chain(3, seed=2)
    q = torch.randn(4, 3, generator=torch.Generator().manual_seed(1))
    point = torch.tensor([0.2, -0.1])
    J = chain.frame_jacobian(q, 1, point)
    assert J.shape == (4, 3, 3)

    def pose(x):
        kin = chain.kinematics(x, jacobian=False)
        return torch.cat([kin.com[1] + kin.rot[1] @ point, x[:2].sum(-1, keepdim=True)])

    for k in range(4):
        torch.testing.assert_close(J[k], torch.autograd.functional.jacobian(pose, q[k]))
    with pytest.raises(ValueError, match=r"link must be an int in \[0, 2\], got 3"):
        chain.frame_jacobian(q, 3)
    with pytest.raises(ValueError, match="point"):
        chain.frame_jacobian(q, 0, torch.zeros(3))
