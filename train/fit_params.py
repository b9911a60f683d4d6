"""Fit a chain to recorded motion: ``python -m train.fit_params --data FILE.npz --out PARAMS.json``.

FILE.npz holds ``t`` (T,) s, ``q`` (T, n) rad (possibly noisy), ``tau`` (T, n) N·m held over each interval and
optionally ``qd``. The chain's kinematics come from one of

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


def main(argv=None) -> dict:
    from torchdyn_arm import SpatialChain, fitting, to_urdf
    from torchdyn_arm.identification import ExcitationWarning

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, help=".npz with t, q, tau (and optionally qd)")
    ap.add_argument("--out", required=True, help="output JSON")
    src = ap.add_mutually_exclusive_group()
    src.add_argument("--urdf", default=None, help="URDF of the arm (kinematics and initial inertials)")
    src.add_argument("--chain", default=None, help="chain JSON (save_chain) as the template")
    src.add_argument("--lengths", type=float, nargs="+", default=None, help="planar link lengths, m (default 1)")
    ap.add_argument("--end-link", default=None, help="URDF link the chain ends at (default: the only leaf)")
    ap.add_argument("--gravity", type=float, default=9.81, help="planar chains: gravity along -y, m/s²")
    ap.add_argument("--windows", type=int, nargs="+", default=None,
                    help="shooting window lengths (samples) of the successive stages (default: 10 25 50 100 for lm, "
                         "10 25 50 for lbfgs)")
    ap.add_argument("--iters", type=int, default=None, help="optimizer iterations per stage (default: 30 for lm, "
                    "60 for lbfgs)")
    ap.add_argument("--method", choices=["lm", "lbfgs"], default=None,
                    help="Levenberg-Marquardt or L-BFGS (default: lm on the compiled fused DEL kernels; lbfgs "
                         "with --no-compile or no compiler; see fit_chain)")
    ap.add_argument("--no-compile", action="store_true",
                    help="do not compile the fused kernels (a 7-joint arm's take ~7 minutes, once per machine): "
                         "L-BFGS on the general code")
    ap.add_argument("--substeps", type=int, default=2, help="integrator steps per data sample")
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
        motion = fitting.load_motion(args.data)
        fitting.check_fit_settings(windows=args.windows, iters=args.iters, holdout=args.holdout,
                                   substeps=args.substeps, gravity=args.gravity)
        template = _template(args, motion.q.shape[1])
    except ValueError as e:
        sys.exit(f"error: {e}")
    if args.out_urdf and not isinstance(template, SpatialChain):
        sys.exit("error: --out-urdf needs a spatial chain (--urdf or a SpatialChain --chain)")
    n = motion.q.shape[1]
    print(f"fitting a {n}-joint {type(template).__name__} to {motion.q.shape[0]} samples at {1 / motion.dt:.0f} Hz")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ExcitationWarning)
        try:
            res = fitting.fit_chain(motion, template, windows=args.windows and tuple(args.windows),
                                    iters=args.iters, holdout=args.holdout, substeps=args.substeps,
                                    method=args.method, compile=not args.no_compile)
        except ValueError as e:
            sys.exit(f"error: {e}")
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    base = {name: {"value": float(b), "std": float(s) if math.isfinite(s) else None}  # None: at a bound
            for name, b, s in zip(res.base.names, res.beta, res.beta_std, strict=True)}
    fit = {"loss_rad2": res.loss, "holdout_rms_rad": res.holdout_rms, "holdout_s": args.holdout,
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
