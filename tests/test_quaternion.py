"""Quaternion calculus against closed forms, finite differences and gradcheck."""

import math

import pytest
import torch

from torchdyn_arm import quaternion as Q


def rand_q(*shape, seed=0):
    g = torch.Generator().manual_seed(seed)
    q = torch.randn(*shape, 4, generator=g)
    return q / q.norm(dim=-1, keepdim=True)


def test_multiply_matches_lmult_and_rmult():
    q1, q2 = rand_q(5, seed=1), rand_q(5, seed=2)
    p = Q.multiply(q1, q2)
    torch.testing.assert_close(p, (Q.lmult(q1) @ q2.unsqueeze(-1)).squeeze(-1))
    torch.testing.assert_close(p, (Q.rmult(q2) @ q1.unsqueeze(-1)).squeeze(-1))


def test_hamilton_product_of_basis_elements():
    i, j, k = torch.eye(4)[1], torch.eye(4)[2], torch.eye(4)[3]
    torch.testing.assert_close(Q.multiply(i, j), k)
    torch.testing.assert_close(Q.multiply(j, i), -k)
    torch.testing.assert_close(Q.multiply(i, i), -torch.eye(4)[0])


def test_to_matrix_is_HT_L_RT_H_and_rotation():
    q = rand_q(3, 2)
    R = Q.to_matrix(q)
    H = Q.H()
    expected = H.T @ Q.lmult(q) @ Q.rmult(q).transpose(-1, -2) @ H
    torch.testing.assert_close(R, expected)
    torch.testing.assert_close(R @ R.transpose(-1, -2), torch.eye(3).expand(3, 2, 3, 3))
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(3, 2))


def test_rotate_matches_sandwich_product_and_matrix():
    q, x = rand_q(4), torch.randn(4, 3)
    sandwich = Q.multiply(Q.multiply(q, torch.cat([torch.zeros(4, 1), x], -1)), Q.conjugate(q))[..., 1:]
    torch.testing.assert_close(Q.rotate(q, x), sandwich)
    torch.testing.assert_close(Q.rotate(q, x), (Q.to_matrix(q) @ x.unsqueeze(-1)).squeeze(-1))


def test_conjugate_is_T():
    q = rand_q(6)
    torch.testing.assert_close(Q.conjugate(q), q @ Q.T())


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-5, 0.3, 2.0, math.pi - 1e-7, math.pi])
def test_from_matrix_inverts_to_matrix(angle):
    axis = torch.tensor([0.3, -0.5, 0.8])
    q = Q.exp(angle * axis / axis.norm())
    q2 = Q.from_matrix(Q.to_matrix(q))
    # same rotation: q2 = ±q
    assert min((q2 - q).abs().max(), (q2 + q).abs().max()) < 1e-12


@pytest.mark.parametrize("angle", [0.0, 1e-12, 1e-6, 1e-3, 1.0, 3.0, math.pi])
def test_exp_log_roundtrip_and_closed_form(angle):
    axis = torch.tensor([1.0, 2.0, -2.0]) / 3.0
    phi = angle * axis
    q = Q.exp(phi)
    expected = torch.cat([torch.tensor([math.cos(angle / 2)]), math.sin(angle / 2) * axis])
    torch.testing.assert_close(q, expected, atol=1e-15, rtol=0)
    torch.testing.assert_close(Q.log(q), phi, atol=1e-12, rtol=0)


def test_attitude_jacobian_is_the_derivative_of_right_perturbation():
    q = rand_q(5)
    phi = 1e-6 * torch.randn(5, 3)
    lhs = Q.multiply(q, Q.exp(phi)) - q
    rhs = 0.5 * (Q.attitude_jacobian(q) @ phi.unsqueeze(-1)).squeeze(-1)
    torch.testing.assert_close(lhs, rhs, atol=1e-11, rtol=0)
    torch.testing.assert_close(Q.attitude_jacobian(q), Q.lmult(q) @ Q.H())


def test_attitude_jacobian_gives_body_angular_velocity_kinematics():
    # integrate Q̇ = ½ G(Q) ω for constant body ω: the exact solution is Q0 * exp(ω t)
    q0, w = rand_q(seed=3), torch.tensor([0.4, -1.1, 0.7])
    q, h = q0.clone(), 1e-4
    f = lambda q: 0.5 * Q.attitude_jacobian(q) @ w
    for _ in range(1000):
        k1 = f(q); k2 = f(q + h / 2 * k1); k3 = f(q + h / 2 * k2); k4 = f(q + h * k3)  # noqa: E702
        q = q + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    torch.testing.assert_close(q, Q.multiply(q0, Q.exp(w * 0.1)), atol=1e-12, rtol=0)


@pytest.mark.parametrize("fn", [Q.exp, Q.log, Q.to_matrix, Q.from_matrix, Q.rotate, Q.attitude_jacobian])
def test_no_nan_gradient_at_identity_and_half_turn(fn):
    for q0 in (torch.tensor([1.0, 0, 0, 0]), torch.tensor([0.0, 0, 0, 1.0]), torch.tensor([0.0, 1.0, 0, 0])):
        if fn is Q.exp:
            x = Q.log(q0).clone().requires_grad_(True)
            y = fn(x)
        elif fn is Q.from_matrix:
            x = Q.to_matrix(q0).clone().requires_grad_(True)
            y = fn(x)
        elif fn is Q.rotate:
            x = q0.clone().requires_grad_(True)
            y = fn(x, torch.tensor([0.2, 0.3, 0.4]))
        else:
            x = q0.clone().requires_grad_(True)
            y = fn(x)
        (g,) = torch.autograd.grad(y.sum(), x)
        assert torch.isfinite(y).all() and torch.isfinite(g).all(), (fn.__name__, q0)


def test_gradcheck_rotation_maps():
    q = rand_q(3).requires_grad_(True)
    phi = torch.randn(3, 3).requires_grad_(True)
    small = (1e-6 * torch.randn(2, 3)).requires_grad_(True)
    assert torch.autograd.gradcheck(Q.exp, (phi,))
    assert torch.autograd.gradcheck(Q.exp, (small,))
    assert torch.autograd.gradcheck(Q.log, (q,))
    assert torch.autograd.gradcheck(Q.to_matrix, (q,))
    assert torch.autograd.gradcheck(lambda m: Q.from_matrix(m), (Q.to_matrix(q.detach()).requires_grad_(True),))
    assert torch.autograd.gradcheck(Q.multiply, (q, rand_q(3, seed=5).requires_grad_(True)))


def test_xyzw_converters_roundtrip_and_order():
    q = torch.tensor([0.1, 0.2, 0.3, 0.4])
    torch.testing.assert_close(Q.wxyz_to_xyzw(q), torch.tensor([0.2, 0.3, 0.4, 0.1]))
    torch.testing.assert_close(Q.xyzw_to_wxyz(Q.wxyz_to_xyzw(q)), q)


def test_batched_shapes_and_broadcast():
    q = rand_q(3, 4)
    assert Q.multiply(q, rand_q(4)).shape == (3, 4, 4)
    assert Q.to_matrix(q).shape == (3, 4, 3, 3)
    assert Q.attitude_jacobian(q).shape == (3, 4, 4, 3)
    assert Q.rotate(rand_q(), torch.randn(7, 3)).shape == (7, 3)
    assert Q.exp(torch.zeros(3)).shape == (4,)


def test_bad_shapes_raise_value_error():
    with pytest.raises(ValueError, match="q1"):
        Q.multiply(torch.zeros(3), torch.zeros(4))
    with pytest.raises(ValueError, match="phi"):
        Q.exp(torch.zeros(4))
    with pytest.raises(ValueError, match="non-zero"):
        Q.normalize(torch.zeros(4))
