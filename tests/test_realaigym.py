"""The RealAIGym performance score v2 against hand-computed cases and the lab's published scores."""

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


def test_bad_trajectories_are_clear_errors():
    with pytest.raises(ValueError, match=r"shapes \(T,\), \(T, 4\), \(T, 2\)"):
        realaigym.performance_score(np.arange(3.0), np.zeros((3, 2)), np.zeros((3, 2)))
    x = np.zeros((3, 4))
    x[1, 2] = np.nan
    with pytest.raises(ValueError, match="finite"):
        realaigym.performance_score(np.arange(3.0), x, np.zeros((3, 2)))
