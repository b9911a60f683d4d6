"""Model fitting: data validation, the CLI end to end, load_chain round trip, and parameter recovery."""

import functools
import json
import warnings

import numpy as np
import pytest
import torch

import torchdyn_arm as tda
from torchdyn_arm import fitting as F
from torchdyn_arm import shooting as S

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
    with pytest.raises(ValueError, match="strictly increasing"):
        F.load_motion(write(tmp_path, t=t[::-1], q=q, tau=q))
    with pytest.raises(ValueError, match="does not exist"):
        F.load_motion(tmp_path / "none.npz")


def test_save_and_load_chain_roundtrip(tmp_path):
    arm = tda.testing.random_spatial_chain(3, seed=1, damping=True)
    arm.friction.copy_(torch.tensor([0.1, 0.0, 0.2]))
    arm.armature.copy_(torch.tensor([0.01, 0.02, 0.0]))
    arm.effort_limit.copy_(torch.tensor([5.0, float("inf"), 2.0]))
    c = tda.testing.random_planar_chain(2, seed=3)
    slider = tda.PlanarChain(c.a, c.b, c.mass, c.inertia, joint_types=["prismatic", "revolute"],
                             axes=[[0.6, 0.8], [1.0, 0.0]])
    for chain in (truth_chain(), arm, slider):
        F.save_chain(chain, tmp_path / "c.json", note="x")
        back = F.load_chain(tmp_path / "c.json")
        q, qd = torch.randn(4, chain.num_dof), torch.randn(4, chain.num_dof)
        torch.testing.assert_close(back.forward_dynamics(q, qd), chain.forward_dynamics(q, qd))
        for a, b in zip(back.limits, chain.limits, strict=True):
            torch.testing.assert_close(a, b)
        assert back.joint_types == chain.joint_types
    # a chain file with a negative friction names the file and the joint model
    d = json.loads((tmp_path / "c.json").read_text())
    d["friction"] = [0.1, -0.2]
    (tmp_path / "bad.json").write_text(json.dumps(d))
    with pytest.raises(ValueError, match=r"bad.json: friction must be non-negative"):
        F.load_chain(tmp_path / "bad.json")
    d["friction"], d["limits"] = [0.1, 0.2], [1.0]
    (tmp_path / "bad.json").write_text(json.dumps(d))
    with pytest.raises(ValueError, match=r"bad.json: 'limits' must be an object"):
        F.load_chain(tmp_path / "bad.json")


def test_fit_cli_end_to_end_on_small_data(tmp_path, capsys):
    from train import fit_params

    m = F.simulate_motion(truth_chain(), seconds=2.0, seed=1)
    data = write(tmp_path, t=m.t, q=m.q, tau=m.tau)
    out = tmp_path / "params.json"
    fit = fit_params.main(["--data", str(data), "--out", str(out), "--lengths", "1.0", "0.8", "--iters", "3",
                           "--windows", "5", "20", "--holdout", "0.5", "--substeps", "1"])
    saved = json.loads(out.read_text())
    assert saved["type"] == "PlanarChain" and set(saved["fit"]["base_parameters"]) >= {"hx1", "Izz1 +1 m2"}
    assert np.isfinite(fit["holdout_rms_rad"]) and fit["loss_rad2"] > 0
    assert F.load_chain(out).num_dof == 2
    with pytest.raises(SystemExit, match="--lengths must have 2 entries"):
        fit_params.main(["--data", str(data), "--out", str(out), "--lengths", "1.0"])
    with pytest.raises(SystemExit, match="data too short"):
        fit_params.main(["--data", str(data), "--out", str(out), "--windows", "100"])
    bad = write(tmp_path, t=m.t, q=m.q)  # (the same file name: written last)
    with pytest.raises(SystemExit, match="missing key 'tau'"):
        fit_params.main(["--data", str(bad), "--out", str(out)])


def test_fit_cli_with_a_urdf_arm_round_trips_to_urdf(tmp_path):
    from train import fit_params

    truth = tda.testing.random_spatial_chain(2, seed=4, damping=True)
    urdf = tmp_path / "arm.urdf"
    urdf.write_text(tda.to_urdf(truth))
    m = F.simulate_motion(truth, seconds=1.5, seed=2, amplitude=0.5)
    data = write(tmp_path, t=m.t, q=m.q, tau=m.tau)
    out, out_urdf = tmp_path / "p.json", tmp_path / "fitted.urdf"
    fit_params.main(["--data", str(data), "--out", str(out), "--urdf", str(urdf), "--end-link", "tip",
                     "--iters", "2", "--windows", "10", "--holdout", "0.2", "--substeps", "1",
                     "--out-urdf", str(out_urdf)])
    chain = F.load_chain(out)
    assert isinstance(chain, tda.SpatialChain) and chain.num_dof == 2
    back = tda.SpatialChain.from_urdf(str(out_urdf))
    q, qd = torch.randn(2, 3, 2, dtype=torch.float64)
    torch.testing.assert_close(back.forward_dynamics(q, qd), chain.forward_dynamics(q, qd))
    three = write(tmp_path, t=m.t, q=np.zeros((len(m.t), 3)), tau=np.zeros((len(m.t), 3)))
    with pytest.raises(SystemExit, match="has 2 joints .* but the data's q has 3 columns"):
        fit_params.main(["--data", str(three), "--out", str(out), "--urdf", str(urdf)])


def test_fit_rejects_a_mismatched_template():
    m = F.simulate_motion(truth_chain(), seconds=1.0, seed=1)
    with pytest.raises(ValueError, match="the chain has 3 joints but the data's q has 2 columns"):
        F.fit_chain(m, tda.testing.random_spatial_chain(3), log=None)
    with pytest.raises(ValueError, match="windows must be one or more increasing"):
        F.fit_chain(m, truth_chain(), windows=(20, 10), log=None)
    with pytest.raises(ValueError, match="compile must be True or False, got 'yes'"):
        F.fit_chain(m, truth_chain(), compile="yes", log=None)
    m.q[5, 1] = np.nan  # a Motion made by hand is checked like a file
    with pytest.raises(ValueError, match=r"q contains NaN or inf \(rows \[5\]\)"):
        F.fit_chain(m, truth_chain(), log=None)


def test_fits_mujoco_data_over_the_whole_configuration_space(monkeypatch):
    from torchdyn_arm.identification import ExcitationWarning, dynamics_errors, inertial_parameters

    monkeypatch.setenv("TORCHDYN_ARM_COMPILE", "1")  # the fit's default path: Levenberg-Marquardt on fused rollouts

    truth, m = tda.testing.pendulum_recording()  # the data of issue 13: MuJoCo, held torques, 1e-3 rad noise
    with pytest.warns(ExcitationWarning, match="d1"):  # the shoulder barely moves: its damping is not excited
        res = F.fit_planar_chain(m, [1.0, 0.8], log=None)
    qd_max = np.abs(np.diff(m.q, axis=0)).max(0) / m.dt
    err = dynamics_errors(truth, res.chain, truth, *tda.testing.whole_space(2, qd_max))
    # measured (Levenberg-Marquardt, 6 torque seeds): M 0.02-0.15 %, G 0.09-0.70 % at the worst q in [-π, π]²
    # (this seed: 0.05 %, 0.27 %), held-out second 0.0010-0.0042 rad RMS; 2-5 s
    assert err["mass_matrix"] < 0.01 and err["gravity"] < 0.01, err  # the targets
    assert res.holdout_rms < 0.005
    # the fit's own standard deviations are calibrated: every base parameter within 4 of them of the truth
    # (measured: 0.4-1.9 here)
    true_beta = res.base.of(inertial_parameters(truth))
    assert ((res.beta - true_beta).abs() < 4 * res.beta_std).all(), ((res.beta - true_beta) / res.beta_std)


def test_levenberg_marquardt_rejects_steps_that_cannot_be_simulated():
    """A Gauss-Newton step far out (here θ = 0.01 → 100) where the model raises is rejected, not fatal."""

    def residual(theta):
        if theta.abs().max() > 10:
            raise ValueError("overflow")
        return theta**2 - 2.0

    theta, loss = S.levenberg_marquardt(torch.tensor([0.01]), residual,
                                         lambda t, r: S.DenseNormal(2 * t[:, None], r), iters=100, lam=1e-12)
    assert abs(float(theta) - 2**0.5) < 1e-8 and loss < 1e-15


def test_levenberg_marquardt_jacobian_matches_forward_mode_ad():
    """The shooting Jacobian (central differences of the batched fused rollouts of all perturbed models) against
    exact forward-mode tangents through the integrator's implicit steps (the general code), column by column;
    the block elimination of its normal equations against the dense solve."""
    import torch.autograd.forward_ad as fwAD

    from torchdyn_arm.identification import PhysicalParameters

    truth, m = tda.testing.pendulum_recording(seconds=0.5)
    template = F.planar_guess([1.0, 0.8])
    physics = S.Physics(template, PhysicalParameters(template))
    q, tau = torch.as_tensor(m.q), torch.as_tensor(m.tau)
    seg = torch.arange(0, 30, 15)[:, None] + torch.arange(16)
    rollout = functools.partial(S.held_rollout, dt=m.dt)
    shoot = S.Shooting(physics, rollout, q[seg], tau[seg[:, :-1]], S.KernelRollout(template, m.dt, 2, False))
    general = S.Shooting(physics, rollout, q[seg], tau[seg[:, :-1]])
    theta = torch.cat([physics.vector(), torch.linspace(-1, 1, 4, dtype=torch.float64), q[seg[:, 0]].reshape(-1)])
    with torch.no_grad():
        J = shoot.jacobian(theta)
        r = shoot.residual(theta)
        torch.testing.assert_close(r, general.residual(theta), atol=1e-11, rtol=0)
        for lam in (1e-3, 1.0):
            torch.testing.assert_close(shoot.normal(theta, r).solve(lam), S.DenseNormal(J, r).solve(lam),
                                       atol=1e-9, rtol=1e-7)
    assert J.shape == (2 * 16 * 2, theta.numel())
    for j in [0, 3, 7, 12, physics.vector().numel() + 1, theta.numel() - 2]:
        with fwAD.dual_level():
            e = torch.zeros_like(theta)
            e[j] = 1.0
            exact = fwAD.unpack_dual(general.residual(fwAD.make_dual(theta, e))).tangent
        torch.testing.assert_close(J[:, j], exact, atol=1e-7 * (1 + exact.abs().max()), rtol=1e-6)
        assert exact.abs().max() > 1e-6, j


def spatial_arm(mass, com, inertia, damping):
    """A 3-dof arm: shoulder yaw (z), shoulder pitch (y), elbow pitch (y); links 0.1, 0.4 and 0.3 m along z."""
    ends = torch.tensor([[0, 0, 0.1], [0, 0, 0.4], [0, 0, 0.3]], dtype=torch.float64)
    return tda.SpatialChain(axes=[[0, 0, 1], [0, 1, 0], [0, 1, 0]], a=com, b=ends - com, mass=mass, inertia=inertia,
                            damping=damping)


@pytest.mark.slow
def test_fits_a_spatial_arm_tracking_a_designed_excitation(monkeypatch):
    from torchdyn_arm.identification import dynamics_errors

    monkeypatch.setenv("TORCHDYN_ARM_COMPILE", "1")  # the default path: Levenberg-Marquardt on compiled split kernels
    f64 = lambda x: torch.tensor(x, dtype=torch.float64)
    truth = spatial_arm(f64([2.0, 1.5, 0.8]), f64([[0.01, 0.0, 0.05], [0.02, 0.01, 0.22], [0.0, -0.01, 0.12]]),
                        0.2 * tda.testing.random_inertia(torch.Generator().manual_seed(3), 3), f64([0.1, 0.08, 0.05]))
    nominal = spatial_arm(f64([1.6, 1.8, 0.6]), f64([[0, 0, 0.05], [0, 0, 0.2], [0, 0, 0.15]]),
                          0.01 * torch.eye(3, dtype=torch.float64).expand(3, 3, 3), f64([0.05, 0.05, 0.05]))
    m = tda.testing.arm_recording(truth, nominal, harmonics=5, q_range=1.5, qd_max=3.0, tau_max=20.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # two off-diagonal inertia combinations are flagged as poorly excited
        res = F.fit_chain(m, nominal, log=None)
    qd_max = np.abs(np.diff(m.q, axis=0)).max(0) / m.dt
    data = dynamics_errors(truth, res.chain, truth, *tda.testing.workspace(m))
    whole = dynamics_errors(truth, res.chain, truth, *tda.testing.whole_space(3, qd_max))
    # measured (20 s at 100 Hz, 1e-3 rad noise; the fit ~15 s after ~150 s of compiling its kernels cold): M 0.021 %,
    # G 0.009 % over the data's workspace (target 2 %), M 0.022 %, G 0.012 % over [-π, π]³ (target 5 %), held-out
    # second 0.0026 rad RMS; the nominal guess was M 6.6 %, G 35 % off
    assert data["mass_matrix"] < 0.005 and data["gravity"] < 0.005, data
    assert whole["mass_matrix"] < 0.005 and whole["gravity"] < 0.005, whole
    assert res.holdout_rms < 0.01


def test_kernel_rollout_simulates_many_models_in_one_batch():
    """K spatial arms of one kinematics (a split DEL step) × W windows in one batch of the fused kernels, each
    against its own rollout on the general code."""
    c = tda.testing.random_spatial_chain(2, seed=0, damping=True)
    chains = [tda.SpatialChain(c.axes, c.a * (1 + k), c.a + c.b - c.a * (1 + k), c.mass * (1 + 0.5 * k),
                               c.inertia * (1 - 0.3 * k), rotations=c.rotations, base=c.base, gravity=c.gravity,
                               damping=c.damping * k) for k in range(3)]
    g = torch.Generator().manual_seed(0)
    q0, qd0 = torch.randn(2, 3, 2, 2, generator=g, dtype=torch.float64)  # (K, W, n)
    tau = torch.randn(2, 4, 2, generator=g, dtype=torch.float64)  # (W, L, n)
    Q, _ = S.KernelRollout(chains[0], 0.01, 2, False)(chains, q0, qd0, tau)
    assert Q.shape == (3, 2, 5, 2)
    far = S.KernelRollout(chains[0], 0.01, 2, False)(chains, q0, qd0, tau, shared=True)[0]  # the split step's
    torch.testing.assert_close(far, Q, atol=1e-12, rtol=0)  # fallback: models too far apart to share a Jacobian
    for k, chain in enumerate(chains):
        ref = S.held_rollout(chain, q0[k], qd0[k], tau, dt=0.01, compile=False)[0]
        torch.testing.assert_close(Q[k], ref, atol=1e-12, rtol=0)
    # a Jacobian's models (perturbations of the first) share the first one's Newton Jacobian: the same roots
    near = [tda.SpatialChain(c.axes, c.a, c.b, c.mass * (1 + 1e-5 * k), c.inertia, rotations=c.rotations, base=c.base,
                             gravity=c.gravity, damping=c.damping + 1e-5 * k) for k in range(3)]
    q0, qd0 = (x[:1] + 1e-5 * torch.arange(3.0)[:, None, None] for x in (q0, qd0))
    roll = S.KernelRollout(c, 0.01, 2, False)
    torch.testing.assert_close(roll(near, q0, qd0, tau, shared=True)[0], roll(near, q0, qd0, tau)[0], atol=1e-12,
                               rtol=0)


def test_fits_coulomb_friction_and_rotor_inertia(monkeypatch):
    """Data from a double pendulum with Coulomb friction (0.12, 0.08 N·m, 10-15 % of the torques) and rotor
    inertia, simulated by RK4 at 0.5 ms: without the joint models the fit is far off and warns; with them it
    recovers the friction, the dampings and the identifiable rotor inertia (the shoulder's adds to link 1's
    inertia about its joint, a base-parameter combination), and M and G to 1 %."""
    from torchdyn_arm.identification import dynamics_errors
    from torchdyn_arm.recordings import Motion

    monkeypatch.setenv("TORCHDYN_ARM_COMPILE", "1")
    base, _ = tda.testing.pendulum_recording()
    truth = tda.PlanarChain(base.a, base.b, base.mass, base.inertia, gravity=base.gravity, damping=base.damping,
                            friction=[0.12, 0.08], armature=[0.02, 0.01])
    tau = torch.as_tensor(tda.testing.held_torques(600, 2, hold=10, amplitude=2.0, seed=3))
    traj = tda.RK4(truth, 5e-4).rollout(torch.zeros(2), torch.zeros(2), tau.repeat_interleave(20, 0))
    q = traj.q[::20].numpy() + 1e-3 * np.random.default_rng(1).standard_normal((601, 2))
    m = Motion(np.arange(601) * 0.01, q, np.concatenate([tau.numpy(), tau.numpy()[-1:]]))
    space = tda.testing.whole_space(2, np.abs(np.diff(m.q, axis=0)).max(0) / m.dt)
    with pytest.warns(F.ModelMismatchWarning):
        plain = F.fit_planar_chain(m, [1.0, 0.8], log=None)
    err = dynamics_errors(truth, plain.chain, truth, *space)
    assert err["gravity"] > 0.05, err  # measured: M 2.8 %, G 20 %, loss 100 × the noise
    res = F.fit_planar_chain(m, [1.0, 0.8], friction=True, armature=True, log=None)
    err = dynamics_errors(truth, res.chain, truth, *space)
    # measured: M 0.55 %, G 0.6 %, friction 0.118 / 0.0797, dampings 0.062 / 0.020, a2 0.0108
    assert any(name.startswith("f1") for name in res.base.names) and "a2" in res.base.names
    assert err["mass_matrix"] < 0.01 and err["gravity"] < 0.01, err
    assert res.loss < 2e-6 and res.holdout_rms < 0.003
    torch.testing.assert_close(res.chain.friction, truth.friction, rtol=0.05, atol=0)
    torch.testing.assert_close(res.chain.damping, truth.damping, rtol=0.15, atol=0)
    assert abs(res.chain.armature[1] - 0.01) < 0.002
