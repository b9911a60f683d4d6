"""The RealAIGym performance score v2 against hand-computed cases and the lab's published scores (real hardware
and simulation)."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from train import realaigym

DATA = Path(__file__).resolve().parent / "data" / "realaigym"
KEYS = {"Swingup Success": "success", "Swingup Time [s]": "swingup_time", "Energy [J]": "energy",
        "Torque Cost[N²m²]": "tau_cost", "Torque Smoothness [Nm]": "tau_smoothness",
        "Velocity Cost [m²/s²]": "velocity_cost", "RealAI Score": "score"}


def test_hand_computed_trajectory():
    # 21 samples 0.5 s apart; the first link flips up (q1 = π) at t = 3 s and stays; q̇1 = 1, q̇2 = 0;
    # u1 = 1, u2 alternates ±2
    t = 0.5 * np.arange(21)
    x = np.zeros((21, 4))
    x[6:, 0] = math.pi
    x[:, 2] = 1.0
    u = np.stack([np.ones(21), 2.0 * (-1.0) ** np.arange(21)], -1)
    out = realaigym.performance_score(t, x, u)
    expected = {"success": 1.0, "swingup_time": 3.0,
                "energy": math.pi * 1.0,              # |Δq1 u1| at the flip
                "tau_cost": 20 * 0.5 * (1.0 + 4.0),  # Σ uᵀu Δt over the 20 intervals
                "tau_smoothness": 0.0 + 4.0,          # std of Δu1 = 0, of Δu2 = ±4
                "velocity_cost": 20 * 0.5 * 1.0}      # Σ q̇ᵀq̇ Δt
    for key, value in expected.items():
        assert out[key] == pytest.approx(value, rel=1e-12), key
    penalty = (math.tanh(math.pi * 3 / 20) + math.tanh(math.pi * math.pi / 60) + math.tanh(math.pi * 50 / 20)
               + math.tanh(math.pi * 4 / 0.1) + math.tanh(math.pi * 10 / 400))
    assert out["score"] == pytest.approx(1 - penalty / 5, rel=1e-12)


def test_a_tip_that_falls_before_the_end_fails_and_a_short_run_never_swings_up():
    t = 0.5 * np.arange(21)
    x = np.zeros((21, 4))
    x[6:18, 0] = math.pi  # up from 3 s, down again at 9 s
    out = realaigym.performance_score(t, x, np.zeros((21, 2)))
    assert out["success"] == 0.0 and out["score"] == 0.0 and out["swingup_time"] == t[-1]
    assert realaigym.swingup_time(t[:15], x[:15]) == math.inf  # 7 s of a 10 s episode


@pytest.mark.parametrize("name", sorted(p.stem for p in DATA.glob("*.npz")))
def test_reproduces_the_published_real_hardware_scores(name):
    published = json.loads((DATA / "published_scores_v2.json").read_text())[name]
    d = dict(np.load(DATA / f"{name}.npz"))
    out = realaigym.performance_score(d["t"], d["x"], d["u"], realaigym.REAL_HARDWARE_V2)
    if d["t"][-1] < 0.99 * realaigym.T_FINAL:
        # an aborted run: the lab's code now gives it no swing-up time (inf); the published table predates that
        # check and lists the run's last time stamp; both fail it (score 0)
        assert out["swingup_time"] == math.inf and published["Swingup Time [s]"] == pytest.approx(d["t"][-1])
        published = {k: v for k, v in published.items() if k != "Swingup Time [s]"}
    for column, key in KEYS.items():
        if column in published:
            assert out[key] == pytest.approx(published[column], rel=1e-9, abs=1e-12), key
    assert round(out["score"], 3) == round(published["RealAI Score"], 3)


@pytest.mark.parametrize("name", sorted(p.stem for p in (DATA / "simulation").glob("*.npz")))
def test_reproduces_the_published_simulation_scores(name):
    published = json.loads((DATA / "simulation" / "published_scores_v2.json").read_text())[name]
    d = dict(np.load(DATA / "simulation" / f"{name}.npz"))
    out = realaigym.performance_score(d["t"], d["x"], d["u"], realaigym.SIMULATION_V2)
    for column, key in KEYS.items():
        assert out[key] == pytest.approx(published[column], rel=1e-9, abs=1e-12), key
    assert round(out["score"], 3) == round(published["RealAI Score"], 3)


def test_bad_trajectories_are_clear_errors():
    with pytest.raises(ValueError, match=r"shapes \(T,\), \(T, 4\), \(T, 2\)"):
        realaigym.performance_score(np.arange(3.0), np.zeros((3, 2)), np.zeros((3, 2)))
    x = np.zeros((3, 4))
    x[1, 2] = np.nan
    with pytest.raises(ValueError, match="finite"):
        realaigym.performance_score(np.arange(3.0), x, np.zeros((3, 2)))


def test_robot_matches_the_labs_equations_of_motion():
    import torch

    # the lab's plant ("UnderactuatedLecture" formulas, inertias about the joint axes, no motor inertia):
    # M = [[I1 + I2 + m2 l1² + 2 m2 l1 r2 c2, I2 + m2 l1 r2 c2], [., I2]], its gravity vector
    # G_lab = -(m1 g r1 s1 + m2 g (l1 s1 + r2 s12), m2 g r2 s12) is minus the library's ∂U/∂q
    (m1, m2), (l1, _), (r1, r2), (I1, I2), g = (realaigym.ROBOT[k] for k in
                                                ("mass", "length", "com", "inertia", "gravity"))
    chain = realaigym.chain()
    q = torch.rand(50, 2, dtype=torch.float64) * 2 * math.pi - math.pi
    c2, s1, s12 = torch.cos(q[:, 1]), torch.sin(q[:, 0]), torch.sin(q[:, 0] + q[:, 1])
    m01 = I2 + m2 * l1 * r2 * c2
    M = torch.stack([torch.stack([I1 + I2 + m2 * l1**2 + 2 * m2 * l1 * r2 * c2, m01], -1),
                     torch.stack([m01, torch.full_like(c2, I2)], -1)], -2)
    torch.testing.assert_close(chain.mass_matrix(q), M, atol=1e-12, rtol=0)
    G_lab = torch.stack([-(m1 * g * r1 * s1 + m2 * g * (l1 * s1 + r2 * s12)), -m2 * g * r2 * s12], -1)
    torch.testing.assert_close(chain.gravity_forces(q), -G_lab, atol=1e-12, rtol=0)


def test_env_preset_runs_the_benchmark_episode_and_scores_it():
    from torchdyn_arm.envs import ForcedDoublePendulumEnv

    with pytest.raises(ValueError, match="robot must be"):
        realaigym.env_kwargs("cartpole")
    kwargs = realaigym.env_kwargs("acrobot", dt=0.05)  # a coarser control period than 2 ms keeps the test short
    assert kwargs["max_episode_steps"] == 200
    env = ForcedDoublePendulumEnv(compile=False, **kwargs)
    env.reset(seed=0)
    core = env.core

    def state():
        return np.concatenate([core.q[0].numpy(), core.velocity()[0].numpy()])

    t, x, u = [0.0], [state()], []
    for _ in range(kwargs["max_episode_steps"]):
        torque = 0.6 * math.sin(2 * math.pi * t[-1])  # N·m on the elbow, 1 Hz
        _, _, _, _, info = env.step(np.array([torque / 6.0], dtype=np.float32))
        assert not info["solver_failed"]
        u.append([0.0, torque])
        t.append(t[-1] + 0.05)
        x.append(state())
    u.append(u[-1])
    assert len(t) == 201 and t[-1] == pytest.approx(10.0)
    out = realaigym.performance_score(np.array(t), np.array(x), np.array(u))
    # a small periodic elbow torque does not swing the acrobot up: the score is 0; the torque cost is what was
    # applied, 0.36 N²m² · mean(sin²) · 10 s
    assert out["success"] == 0.0 and out["score"] == 0.0
    assert out["tau_cost"] == pytest.approx(0.36 * 0.5 * 10.0, rel=1e-9)
