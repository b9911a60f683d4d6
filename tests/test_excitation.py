"""Excitation design: the Fourier series' derivatives, the limits, and a better-conditioned regressor than the
random-torque recording of issue 13."""

import math

import numpy as np
import pytest
import torch

import torchdyn_arm as tda
from torchdyn_arm import excitation as E
from torchdyn_arm import identification as I
from torchdyn_arm.fitting import planar_guess


def test_fourier_derivatives_are_exact():
    g = torch.Generator().manual_seed(0)
    a, b = torch.randn(2, 3, 4, generator=g, dtype=torch.float64).unbind(0)
    q0 = torch.randn(3, generator=g, dtype=torch.float64)
    t = torch.linspace(0, 5, 7, dtype=torch.float64, requires_grad=True)
    q, qd, qdd = E.fourier_trajectory(t, a, b, q0, 0.2)
    dq = torch.stack([torch.autograd.grad(q[:, j].sum(), t, create_graph=True)[0] for j in range(3)], -1)
    ddq = torch.stack([torch.autograd.grad(dq[:, j].sum(), t, retain_graph=True)[0] for j in range(3)], -1)
    torch.testing.assert_close(dq, qd)
    torch.testing.assert_close(ddq, qdd)
    # periodic with period 1 / f
    torch.testing.assert_close(E.fourier_trajectory(t.detach() + 5.0, a, b, q0, 0.2)[0], q.detach())


def scaled_condition(chain, q, qd, qdd):
    base = I.base_parameters(chain)
    beta = base.of(I.inertial_parameters(chain))
    Y = base.columns(I.regressor(chain, q, qd, qdd)).reshape(-1, base.rank) * beta.abs().clamp_min(
        0.1 * beta.abs().median())
    s = torch.linalg.svdvals(Y)
    return float(s[0] / s[-1])


def test_designed_excitation_respects_limits_and_is_better_conditioned():
    nominal = planar_guess([1.0, 0.8])
    ex = E.design_excitation(nominal, seconds=6.0, harmonics=5, qd_max=4.0, tau_max=15.0, iters=150)
    assert np.abs(ex.q - ex.q0).max() <= math.pi * 1.01 and np.abs(ex.qd).max() <= 4.0 * 1.01
    assert np.abs(ex.tau).max() <= 15.0 * 1.01
    start = E.design_excitation(nominal, seconds=6.0, harmonics=5, qd_max=4.0, tau_max=15.0, iters=0)
    assert ex.condition < 0.8 * start.condition, (ex.condition, start.condition)
    # the kind of data users record by poking the robot with held random torques is worse conditioned
    _, m = tda.testing.pendulum_recording(noise=0.0)
    from torchdyn_arm.fitting import _derivatives

    _, qd, qdd = (torch.as_tensor(x) for x in _derivatives(m.q, m.dt, 3))
    assert ex.condition < 0.8 * scaled_condition(nominal, torch.as_tensor(m.q), qd, qdd)
    # the feed-forward torque is the nominal inverse dynamics along the trajectory
    x = [torch.as_tensor(v) for v in (ex.q, ex.qd, ex.qdd)]
    np.testing.assert_allclose(nominal.inverse_dynamics(*x).numpy(), ex.tau, atol=1e-10)


def test_the_chains_joint_limits_bound_the_design():
    """Position limits that exclude 0 on joint 1 and a velocity limit tighter than ``qd_max`` on joint 2: the
    design stays within both (``JointLimits`` are model data that the excitation reads)."""
    nominal = planar_guess([1.0, 0.8])
    limits = {"lower": [0.3, -math.inf], "upper": [1.3, math.inf], "velocity": [math.inf, 2.0]}
    limited = tda.PlanarChain(nominal.a, nominal.b, nominal.mass, nominal.inertia, gravity=nominal.gravity,
                              limits=limits)
    ex = E.design_excitation(limited, seconds=6.0, harmonics=5, qd_max=4.0, iters=150)
    assert ex.q[:, 0].min() >= 0.3 - 0.01 and ex.q[:, 0].max() <= 1.3 + 0.01
    assert np.abs(ex.qd[:, 1]).max() <= 2.0 * 1.01 and np.abs(ex.qd[:, 0]).max() <= 4.0 * 1.01
    assert np.abs(ex.qd[:, 1]).max() > 1.0  # still excites the limited joint
    with pytest.raises(ValueError, match="position limits of joint 1"):
        tight = {"lower": [0.3, -math.inf], "upper": [0.31, math.inf]}
        E.design_excitation(tda.PlanarChain(nominal.a, nominal.b, nominal.mass, nominal.inertia, limits=tight),
                            seconds=2.0, harmonics=2, iters=0)


def test_impossible_limits_are_a_clear_error():
    with pytest.raises(ValueError, match="exceeds tau_max"):
        E.design_excitation(planar_guess([1.0, 0.8]), seconds=2.0, tau_max=0.01, iters=5)
    with pytest.raises(ValueError, match="harmonics"):
        E.design_excitation(planar_guess([1.0, 0.8]), harmonics=0)


def test_excitation_for_friction_and_rotor_inertia_conditions_their_columns():
    """With ``joints``, the friction (sign of velocity) and rotor columns join the design: the result is better
    conditioned for them than the design that ignores them, and reverses every joint's velocity often."""
    nominal = planar_guess([1.0, 0.8])
    nominal = tda.PlanarChain(nominal.a, nominal.b, nominal.mass, nominal.inertia, gravity=nominal.gravity,
                              friction_velocity=[0.05, 0.05])  # no damping, friction or rotors known yet
    joints = ("armature", "friction")
    kw = dict(seconds=6.0, harmonics=5, qd_max=4.0, tau_max=15.0, iters=150)
    ex = E.design_excitation(nominal, joints=joints, **kw)
    plain = E.design_excitation(nominal, **kw)
    base = I.base_parameters(nominal, joints=joints)
    assert ex.condition < 0.8 * plain_condition(nominal, base, plain), (ex.condition, plain.condition)
    reversals = (np.diff(np.sign(ex.qd), axis=0) != 0).sum(0)
    assert (reversals >= 4).all(), reversals


def plain_condition(chain, base, ex):
    """The scaled condition number (as the design computes it) of ``base``'s regressor along ``ex``."""
    size = base.of(I.inertial_parameters(chain, base.joints)).abs()
    middle = size.median() if size.median() > 0 else size[size > 0].median()
    scale = size.clamp_min(0.1 * middle)
    x = [torch.as_tensor(v) for v in (ex.q, ex.qd, ex.qdd)]
    s = torch.linalg.svdvals(base.columns(I.regressor(chain, *x, base.joints)).reshape(-1, base.rank) * scale)
    return float(s[0] / s[-1])


def test_a_prismatic_joint_takes_its_stroke_from_its_position_limits():
    """A linear axis has a stroke, not a turn: without position limits (or a ``q_range``) the design is refused,
    naming the joint; with them the trajectory stays inside them."""
    c = tda.testing.random_planar_chain(2, seed=1)
    types = ["revolute", "prismatic"]
    free = tda.PlanarChain(c.a, c.b, c.mass, c.inertia, joint_types=types, gravity=[0.0, -9.81])
    with pytest.raises(ValueError, match="joint 2 is prismatic without position limits"):
        E.design_excitation(free, seconds=2.0, harmonics=2, iters=0)
    limited = tda.PlanarChain(c.a, c.b, c.mass, c.inertia, joint_types=types, gravity=[0.0, -9.81],
                              limits={"lower": [-math.inf, -0.2], "upper": [math.inf, 0.3]})
    ex = E.design_excitation(limited, seconds=2.0, harmonics=3, qd_max=1.0, iters=100)
    assert ex.q[:, 1].min() >= -0.2 - 0.005 and ex.q[:, 1].max() <= 0.3 + 0.005
    assert np.ptp(ex.q[:, 1]) > 0.05  # the axis moves
