"""Bad input gets a ValueError naming the argument, raised before any computation."""

import pytest
import torch

import torchdyn_arm as tda

GOOD = dict(a=torch.zeros(2, 2), b=torch.ones(2, 2), mass=torch.ones(2), inertia=torch.ones(2))


def spatial(**kw):
    args = dict(axes=torch.eye(3)[:2], a=torch.zeros(2, 3), b=torch.ones(2, 3), mass=torch.ones(2),
                inertia=torch.eye(3).expand(2, 3, 3).clone())
    args.update(kw)
    return tda.SpatialChain(**args)


@pytest.mark.parametrize("mass", [[1.0, 0.0], [1.0, -2.0]])
def test_non_positive_mass(mass):
    with pytest.raises(ValueError, match="mass must be positive"):
        tda.PlanarChain(**{**GOOD, "mass": torch.tensor(mass)})
    with pytest.raises(ValueError, match="mass must be positive"):
        spatial(mass=torch.tensor(mass))


def test_non_symmetric_inertia():
    J = torch.eye(3).expand(2, 3, 3).clone()
    J[1, 0, 1] = 0.5
    with pytest.raises(ValueError, match=r"inertia\[1\] must be symmetric"):
        spatial(inertia=J)


def test_non_positive_definite_inertia():
    J = torch.eye(3).expand(2, 3, 3).clone()
    J[0, 2, 2] = -1.0
    with pytest.raises(ValueError, match=r"inertia\[0\] must be positive definite"):
        spatial(inertia=J)
    with pytest.raises(ValueError, match="inertia must be positive"):
        tda.PlanarChain(**{**GOOD, "inertia": torch.tensor([1.0, 0.0])})


def test_zero_length_axis():
    with pytest.raises(ValueError, match=r"axes\[1\] must be non-zero"):
        spatial(axes=torch.tensor([[0.0, 0, 1], [0, 0, 0]]))


def test_mismatched_parameter_lengths():
    with pytest.raises(ValueError, match=r"a must have shape \(2, 2\), got \(3, 2\)"):
        tda.PlanarChain(**{**GOOD, "a": torch.zeros(3, 2)})
    with pytest.raises(ValueError, match=r"inertia must have shape \(2,\)"):
        tda.PlanarChain(**{**GOOD, "inertia": torch.ones(3)})
    with pytest.raises(ValueError, match=r"axes must have shape \(2, 3\)"):
        spatial(axes=torch.eye(3))
    with pytest.raises(ValueError, match="rotations"):
        spatial(rotations=torch.ones(2, 4))
    with pytest.raises(ValueError, match="lengths"):
        tda.double_pendulum(lengths=(1.0, 1.0, 1.0))


def test_state_with_wrong_last_dim():
    chain = tda.double_pendulum()
    with pytest.raises(ValueError, match=r"q must have shape \(\.\.\., 2\), got \(5, 3\)"):
        chain.mass_matrix(torch.zeros(5, 3))
    with pytest.raises(ValueError, match="qd must have shape"):
        chain.forward_dynamics(torch.zeros(2), torch.zeros(3))
    with pytest.raises(ValueError, match="tau must have shape"):
        chain.forward_dynamics(torch.zeros(2), torch.zeros(2), torch.zeros(1))
    with pytest.raises(ValueError, match="float32 or float64"):
        chain.mass_matrix(torch.zeros(2, dtype=torch.long))


def test_wrench_on_missing_link_or_bad_force():
    chain = tda.double_pendulum()
    q = torch.zeros(2)
    with pytest.raises(ValueError, match=r"wrenches\[0\].link must be an int in \[0, 1\], got 2"):
        chain.generalized_force(q, [tda.Wrench(2, torch.zeros(2))])
    with pytest.raises(ValueError, match=r"wrenches\[0\].force must have shape \(\.\.\., 2\)"):
        chain.forward_dynamics(q, q, wrenches=[tda.Wrench(0, torch.zeros(3))])
    with pytest.raises(ValueError, match="single Wrench"):
        chain.forward_dynamics(q, q, wrenches=tda.Wrench(0, torch.zeros(2)))


def test_negative_damping():
    with pytest.raises(ValueError, match="damping must be non-negative"):
        tda.double_pendulum(damping=(0.1, -0.1))


def test_non_finite_parameter():
    with pytest.raises(ValueError, match="b must be finite"):
        tda.PlanarChain(**{**GOOD, "b": torch.tensor([[1.0, float("nan")], [0.0, 1.0]])})
