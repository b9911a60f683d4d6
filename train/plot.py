"""Learning curves of several runs in one figure: ``python -m train.plot RUN [RUN ...] --out curves.png``.

Each RUN is a directory written by ``train.sac`` / ``train.ppo``; the figure shows each run's evaluation
success rate and mean return (``evaluations.npz``) against environment steps, labelled by seed.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def main(argv=None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", type=Path, nargs="+")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--title", default=None)
    args = ap.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.5))
    for run in args.runs:
        ev = run / "evaluations.npz"
        if not ev.exists():
            raise SystemExit(f"error: {ev} not found; pass directories written by train.sac or train.ppo")
        d = np.load(ev)
        summary = json.loads((run / "summary.json").read_text()) if (run / "summary.json").exists() else {}
        label = f"seed {summary.get('seed', '?')}"
        if "success_rate" in summary:
            label += f": {summary['success_rate']:.0%} final, {summary.get('wall_time_s', 0):.0f} s"
        ax1.plot(d["timesteps"], d["successes"].mean(1) if "successes" in d else np.nan, "o-", ms=3, label=label)
        ax2.plot(d["timesteps"], d["results"].mean(1), "o-", ms=3, label=label)
    ax1.set_ylabel("evaluation success rate")
    ax1.set_ylim(-0.05, 1.05)
    ax2.set_ylabel("evaluation mean return")
    for ax in (ax1, ax2):
        ax.set_xlabel("environment steps")
        ax.grid(alpha=0.3)
    ax1.legend(loc="lower right", fontsize=8)
    if args.title:
        fig.suptitle(args.title)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=100)
    plt.close(fig)
    print(args.out)
    return args.out


if __name__ == "__main__":
    main()
