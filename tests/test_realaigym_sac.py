"""The RL entry of the RealAIGym benchmark: its training env is the protocol's own simulator (same states, bit for
bit, as the scorer under the same policy), its disturbances stay in the protocol's ranges, its reward is the
stated formula, and the trained actor runs without SB3 as it runs inside it."""

import math

import numpy as np
import pytest
import torch

from train import realaigym, robustness
from train.realaigym_env import RANGES, RealAIGymVecEnv, random_cases


def policy(obs):
    """A deterministic policy of the observation: a pump on the velocities with a bias on sin q1."""
    return np.tanh(0.3 * obs[:, 4:5] - 0.2 * obs[:, 5:6] + 0.5 * obs[:, 1:2])


@pytest.mark.parametrize("robot", ["acrobot", "pendubot"])
def test_the_env_is_the_protocols_simulator_under_the_policy_controller(robot):
    """The env's states after each control period equal the scorer's (:func:`train.robustness.simulate`) under
    :class:`~torchdyn_arm.control.PolicyController` of the same policy, with disturbances on (delay, noise,
    response, perturbations, model): the env holds the action as the controller does, and steps the same loop."""
    from torchdyn_arm.control import PolicyController

    env = RealAIGymVecEnv(robot, 6, period=0.02, p=1.0, seed=4, t_final=0.3)
    obs = env.reset()
    cases = env.loop.cases
    states = []
    for _ in range(env.steps - 1):
        env.step_async(policy(obs))
        obs, reward, done, _ = env.step_wait()
        states.append(env.loop.x.numpy().copy())
        assert not done.any() and np.isfinite(reward).all()

    class Model:
        def predict(self, o, deterministic):
            return policy(o), None

    c = PolicyController(Model(), (realaigym.active_joint(robot),), realaigym.TORQUE_LIMIT, 0.02)
    rng = np.random.default_rng(4)  # the env's generator: its cases, then its loop's noise seed
    random_cases(rng, 6, 1.0)
    _, _, xs, _ = robustness.simulate(c, cases, robot, seed=int(rng.integers(2**31)), t_final=0.3, record=True)
    for k, x in enumerate(states):
        np.testing.assert_array_equal(x, xs[:, 10 * (k + 1)])


def test_random_cases_vary_one_quantity_at_a_time_in_the_protocols_ranges():
    rng = np.random.default_rng(0)
    fields = ("mass", "com", "inertia", "damping", "coulomb", "motor_inertia", "velocity_noise", "torque_noise",
              "response", "delay", "perturbation")
    nominal = robustness.nominal_cases(600)
    calm = random_cases(rng, 5, 0.0)
    for key in fields[:-1]:
        np.testing.assert_array_equal(getattr(calm, key), getattr(nominal, key)[:5])
    assert not calm.perturbation.any()
    wild = random_cases(rng, 600, 1.0)
    changed = np.stack([(getattr(wild, k) != (getattr(nominal, k) if k != "perturbation" else 0.0)).reshape(600, -1)
                        .any(-1) for k in fields], -1)
    assert (changed.sum(-1) == 1).all()  # one quantity per run (m2 r2 moves the COM alone)
    assert changed.any(0).all()  # every kind is drawn
    m, r, inertia = (np.array(realaigym.ROBOT[k]) for k in ("mass", "com", "inertia"))
    between = lambda x, name, scale=1.0: ((RANGES[name][0] * scale <= x) & (x <= RANGES[name][1] * scale)).all()
    assert between(wild.mass[:, 0] * wild.com[:, 0], "m1r1", m[0] * r[0])
    assert between(wild.mass[:, 1], "m2", m[1]) and between(wild.inertia[:, 1], "I2", inertia[1])
    assert between(wild.coulomb[:, 1], "cf2") and between(wild.delay, "delay") and between(wild.motor_inertia, "Ir")
    assert between(wild.response, "response") and between(wild.velocity_noise, "velocity_noise")
    assert (wild.mass[:, 0] == m[0]).all()  # the protocol never varies m1 alone
    assert (wild.com[:, 1][wild.mass[:, 1] != m[1]] == r[1]).all()  # m2 varies at the nominal COM distance
    assert wild.perturbation.shape == (600, 2, 5000)
    some = random_cases(np.random.default_rng(1), 2000, 0.3)
    changed = [(getattr(some, k) != getattr(robustness.nominal_cases(2000), k)).reshape(2000, -1).any(-1)
               for k in fields[:-1]] + [some.perturbation.any((1, 2))]
    assert 0.27 < np.any(changed, 0).mean() < 0.33
    with pytest.raises(ValueError, match=r"p must be a probability in \[0, 1\], got 1.5"):
        random_cases(rng, 3, 1.5)
    with pytest.raises(ValueError, match="period must be a positive multiple of 0.002 s, got 0.003"):
        RealAIGymVecEnv("acrobot", 2, period=0.003)
    with pytest.raises(ValueError, match="robot must be 'acrobot' or 'pendubot'"):
        RealAIGymVecEnv("cartpole", 2)


def test_the_reward_is_the_documented_shaping():
    env = RealAIGymVecEnv("acrobot", 3, p=0.0)
    env.reset()
    up, down = [math.pi, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]
    x = np.array([up, down, [math.pi, 0.0, 3.0, 0.0]])
    env.prev = np.array([0.0, 0.0, 1.0])
    r = env.reward(x, np.array([0.5, 0.0, -1.0]))
    E = realaigym.chain().energy(torch.tensor([math.pi, 0.0], dtype=torch.float64),
                                 torch.tensor([3.0, 0.0], dtype=torch.float64))
    gap = min(abs(float(E) - env.energy_top) / env.energy_gap, 2.0)
    np.testing.assert_allclose(r, [2.0 - 0.01 * 0.25 - 0.1 * 0.25, -1.0, 2.0 - gap - 0.01 - 0.1 * 4.0], atol=1e-12)


def test_an_episode_ends_together_with_the_protocols_success():
    env = RealAIGymVecEnv("pendubot", 2, p=0.0, t_final=0.04)
    env.reset()
    for _ in range(2):
        env.step_async(np.zeros((2, 1)))
        obs, _, done, infos = env.step_wait()
    assert done.all() and all(i["TimeLimit.truncated"] and i["is_success"] is False for i in infos)
    assert obs.shape == (2, 6) and (obs[:, 0] == 1.0).all()  # reset: hanging at rest
    with pytest.raises(ValueError, match=r"actions must have shape \(2, 1\), got \(3,\)"):
        env.step_async(np.zeros(3))


def test_the_exported_actor_acts_as_the_sb3_policy(tmp_path):
    """:class:`~torchdyn_arm.control.MLPPolicy` (numpy) of an exported SAC actor gives SB3's deterministic
    actions, and the exported file loads as a controller with the LQR hand-off."""
    from stable_baselines3 import SAC

    from torchdyn_arm.control import MLPPolicy, PolicyController, _hand_off
    from train.realaigym_sac import export_policy

    default = torch.get_default_dtype()
    torch.set_default_dtype(torch.float32)  # SB3's layers, as training builds them
    try:
        model = SAC("MlpPolicy", RealAIGymVecEnv("acrobot", 2), policy_kwargs={"net_arch": [32, 32]}, seed=0,
                    device="cpu")
    finally:
        torch.set_default_dtype(default)
    path = tmp_path / "policy.npz"
    export_policy(model, path, "acrobot", 0.02)
    obs = np.random.default_rng(0).normal(size=(50, 6)).astype(np.float32)
    np.testing.assert_allclose(MLPPolicy(path).predict(obs)[0], model.predict(obs, deterministic=True)[0],
                               atol=1e-6)
    d = np.load(path)
    assert str(d["robot"]) == "acrobot" and d["joints"].tolist() == [1] and float(d["dt"]) == 0.02
    K, P, cut = _hand_off("acrobot")
    c = PolicyController(MLPPolicy(path), (1,), 6.0, 0.02, hand_off=(K, P, cut))
    near = np.array([[math.pi + 0.01, -0.01, 0.05, 0.0], [0.0, 0.0, 0.0, 0.0]])
    u = c(0.0, near)
    e = near[0] - [math.pi, 0, 0, 0]
    np.testing.assert_allclose(u[0], [0.0, np.clip(e @ K, -6, 6)], atol=1e-12)  # inside: the LQR
    pure = PolicyController(MLPPolicy(path), (1,), 6.0, 0.02)
    np.testing.assert_allclose(u[1], pure(0.0, near)[1])  # outside: the policy
    with pytest.raises(ValueError, match=r"hand_off needs one actuated joint, got joints \(0, 1\)"):
        PolicyController(MLPPolicy(path), (0, 1), 6.0, 0.02, hand_off=(K, P, cut))


def test_the_command_writes_a_run_that_loads_as_a_controller(tmp_path):
    from torchdyn_arm.control import PolicyController, load_controller
    from train import realaigym_sac

    out = tmp_path / "run"
    realaigym_sac.main(["--robot", "pendubot", "--timesteps", "64", "--num-envs", "2", "--eval-episodes", "2",
                        "--no-score", "--no-progress", "--out", str(out)])
    for name in ("config.json", "model.zip", "policy.npz", "scores.json", "progress.csv"):
        assert (out / name).is_file(), name
    pure, lqr = load_controller(out), load_controller(out, hand_off=True)
    assert isinstance(pure, PolicyController) and pure.joints == (0,) and pure.dt == 0.02 and pure.hand_off is None
    assert lqr.hand_off is not None
    u = pure(0.0, [0.1, 0.0, 0.0, 0.0])
    assert u[1] == 0.0 and abs(u[0]) <= 6.0
    at_top = lqr(0.0, [math.pi, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(at_top, [0.0, 0.0], atol=1e-12)  # the LQR at its goal
    with pytest.raises(ValueError, match="hand_off needs a run of the acrobot or pendubot"):
        (out / "config.json").write_text((out / "config.json").read_text().replace('"pendubot"', '"full"'))
        load_controller(out, hand_off=True)


def test_the_shipped_policy_swings_the_pendubot_up_and_holds_it():
    """The shipped ``realaigym-pendubot-sac-lqr`` (numpy actor, the global entry's LQR near the top) on the
    nominal plant: the leaderboard's success and the score ``python -m train.realaigym_sac`` measured for the
    SB3 model it was exported from (0.402), to the rounding of a float32 actor."""
    from torchdyn_arm.control import MLPPolicy, PolicyController, load_controller

    for name in ("realaigym-acrobot-sac", "realaigym-pendubot-sac"):
        c = load_controller(name)
        assert isinstance(c, PolicyController) and isinstance(c.model, MLPPolicy) and c.hand_off is None
        assert c.joints == ((1,) if "acrobot" in name else (0,)) and c.dt == 0.02
    c = load_controller("realaigym-pendubot-sac-lqr")
    assert c.hand_off is not None and c.hand_off[2] == 2000.0
    _, t, x, u = robustness.simulate(c, robustness.nominal_cases(1), "pendubot", record=True)
    out = realaigym.performance_score(t, x[0], u[0])
    assert out["success"] == 1.0 and robustness.success(x[:, -1]).all()
    assert abs(out["score"] - 0.402) < 0.005 and out["swingup_time"] < 1.0
