"""MPPI: its rollout costs against the lab's plant stepped by hand, its update rule, and a recovery it can make."""

import math

import numpy as np
import pytest
import torch
from lab_plant import lab_rk4

from torchdyn_arm.control import TVLQRController
from torchdyn_arm.mpc import MAX_SPEED, MPPIController
from train import mppi as entry
from train import realaigym, robustness

ARGS = (realaigym.ROBOT["mass"], realaigym.ROBOT["com"], realaigym.ROBOT["inertia"], np.zeros(2), np.zeros(2), 0.0,
        np.ones(2))


def controller(**kw):
    settings = {"samples": 64, "horizon": 10, "smoothing": 1, **kw}
    return MPPIController(realaigym.model_kwargs(), 1, realaigym.TORQUE_LIMIT, **settings)


def wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def link_cost(x, w):
    """The quadratic cost in the links' angles from upright and the joint velocities."""
    a = [wrap(x[0] - math.pi), wrap(x[0] + x[1] - math.pi)]
    return w[0] * a[0] ** 2 + w[1] * a[1] ** 2 + w[2] * x[2] ** 2 + w[3] * x[3] ** 2


def hand_cost(x, us, dt=0.02, w=(10.0, 1.0, 0.1, 0.1), r=0.1, p=(5.0, 5.0, 2.0, 2.0), terminal=1e3, joint=1,
              hold=None):
    """The rollout's cost, knot by knot on the lab's plant; with ``hold = (P, cut, weight)`` it ends at the first
    knot inside ``eᵀ P e < cut``. Returns the cost and whether it entered."""
    J = 0.0
    for u in us:
        tau = np.zeros(2)
        tau[joint] = u
        x = lab_rk4(x, tau, dt, *ARGS)
        J += (link_cost(x, w) + r * u**2) * dt
        if hold is not None:
            P, cut, weight = hold
            e = np.array([wrap(x[0] - math.pi), wrap(x[1]), x[2], x[3]])
            if e @ P @ e < cut:
                return J + weight * (e @ P @ e), True
    return J + terminal * link_cost(x, p), False


def test_rollout_costs_equal_the_labs_plant_stepped_by_hand():
    mppi = controller()
    rng = np.random.default_rng(0)
    x = np.array([2.0, -0.7, 1.5, -3.0])
    U = torch.from_numpy(rng.uniform(-6, 6, (5, 10)))
    J = mppi.rollout_costs(x, U).numpy()
    expected = [hand_cost(x, u)[0] for u in U.numpy()]
    np.testing.assert_allclose(J, expected, rtol=1e-9)
    # the variational step approximates the same motion: at a short step the costs agree to its O(h²)
    J_del = controller(integrator="del", dt=0.002).rollout_costs(x, U).numpy()
    np.testing.assert_allclose(J_del, [hand_cost(x, u, dt=0.002)[0] for u in U.numpy()], rtol=1e-3)


def test_rollouts_end_where_they_enter_the_hold_region():
    """With a hold region a sample costs its stage terms up to its first knot inside plus the hold's weighted
    cost-to-go there; the others run on to the terminal term (both kinds among the samples)."""
    P, cut, weight = np.diag([1.0, 0.5, 0.01, 0.01]), 0.05, 3.0
    mppi = controller(hold_matrix=P.tolist(), hold_cut=cut, hold_weight=weight)
    x = np.array([math.pi - 0.25, 0.15, 0.3, -0.5])
    U = torch.from_numpy(np.random.default_rng(1).uniform(-6, 6, (16, 10)))
    J = mppi.rollout_costs(x, U).numpy()
    expected, entered = zip(*(hand_cost(x, u, hold=(P, cut, weight)) for u in U.numpy()), strict=True)
    assert 0 < sum(entered) < len(entered)
    np.testing.assert_allclose(J, expected, rtol=1e-9)


def test_a_greedy_update_takes_the_best_sample_and_never_gets_worse():
    mppi = controller(temperature=1e-9)
    x = np.array([1.0, 0.5, 0.0, 2.0])
    costs = []
    for _ in range(8):
        before = mppi.plan.copy()
        state = mppi._generator.get_state()
        mppi.update(x)
        # replay the update's draw: the new plan is the cheapest of the clamped samples
        mppi._generator.set_state(state)
        eps = 0.5 * torch.randn(64, 10, generator=mppi._generator, dtype=torch.float64)
        eps[0] = 0.0
        U = torch.clamp(torch.from_numpy(before) + eps, -6, 6)
        J = mppi.rollout_costs(x, U)
        np.testing.assert_allclose(mppi.plan, U[int(J.argmin())].numpy(), atol=1e-12)
        costs.append(float(J.min()))
    assert all(b <= a for a, b in zip(costs, costs[1:], strict=False))
    assert costs[-1] < costs[0]


def closed_loop(c, x, seconds, dt=0.002):
    """``c`` on the lab's plant (RK4 at 2 ms, 6 N·m on each joint's clip) from ``x``: the final state."""
    t = 0.0
    for _ in range(round(seconds / dt)):
        x = lab_rk4(x, np.clip(c(t, x), -6.0, 6.0), dt, *ARGS)
        t += dt
    return x


def test_mppi_brings_the_acrobot_back_where_the_hold_alone_cannot(monkeypatch):
    monkeypatch.setenv("TORCHDYN_ARM_COMPILE", "1")  # the rollouts on the compiled RK4 step (test_fused builds it)
    start = np.array([math.pi - 0.9, 1.4, 0.0, 0.0])
    shipped = entry.controller("acrobot")
    e = start - np.array([math.pi, 0, 0, 0])
    assert e @ shipped.P_top @ e > entry.CATCH  # outside the hold's region: MPPI acts first
    # the hold and MPPI without the swing-up trajectory (which would be tracked from t = 0 on)
    top = (1, shipped.x[-1:], np.zeros(0), np.zeros((0, 4)), shipped.K_top, shipped.knot, shipped.torque_limit)
    c = TVLQRController(*top, P_top=shipped.P_top, hold_cut=entry.CATCH, recovery=shipped.recovery)
    final = closed_loop(c, start, 3.0)
    assert robustness.success(final[None]).all(), final
    assert not robustness.success(closed_loop(TVLQRController(*top), start, 3.0)[None]).any()


def test_save_and_load_keep_the_recovery(tmp_path):
    c = entry.controller("pendubot", samples=32)
    c.save(tmp_path / "c.npz")
    d = TVLQRController.load(tmp_path / "c.npz")
    assert d.recovery.settings == c.recovery.settings and d.hold_cut == entry.CATCH
    x = np.array([0.5, -1.0, 2.0, 1.0])
    for t in (3.0, 3.002, 3.004):
        np.testing.assert_array_equal(c(t, x), d(t, x))


def test_bad_arguments_are_clear_errors():
    with pytest.raises(ValueError, match="joint"):
        MPPIController(realaigym.model_kwargs(), 2, 6.0)
    with pytest.raises(ValueError, match="integrator"):
        controller(integrator="euler")
    with pytest.raises(ValueError, match="samples"):
        controller(samples=0)
    with pytest.raises(ValueError, match="noise"):
        controller(noise=-1.0)
    with pytest.raises(ValueError, match=r"hold_matrix must be a finite \(4, 4\) matrix, got shape \(3, 3\)"):
        controller(hold_matrix=np.eye(3))
    with pytest.raises(ValueError, match="hold_cut"):
        controller(hold_matrix=np.eye(4), hold_cut=math.nan)
    with pytest.raises(ValueError, match=r"\(4,\)"):
        controller()(0.0, np.zeros((2, 4)))


@pytest.mark.parametrize("robot", ["acrobot", "pendubot"])
def test_the_shipped_global_controllers_are_the_entrys(robot):
    from torchdyn_arm.control import load_controller

    shipped, made = load_controller(f"realaigym-{robot}-global"), entry.controller(robot)
    assert shipped.recovery.settings == made.recovery.settings and shipped.hold_cut == entry.CATCH
    assert shipped.observer is None and shipped.energy_gain == 0.0
    swingup = load_controller(f"realaigym-{robot}")
    for name in ("x", "u", "K", "K_top", "P_top"):
        np.testing.assert_array_equal(getattr(shipped, name), getattr(swingup, name))


def test_cli_builds_scores_and_times_the_entry(tmp_path, monkeypatch):
    import json

    monkeypatch.setenv("TORCHDYN_ARM_COMPILE", "1")  # the rollouts on the compiled RK4 step (test_fused builds it)
    scores = entry.main(["--robot", "pendubot", "--seeds", "4", "--seconds", "2.5", "--resets", "0",
                         "--out", str(tmp_path)])
    assert 0.1 < scores[4] < 0.6  # the swing-up is up after about 1.3 s of the 2.5
    timing = json.loads((tmp_path / "timing.json").read_text())
    assert 0 < timing["median_s"] <= timing["p90_s"]
    assert TVLQRController.load(tmp_path / "controller.npz").recovery.settings == entry.RECIPES["pendubot"] | {
        "weights": [10.0, 1.0, 0.1, 0.1], "torque_weight": 0.1, "terminal": [5.0, 5.0, 2.0, 2.0], "smoothing": 10,
        "seed": 0, "integrator": "rk4", "hold_matrix": TVLQRController.load(tmp_path / "controller.npz").P_top.tolist()}


def test_rollouts_beyond_the_speed_limit_are_discarded():
    mppi = controller(samples=8, horizon=3)
    x = np.array([0.0, 0.0, 2.0 * MAX_SPEED, 0.0])
    assert torch.isinf(mppi.rollout_costs(x, torch.zeros(8, 3))).all()
    mppi.plan[:] = 1.0
    mppi.update(x)  # nothing to learn from: the plan stays
    np.testing.assert_array_equal(mppi.plan, np.ones(3))
