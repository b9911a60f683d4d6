"""Fit a double pendulum's physical parameters to recorded motion by backpropagating through the physics.

The recording is the kind a user brings: MuJoCo simulating a damped double pendulum with off-axis COMs under
random held torques, angles at 100 Hz with 1e-3 rad of noise. The fit starts from uniform 1 kg rods and
recovers masses, COMs, inertias and damping; the errors are the worst over the whole configuration space.

Run: ``python examples/fit_pendulum.py [--seconds S] [--out DIR]`` (writes ``DIR/fit_pendulum.png``; needs
MuJoCo, ``pip install -e ".[dev]"``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

import torchdyn_arm as tda
from torchdyn_arm import fitting, shooting
from torchdyn_arm.identification import dynamics_errors


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=6.0, help="length of the recording (the last 1 s is held out)")
    ap.add_argument("--out", type=Path, default=Path("out"))
    args = ap.parse_args(argv)
    truth, motion = tda.testing.pendulum_recording(seconds=args.seconds)
    guess = fitting.planar_guess([1.0, 0.8])
    result = fitting.fit_planar_chain(motion, [1.0, 0.8], log=print)
    qd_max = np.abs(np.diff(motion.q, axis=0)).max(0) / motion.dt
    space = tda.testing.whole_space(2, qd_max)
    before = dynamics_errors(truth, guess, truth, *space)
    after = dynamics_errors(truth, result.chain, truth, *space)
    for name in ("mass_matrix", "gravity"):
        print(f"{name}: {100 * before[name]:.1f} % off before the fit, {100 * after[name]:.3f} % after")
    print(f"held-out second: {result.holdout_rms:.4f} rad RMS; {result.wall_time:.1f} s")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # the fitted model replays the recording's first second open-loop from its first two samples (the pendulum is
    # chaotic: longer open-loop replays of any model part from the data)
    n = min(100, len(motion.t) - 1)
    q = torch.as_tensor(motion.q, dtype=torch.float64)
    with torch.no_grad():
        replay, _ = shooting.held_rollout(result.chain, q[0], (q[1] - q[0]) / motion.dt,
                                          torch.as_tensor(motion.tau[:n], dtype=torch.float64), dt=motion.dt)
    t = np.asarray(motion.t)
    fig, ax = plt.subplots(figsize=(7, 3.6))
    for k in range(2):
        ax.plot(t[: n + 1], motion.q[: n + 1, k], ".", ms=3, label=f"recorded q{k + 1}")
        ax.plot(t[: n + 1], replay[:, k], lw=1, label=f"fitted model q{k + 1}")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("angle (rad)")
    ax.set_title(f"fit: M {100 * after['mass_matrix']:.2f} %, G {100 * after['gravity']:.2f} % off (worst state)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    args.out.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out / "fit_pendulum.png", dpi=100)
    plt.close(fig)
    print(f"wrote {args.out / 'fit_pendulum.png'}")
    return {"before": before, "after": after, "holdout_rms": result.holdout_rms}


if __name__ == "__main__":
    main()
