"""Fit a chain to recorded motion: ``python -m train.fit_params --data FILE [FILE ...] --out PARAMS.json``.

Each FILE is a recording, ``.npz`` with ``t`` (T,) s, ``q`` (T, n) rad (possibly noisy), ``tau`` (T, n) N·m held
over each interval and optionally measured velocities ``qd``, or a CSV with the columns ``t, q1..qn, tau1..taun``
(optionally ``qd1..qdn``). Jittered timestamps are put on a uniform grid (``--rate``, ``--max-gap``:
``torchdyn_arm.recordings``); several recordings are fitted together, each cut into its own windows. The chain's
kinematics come from one of

- ``--urdf robot.urdf [--end-link L]``: a URDF arm (its inertials are the initial guess);
- ``--chain C.json``: a chain saved by ``torchdyn_arm.fitting.save_chain`` (planar or spatial);
- ``--lengths l1 l2 ...`` (default 1 m each): a planar chain hanging along -y at q = 0.

Masses, COMs, inertias (physically consistent at every iterate) and joint damping are fitted through
variational-integrator rollouts (``torchdyn_arm.fitting.fit_chain``). PARAMS.json loads back with
``torchdyn_arm.load_chain`` and records the fit's loss, its held-out prediction error and the identifiable base
parameters with their standard deviations; ``--out-urdf F.urdf`` also writes the fitted chain as a URDF.
"""

from __future__ import annotations

import argparse
import math
import sys
import warnings
from pathlib import Path

import torch


def _template(args, n: int):
    """The chain whose kinematics and initial inertials the fit starts from (``ValueError`` on a mismatch)."""
    from torchdyn_arm import SpatialChain, fitting

    if args.urdf is not None:
        chain = SpatialChain.from_urdf(args.urdf, end_link=args.end_link)
    elif args.chain is not None:
        chain = fitting.load_chain(args.chain)
    else:
        return fitting.planar_guess(args.lengths or [1.0] * n, n, args.gravity, name="--lengths")
    if chain.num_dof != n:
        source = args.urdf or args.chain
        raise ValueError(f"{source} has {chain.num_dof} joints (to {args.end_link or 'its leaf'}) but the data's q "
                         f"has {n} columns")
    return chain


def _integer(text: str, flag: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise ValueError(f"{flag} must be an integer or 'auto', got {text!r}") from None


def main(argv=None) -> dict:
    from torchdyn_arm import SpatialChain, fitting, recordings, to_urdf
    from torchdyn_arm.identification import ExcitationWarning

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, nargs="+", help="recordings: .npz with t, q, tau (and optionally qd) "
                    "or .csv with columns t, q1..qn, tau1..taun (and optionally qd1..qdn)")
    ap.add_argument("--rate", type=float, default=None, help="resample the recordings at this rate, Hz (default: "
                    "their own where uniform, else one over the median interval)")
    ap.add_argument("--max-gap", type=float, default=None, help="longest sample interval accepted, s (default: "
                    "five median intervals)")
    ap.add_argument("--out", required=True, help="output JSON")
    src = ap.add_mutually_exclusive_group()
    src.add_argument("--urdf", default=None, help="URDF of the arm (kinematics and initial inertials)")
    src.add_argument("--chain", default=None, help="chain JSON (save_chain) as the template")
    src.add_argument("--lengths", type=float, nargs="+", default=None, help="planar link lengths, m (default 1)")
    ap.add_argument("--end-link", default=None, help="URDF link the chain ends at (default: the only leaf)")
    ap.add_argument("--gravity", type=float, default=9.81, help="planar chains: gravity along -y, m/s²")
    ap.add_argument("--windows", type=int, nargs="+", default=None,
                    help="shooting window lengths (samples) of the successive stages (default: 0.1, 0.25, 0.5 and "
                         "1 s of samples for lm, the first three for lbfgs: 10 25 50 100 at 100 Hz)")
    ap.add_argument("--iters", type=int, default=None, help="optimizer iterations per stage (default: 30 for lm, "
                    "60 for lbfgs)")
    ap.add_argument("--method", choices=["lm", "lbfgs"], default=None,
                    help="Levenberg-Marquardt or L-BFGS (default: lm on the compiled fused DEL kernels; lbfgs "
                         "with --no-compile or no compiler; see fit_chain)")
    ap.add_argument("--no-compile", action="store_true",
                    help="do not compile the fused kernels (a 7-joint arm's take ~7 minutes, once per machine): "
                         "L-BFGS on the general code")
    ap.add_argument("--substeps", default="auto", help="integrator steps per data sample, or 'auto' (default: the "
                    "fewest of 2, 4, 8, 16 whose integration error stays below the angle noise)")
    ap.add_argument("--torque-offset", action="store_true",
                    help="also fit a constant torque offset per joint (a torque sensor's bias), N·m")
    ap.add_argument("--friction", action="store_true",
                    help="also fit each joint's Coulomb friction, N·m (smoothed: f tanh(qd / v_s))")
    ap.add_argument("--armature", action="store_true", help="also fit each joint's rotor inertia, kg·m²")
    ap.add_argument("--holdout", type=float, default=1.0, help="seconds kept out of the fit for prediction")
    ap.add_argument("--out-urdf", default=None, help="also write the fitted chain as a URDF (spatial chains)")
    args = ap.parse_args(argv)
    torch.set_num_threads(2)
    for flag, path in (("--out", args.out), ("--out-urdf", args.out_urdf)):
        out_dir = Path(path).resolve().parent if path else None
        if out_dir is not None and not out_dir.is_dir():  # checked before the fit, not after minutes of it
            sys.exit(f"error: {flag} {path}: directory {out_dir} does not exist")
    if args.end_link is not None and args.urdf is None:
        sys.exit("error: --end-link needs --urdf")
    try:
        motions = recordings.load_motions(args.data, rate=args.rate, max_gap=args.max_gap)
        if args.substeps != "auto":
            args.substeps = _integer(args.substeps, "--substeps")
        fitting.check_fit_settings(windows=args.windows, iters=args.iters, holdout=args.holdout,
                                   substeps=2 if args.substeps == "auto" else args.substeps, gravity=args.gravity)
        widths = {m.q.shape[1] for m in motions}
        if len(widths) > 1:
            raise ValueError(f"the recordings have different joint counts: {[m.q.shape[1] for m in motions]}")
        template = _template(args, motions[0].q.shape[1])
    except ValueError as e:
        sys.exit(f"error: {e}")
    if args.out_urdf and not isinstance(template, SpatialChain):
        sys.exit("error: --out-urdf needs a spatial chain (--urdf or a SpatialChain --chain)")
    n = motions[0].q.shape[1]
    samples = sum(m.q.shape[0] for m in motions)
    print(f"fitting a {n}-joint {type(template).__name__} to {samples} samples at {1 / motions[0].dt:.0f} Hz "
          f"({len(motions)} recording{'s' if len(motions) > 1 else ''})")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ExcitationWarning)
        warnings.simplefilter("always", fitting.ModelMismatchWarning)
        try:
            res = fitting.fit_chain(motions, template, windows=args.windows and tuple(args.windows),
                                    iters=args.iters, holdout=args.holdout, substeps=args.substeps,
                                    method=args.method, compile=not args.no_compile, offsets=args.torque_offset,
                                    friction=args.friction, armature=args.armature)
        except ValueError as e:
            sys.exit(f"error: {e}")
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    base = {name: {"value": float(b), "std": float(s) if math.isfinite(s) else None}  # None: at a bound
            for name, b, s in zip(res.base.names, res.beta, res.beta_std, strict=True)}
    fit = {"loss_rad2": res.loss, "noise_rad2": res.noise if math.isfinite(res.noise) else None,
           "substeps": res.substeps,
           "holdout_rms_rad": res.holdout_rms, "holdout_s": args.holdout, "recordings": args.data,
           "torque_offset_Nm": None if res.torque_offset is None else res.torque_offset.tolist(),
           "torque_offset_std_Nm": None if res.torque_offset_std is None else res.torque_offset_std.tolist(),
           "wall_time_s": round(res.wall_time, 1), "base_parameters": base, "unexcited": res.unexcited,
           "identifiable": "joint-space data determine only the base parameters (independent combinations of "
                           "the links' masses, first moments and inertias, and the dampings); the individual "
                           "masses, COMs and inertias are one physically consistent choice among many"}
    fitting.save_chain(res.chain, args.out, fit=fit)
    if args.out_urdf:
        Path(args.out_urdf).write_text(to_urdf(res.chain))
    print(f"loss {res.loss:.3e} rad², held-out RMS {res.holdout_rms:.4f} rad, {res.wall_time:.0f} s -> {args.out}")
    return fit


if __name__ == "__main__":
    main()
