"""The model-based RealAIGym entry's parts: finite-difference linearizations, the Riccati recursion, the
iLQR's descent, the controller's interpolation, hand-over and clipping, its state observer, and the shipped
controllers' swing-ups."""

import math

import numpy as np
import pytest
import torch

from train import realaigym, tvlqr


def test_linearize_recovers_a_linear_system():
    rng = np.random.default_rng(0)
    A, b = rng.standard_normal((4, 4)), rng.standard_normal(4)
    f = lambda X, U: X @ torch.from_numpy(A).T + U[:, None] * torch.from_numpy(b)
    At, Bt = tvlqr.linearize(f, rng.standard_normal((7, 4)), rng.standard_normal(7))
    np.testing.assert_allclose(At, np.broadcast_to(A, (7, 4, 4)), atol=1e-8)
    np.testing.assert_allclose(Bt[..., 0], np.broadcast_to(b, (7, 4)), atol=1e-8)


def test_riccati_recursion_converges_to_scipys_lqr():
    from scipy.linalg import solve_discrete_are

    A, b = tvlqr.linearize(tvlqr.step_model("pendubot"), tvlqr.GOAL[None], np.zeros(1))
    Q, R = np.diag([10.0, 10.0, 0.5, 0.5]), 0.1
    P = solve_discrete_are(A[0], b[0], Q, np.array([[R]]))
    K_inf = -(b[0].T @ P @ A[0]) / (R + b[0].T @ P @ b[0])
    K = tvlqr.tvlqr_gains(np.repeat(A, 400, 0), np.repeat(b, 400, 0), np.zeros((4, 4)))
    np.testing.assert_allclose(K[0], K_inf[0], rtol=1e-8)
    K_top, _ = tvlqr.lqr_top("pendubot", tvlqr.KNOT)
    np.testing.assert_allclose(K_top, K_inf[0], rtol=1e-8)
    assert np.abs(np.linalg.eigvals(A[0] + np.outer(b[0, :, 0], K_top))).max() < 1  # it stabilizes the top


def test_ilqr_lowers_its_cost_on_a_trajectory_of_the_model():
    costs = []
    xs, us, J = tvlqr.ilqr("acrobot", horizon=0.3, iterations=4, progress=lambda it, c: costs.append(c))
    assert costs == sorted(costs, reverse=True) and J == costs[-1]
    f = tvlqr.step_model("acrobot")
    x = torch.zeros(1, 4)
    for k in range(len(us)):  # the returned knots are the model's rollout of the returned torques
        x = f(x, torch.tensor([us[k]]))
        np.testing.assert_allclose(x[0].numpy(), xs[k + 1], atol=1e-12)
    assert np.abs(us).max() <= realaigym.TORQUE_LIMIT


def test_ilqr_moves_a_knot_off_the_torque_limit_when_its_update_points_inwards():
    # a saturated knot the cost does not want: the step back from the limit is smaller than the limit, so
    # freezing every knot whose updated value keeps its sign would leave it at 6 N·m forever
    init = np.zeros(20)
    init[5] = realaigym.TORQUE_LIMIT
    _, us, _ = tvlqr.ilqr("pendubot", horizon=0.2, iterations=3, Q=(0.0, 0.0, 0.0, 0.0), R=1.0,
                          Qf=(0.0, 0.0, 0.0, 0.0), init=init)
    assert abs(us[5]) < 0.5 * realaigym.TORQUE_LIMIT


def test_ilqr_solves_a_torque_rate_cost_in_a_few_newton_steps():
    # a cost of the torques alone (R u² + R_d (Δu)², from u_{-1} = 0) is quadratic: the backward pass on
    # (x, u_{k-1}) is then exact, and iLQR from alternating torques reaches its minimum u = 0 at once
    init = np.where(np.arange(20) % 2 == 0, 1.0, -1.0)
    costs = []
    _, us, J = tvlqr.ilqr("pendubot", horizon=0.2, iterations=3, Q=(0.0, 0.0, 0.0, 0.0), R=0.01,
                          Qf=(0.0, 0.0, 0.0, 0.0), init=init, Rd=1.0, progress=lambda it, c: costs.append(c))
    first = 0.01 * tvlqr.KNOT * 20 + 1.0 * (1 + 19 * 4)
    assert costs[0] < 1e-3 * first and J < 1e-4 * first
    assert np.abs(us).max() < 1e-2


def test_controller_interpolates_between_knots_hands_over_to_lqr_and_clips():
    from torchdyn_arm.control import TVLQRController

    T = 3
    c = TVLQRController(1, np.zeros((T + 1, 4)), np.array([1.0, 2.0, 3.0]), np.tile([1.0, 0, 0, 0], (T, 1)),
                        np.array([-100.0, 0, 0, 0]), knot=0.01, torque_limit=6.0)
    x = np.array([[0.5, 0, 0, 0], [0.0, 0, 0, 0]])
    np.testing.assert_allclose(c(0.0, x), [[0, 1.5], [0, 1.0]])
    np.testing.assert_allclose(c(0.004, 2 * x), [[0, 2.4], [0, 1.4]])  # 0.4 of the way to the next knot
    np.testing.assert_allclose(c(0.01, x), [[0, 2.5], [0, 2.0]])
    np.testing.assert_allclose(c(0.025, x), [[0, 3.5], [0, 3.0]])  # past the last knot's torque: held
    top = np.array([[math.pi + 0.01, 0, 0, 0], [-math.pi + 0.01, 0, 0, 0], [math.pi + 0.5, 0, 0, 0]])
    np.testing.assert_allclose(c(0.03, top), [[0, -1.0], [0, -1.0], [0, -6.0]])  # wrapped, then clipped
    np.testing.assert_allclose(c(0.03, top[0]), [0, -1.0])  # one state in, one torque pair out
    with pytest.raises(ValueError, match="x must be 4 finite numbers"):
        c(0.03, [0.0, np.nan, 0.0, 0.0])


def test_hold_stops_pushing_beyond_its_cost_to_go_cut(tmp_path):
    from torchdyn_arm.control import TVLQRController

    c = TVLQRController(1, np.zeros((2, 4)), np.zeros(1), np.zeros((1, 4)), np.array([-2.0, 0, 0, 0]), knot=0.01,
                        torque_limit=6.0, P_top=np.diag([4.0, 1.0, 1.0, 1.0]), hold_cut=1.0)
    top = np.array([[math.pi + 0.4, 0, 0, 0], [math.pi + 0.6, 0, 0, 0], [math.pi, 0, 0, 0.9], [math.pi, 0, 0, 1.1]])
    np.testing.assert_allclose(c(0.05, top), [[0, -0.8], [0, 0.0], [0, 0.0], [0, 0.0]])  # cost 0.64, 1.44, 0.81, 1.21
    c.save(tmp_path / "c.npz")
    again = TVLQRController.load(tmp_path / "c.npz")
    assert again.hold_cut == 1.0 and np.array_equal(again.P_top, c.P_top)
    assert TVLQRController(1, c.x, c.u, c.K, c.K_top, 0.01, 6.0).hold_cut == math.inf  # no cut by default


def test_beyond_the_cut_an_energy_pump_drives_the_energy_to_the_tops(tmp_path):
    from torchdyn_arm.control import TVLQRController

    (m1, m2), (l1, _), (r1, r2), (I1, I2), g = (realaigym.ROBOT[k] for k in
                                                ("mass", "length", "com", "inertia", "gravity"))

    def energy(q1, q2, v1, v2):  # the double pendulum's, inertias about the joints, q = 0 hanging down
        kinetic = (0.5 * (I1 + m2 * l1**2) * v1**2 + 0.5 * I2 * (v1 + v2) ** 2
                   + m2 * l1 * r2 * math.cos(q2) * v1 * (v1 + v2))
        return kinetic - (m1 * r1 + m2 * l1) * g * math.cos(q1) - m2 * r2 * g * math.cos(q1 + q2)

    c = TVLQRController(1, np.zeros((2, 4)), np.zeros(1), np.zeros((1, 4)), np.array([-2.0, 0, 0, 0]), knot=0.01,
                        torque_limit=6.0, P_top=np.eye(4), hold_cut=1.0, model=realaigym.model_kwargs(),
                        energy_gain=0.2)
    x = np.array([[0.3, -0.2, 1.0, 2.0], [0.1, 0.4, 0.0, -3.0], [math.pi + 0.1, 0, 0, 0], [3.0, 0.5, 9.0, 20.0]])
    u = c(0.05, x)
    top = energy(math.pi, 0, 0, 0)
    expected = [0.2 * (top - energy(*row)) * row[3] for row in x[:2]]
    np.testing.assert_allclose(u[:2, 1], expected, rtol=1e-12)
    assert u[0, 1] > 0 > u[1, 1]  # below the top's energy: power in along q̇2
    assert u[2, 1] == pytest.approx(-0.2) and u[3, 1] == -6.0  # inside the cut the hold; above the energy: out
    c.save(tmp_path / "c.npz")
    again = TVLQRController.load(tmp_path / "c.npz")
    assert again.energy_gain == 0.2 and again.model == c.model
    np.testing.assert_array_equal(again(0.05, x), u)
    with pytest.raises(ValueError, match="energy_gain > 0 needs the model"):
        TVLQRController(1, c.x, c.u, c.K, c.K_top, 0.01, 6.0, energy_gain=1.0)
    with pytest.raises(ValueError, match="energy_gain must be a number >= 0, got -1.0"):
        TVLQRController(1, c.x, c.u, c.K, c.K_top, 0.01, 6.0, model=c.model, energy_gain=-1.0)


def test_the_hold_catches_every_state_low_on_its_cost_to_go_and_none_far_above_the_cut():
    for robot in ("acrobot", "pendubot"):
        K, P = tvlqr.lqr_top(robot, realaigym.DT, *tvlqr.FEEDBACK)
        rates = tvlqr.capture_rates(robot, K, P, [1e2, 5 * tvlqr.HOLD_CUT], samples=20, seconds=1.5)
        np.testing.assert_array_equal(rates, [1.0, 0.0])


def test_observer_gain_is_the_steady_state_kalman_gain():
    from scipy.linalg import solve_discrete_are

    from torchdyn_arm.control import StateObserver

    observer = StateObserver(realaigym.model_kwargs(), 1e-4, 0.3, 30.0)
    for dt in (0.002, 0.01):
        A, g = np.array([[1.0, dt], [0.0, 1.0]]), np.array([0.5 * dt * dt, dt])
        W, V = 30.0**2 * np.outer(g, g), np.diag([1e-8, 0.09])
        P = solve_discrete_are(A.T, np.eye(2), W, V)  # the filter's Riccati equation: the prior's covariance
        np.testing.assert_allclose(observer.gain(dt), P @ np.linalg.inv(P + V), rtol=1e-7, atol=1e-12)
    with pytest.raises(ValueError, match="velocity_noise must be a positive number, got 0.0"):
        StateObserver(realaigym.model_kwargs(), velocity_noise=0.0)


def test_observer_follows_the_models_motion_and_filters_velocity_noise():
    import torchdyn_arm as tda
    from torchdyn_arm.control import StateObserver

    rk4 = tda.RK4(realaigym.chain(), realaigym.DT)
    q = torch.tensor([[0.0, 0.0], [0.5, -0.3], [3.0, 0.2], [-1.0, 2.0]], dtype=torch.float64)
    v = torch.tensor([[0.0, 0.0], [1.0, -2.0], [0.5, 3.0], [-4.0, 1.0]], dtype=torch.float64)
    exact, noisy = StateObserver(realaigym.model_kwargs()), StateObserver(realaigym.model_kwargs())
    rng = np.random.default_rng(0)
    u, errors, noisy_errors, speed = np.zeros((4, 2)), [], [], 0.0
    for k in range(500):
        t, x = k * realaigym.DT, torch.cat([q, v], -1).numpy()
        errors.append(exact(t, x, u) - x)
        y = x + np.concatenate([np.zeros((4, 2)), 0.3 * rng.standard_normal((4, 2))], -1)
        y[:, :2] = (y[:, :2] + math.pi) % (2 * math.pi) - math.pi  # angles measured in [-π, π): they jump by 2π
        e = noisy(t, y, u) - x
        e[:, :2] = (e[:, :2] + math.pi) % (2 * math.pi) - math.pi
        noisy_errors.append(e)
        speed = max(speed, np.abs(x[:, 2:]).max())
        u = np.zeros((4, 2))
        u[:, 1] = math.sin(7 * t)  # the torque applied until the next call
        q, v = rk4.step(q, v, torch.from_numpy(u))
    errors, noisy_errors = np.array(errors), np.array(noisy_errors[50:])
    assert speed > 20  # fast enough for the prediction's error to show
    assert np.abs(errors[:, :, :2]).max() < 1e-3 and np.abs(errors[:, :, 2:]).max() < 1e-2 * speed
    assert np.sqrt((noisy_errors[..., 2:] ** 2).mean()) < 0.1 * 0.3  # a tenth of the measurement's noise
    assert np.abs(noisy_errors[..., :2]).max() < 1e-3


def test_controller_with_observer_saves_loads_and_resets(tmp_path):
    from torchdyn_arm.control import StateObserver, TVLQRController

    T = 3
    c = TVLQRController(1, np.zeros((T + 1, 4)), np.zeros(T), np.tile([1.0, 0, 0.1, 0.1], (T, 1)),
                        np.array([-10.0, 0, -1.0, -1.0]), knot=0.01, torque_limit=6.0,
                        observer=StateObserver(realaigym.model_kwargs(), 1e-3, 0.5, 10.0))
    c.save(tmp_path / "c.npz")
    again = TVLQRController.load(tmp_path / "c.npz")
    assert again.observer.noise == (1e-3, 0.5, 10.0) and again.observer.model == c.observer.model
    xs = np.random.default_rng(1).standard_normal((8, 2, 4))
    first = [c(k * 0.002, x) for k, x in enumerate(xs)]
    np.testing.assert_array_equal(first, [again(k * 0.002, x) for k, x in enumerate(xs)])
    c.reset()
    np.testing.assert_array_equal(first, [c(k * 0.002, x) for k, x in enumerate(xs)])  # reset forgets the estimate
    plain = TVLQRController(1, c.x, c.u, c.K, c.K_top, 0.01, 6.0)
    assert not np.allclose(first[1:], [plain(k * 0.002, x) for k, x in enumerate(xs)][1:])  # it acts on x̂


@pytest.mark.slow
@pytest.mark.parametrize("robot", ["acrobot", "pendubot"])
def test_the_shipped_controllers_swing_up_and_hold(tmp_path, robot):
    from torchdyn_arm.control import SHIPPED, TVLQRController, load_controller
    from train import robustness

    c = load_controller(f"realaigym-{robot}")
    assert isinstance(c, TVLQRController) and c.joint == {"acrobot": 1, "pendubot": 0}[robot]
    assert (c.observer is not None) == tvlqr.OBSERVED[robot] and c.hold_cut == tvlqr.HOLD_CUT
    assert c.energy_gain == tvlqr.RECOVERY_GAIN
    c.save(tmp_path / "c.npz")
    again = TVLQRController.load(tmp_path / "c.npz")
    np.testing.assert_array_equal(again.K, c.K)
    with pytest.raises(ValueError, match=r"no shipped controller named 'realaigym-cartpole'; shipped: "):
        load_controller("realaigym-cartpole")
    assert sorted(SHIPPED) == ["realaigym-acrobot", "realaigym-acrobot-global", "realaigym-acrobot-sac",
                               "realaigym-acrobot-sac-lqr", "realaigym-pendubot", "realaigym-pendubot-global",
                               "realaigym-pendubot-sac", "realaigym-pendubot-sac-lqr"]
    cases = robustness.protocol_cases()
    nominal = cases.select(np.flatnonzero(cases.test == "delay")[:1])
    _, t, x, u = robustness.simulate(c, nominal, robot, record=True)
    out = realaigym.performance_score(t, x[0], u[0])
    # the scores python -m train.tvlqr measured for them (the same simulation, to rounding)
    assert out["success"] == 1.0
    assert out["score"] == pytest.approx({"acrobot": 0.7024, "pendubot": 0.6905}[robot], abs=2e-3)
