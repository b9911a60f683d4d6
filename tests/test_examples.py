"""The examples run end to end with short settings, write their figures and show what their pages claim."""

import importlib.util
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def run(name, *argv):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main(list(argv))


def test_tumbling_body_conserves_its_momentum(tmp_path):
    out = run("tumbling_body", "--steps", "300", "--out", str(tmp_path))
    assert (tmp_path / "tumbling_body.png").stat().st_size > 0
    assert out["momentum_drift"] < 1e-11 and out["energy_error"] < 1e-8, out


def test_urdf_arm_loses_the_energy_its_damping_dissipates(tmp_path):
    out = run("urdf_arm", "--seconds", "0.5", "--out", str(tmp_path))
    assert (tmp_path / "urdf_arm.png").stat().st_size > 0
    assert out["energy_balance"] < 1e-2, out  # the trapezoid rule's error on the damping power


def test_batched_rollout_times_against_mujoco(tmp_path):
    out = run("batched_rollout", "--batches", "4", "--steps", "10", "--out", str(tmp_path))
    assert (tmp_path / "batched_rollout.png").stat().st_size > 0
    assert out["ours"][0] > 0 and out["mujoco"][0] > 0, out


@pytest.mark.slow
def test_fit_pendulum_recovers_the_dynamics(tmp_path, monkeypatch):
    # the fit's default path (Levenberg–Marquardt on the compiled kernels: the packages test_fitting.py builds)
    monkeypatch.setenv("TORCHDYN_ARM_COMPILE", "1")
    out = run("fit_pendulum", "--seconds", "3", "--out", str(tmp_path))
    assert (tmp_path / "fit_pendulum.png").stat().st_size > 0
    assert out["after"]["mass_matrix"] < 0.2 * out["before"]["mass_matrix"], out
    assert out["after"]["gravity"] < 0.2 * out["before"]["gravity"], out
