"""Model fitting against the classical anchor: linear least-squares identification (inverse dynamics on
filtered derivatives, ``τ = Y_b β``) beside the variational-integrator shooting fit, on the same recordings.

Data: ``torchdyn_arm.testing.pendulum_recording`` (MuJoCo RK4 at 1 ms, a damped double pendulum the fit has not
seen, 6 s at 100 Hz, random torques held 0.1 s), noise-free and with 1e-3 rad angle noise, position-only.
Errors: worst point over q ∈ [-π, π]² (q̇ within the recorded range) of |ΔX| / max(|X|, 1), X = M, G, C + G;
base parameters: the median relative error, and the worst one without the two dampings (the shoulder's
barely moves in this recording: every method gets d1 wrong, and the fit warns about it). Least squares uses
Savitzky–Golay derivatives of half-width 3 and 8 samples (the filter a user would tune). The VI fit with both
of its optimizers (``fit_chain(method=...)``); the first fit's time includes loading the compiled kernels.
2 threads.

``--arm``: the 7-joint arm instead (``testing.seven_joint_arm``, 20 s of a designed excitation tracked in MuJoCo,
1e-3 rad noise: ``testing.arm_recording``), errors over the recording's workspace and over [-π, π]⁷; least
squares with half-widths 3, 8 and 15 beside the default Levenberg–Marquardt fit (its
kernels compile once per machine, ~6 minutes, before the fit: the wall time is the fit's).
Run: ``python benchmarks/bench_fitting.py [--quick | --arm]``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import setup_threads, table  # noqa: E402

import torchdyn_arm as tda  # noqa: E402
from torchdyn_arm import fitting as F  # noqa: E402
from torchdyn_arm import identification as ident  # noqa: E402

OUT = Path(__file__).resolve().parent / "out"


def errors(truth, pi, motion, base):
    qd_max = np.abs(np.diff(motion.q, axis=0)).max(0) / motion.dt
    e = ident.dynamics_errors(truth, pi, truth, *tda.testing.whole_space(2, qd_max))
    bt = base.of(ident.inertial_parameters(truth))
    full = pi if isinstance(pi, torch.Tensor) else ident.inertial_parameters(pi).detach()
    rel = (base.of(full) - bt).abs() / bt.abs()
    e["base (median)"] = float(rel.median())
    e["base, excited (worst)"] = float(rel[:-2].max())  # the shoulder damping d1 is barely excited here
    return e


def least_squares(truth, m, half, base):
    """Inverse-dynamics least squares on Savitzky–Golay derivatives: ``(π with the base parameters, wall s)``."""
    t0 = time.perf_counter()
    q = torch.as_tensor(m.q)
    _, qd, qdd = (torch.as_tensor(x) for x in F._derivatives(m.q, m.dt, half))
    tau = torch.as_tensor(F._derivatives(m.tau, m.dt, half)[0])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ls = ident.least_squares(truth, q, qd, qdd, tau, base)
    pi = torch.zeros(len(ident.parameter_names(truth)), dtype=torch.float64)
    pi[base.independent] = ls.beta  # Y π = Y_b β: least squares need not give a physical body
    return pi, time.perf_counter() - t0


def arm(quick: bool):
    """The 7-joint arm: least squares and the VI fit, M and G over the workspace and the whole space."""
    truth, nominal = tda.testing.seven_joint_arm()
    m = tda.testing.arm_recording(truth, nominal)
    base = ident.base_parameters(truth)
    qd_max = np.abs(np.diff(m.q, axis=0)).max(0) / m.dt
    spaces = (tda.testing.workspace(m), tda.testing.whole_space(7, qd_max))

    def errs(model):
        e = [ident.dynamics_errors(truth, model, truth, *x) for x in spaces]
        return [e[i][k] for i in (0, 1) for k in ("mass_matrix", "gravity")]

    rows = [("nominal guess", *errs(nominal), 0.0, float("nan"))]
    for half in (3, 8, 15):
        pi, wall = least_squares(truth, m, half, base)
        rows.append((f"least squares (SG ±{half})", *errs(pi), wall, float("nan")))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        F.fit_chain(m, nominal, iters=1, windows=(10,), log=None)  # compiles the kernels, if needed
        res = F.fit_chain(m, nominal, log=None, **({"iters": 3} if quick else {}))
    rows.append(("VI fit, Levenberg-Marquardt", *errs(res.chain), res.wall_time, res.holdout_rms))
    head = ("method", "M (workspace)", "G (workspace)", "M (whole space)", "G (whole space)", "wall (s)",
            "held-out 1 s RMS (rad)")
    print(table([(r[0], *(f"{100 * v:.3g} %" for v in r[1:5]), f"{r[5]:.1f}", f"{r[6]:.3g}") for r in rows],
                list(head)))
    OUT.mkdir(exist_ok=True)
    (OUT / "fitting_arm.json").write_text(json.dumps([dict(zip(head, r, strict=True)) for r in rows], indent=2))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="one noise level, fewer iterations (a smoke run)")
    ap.add_argument("--arm", action="store_true", help="the 7-joint arm instead of the double pendulum")
    args = ap.parse_args(argv)
    setup_threads(2)
    if args.arm:
        return arm(args.quick)
    rows, out = [], {}
    for noise in ([1e-3] if args.quick else [0.0, 1e-3]):
        truth, m = tda.testing.pendulum_recording(noise=noise)
        base = ident.base_parameters(truth)
        for half in (3, 8):
            pi, wall = least_squares(truth, m, half, base)
            rows.append((f"{noise:g}", f"least squares (SG ±{half})", *errors(truth, pi, m, base).values(), wall))
        for method, label in (("lm", "VI fit, Levenberg-Marquardt (default)"), ("lbfgs", "VI fit, L-BFGS")):
            t0 = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                res = F.fit_planar_chain(m, [1.0, 0.8], log=None, method=method,
                                         **({"iters": 10} if args.quick else {}))
            rows.append((f"{noise:g}", label, *errors(truth, res.chain, m, base).values(), time.perf_counter() - t0))
    head = ("noise (rad)", "method", "M", "G", "C + G", "base (median)", "base w/o damping (worst)", "wall (s)")
    fmt = [(r[0], r[1], *(f"{100 * v:.3g} %" for v in r[2:7]), f"{r[7]:.2f}") for r in rows]
    print(table(fmt, list(head)))
    out = [dict(zip(head, r, strict=True)) for r in rows]
    OUT.mkdir(exist_ok=True)
    (OUT / "fitting.json").write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
