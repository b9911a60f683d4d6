"""Fit a planar chain to recorded motion: ``python -m train.fit_params --data FILE.npz --out PARAMS.json``.

FILE.npz holds ``t`` (T,) s, ``q`` (T, n) rad (possibly noisy), ``tau`` (T, n) N·m held over each interval and
optionally ``qd``. The chain's links hang along -y at q = 0 with the given lengths; masses, COM offsets,
inertias and joint damping are fitted by gradient descent through variational-integrator rollouts. PARAMS.json
loads back with ``torchdyn_arm.fitting.load_chain`` and also records the fit's loss, its held-out prediction
error and, for two links, the identifiable base parameters.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch


def main(argv=None) -> dict:
    from torchdyn_arm import fitting

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, help=".npz with t, q, tau (and optionally qd)")
    ap.add_argument("--out", required=True, help="output JSON")
    ap.add_argument("--lengths", type=float, nargs="+", default=None, help="link lengths, m (default 1 each)")
    ap.add_argument("--gravity", type=float, default=9.81)
    ap.add_argument("--window", type=int, default=50, help="shooting window, samples")
    ap.add_argument("--iters", type=int, default=100, help="shooting Adam iterations")
    ap.add_argument("--lbfgs-iters", type=int, default=40, help="L-BFGS polish iterations (0: none)")
    ap.add_argument("--id-iters", type=int, default=1500, help="equation-error iterations")
    ap.add_argument("--holdout", type=float, default=1.0, help="seconds kept out of the fit for prediction")
    args = ap.parse_args(argv)
    torch.set_num_threads(2)
    out_dir = Path(args.out).resolve().parent
    if not out_dir.is_dir():  # checked before the fit, not after minutes of it
        sys.exit(f"error: --out {args.out}: directory {out_dir} does not exist")
    try:
        motion = fitting.load_motion(args.data)
        fitting.check_fit_settings(window=args.window, iters=args.iters, id_iters=args.id_iters,
                                   lbfgs_iters=args.lbfgs_iters, holdout=args.holdout, gravity=args.gravity)
    except ValueError as e:
        sys.exit(f"error: {e}")
    n = motion.q.shape[1]
    lengths = args.lengths or [1.0] * n
    print(f"fitting {n}-link chain to {motion.q.shape[0]} samples at {1 / motion.dt:.0f} Hz")
    res = fitting.fit_planar_chain(motion, lengths, gravity=args.gravity, window=args.window, iters=args.iters,
                                   id_iters=args.id_iters, lbfgs_iters=args.lbfgs_iters, holdout=args.holdout)
    fit = {"loss_rad2": res.loss, "holdout_rms_rad": res.holdout_rms, "holdout_s": args.holdout,
           "wall_time_s": round(res.wall_time, 1), "lengths": lengths,
           "identifiable": "joint-space data determine the base parameters (for 2 links: Z1, Z2, h1, h2, "
                           "damping); individual masses, COM offsets and inertias are not identifiable"}
    if n == 2:
        fit["base_parameters"] = fitting.base_parameters(res.chain)
    fitting.save_chain(res.chain, args.out, fit=fit)
    print(f"loss {res.loss:.3e} rad², held-out RMS {res.holdout_rms:.4f} rad, {res.wall_time:.0f} s -> {args.out}")
    return fit


if __name__ == "__main__":
    main()
