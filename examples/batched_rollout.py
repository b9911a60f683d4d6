"""A batched rollout of the double pendulum's DEL step, timed against MuJoCo's threaded rollout of the same
pendulum (RK4, 2 threads) when MuJoCo is installed.

Run: ``python examples/batched_rollout.py [--batches 64 4096] [--steps N] [--out DIR]``
(writes ``DIR/batched_rollout.png``). The first run compiles the DEL kernel (tens of seconds, once per machine).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

import torchdyn_arm as tda


def steps_per_second(run, batch: int, steps: int) -> float:
    run()  # warm: compiles or loads the package, allocates
    t0 = time.perf_counter()
    run()
    return batch * steps / (time.perf_counter() - t0)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--batches", type=int, nargs="+", default=[64, 4096])
    ap.add_argument("--steps", type=int, default=200, help="steps of dt = 0.01 s")
    ap.add_argument("--out", type=Path, default=Path("out"))
    args = ap.parse_args(argv)
    torch.set_num_threads(2)
    chain = tda.double_pendulum()
    vi = tda.VariationalIntegrator(chain, dt=0.01)
    ours, theirs = [], []
    for batch in args.batches:
        q = torch.rand(batch, 2, dtype=torch.float64) * 2 - 1
        qd = torch.zeros_like(q)
        ours.append(steps_per_second(lambda q=q, qd=qd: vi.rollout(q, qd, steps=args.steps), batch, args.steps))
        theirs.append(mujoco_rate(chain, q, args.steps))
        ratio = f", {ours[-1] / theirs[-1]:.1f}x MuJoCo's {theirs[-1]:,.0f}" if theirs[-1] else ""
        print(f"batch {batch}: {ours[-1]:,.0f} steps/s{ratio}")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6))
    x = np.arange(len(args.batches))
    ax.bar(x - 0.2, ours, 0.4, label="torchdyn_arm DEL")
    if all(theirs):
        ax.bar(x + 0.2, theirs, 0.4, label="mujoco.rollout RK4 (2 threads)")
    ax.set_xticks(x, [str(b) for b in args.batches])
    ax.set_xlabel("batch")
    ax.set_ylabel("steps / s")
    ax.set_yscale("log")
    ax.legend()
    fig.tight_layout()
    args.out.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out / "batched_rollout.png", dpi=100)
    plt.close(fig)
    print(f"wrote {args.out / 'batched_rollout.png'}")
    return {"ours": ours, "mujoco": theirs}


def mujoco_rate(chain, q0: torch.Tensor, steps: int) -> float:
    """MuJoCo's steps/s for the same pendulum and start states, measured as the benchmarks do (0 without
    MuJoCo)."""
    try:
        import mujoco  # noqa: F401
    except ImportError:
        return 0.0
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from _common import mujoco_step_time

    return len(q0) / mujoco_step_time(chain, q0, torch.zeros_like(q0), 0.01, steps)


if __name__ == "__main__":
    main()
