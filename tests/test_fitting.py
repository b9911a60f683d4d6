"""Model fitting: data validation, the CLI end to end, load_chain round trip, and parameter recovery."""

import json

import numpy as np
import pytest
import torch

import torchdyn_arm as tda
from torchdyn_arm import fitting as F

TRUTH = dict(lengths=[1.0, 0.8], mass=torch.tensor([1.2, 0.7]), com=torch.tensor([[0.02, -0.45], [-0.03, -0.35]]),
             inertia=torch.tensor([0.1, 0.05]), damping=torch.tensor([0.05, 0.03]))


def truth_chain():
    return F.hanging_chain(**TRUTH)


def write(tmp_path, **data):
    path = tmp_path / "d.npz"
    np.savez(path, **data)
    return path


def test_bad_data_files_are_clear_errors(tmp_path):
    t, q = np.arange(10) * 0.01, np.zeros((10, 2))
    with pytest.raises(ValueError, match="missing key 'tau'"):
        F.load_motion(write(tmp_path, t=t, q=q))
    with pytest.raises(ValueError, match="tau must have the shape of q"):
        F.load_motion(write(tmp_path, t=t, q=q, tau=np.zeros((9, 2))))
    with pytest.raises(ValueError, match=r"q must have shape \(T, n\) = \(10, n\)"):
        F.load_motion(write(tmp_path, t=t, q=np.zeros((8, 2)), tau=np.zeros((8, 2))))
    bad = q.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match=r"q contains NaN or inf \(rows \[3\]\)"):
        F.load_motion(write(tmp_path, t=t, q=bad, tau=q))
    with pytest.raises(ValueError, match="uniform"):
        F.load_motion(write(tmp_path, t=t[::-1], q=q, tau=q))
    with pytest.raises(ValueError, match="does not exist"):
        F.load_motion(tmp_path / "none.npz")


def test_save_and_load_chain_roundtrip(tmp_path):
    for chain in (truth_chain(), tda.testing.random_spatial_chain(3, seed=1, damping=True)):
        F.save_chain(chain, tmp_path / "c.json", note="x")
        back = F.load_chain(tmp_path / "c.json")
        q, qd = torch.randn(4, chain.num_dof), torch.randn(4, chain.num_dof)
        torch.testing.assert_close(back.forward_dynamics(q, qd), chain.forward_dynamics(q, qd))


def test_fit_cli_end_to_end_on_small_data(tmp_path, capsys):
    from train import fit_params

    m = F.simulate_motion(truth_chain(), seconds=2.0, seed=1)
    data = write(tmp_path, t=m.t, q=m.q, tau=m.tau)
    out = tmp_path / "params.json"
    fit = fit_params.main(["--data", str(data), "--out", str(out), "--lengths", "1.0", "0.8", "--iters", "3",
                           "--id-iters", "20", "--lbfgs-iters", "2", "--window", "20", "--holdout", "0.5"])
    saved = json.loads(out.read_text())
    assert saved["type"] == "PlanarChain" and set(saved["fit"]["base_parameters"]) >= {"Z1", "Z2", "h1x", "h2y"}
    assert np.isfinite(fit["holdout_rms_rad"]) and fit["loss_rad2"] > 0
    assert F.load_chain(out).num_dof == 2
    bad = write(tmp_path, t=m.t, q=m.q)
    with pytest.raises(SystemExit, match="missing key 'tau'"):
        fit_params.main(["--data", str(bad), "--out", str(out)])


@pytest.mark.slow
def test_recovers_mass_matrix_and_gravity_from_own_noisy_data():
    truth = truth_chain()
    m = F.simulate_motion(truth, seconds=6.0, rate=100.0, noise=1e-3, seed=0, amplitude=2.0)
    res = F.fit_planar_chain(m, TRUTH["lengths"], log=None)
    err = F.relative_errors(res.chain, truth, torch.as_tensor(m.q))
    # the acceptance targets; measured with the defaults (100 Adam shooting steps + 40 L-BFGS): M 0.32 %, G 0.73 %,
    # held-out second 0.0026 rad RMS (the fit took 60 s on 2 cores: timing is reported, not asserted)
    assert err["mass_matrix"] < 0.02, err
    assert err["gravity"] < 0.02, err
    assert res.holdout_rms < 0.01


@pytest.mark.slow
def test_fits_data_from_mujoco():
    import mujoco

    from torchdyn_arm.export import to_mjcf

    truth = truth_chain()
    rate, sub = 100, 10
    model = mujoco.MjModel.from_xml_string(to_mjcf(truth, timestep=1.0 / (rate * sub), integrator="RK4"))
    data = mujoco.MjData(model)
    ref = F.simulate_motion(truth, seconds=6.0, noise=0.0, seed=0, amplitude=2.0)  # for its torque signal
    qs = [data.qpos.copy()]
    for k in range(len(ref.t) - 1):
        data.ctrl[:] = ref.tau[k]
        for _ in range(sub):
            mujoco.mj_step(model, data)
        qs.append(data.qpos.copy())
    q = np.array(qs) + 1e-3 * np.random.default_rng(1).standard_normal((len(qs), 2))
    res = F.fit_planar_chain(F.Motion(ref.t, q, ref.tau), TRUTH["lengths"], log=None)
    err = F.relative_errors(res.chain, truth, torch.as_tensor(q))
    # an independent simulator (MuJoCo RK4 at 1 ms) behind the same targets; measured M 0.16 %, G 1.01 %, 0.0020 rad
    assert err["mass_matrix"] < 0.02, err
    assert err["gravity"] < 0.02, err
    assert res.holdout_rms < 0.01
