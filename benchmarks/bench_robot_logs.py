"""Fitting logs like a real robot's: friction and rotor inertia identified, against the fit without them and
classical least squares with friction and rotor-inertia columns (Gautier–Khalil / Swevers style).

Truth: the reference double pendulum (``testing.pendulum_recording``'s) with Coulomb friction 0.12 and 0.08 N·m
(smoothed over 0.01 rad/s) and rotor inertia 0.03 and 0.01 kg·m² (about 5 % of the links' inertia about the
shoulder). Recordings: MuJoCo (RK4 at 0.5 ms; armature and damping MuJoCo's own, the smoothed friction applied
through ``qfrc_applied``) sampled at jittered intervals of 2–6 ms (``testing.jittered_log``), angles with 1e-3
rad noise and quantized by a 14-bit encoder, velocities differenced from those angles as a logger does,
measured torques with 0.01 N·m noise. The fit gets 10 s of random torques (±2 N·m held 0.1 s); the test
recordings are ones it never saw: another 10 s of random torques, and a swing-up (an energy-pumping torque
that drives both joints through full turns, up to about twice the training speeds).

Figures: M and G worst relative error over q ∈ [-π, π]² (q̇ within the training range; M with the rotors);
friction and the elbow's rotor inertia relative to the truth (the shoulder's rotor only shows together with
link 1's inertia about that joint); the held-out prediction RMS over 0.25 s windows simulated from the
measured state (Savitzky–Golay angle and velocity) with the measured torques (RK4 at 1 ms), on each test
recording. Least squares uses Savitzky–Golay derivatives of half-width 8, 15 and 25 (32–100 ms); it is
simulated from its base parameters directly (``M`` and the forces from the regressor), since an estimate
need not be a physical body.

``--arm``: a 3-joint spatial arm (:func:`arm_chains`: base yaw, shoulder and elbow pitch, with damping, Coulomb
friction and rotor inertia) driven by fast random torques (±1, ±4 and ±0.6 N·m held 0.1 s: the shoulder goes
over the top, the elbow turns through full revolutions at up to ~16 rad/s), logged the same way; held out:
another 10 s of random torques and a velocity-pumping motion (up to ~25 rad/s, faster than the training data).
M and G errors over the training workspace and over [-π, π]³; the elbow's rotor error (the base's rotor is
lumped with link 1's inertia about the vertical axis, the shoulder's with link 2's about its pitch axis: each
pair only enters ``M`` as a sum).

Run: ``python benchmarks/bench_robot_logs.py [--arm]`` (2 threads; the fits' kernels compile once per machine
first).
"""

from __future__ import annotations

import json
import sys
import time
import warnings
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import setup_threads, table  # noqa: E402

import torchdyn_arm as tda  # noqa: E402
from torchdyn_arm import fitting as F  # noqa: E402
from torchdyn_arm import identification as ident  # noqa: E402
from torchdyn_arm import recordings  # noqa: E402

OUT = Path(__file__).resolve().parent / "out"
RATE = 250.0  # Hz: the jittered logs' median interval (4 ms) is the grid they are resampled onto
WINDOW = 0.25  # s of each held-out prediction
JOINTS = ("armature", "friction")


def truth_chain():
    base, _ = tda.testing.pendulum_recording()
    return tda.PlanarChain(base.a, base.b, base.mass, base.inertia, gravity=base.gravity, damping=base.damping,
                           friction=[0.12, 0.08], armature=[0.03, 0.01])


def log(truth, tau, seconds: float, seed: int):
    """A jittered robot log of ``truth`` under ``tau`` (an array held per sample, or a controller)."""
    steps = round(seconds * RATE)
    raw = tda.testing.jittered_log(truth, tau, steps=steps, noise=1e-3, resolution=2 * np.pi / 2**14, seed=seed)
    raw["tau"] = raw["tau"] + 0.01 * np.random.default_rng(seed + 100).standard_normal(raw["tau"].shape)
    return recordings.load_motion(raw, rate=RATE)


def pumping(k, q, qd):
    """A swing-up: torque along each joint's velocity, saturated (energy pumping), more on the shoulder."""
    return np.array([1.2, 0.3]) * np.tanh(qd / 0.5) + np.where(np.abs(qd) < 1e-3, 0.5, 0.0)


def rk4_from_regressor(template, pi, q0, qd0, tau, dt, substeps=4):
    """Rollouts of the model ``π`` (with :data:`JOINTS`) from the regressor alone: ``M(q) e_j = Y(q, 0, e_j) π -
    Y(q, 0, 0) π``, forces ``Y(q, q̇, 0) π``. ``q0, qd0 (W, n)``, ``tau (W, L, n)`` → angles ``(W, L + 1, n)``."""
    n = template.num_dof
    eye = torch.eye(n, dtype=torch.float64)

    def acc(q, qd, u):
        z = torch.zeros_like(q)
        Y0 = ident.regressor(template, q, z, z, JOINTS)
        Ye = ident.regressor(template, q.unsqueeze(-2).expand(*q.shape[:-1], n, n), torch.zeros_like(eye).expand(
            *q.shape[:-1], n, n), eye.expand(*q.shape[:-1], n, n), JOINTS) - Y0.unsqueeze(-3)
        M = (Ye @ pi).transpose(-1, -2)
        h = ident.regressor(template, q, qd, z, JOINTS) @ pi
        return torch.linalg.solve(M, (u - h).unsqueeze(-1)).squeeze(-1)

    h = dt / substeps
    q, v, qs = q0, qd0, [q0]
    for k in range(tau.shape[1]):
        u = tau[:, k]
        for _ in range(substeps):
            a1 = acc(q, v, u)
            v2 = v + 0.5 * h * a1
            a2 = acc(q + 0.5 * h * v, v2, u)
            v3 = v + 0.5 * h * a2
            a3 = acc(q + 0.5 * h * v2, v3, u)
            v4 = v + h * a3
            a4 = acc(q + h * v3, v4, u)
            q, v = q + h / 6 * (v + 2 * v2 + 2 * v3 + v4), v + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
        qs.append(q)
    return torch.stack(qs, 1)


def held_out_rms(simulate, motion):
    """RMS angle error over 0.25 s windows (every other window) of a test recording, each simulated from its
    measured start state with the measured torques: the angles and velocities a Savitzky–Golay filter
    (half-width 8) gives at the window's start (the logged velocities, differenced from two noisy angles 4 ms
    apart, are too noisy for a 0.25 s prediction: ~0.35 rad/s)."""
    L = round(WINDOW / motion.dt)
    starts = np.arange(8, len(motion.t) - L - 1, 2 * L)
    q, qd, _ = (torch.as_tensor(x) for x in F._derivatives(motion.q, motion.dt, 8))
    tau = torch.as_tensor(motion.tau)
    seg = torch.as_tensor(starts)[:, None] + torch.arange(L)
    try:
        pred = simulate(q[starts], qd[starts], tau[seg])
    except ValueError:  # a model whose simulation leaves the finite numbers (least squares need not be physical)
        return float("inf")
    true = torch.as_tensor(motion.q)[torch.as_tensor(starts)[:, None] + torch.arange(L + 1)]
    return float(torch.sqrt(((pred - true) ** 2).mean()))


def chain_simulator(chain, dt):
    def simulate(q0, qd0, tau):
        with torch.no_grad():
            return tda.RK4(chain, dt / 4).rollout(q0, qd0, tau.repeat_interleave(4, 1)).q[:, ::4]
    return simulate


def least_squares(template, motion, half: int):
    """Inverse-dynamics least squares with rotor and friction columns on Savitzky–Golay derivatives of
    half-width ``half``: ``(π (full, min-norm), wall s)``."""
    t0 = time.perf_counter()
    _, qd, qdd = (torch.as_tensor(x) for x in F._derivatives(motion.q, motion.dt, half))
    tau = torch.as_tensor(F._derivatives(motion.tau, motion.dt, half)[0])
    base = ident.base_parameters(template, joints=JOINTS)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ls = ident.least_squares(template, torch.as_tensor(motion.q), qd, qdd, tau, base)
    pi = torch.zeros(len(ident.parameter_names(template, JOINTS)), dtype=torch.float64)
    pi[base.independent] = ls.beta  # Y π = Y_b β
    return pi, time.perf_counter() - t0


class Case(NamedTuple):
    """One benchmark robot: the truth, the user's template, the training log and the held-out ones, which rotor
    inertias are identifiable (a rotor whose joint axis only one link's inertia turns about is lumped with that
    inertia) and the states the M and G errors are taken over."""

    name: str
    truth: object
    template: object
    train: object
    tests: dict
    rotors: list
    spaces: dict


def pendulum_case() -> Case:
    truth = truth_chain()
    train = log(truth, tda.testing.held_torques(round(10 * RATE), 2, hold=25, amplitude=2.0, seed=3), 10.0, 1)
    tests = {"random torques": log(truth, tda.testing.held_torques(round(10 * RATE), 2, hold=25, amplitude=2.0,
                                                                   seed=11), 10.0, 2),
             "swing-up": log(truth, pumping, 6.0, 3)}
    t = F.planar_guess([1.0, 0.8], gravity=9.81)
    template = tda.PlanarChain(t.a, t.b, t.mass, t.inertia, gravity=t.gravity, damping=t.damping,
                               friction_velocity=truth.friction_velocity)
    return Case("double pendulum", truth, template, train, tests, [1],
                {"whole space": tda.testing.whole_space(2, np.abs(train.qd).max(0))})


def arm_chains():
    """``(truth, template)``: a 3-joint arm (axes z-y-y: base yaw, shoulder and elbow pitch; links 0.1, 0.35 and
    0.3 m; 2.5, 1.6 and 0.8 kg with COMs off the link axes and random inertias) with damping, Coulomb friction
    (0.3, 0.25, 0.1 N·m) and rotor inertia (0.04, 0.03, 0.01 kg·m²), and the guess a user starts from: masses
    15-25 % off, COMs at the link midpoints, small isotropic inertias, uniform damping, no friction or rotors."""
    f64 = lambda x: torch.tensor(x, dtype=torch.float64)
    z, y = [0, 0, 1], [0, 1, 0]
    ends = f64([[0, 0, 0.1], [0, 0, 0.35], [0, 0, 0.3]])
    off = 0.015 * torch.randn(3, 3, generator=torch.Generator().manual_seed(5), dtype=torch.float64)
    truth = tda.SpatialChain(axes=[z, y, y], a=ends * f64([0.5, 0.55, 0.45])[:, None] + off,
                             b=ends - (ends * f64([0.5, 0.55, 0.45])[:, None] + off), mass=f64([2.5, 1.6, 0.8]),
                             inertia=0.02 * tda.testing.random_inertia(torch.Generator().manual_seed(4), 3),
                             damping=f64([0.08, 0.06, 0.03]), friction=f64([0.3, 0.25, 0.1]),
                             armature=f64([0.04, 0.03, 0.01]), friction_velocity=0.01)
    template = tda.SpatialChain(axes=[z, y, y], a=ends * 0.5, b=ends * 0.5, mass=f64([2.0, 2.0, 0.6]),
                                inertia=0.005 * torch.eye(3, dtype=torch.float64).expand(3, 3, 3),
                                damping=f64([0.05] * 3), friction_velocity=0.01)
    return truth, template


def arm_pumping(k, q, qd):
    """A fast motion the fit never saw: torque along each joint's velocity, saturated, strongest at the base."""
    return np.array([0.5, 1.5, 0.25]) * np.tanh(qd / 0.5) + np.where(np.abs(qd) < 1e-3, 0.3, 0.0)


def arm_case() -> Case:
    truth, template = arm_chains()
    amp = np.array([1.0, 4.0, 0.6])  # N·m: the shoulder also fights gravity (about 4 N·m outstretched)
    held = lambda seed: tda.testing.held_torques(round(10 * RATE), 3, hold=25, amplitude=1.0, seed=seed) * amp
    train = log(truth, held(5), 10.0, 4)
    tests = {"random torques": log(truth, held(13), 10.0, 5), "pumping": log(truth, arm_pumping, 6.0, 6)}
    return Case("3-joint arm", truth, template, train, tests, [2],
                {"workspace": tda.testing.workspace(train), "whole space":
                 tda.testing.whole_space(3, np.abs(train.qd).max(0))})


def main(argv=None):
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--arm", action="store_true", help="the 3-joint spatial arm instead of the double pendulum")
    args = ap.parse_args(argv)
    setup_threads(2)
    case = arm_case() if args.arm else pendulum_case()
    truth, template, train, tests = case.truth, case.template, case.train, case.tests
    speeds = {k: np.abs(m.qd).max(0).round(1).tolist() for k, m in {"train": train, **tests}.items()}
    print(f"{case.name}: recorded speeds (rad/s, per joint): {speeds}")
    true_pi = ident.inertial_parameters(truth, JOINTS)
    n = truth.num_dof
    rows = []

    def report(label, model_pi, simulate, wall):
        errs = [ident.dynamics_errors(truth, model_pi, true_pi, *space, joints=JOINTS)
                for space in case.spaces.values()]
        f = model_pi[-n:]
        a = model_pi[-2 * n:-n]
        ferr = float(((f - truth.friction).abs() / truth.friction).max())
        aerr = float(max(abs(a[j] - truth.armature[j]) / truth.armature[j] for j in case.rotors))
        rms = [held_out_rms(simulate, m) for m in tests.values()]
        rows.append((label, *(e[k] for e in errs for k in ("mass_matrix", "gravity")), ferr, aerr, *rms, wall))

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        F.fit_chain(train, template, iters=1, windows=(10,), log=None)  # compiles the kernels, if needed
        for label, on in (("VI fit, damping only", False), ("VI fit, friction + rotor inertia", True)):
            res = F.fit_chain(train, template, friction=on, armature=on, log=None)
            report(label, ident.inertial_parameters(res.chain, JOINTS).detach(),
                   chain_simulator(res.chain, train.dt), res.wall_time)
    for half in (8, 15, 25):  # the filter a user would tune: 32, 60 and 100 ms at 250 Hz
        pi, wall = least_squares(template, train, half)
        report(f"least squares, friction + rotor columns (SG ±{half})", pi,
               lambda q0, qd0, tau, pi=pi: rk4_from_regressor(template, pi, q0, qd0, tau, train.dt), wall)
    report("truth", true_pi, chain_simulator(truth, train.dt), 0.0)
    rotors = ", ".join(f"a{j + 1}" for j in case.rotors)
    head = ("method", *(f"{x} ({k})" for k in case.spaces for x in ("M", "G")), "friction (worst)",
            f"rotor {rotors} (worst)", *(f"held-out {WINDOW} s RMS, {k} (rad)" for k in tests), "wall (s)")
    e = 2 * len(case.spaces) + 2
    print(table([(r[0], *(f"{100 * v:.3g} %" for v in r[1:e + 1]), *(f"{v:.2e}" for v in r[e + 1:-1]),
                  f"{r[-1]:.1f}") for r in rows], list(head)))
    OUT.mkdir(exist_ok=True)
    name = "robot_logs_arm.json" if args.arm else "robot_logs.json"
    (OUT / name).write_text(json.dumps({"speeds": speeds, "rows": [dict(zip(head, r, strict=True)) for r in rows]},
                                       indent=2))


if __name__ == "__main__":
    main()
