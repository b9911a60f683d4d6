"""The batched RealAIGym robustness protocol against a step-by-step port of the lab's simulator and plant."""

import math

import numpy as np
import pytest
import torch
from lab_plant import L1, M1, M2, R1, R2, G, lab_rk4

from train import realaigym, robustness


def lab_simulation(controller, cases, i, limits, noise, dt, steps):
    """Run ``i`` of ``cases`` as the lab's ``Simulator.simulate`` runs it, with the batch's noise draws."""
    x, xs, taus = np.zeros(4), [np.zeros(4)], []
    lim, actuated = np.array(limits), (np.array(limits) != 0).astype(float)
    t = 0.0
    args = (cases.mass[i], cases.com[i], cases.inertia[i], cases.damping[i], cases.coulomb[i],
            cases.motor_inertia[i], actuated)
    for k in range(steps):
        n_delay = int(cases.delay[i] / dt) + 1
        meas = np.copy(xs[max(-n_delay, -len(xs))]) if n_delay > 1 else np.copy(x)
        meas[2:] += cases.velocity_noise[i] * noise[k, 0, i]
        u = controller(t, meas[None])[0]
        last = np.asarray(taus[-1]) if taus else np.zeros(2)
        nu = last + cases.response[i] * (u - last)
        nu = nu + cases.torque_noise[i] * actuated * noise[k, 1, i]
        nu = np.clip(nu, -lim, lim)
        index = int(t / dt)
        if index < cases.perturbation.shape[-1]:
            nu = nu + cases.perturbation[i, :, index]
        x = lab_rk4(x, nu, dt, *args)
        t += dt
        xs.append(x.copy())
        taus.append(nu)
    return x


def pumping(t, x):
    """A deterministic controller that reads the whole measured state: torques of a few N·m on both joints."""
    u = 4.0 * np.sin(6.0 * t) - 0.8 * x[:, 2:] - 2.0 * np.sin(x[:, :2])
    return u


def test_the_cases_are_the_labs_lists():
    cases = robustness.protocol_cases(seed=3)
    assert len(cases) == 722
    assert {t: int((cases.test == t).sum()) for t in robustness.TESTS} == {
        "model": 210, "measurement_noise": 210, "u_noise": 210, "u_responsiveness": 21, "delay": 21,
        "perturbation": 50}
    model = cases.select(cases.test == "model")
    np.testing.assert_allclose(model.mass[21:42, 0] * model.com[21:42, 0], np.linspace(0.75, 1.25, 21) * M1 * R1)
    np.testing.assert_allclose(model.motor_inertia[:21], np.linspace(0, 1e-4, 21))
    np.testing.assert_allclose(model.coulomb[189:, 1], np.linspace(-0.2, 0.2, 21))
    np.testing.assert_allclose(model.mass[126:147, 1], np.linspace(0.75, 1.25, 21) * M2)  # m2, with r2 fixed
    assert (model.com[126:147, 1] == R2).all()
    delay = cases.delay[cases.test == "delay"]
    np.testing.assert_allclose(delay, np.linspace(0, 0.04, 21))
    pert = cases.perturbation[cases.test == "perturbation"]
    assert pert.shape == (50, 2, 5000)
    t = np.arange(5000) * realaigym.DT
    for profile in pert[:5]:
        for joint in profile:  # three pulses per joint, each of 0.5-5 N·m, at least 1 s from the start
            peaks = [k for k in range(1, 4999) if abs(joint[k]) >= abs(joint[k - 1]) and abs(joint[k]) >
                     abs(joint[k + 1]) and abs(joint[k]) > 0.3]
            assert len(peaks) == 3 and all(0.45 < abs(joint[k]) < 5.1 and t[k] > 0.99 for k in peaks)
    assert (cases.perturbation[cases.test != "perturbation"] == 0).all()


def test_equivalent_chains_have_the_labs_dynamics_for_every_varied_model():
    cases = robustness.protocol_cases()
    model = cases.select(cases.test == "model")
    q = torch.rand(20, 2) * 2 * math.pi - math.pi
    c2, s1, s12 = torch.cos(q[:, 1]), torch.sin(q[:, 0]), torch.sin(q[:, 0] + q[:, 1])
    nonphysical = 0
    for chain, m, r, inertia in zip(robustness.plant_chains(model), model.mass, model.com, model.inertia,
                                    strict=True):
        nonphysical += inertia[1] < m[1] * r[1] ** 2 or inertia[0] < m[0] * r[0] ** 2
        k = m[1] * L1 * r[1]
        M = torch.stack([torch.stack([inertia[0] + inertia[1] + m[1] * L1**2 + 2 * k * c2, inertia[1] + k * c2], -1),
                         torch.stack([inertia[1] + k * c2, torch.full_like(c2, inertia[1])], -1)], -2)
        torch.testing.assert_close(chain.mass_matrix(q), M, atol=1e-12, rtol=0)
        grav = torch.stack([(m[0] * r[0] + m[1] * L1) * G * s1 + m[1] * G * r[1] * s12, m[1] * G * r[1] * s12], -1)
        torch.testing.assert_close(chain.gravity_forces(q), grav, atol=1e-12, rtol=0)
    assert nonphysical >= 5  # the regrouping was needed


@pytest.mark.parametrize("robot", ["acrobot", "pendubot"])
def test_batch_equals_the_labs_simulator_run_by_run(robot):
    cases = robustness.protocol_cases(seed=1)
    pick = np.concatenate([np.flatnonzero(cases.test == "model")[[0, 20, 41, 62, 83, 104, 125, 146, 160, 188, 209]],
                           np.flatnonzero(cases.test == "measurement_noise")[[205]],
                           np.flatnonzero(cases.test == "u_noise")[[209]],
                           np.flatnonzero(cases.test == "u_responsiveness")[[0, 20]],
                           np.flatnonzero(cases.test == "delay")[[3, 20]],
                           np.flatnonzero(cases.test == "perturbation")[[0]]])
    sub = cases.select(pick)
    sub.perturbation[-1, :, 30:60] = np.linspace(-3, 3, 30)  # a pulse inside the short horizon, on both joints
    dt, t_final, seed = realaigym.DT, 0.3, 5
    final = robustness.simulate(pumping, sub, robot, seed=seed, t_final=t_final)
    steps = len(robustness._times(dt, t_final))
    rng = np.random.default_rng(seed)
    noise = np.stack([rng.standard_normal((2, len(sub), 2)) for _ in range(steps)])
    limits = robustness.applied_limits(robot)
    for i in range(len(sub)):
        np.testing.assert_allclose(final[i], lab_simulation(pumping, sub, i, limits, noise, dt, steps),
                                   rtol=0, atol=1e-9)
    assert np.abs(final[:, :2]).max() > 0.1  # the runs moved


def test_success_wraps_angles_as_the_lab_does():
    final = np.array([[math.pi, 0, 0, 0], [-math.pi + 0.3, 0.3, 0.9, -0.9], [3 * math.pi, 2 * math.pi - 0.1, 0, 0],
                      [math.pi, 0, 1.0, 0], [math.pi + 0.36, 0, 0, 0], [0, 0, 0, 0], [np.inf, 0, 0, 0]])
    assert robustness.success(final).tolist() == [True, True, True, False, False, False, False]


def test_scores_by_hand():
    cases = robustness.protocol_cases()
    ok = np.ones(len(cases), dtype=bool)
    assert robustness.scores(cases, ok) == {**{t: 1.0 for t in robustness.TESTS}, "robustness": 1.0}
    noise = np.flatnonzero(cases.test == "u_noise")
    ok[noise[:5]] = False  # value 0: 5 of 10 runs succeed, which is not a majority
    ok[noise[10:14]] = False  # value 1: 6 of 10 do
    ok[np.flatnonzero(cases.test == "delay")[-3:]] = False
    ok[np.flatnonzero(cases.test == "model")[:21]] = False  # every motor inertia
    s = robustness.scores(cases, ok)
    assert s["u_noise"] == pytest.approx(20 / 21) and s["delay"] == pytest.approx(18 / 21)
    assert s["model"] == pytest.approx(189 / 210) and s["measurement_noise"] == 1.0
    assert s["robustness"] == pytest.approx((20 / 21 + 18 / 21 + 189 / 210 + 3) / 6)


def test_bad_inputs_are_clear_errors():
    cases = robustness.protocol_cases()
    with pytest.raises(ValueError, match="robot must be 'acrobot' or 'pendubot', got 'cartpole'"):
        robustness.simulate(pumping, cases.select([0]), "cartpole")
    with pytest.raises(ValueError, match="cases must hold at least one run"):
        robustness.simulate(pumping, cases.select([]), "acrobot")


def test_cli_scores_a_training_run(tmp_path, float32_default):
    import json

    from train import robustness, sac

    out = tmp_path / "pendubot"
    sac.main(["--timesteps", "100", "--out", str(out), "--actuation", "pendubot", "--num-envs", "4",
              "--max-episode-steps", "10", "--eval-every", "40", "--eval-episodes", "2", "--no-progress",
              "--no-compile"])
    scores = robustness.main([str(out), "--seconds", "0.05"])
    saved = json.loads((out / "robustness.json").read_text())
    assert saved["robot"] == "pendubot" and saved["scores"] == scores and len(saved["runs"]) == 722
    assert (out / "robustness.png").stat().st_size > 10_000
    assert set(scores) == {*robustness.TESTS, "robustness"} and all(0 <= v <= 1 for v in scores.values())
    assert scores["robustness"] == 0.0  # 50 ms from hanging down is not a swing-up


def test_cli_scores_shipped_and_tvlqr_controllers(tmp_path):
    import json

    from torchdyn_arm.control import load_controller
    from train import robustness

    scores = robustness.main(["realaigym-pendubot", "--seconds", "0.05", "--out", str(tmp_path / "shipped")])
    saved = json.loads((tmp_path / "shipped" / "robustness.json").read_text())
    assert saved["robot"] == "pendubot" and saved["scores"] == scores
    run = tmp_path / "tvlqr"  # what python -m train.tvlqr writes: the run is its controller.npz
    run.mkdir()
    load_controller("realaigym-acrobot").save(run / "controller.npz")
    assert load_controller(run).observer is not None
    robustness.main([str(run), "--seconds", "0.05"])
    assert json.loads((run / "robustness.json").read_text())["robot"] == "acrobot"
    with pytest.raises(SystemExit):
        robustness.main(["realaigym-cartpole", "--seconds", "0.05"])
