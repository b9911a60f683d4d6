"""Smoke runs of the training CLIs (a few hundred steps) and of the evaluation CLI on the saved model."""

import json

import pytest
import torch


@pytest.fixture
def float32_default():
    torch.set_default_dtype(torch.float32)  # SB3 policies are float32; the suite's default is float64
    yield
    torch.set_default_dtype(torch.float64)


SMALL = ["--num-envs", "4", "--max-episode-steps", "10", "--evals", "1", "--eval-episodes", "3", "--no-progress",
         "--no-compile"]


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_training_cli_writes_outputs_and_evaluate_reloads(tmp_path, algo, float32_default):
    import importlib

    from train import evaluate

    mod = importlib.import_module(f"train.{algo}")
    out = tmp_path / algo
    summary = mod.main(["--timesteps", "200", "--out", str(out), *SMALL])
    for name in ("model.zip", "config.json", "progress.csv", "learning_curve.png", "rollout.gif", "summary.json"):
        assert (out / name).exists(), name
    saved = json.loads((out / "summary.json").read_text())
    assert saved["timesteps"] >= 200 and saved["episodes"] == 3 and 0.0 <= saved["success_rate"] <= 1.0
    assert saved == summary
    result = evaluate.main([str(out), "--episodes", "2"])
    assert result["episodes"] == 2 and (out / "rollout_eval.gif").exists()


def test_evaluate_on_missing_run_is_a_clear_error(tmp_path):
    from train import evaluate

    with pytest.raises(SystemExit, match="config.json not found"):
        evaluate.main([str(tmp_path)])
