"""Gymnasium environment: API checks, determinism, vector ≡ single, physics, pushes, rendering, SB3."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from torchdyn_arm.envs import ENV_ID, ForcedDoublePendulumEnv, ForcedDoublePendulumVectorEnv

import torchdyn_arm  # noqa: F401  (registers the env)
from torchdyn_arm import aot


def rollout(env, actions, seed):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    rews, infos = [], []
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out.append(obs)
        rews.append(r)
        infos.append(info)
    return np.array(out), np.array(rews), infos


def test_gymnasium_and_sb3_check_env():
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    check_env(gym.make(ENV_ID).unwrapped)
    sb3_check_env(ForcedDoublePendulumEnv(), warn=True)


def test_make_applies_time_limit_and_registered_spaces():
    env = gym.make(ENV_ID, max_episode_steps=5)
    env.reset(seed=0)
    for _ in range(5):
        *_, trunc, _ = env.step(env.action_space.sample())
    assert trunc
    assert env.observation_space.shape == (6,) and env.action_space.shape == (2,)
    assert gym.make(ENV_ID, actuation="acrobot").action_space.shape == (1,)


def test_seeded_determinism():
    actions = np.random.default_rng(0).uniform(-1, 1, (30, 2))
    a = rollout(gym.make(ENV_ID), actions, seed=3)
    b = rollout(gym.make(ENV_ID), actions, seed=3)
    c = rollout(gym.make(ENV_ID), actions, seed=4)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.allclose(a[0], c[0])


def test_vector_env_equals_single_envs():
    n, T = 3, 25
    actions = np.random.default_rng(1).uniform(-1.2, 1.2, (T, n, 2)).astype(np.float32)
    venv = gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", push_rate=1.0)
    vobs, vrew, _ = rollout(venv, actions, seed=10)
    for i in range(n):
        sobs, srew, _ = rollout(gym.make(ENV_ID, push_rate=1.0), actions[:, i], seed=10 + i)
        np.testing.assert_allclose(vobs[:, i], sobs, atol=1e-6)
        np.testing.assert_allclose(vrew[:, i], srew, atol=1e-9)


def test_vector_env_next_step_autoreset():
    venv = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", max_episode_steps=3)
    assert venv.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
    venv.reset(seed=0)
    a = np.zeros((2, 2), dtype=np.float32)
    for _ in range(3):
        obs, r, term, trunc, info = venv.step(a)
    assert trunc.all()
    obs, r, term, trunc, info = venv.step(a)  # the reset step
    assert (r == 0).all() and not trunc.any() and not term.any()
    np.testing.assert_allclose(obs[:, 0], 1.0, atol=0.01)  # cos q1 ≈ 1: hanging down again


def test_same_step_autoreset_reports_final_obs():
    venv = ForcedDoublePendulumVectorEnv(2, max_episode_steps=2, autoreset_mode="SameStep")
    venv.reset(seed=0)
    venv.step(np.zeros((2, 2)))
    obs, r, term, trunc, info = venv.step(np.ones((2, 2)))
    assert trunc.all() and info["_final_obs"].all()
    assert not np.allclose(info["final_obs"], obs)


def test_undisturbed_unforced_physics_conserves_energy():
    env = ForcedDoublePendulumEnv(push_magnitude=0.0)
    env.reset(seed=0)
    core = env.core
    core.q[:] = core.q.new_tensor([[2.0, -1.0]])
    core.p[:] = 0.0
    E0 = core.energy()[0]
    energies = []
    for _ in range(200):
        env.step(np.zeros(2, dtype=np.float32))
        energies.append(core.energy()[0])
    # midpoint VI at h = dt / substeps = 0.0125: bounded O(h²) oscillation, no drift
    assert np.abs(np.array(energies) - E0).max() < 1e-2 * abs(E0 - core.chain.potential_energy(core.q * 0).item())


def test_swingup_reward_terms():
    """Hanging at rest: height 0, energy gap 1 -> reward -1. Upright at rest: height 1 + near bonus 1 + hold bonus 1,
    no gap -> 3 (v0, without the hold bonus: 2). ΔE in closed form: the mid-link COMs rise by l1 = 1 m and
    2 l1 + l2 = 3 m, so ΔE = g (m1 · 1 + m2 · 3)."""
    env = ForcedDoublePendulumEnv(push_magnitude=0.0)
    core = env.core
    assert core.energy_gap == pytest.approx(9.81 * (1.0 + 3.0), rel=1e-12)  # 39.24 J
    for q, expected in (([0.0, 0.0], -1.0), ([np.pi, 0.0], 3.0)):
        env.reset(seed=0)
        core.q[:] = core.q.new_tensor([q])
        core.p[:] = 0.0
        _, r, *_ = env.step(np.zeros(2, dtype=np.float32))
        assert r == pytest.approx(expected, abs=1e-3)
    no_shaping = ForcedDoublePendulumEnv(push_magnitude=0.0, energy_cost=0.0)
    no_shaping.reset(seed=0)
    no_shaping.core.q[:] = 0.0
    no_shaping.core.p[:] = 0.0
    assert no_shaping.step(np.zeros(2, dtype=np.float32))[1] == pytest.approx(0.0, abs=1e-3)
    with pytest.raises(ValueError, match="energy_cost"):
        ForcedDoublePendulumEnv(energy_cost=-1.0)


def test_hold_bonus_is_v1_and_linear_inside_the_target_circle():
    """v1 minus v0 at the same state is ``max(1 - d / ρ, 0)``, d the tip's distance from the top after the step,
    ρ = 0.1 (l1 + l2); the under-actuated modes default to no bonus."""
    import gymnasium as gym

    v1 = gym.make("torchdyn_arm/ForcedDoublePendulum-v1", push_magnitude=0.0).unwrapped
    v0 = gym.make("torchdyn_arm/ForcedDoublePendulum-v0", push_magnitude=0.0).unwrapped
    assert (v1.core.hold_bonus, v0.core.hold_bonus) == (1.0, 0.0)
    for q in ([np.pi, 0.05], [np.pi - 0.02, 0.06], [np.pi - 0.3, 0.0]):
        rewards = []
        for env in (v1, v0):
            env.reset(seed=0)
            env.core.q[:] = env.core.q.new_tensor([q])
            env.core.p[:] = 0.0
            rewards.append(env.step(np.zeros(2, dtype=np.float32))[1])
        tip = v1.core.tip()[0].numpy()
        d = np.hypot(tip[0], tip[1] - 2.0)
        np.testing.assert_allclose(v0.core.tip()[0].numpy(), tip, atol=1e-12)
        assert rewards[0] - rewards[1] == pytest.approx(max(1.0 - d / 0.2, 0.0), abs=1e-6)
    assert ForcedDoublePendulumEnv(actuation="acrobot").core.hold_bonus == 0.0
    assert ForcedDoublePendulumEnv(actuation="pendubot").core.hold_bonus == 0.0


@pytest.mark.parametrize("mode,joints", [("full", [0, 1]), ("acrobot", [1]), ("pendubot", [0])])
def test_actuation_modes_apply_torque_only_where_they_should(mode, joints):
    env = ForcedDoublePendulumEnv(actuation=mode, push_magnitude=0.0)
    env.reset(seed=0)
    k = env.action_space.shape[0]
    tau = env.core.torques(np.full((1, k), 0.5))[0].numpy()
    expected = np.zeros(2)
    expected[joints] = 0.5 * env.core.torque_limit
    np.testing.assert_allclose(tau, expected)
    # and through the physics: the generalized momentum changes as the torque says over one tiny step
    env2 = ForcedDoublePendulumEnv(actuation=mode, push_magnitude=0.0, gravity=0.0)
    env2.reset(seed=0)
    env2.core.p[:] = 0.0
    env2.core.q[:] = 0.0
    env2.step(np.ones(k, dtype=np.float32))
    dp = env2.core.p[0].numpy()  # no gravity, started at rest: Δp ≈ τ dt to first order
    np.testing.assert_allclose(dp, env2.core.torques(np.ones((1, k)))[0].numpy() * env2.core.dt, atol=0.05)


def test_each_actuation_mode_has_its_documented_defaults_and_arguments_override_them():
    from torchdyn_arm.envs.core import MODE_DEFAULTS

    import torchdyn_arm as tda

    q = torch.tensor([0.3, -0.7])
    for mode, d in MODE_DEFAULTS.items():
        core = ForcedDoublePendulumEnv(actuation=mode).core
        assert (core.torque_limit, core.push_magnitude) == (d["torque_limit"], d["push_magnitude"])
        ref = tda.double_pendulum(inertia=d["inertia"])  # None: uniform rods
        torch.testing.assert_close(core.chain.mass_matrix(q), ref.mass_matrix(q))
    core = ForcedDoublePendulumEnv(actuation="acrobot", torque_limit=3.0, push_magnitude=2.0, inertia=(0.5, 0.5)).core
    assert (core.torque_limit, core.push_magnitude) == (3.0, 2.0)
    torch.testing.assert_close(core.chain.mass_matrix(q), tda.double_pendulum(inertia=(0.5, 0.5)).mass_matrix(q))


def test_actions_are_clipped():
    env = ForcedDoublePendulumEnv(push_magnitude=0.0)
    env.reset(seed=0)
    a = env.step(np.array([5.0, -5.0], dtype=np.float32))[0]
    env.reset(seed=0)
    b = env.step(np.array([1.0, -1.0], dtype=np.float32))[0]
    np.testing.assert_array_equal(a, b)


def test_push_reaches_the_physics_and_shows_in_info():
    actions = np.zeros((60, 2), dtype=np.float32)
    calm, _, _ = rollout(gym.make(ENV_ID, push_magnitude=0.0), actions, seed=5)
    pushed, _, infos = rollout(gym.make(ENV_ID, push_magnitude=5.0, push_rate=2.0), actions, seed=5)
    forces = np.array([i["push_force"] for i in infos])
    assert (np.linalg.norm(forces, axis=1) > 0).any()
    assert np.abs(calm - pushed).max() > 1e-2


def test_joint_limits_are_model_data_and_stop_an_episode():
    """The env's model carries its limits (effort: the torque limit on the actuated joint), and an episode ends
    at the first step whose state leaves the position or velocity limits: against the same env without limits,
    whose states are checked against the limits here."""
    from torchdyn_arm.export import to_mjcf

    limits = {"upper": (0.6, 2.0), "velocity": 6.0}
    env = gym.make(ENV_ID, actuation="acrobot", limits=limits, push_rate=0.0, compile=False)
    lim = env.unwrapped.core.chain.limits
    np.testing.assert_array_equal(lim.effort.numpy(), [np.inf, 10.0])
    np.testing.assert_array_equal(lim.upper.numpy(), [0.6, 2.0])
    np.testing.assert_array_equal(lim.lower.numpy(), [-np.inf, -np.inf])
    xml = to_mjcf(env.unwrapped.core.chain)
    assert xml.count("actuatorfrcrange") == 1 and 'actuatorfrcrange="-10 10"' in xml
    free = gym.make(ENV_ID, actuation="acrobot", push_rate=0.0, compile=False)
    env.reset(seed=0)
    free.reset(seed=0)
    for k in range(200):
        obs, r, term, _, info = env.step(np.array([1.0]))
        fobs, fr, fterm, _, finfo = free.step(np.array([1.0]))
        core = free.unwrapped.core
        q, qd = core.q[0].numpy(), core.velocity()[0].numpy()
        beyond = bool((q > limits["upper"]).any() or (np.abs(qd) > limits["velocity"]).any())
        assert not fterm and not finfo["limit_exceeded"]
        assert (term, info["limit_exceeded"]) == (beyond, beyond), k
        np.testing.assert_array_equal(obs, fobs)
        assert r == fr
        if term:
            break
    assert term and k > 5  # it ran, and then it stopped


def test_render_rgb_array_frames_are_not_empty():
    env = gym.make(ENV_ID, render_mode="rgb_array", push_rate=5.0, push_magnitude=5.0)
    env.reset(seed=0)
    for _ in range(10):
        env.step(env.action_space.sample())
    frame = env.render()
    assert frame.shape == (500, 500, 3) and frame.dtype == np.uint8
    assert (frame < 250).mean() > 0.005  # links, joints and trail are drawn on the white canvas
    venv = ForcedDoublePendulumVectorEnv(2, render_mode="rgb_array")
    venv.reset(seed=0)
    assert len(venv.render()) == 2


def test_bad_actions_raise():
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0], dtype=np.float32))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3, dtype=np.float32))
    venv = ForcedDoublePendulumVectorEnv(2)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros(2))
    with pytest.raises(ValueError, match="actuation"):
        ForcedDoublePendulumEnv(actuation="both")


def test_solver_failure_truncates_without_nan():
    env = ForcedDoublePendulumEnv()
    env.reset(seed=0)
    env.core.integ.max_iters, env.core.integ.tol = 1, 1e-300  # force a non-converged step
    obs, r, term, trunc, info = env.step(np.ones(2, dtype=np.float32))
    assert trunc and info["solver_failed"] and np.isfinite(obs).all() and np.isfinite(r)


def test_sb3_adapter_reports_terminal_observation_and_trains_ppo():
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecEnv
    from torchdyn_arm.envs import SB3VecEnv

    venv = SB3VecEnv(4, seed=0, max_episode_steps=3)
    assert isinstance(venv, VecEnv)
    venv.reset()
    for _ in range(3):
        venv.step_async(np.zeros((4, 2)))
        obs, rew, dones, infos = venv.step_wait()
    assert dones.all() and all("terminal_observation" in i and i["TimeLimit.truncated"] for i in infos)
    import torch

    torch.set_default_dtype(torch.float32)  # SB3 policies are float32; the suite's default is float64
    try:
        model = PPO("MlpPolicy", SB3VecEnv(4, seed=0), n_steps=16, batch_size=32, n_epochs=1, seed=0)
        model.learn(64)
    finally:
        torch.set_default_dtype(torch.float64)
    assert model.num_timesteps >= 64


@pytest.mark.slow
def test_compiled_env_step_equals_the_eager_env(monkeypatch):
    """The default env step (one compiled call: fused DEL substeps, pushes, reward, bookkeeping, observation)
    against the env on the general integrator, over episodes with pushes and an autoreset, single and vector;
    an env whose fixed iterations miss the tolerance is redone on the general solver with the same result."""
    actions = np.random.default_rng(2).uniform(-1, 1, (40, 3, 2)).astype(np.float32)
    kw = dict(num_envs=3, vectorization_mode="vector_entry_point", push_rate=2.0, push_magnitude=5.0,
              max_episode_steps=25)
    eager = rollout(gym.make_vec(ENV_ID, compile=False, **kw), actions, seed=7)
    monkeypatch.setenv("TORCHDYN_ARM_COMPILE", "1")
    venv = gym.make_vec(ENV_ID, **kw)
    fast = rollout(venv, actions, seed=7)
    assert not aot._BROKEN, aot._BROKEN  # the compiled path ran (a failed compile would fall back)
    np.testing.assert_allclose(fast[0], eager[0], atol=1e-6)  # float32 observations
    np.testing.assert_allclose(fast[1], eager[1], atol=1e-9)
    for key in ("is_success", "solver_failed", "push_force"):
        np.testing.assert_allclose([i[key] for i in fast[2]], [i[key] for i in eager[2]])
    # the numbers that configure a step are runtime inputs: v0 (no hold bonus) with another torque limit, cost
    # and control period runs on the same package, with its own rewards
    built = len(aot._PACKAGES)
    other = dict(kw, torque_limit=2.5, ctrl_cost=0.05, dt=0.04, limits={"lower": -0.4, "upper": 0.3, "velocity": 3.0})
    v0 = rollout(gym.make_vec("torchdyn_arm/ForcedDoublePendulum-v0", **other), actions[:10], seed=7)
    assert len(aot._PACKAGES) == built, "a new package was compiled for new env numbers"
    monkeypatch.setenv("TORCHDYN_ARM_COMPILE", "0")
    v0_eager = rollout(gym.make_vec("torchdyn_arm/ForcedDoublePendulum-v0", **other), actions[:10], seed=7)
    monkeypatch.setenv("TORCHDYN_ARM_COMPILE", "1")
    np.testing.assert_allclose(v0[1], v0_eager[1], atol=1e-9)
    stops = [i["limit_exceeded"] for i in v0[2]]
    np.testing.assert_array_equal(stops, [i["limit_exceeded"] for i in v0_eager[2]])
    assert np.any(stops)  # the limits stopped some episode
    assert np.abs(v0[1] - fast[1][:10]).max() > 1e-3  # and they are not v1's
    # force the fallback: a zero tolerance on the fast path fails every env; the general solver redoes them
    venv.unwrapped.core.fast_tol.fill_(0.0)
    redo = rollout(venv, actions[:5], seed=7)
    np.testing.assert_allclose(redo[0], eager[0][:6], atol=1e-6)
    assert not any(i["solver_failed"].any() for i in redo[2])
    single = rollout(gym.make(ENV_ID, push_rate=2.0), actions[:, 0], seed=7)
    single_eager = rollout(gym.make(ENV_ID, push_rate=2.0, compile=False), actions[:, 0], seed=7)
    np.testing.assert_allclose(single[0], single_eager[0], atol=1e-6)
    np.testing.assert_allclose(single[1], single_eager[1], atol=1e-9)
