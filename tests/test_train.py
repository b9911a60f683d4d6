"""Smoke runs of the training CLIs (a few hundred steps) and of the evaluation CLI on the saved model."""

import json

import numpy as np
import pytest

SMALL = ["--num-envs", "4", "--max-episode-steps", "10", "--eval-every", "40", "--eval-episodes", "3", "--no-progress",
         "--no-compile"]


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_training_cli_writes_outputs_and_evaluate_reloads(tmp_path, algo, float32_default):
    import importlib

    from train import evaluate

    mod = importlib.import_module(f"train.{algo}")
    out = tmp_path / algo
    tb = ["--tensorboard", str(tmp_path / "tb")] if algo == "sac" else []
    summary = mod.main(["--timesteps", "200", "--out", str(out), *SMALL, *tb])
    for name in ("model.zip", "config.json", "progress.csv", "learning_curve.png", "rollout.gif", "summary.json"):
        assert (out / name).exists(), name
    if tb:
        assert list((tmp_path / "tb").rglob("events.out.tfevents*")), "no TensorBoard events written"
    saved = json.loads((out / "summary.json").read_text())
    assert saved["timesteps"] >= 200 and saved["episodes"] == 3 and 0.0 <= saved["success_rate"] <= 1.0
    assert saved == summary
    result = evaluate.main([str(out), "--episodes", "2"])
    assert result["episodes"] == 2 and (out / "rollout_eval.gif").exists()
    # the run as a controller outside Gymnasium: the env's observation of a state, the policy's action, torques
    from torchdyn_arm.envs import ForcedDoublePendulumEnv

    from torchdyn_arm.control import load_controller

    controller = load_controller(out)
    env = ForcedDoublePendulumEnv(compile=False)
    obs, _ = env.reset(seed=3)
    x = np.array([np.arctan2(obs[1], obs[0]), np.arctan2(obs[3], obs[2]), obs[4], obs[5]], dtype=np.float64)
    action, _ = controller.model.predict(obs, deterministic=True)
    np.testing.assert_allclose(controller(0.0, x), np.clip(action, -1, 1) * env.core.torque_limit, atol=1e-5)


def test_wilson_bound_solves_the_score_equation():
    from train.common import wilson_lower_bound

    z = 1.645
    for k, n in [(58, 60), (57, 60), (20, 20), (3, 10)]:
        lb, p_hat = wilson_lower_bound(k, n, z), k / n
        # the Wilson bound is the root below p_hat of (p_hat - p)^2 = z^2 p (1 - p) / n
        assert (p_hat - lb) ** 2 == pytest.approx(z * z * lb * (1 - lb) / n, rel=1e-12)
        assert 0.0 < lb < p_hat or (k == n and lb == pytest.approx(n / (n + z * z)))
    assert wilson_lower_bound(0, 0) == 0.0


def test_stop_probability_matches_sampling():
    from train.common import stop_probability, wilson_lower_bound

    rng = np.random.default_rng(0)
    stops = {k: wilson_lower_bound(k, 60) >= 0.9 for k in range(61)}
    for rate in (0.85, 0.95):
        sampled = np.mean([stops[int(k)] for k in rng.binomial(60, rate, size=200_000)])
        assert stop_probability(rate) == pytest.approx(sampled, abs=3e-3)
    assert stop_probability(0.85) < 0.01 < 0.3 < stop_probability(0.95)


def test_training_stops_when_the_wilson_bound_reaches_the_target():
    from train.common import stop_when_solved

    def evaluation(successes):
        return [1.0] * successes + [0.0] * (20 - successes)

    class Parent:
        evaluations_successes = [evaluation(20), evaluation(0), evaluation(20)]

    cb = stop_when_solved(0.9, 60)
    cb.parent = Parent()
    # successes over the last 60 episodes: 40, 39, 57 (bound 0.88): go on; 58 (bound 0.904): stop
    for successes, go_on in ((None, True), (19, True), (18, True), (20, True), (20, False)):
        if successes is not None:
            Parent.evaluations_successes.append(evaluation(successes))
        assert cb._on_step() is go_on
    short = stop_when_solved(0.9, 60)
    short.parent = type("P", (), {"evaluations_successes": [evaluation(20), evaluation(20)]})()
    assert short._on_step()  # 40 episodes are not yet a window


def test_evaluations_wait_while_a_package_builds(tmp_path, monkeypatch, float32_default):
    """While a compiled package is being built the scheduled evaluations are skipped; afterwards they run."""
    from torchdyn_arm import aot
    from train import sac

    checks = []

    def pending():  # the build ends after the third scheduled evaluation
        checks.append(len(checks))
        return ["a package"] if len(checks) <= 3 else []

    monkeypatch.setattr(aot, "pending", pending)
    summary = sac.main(["--timesteps", "200", "--out", str(tmp_path), *SMALL])
    # 200 steps of 4 envs: 50 vector steps, an evaluation scheduled every 10 (40 env steps): 5, the first 3 skipped
    assert len(checks) == 5 and len(summary["eval_success_during_training"]) == 2


def test_evaluate_on_missing_run_is_a_clear_error(tmp_path):
    from train import evaluate

    with pytest.raises(SystemExit, match="config.json not found"):
        evaluate.main([str(tmp_path)])


def test_rl_zoo_trains_with_the_shipped_hyperparameters(tmp_path):
    """``python -m rl_zoo3.train ... -conf train/zoo/sac.yml`` runs (a few hundred steps) and saves a model."""
    pytest.importorskip("rl_zoo3")
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    cmd = [sys.executable, "-m", "rl_zoo3.train", "--algo", "sac", "--env", "torchdyn_arm/ForcedDoublePendulum-v1",
           "--gym-packages", "torchdyn_arm", "-conf", str(root / "train/zoo/sac.yml"), "-n", "300",
           "-f", str(tmp_path), "--eval-freq", "-1", "--seed", "0", "--device", "cpu",
           "-params", "learning_starts:100", "n_envs:2", "--env-kwargs", "compile:False"]
    env = {**os.environ, "TORCHDYN_ARM_COMPILE": "0", "CUDA_VISIBLE_DEVICES": ""}
    done = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    models = list(tmp_path.rglob("*ForcedDoublePendulum-v1.zip"))
    assert models, f"no model saved under {tmp_path}: {sorted(p.name for p in tmp_path.rglob('*'))}"


def test_controller_holds_its_output_for_the_control_period_and_checks_its_input(tmp_path):
    from torchdyn_arm.control import PolicyController, load_controller

    class Policy:  # acts with the sign of sin q1 (the observation's second entry)
        calls = 0

        def predict(self, obs, deterministic):
            Policy.calls += 1
            return np.array([np.sign(obs[1])], dtype=np.float32), None

    c = PolicyController(Policy(), joints=(1,), torque_limit=6.0, dt=0.05)  # the acrobot: elbow only
    np.testing.assert_array_equal(c(0.0, [0.5, 0, 0, 0]), [0.0, 6.0])
    np.testing.assert_array_equal(c(0.03, [-0.5, 0, 0, 0]), [0.0, 6.0])  # held within the period
    np.testing.assert_array_equal(c(0.05, [-0.5, 0, 0, 0]), [0.0, -6.0])  # the next period acts
    assert Policy.calls == 2
    c(0.5, [0.5, 0, 0, 0])
    np.testing.assert_array_equal(c(0.52, [-0.5, 0, 0, 0]), [0.0, 6.0])  # a skipped stretch: periods re-align
    with pytest.raises(ValueError, match=r"x must be 4 finite numbers .* got non-finite values"):
        c(0.6, [0.0, 0.0, np.nan, 0.0])
    with pytest.raises(ValueError, match=r"or a batch \(N, 4\) of them, got shape \(3,\)"):
        c(0.6, [0.0, 0.0, 0.0])

    class BatchPolicy:  # as an SB3 policy acts on a batch of observations: one action row per row
        def predict(self, obs, deterministic):
            return np.sign(obs[..., 1:2]), None

    batch = PolicyController(BatchPolicy(), joints=(0,), torque_limit=6.0, dt=0.05)  # the pendubot: shoulder
    x = np.array([[0.5, 0, 0, 0], [-0.5, 0, 0, 0], [0.2, 0, 0, 0]])
    np.testing.assert_array_equal(batch(0.0, x), [[6.0, 0.0], [-6.0, 0.0], [6.0, 0.0]])
    np.testing.assert_array_equal(batch(0.02, -x), [[6.0, 0.0], [-6.0, 0.0], [6.0, 0.0]])  # held
    np.testing.assert_array_equal(batch(0.05, -x), [[-6.0, 0.0], [6.0, 0.0], [-6.0, 0.0]])
    with pytest.raises(ValueError, match=r"config.json and model.zip\) or a controller.npz"):
        load_controller(tmp_path)


def test_a_zoo_sweep_runs_on_two_workers_that_share_one_storage(tmp_path):
    """A hyperparameter sweep across processes (or machines) through Optuna: two ``rl_zoo3.train -optimize``
    workers on one study in one storage (a journal file here; a database URL across machines) each run a
    trial of the shipped SAC search, and the study holds both, each with its own sampled hyperparameters."""
    optuna = pytest.importorskip("optuna")
    pytest.importorskip("rl_zoo3")
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    storage = str(tmp_path / "sweep.log")
    cmd = [sys.executable, "-m", "rl_zoo3.train", "--algo", "sac", "--env", "torchdyn_arm/ForcedDoublePendulum-v1",
           "--gym-packages", "torchdyn_arm", "-conf", str(root / "train/zoo/sac.yml"), "-n", "200", "-optimize",
           "--n-trials", "1", "--n-evaluations", "1", "--eval-episodes", "1", "--sampler", "random",
           "--pruner", "none", "--no-optim-plots", "--storage", storage, "--study-name", "sweep", "--device", "cpu",
           "--env-kwargs", "compile:False", "max_episode_steps:50", "-f", str(tmp_path / "logs")]
    env = {**os.environ, "TORCHDYN_ARM_COMPILE": "0", "CUDA_VISIBLE_DEVICES": ""}
    workers = [subprocess.Popen([*cmd, "--seed", str(k)], cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True) for k in range(2)]
    for w in workers:
        out, _ = w.communicate(timeout=600)
        assert w.returncode == 0, out[-3000:]
    backend = optuna.storages.journal.JournalFileBackend(storage)
    study = optuna.load_study(study_name="sweep", storage=optuna.storages.JournalStorage(backend))
    done = study.get_trials(states=[optuna.trial.TrialState.COMPLETE])
    assert len(done) == 2, [t.state for t in study.trials]
    assert done[0].params != done[1].params and all(np.isfinite(t.value) for t in done)
