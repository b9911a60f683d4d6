"""The model-based baselines (train/baselines.py): the linearization against Gymnasium's Acrobot equations, and
the feasibility of each actuation mode's defaults (a saturated LQR holds the top)."""

import numpy as np
import pytest

from train.baselines import LQRController, _core, hold_from_top, linearize_top


def test_linearization_at_the_top_matches_gymnasium_acrobot():
    """Acrobot-v1's own equations of motion (``_dsdt``, book formulation), differentiated by central differences
    at the upright rest, against the library's autograd linearization of the same pendulum."""
    from gymnasium.envs.classic_control.acrobot import AcrobotEnv

    acro = AcrobotEnv()
    core = _core({"actuation": "acrobot", "com": (0.5, 0.5), "inertia": (1.0, 1.0), "gravity": 9.8})
    A, B = linearize_top(core)

    def f(x, u):  # Acrobot-v1's state is (θ1, θ2, θ̇1, θ̇2) with θ1 = 0 hanging down, as ours
        s = np.array([np.pi + x[0], x[1], x[2], x[3], u])
        return np.asarray(acro._dsdt(s))[:4]

    eps = 1e-6
    A_ref = np.stack([(f(eps * e, 0.0) - f(-eps * e, 0.0)) / (2 * eps) for e in np.eye(4)], 1)
    B_ref = (f(np.zeros(4), eps) - f(np.zeros(4), -eps)) / (2 * eps)
    np.testing.assert_allclose(A, A_ref, atol=1e-7)
    np.testing.assert_allclose(B[:, 0], B_ref, atol=1e-7)


@pytest.mark.parametrize("actuation", ["full", "acrobot", "pendubot"])
def test_each_mode_defaults_let_the_lqr_hold_the_top(actuation):
    """The mode's default torque limit, pushes and inertias make holding the swing-up goal feasible: a saturated
    LQR at the top succeeds (env's swing-up rule) in >= 95 % of 20 pushed episodes."""
    kw = {"actuation": actuation}
    lqr = LQRController(kw)
    assert np.abs(lqr.closed_loop_poles).max() < 1.0
    result = hold_from_top(lqr, kw, 20, seed=20_000)
    assert result["success_rate"] >= 0.95, result


def test_uniform_rod_acrobot_is_not_held_which_is_why_its_mode_has_other_inertias():
    kw = {"actuation": "acrobot", "inertia": (1 / 12, 1 / 12), "push_magnitude": 0.0}
    assert hold_from_top(LQRController(kw), kw, 20, seed=20_000)["success_rate"] < 0.7
