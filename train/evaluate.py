"""Re-evaluate a saved run: ``python -m train.evaluate runs/<name> [--episodes 50]``.

Loads ``model.zip`` and ``config.json``, evaluates deterministically, writes ``evaluation.json`` and a new
``rollout_eval.gif`` in the run directory.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from .common import evaluate, write_gif


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("run", type=Path)
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--seed", type=int, default=40_000)
    args = ap.parse_args(argv)
    cfg_path, model_path = args.run / "config.json", args.run / "model.zip"
    for p in (cfg_path, model_path):
        if not p.exists():
            raise SystemExit(f"error: {p} not found; pass a directory written by train.ppo or train.sac")
    cfg = json.loads(cfg_path.read_text())
    from stable_baselines3 import PPO, SAC

    model = {"ppo": PPO, "sac": SAC}[cfg["algo"]].load(model_path, device="cpu")
    result = evaluate(model, cfg["env_kwargs"], args.episodes, seed=args.seed)
    (args.run / "evaluation.json").write_text(json.dumps(result, indent=2))
    write_gif(model, cfg["env_kwargs"], args.run / "rollout_eval.gif", seed=args.seed)
    print(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
