"""Recordings: CSV and npz logs, jittered timestamps on a uniform grid, gaps, the noise estimate, and fits of
several jittered logs with measured velocities."""

import warnings

import numpy as np
import pytest
import torch

import torchdyn_arm as tda
from torchdyn_arm import fitting as F
from torchdyn_arm import recordings as R
from torchdyn_arm import shooting as S


def test_csv_and_npz_round_trip(tmp_path):
    g = np.random.default_rng(0)
    m = R.Motion(np.arange(12) * 0.01, g.standard_normal((12, 2)), g.standard_normal((12, 2)),
                 g.standard_normal((12, 2)))
    for name in ("a.csv", "a.npz"):
        R.save_motion(m, tmp_path / name)
        back = R.load_motion(tmp_path / name)
        for key in ("t", "q", "tau", "qd"):
            np.testing.assert_array_equal(getattr(back, key), getattr(m, key))
        assert back.source == str(tmp_path / name)
    # columns in any order, extra columns ignored, no measured velocities
    (tmp_path / "b.csv").write_text("tau1,q1,t,note\n1,0.5,0,x\n2,0.6,0.1,y\n3,0.7,0.2,z\n")
    b = R.load_motion(tmp_path / "b.csv")
    np.testing.assert_array_equal(b.q[:, 0], [0.5, 0.6, 0.7])
    np.testing.assert_array_equal(b.tau[:, 0], [1, 2, 3])
    assert b.qd is None


def test_bad_logs_are_errors_that_name_the_file_column_line_and_time(tmp_path):
    path = tmp_path / "log.csv"
    path.write_text("t,q1,q2,tau1\n0,0,0,0\n0.1,0,0,0\n0.2,0,0,0\n")
    with pytest.raises(ValueError, match=r"log.csv: missing column 'tau2'"):
        R.load_motion(path)
    path.write_text("t,q1,tau1\n0,0,0\n0.1,abc,0\n0.2,0,0\n")
    with pytest.raises(ValueError, match=r"log.csv: line 3, column 'q1': 'abc' is not a number"):
        R.load_motion(path)
    path.write_text("t,q1,q2,tau1,tau2,qd2\n0,0,0,0,0,0\n0.1,0,0,0,0,0\n0.2,0,0,0,0,0\n")
    with pytest.raises(ValueError, match=r"missing column 'qd1'"):
        R.load_motion(path)
    t = np.array([0.0, 0.002, 0.004, 0.006, 0.05, 0.052, 0.054])
    z = np.zeros((7, 1))
    with pytest.raises(ValueError, match=r"gap.log: a gap of 44.0 ms from t = 0.0060 s to 0.0500 s exceeds max_gap "
                                         r"= 10.0 ms"):
        R.resample(t, z, z, source="gap.log")
    assert R.resample(t, z, z, max_gap=0.05).t.shape == (28,)  # allowed when asked for
    with pytest.raises(ValueError, match=r"strictly increasing, but t\[2\] = 0.001 s follows t\[1\] = 0.002 s"):
        R.load_motion({"t": [0.0, 0.002, 0.001, 0.003], "q": np.zeros((4, 1)), "tau": np.zeros((4, 1))})


def test_resampling_keeps_cubics_and_each_intervals_impulse():
    """Hand-computed: on the grid 0, 1, 2, 3, 4 s the torque held from each irregular sample (t = 0, 1, 3, 4 s) to
    the next averages to 1, 2, 2, 3 (and the last sample's 4); a cubic in t is interpolated exactly."""
    t = np.array([0.0, 1.0, 3.0, 4.0, 4.5])
    q = (t**3 - 2 * t)[:, None]
    m = R.resample(t, q, np.array([[1.0], [2.0], [3.0], [4.0], [5.0]]), rate=1.0)
    np.testing.assert_array_equal(m.t, [0, 1, 2, 3, 4])
    np.testing.assert_allclose(m.tau[:, 0], [1, 2, 2, 3, 5], atol=1e-12)
    np.testing.assert_allclose(m.q[:, 0], m.t**3 - 2 * m.t, atol=1e-12)
    assert np.isclose(m.dt, 1.0)


def test_noise_level_reads_the_noise_of_irregular_samples_of_smooth_motion():
    g = np.random.default_rng(1)
    t = np.cumsum(g.uniform(0.002, 0.006, 4000))
    smooth = np.stack([np.sin(3 * t), 0.5 * np.cos(7 * t + 1)], -1)
    est = R.noise_level(t, smooth + 1e-3 * g.standard_normal(smooth.shape))
    np.testing.assert_allclose(est, 1e-3, rtol=0.1)
    assert (R.noise_level(t, smooth) < 1e-6).all()


def test_windows_never_cross_from_one_recording_to_the_next():
    idx = S.windows([10, 20], [10, 15], 4)
    assert idx.tolist() == [0, 4, 10, 14, 18]  # windows [0, 4], [4, 8] | [10, 14], [14, 18], [18, 22]


def test_substeps_are_the_fewest_whose_error_is_below_the_noise():
    q = torch.zeros(50, 1)
    exact = torch.zeros(1, 10, 1)
    calls = []

    def simulate(s, q0, qd0, taus):  # a second-order method: error 0.01 / s²
        calls.append(s)
        return exact + 0.01 / s**2

    s, err = S.choose_substeps(simulate, q, q, q, torch.tensor([0]), 10, noise=1e-3)
    assert s == 8 and np.isclose(err, 0.01 / 64) and calls == [2, 4, 8, 16]
    assert S.choose_substeps(simulate, q, q, q, torch.tensor([0]), 10, noise=0.1)[0] == 2


def test_fits_two_jittered_logs_with_measured_velocities(tmp_path, monkeypatch):
    """Two 250 Hz logs (intervals 2-6 ms, encoder-differenced velocities, 1e-3 rad noise) of the MuJoCo double
    pendulum, one as CSV and one as npz, fitted together from uniform rods."""
    from torchdyn_arm.identification import dynamics_errors

    monkeypatch.setenv("TORCHDYN_ARM_COMPILE", "1")  # the fit's default path
    truth, _ = tda.testing.pendulum_recording()
    files = []
    for seed, name in ((0, "a.csv"), (1, "b.npz")):
        tau = tda.testing.held_torques(1000, 2, hold=25, amplitude=2.0, seed=seed)
        log = tda.testing.jittered_log(truth, tau, seed=seed)
        assert np.diff(log["t"]).min() >= 0.002 - 1e-12 and np.diff(log["t"]).max() <= 0.006 + 1e-12
        files.append(tmp_path / name)
        R.save_motion(R.Motion(**log), files[-1])  # the raw log, as a logger writes it
    motions = R.load_motions(files)
    assert len({m.dt for m in motions}) == 1 and all(np.allclose(m.noise, 1e-3, rtol=0.2) for m in motions)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", tda.identification.ExcitationWarning)
        warnings.simplefilter("error", F.ModelMismatchWarning)
        res = F.fit_planar_chain(motions, [1.0, 0.8], log=None)
    qd_max = np.abs(np.concatenate([np.diff(m.q, axis=0) for m in motions])).max(0) / motions[0].dt
    err = dynamics_errors(truth, res.chain, truth, *tda.testing.whole_space(2, qd_max))
    assert err["mass_matrix"] < 0.01 and err["gravity"] < 0.01, err
    assert res.loss < 2 * res.noise and res.holdout_rms < 0.01


def test_a_model_that_cannot_match_warns(monkeypatch):
    monkeypatch.setenv("TORCHDYN_ARM_COMPILE", "1")
    _, m = tda.testing.pendulum_recording(seconds=4.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", tda.identification.ExcitationWarning)
        with pytest.warns(F.ModelMismatchWarning, match="times the recordings' angle noise variance"):
            F.fit_planar_chain(m, [0.6, 0.8], log=None, windows=(10, 25), iters=5)  # the upper link is 1 m


def test_fit_cli_takes_several_csv_and_npz_recordings(tmp_path):
    from train import fit_params

    chain = F.hanging_chain([1.0, 0.8], torch.tensor([1.2, 0.7]), torch.tensor([[0.02, -0.45], [-0.03, -0.35]]),
                            torch.tensor([0.1, 0.05])).double()
    files = []
    for seed, name in ((1, "a.csv"), (2, "b.npz")):
        files.append(str(tmp_path / name))
        R.save_motion(F.simulate_motion(chain, seconds=1.5, seed=seed), files[-1])
    out = tmp_path / "p.json"
    fit = fit_params.main(["--data", *files, "--out", str(out), "--iters", "2", "--windows", "5", "20",
                           "--holdout", "0.3", "--substeps", "1"])
    assert fit["recordings"] == files and fit["substeps"] == 1 and fit["loss_rad2"] > 0
    with pytest.raises(SystemExit, match="--substeps must be an integer or 'auto', got 'two'"):
        fit_params.main(["--data", *files, "--out", str(out), "--substeps", "two"])
    with pytest.raises(SystemExit, match="b.npz is missing key 'tau'"):
        np.savez(files[1], t=np.arange(5.0), q=np.zeros((5, 2)))
        fit_params.main(["--data", *files, "--out", str(out)])


def test_fits_a_torque_sensors_bias(monkeypatch):
    """The recorded torques read 0.15 and -0.1 N·m below what the joints received: the fit with offsets finds the
    bias (within its own standard deviations) and the dynamics; without them the bias goes into gravity."""
    from torchdyn_arm.identification import dynamics_errors

    monkeypatch.setenv("TORCHDYN_ARM_COMPILE", "1")
    truth, m = tda.testing.pendulum_recording()
    bias = np.array([0.15, -0.1])
    m = R.Motion(m.t, m.q, m.tau - bias)
    qd_max = np.abs(np.diff(m.q, axis=0)).max(0) / m.dt
    errors = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for offsets in (True, False):
            res = F.fit_planar_chain(m, [1.0, 0.8], log=None, offsets=offsets)
            errors[offsets] = dynamics_errors(truth, res.chain, truth, *tda.testing.whole_space(2, qd_max))
            if offsets:
                found, std = res.torque_offset.numpy(), res.torque_offset_std.numpy()
    assert (np.abs(found - bias) < 4 * std).all() and (np.abs(found - bias) < 0.01).all(), (found, std)
    assert errors[True]["gravity"] < 0.01 and errors[True]["mass_matrix"] < 0.01, errors[True]
    assert errors[False]["gravity"] > 3 * errors[True]["gravity"], errors
