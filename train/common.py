"""Shared training loop in the stable-baselines3 shape: native batched env, EvalCallback, CSV logs, progress bar.

Each run writes to ``runs/<name>/``: ``model.zip``, ``config.json``, ``progress.csv`` (SB3 logger),
``evaluations.npz`` (EvalCallback), ``learning_curve.png``, ``rollout.gif`` and ``summary.json``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

ENV_ARGS = ("actuation", "task", "push_magnitude", "push_rate", "push_duration", "torque_limit", "dt", "substeps",
            "max_episode_steps")


def parser(algo: str) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=f"Train {algo.upper()} on torchdyn_arm/ForcedDoublePendulum-v0")
    ap.add_argument("--timesteps", type=int, default=None, help="total environment steps")
    ap.add_argument("--num-envs", type=int, default=None, help="parallel envs in the native batched env")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=str, default=None, help="output directory (default runs/<algo>_<actuation>)")
    ap.add_argument("--actuation", choices=["full", "acrobot", "pendubot"], default="full")
    ap.add_argument("--task", choices=["swingup", "balance"], default="swingup")
    ap.add_argument("--push-magnitude", type=float, default=3.0, help="N; 0 disables the pushes")
    ap.add_argument("--push-rate", type=float, default=0.2, help="pushes per second")
    ap.add_argument("--push-duration", type=float, default=0.2, help="s")
    ap.add_argument("--torque-limit", type=float, default=None, help="N·m (default: the env's)")
    ap.add_argument("--dt", type=float, default=0.05)
    ap.add_argument("--substeps", type=int, default=4)
    ap.add_argument("--max-episode-steps", type=int, default=200, help="episode length in control steps")
    ap.add_argument("--eval-episodes", type=int, default=50, help="final evaluation episodes")
    ap.add_argument("--evals", type=int, default=10, help="EvalCallback evaluations during training")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    ap.add_argument("--threads", type=int, default=2, help="torch threads")
    ap.add_argument("--no-compile", action="store_true",
                    help="run the training env's step on the general integrator instead of the compiled fused "
                         "step (which compiles once, ~110 s cold)")
    return ap


def env_kwargs(args) -> dict:
    kw = {k: getattr(args, k) for k in ENV_ARGS}
    return {k: v for k, v in kw.items() if v is not None}


def evaluate(model, kwargs: dict, episodes: int, seed: int) -> dict:
    """Deterministic evaluation on ``episodes`` batched envs at once: mean return and success rate."""
    from torchdyn_arm.envs import ForcedDoublePendulumVectorEnv

    venv = ForcedDoublePendulumVectorEnv(episodes, autoreset_mode="SameStep", compile=False, **kwargs)
    obs, _ = venv.reset(seed=seed)
    ret = np.zeros(episodes)
    done = np.zeros(episodes, dtype=bool)
    success = np.zeros(episodes, dtype=bool)
    while not done.all():
        action, _ = model.predict(obs, deterministic=True)
        obs, r, term, trunc, info = venv.step(action)
        ret += np.where(done, 0.0, r)
        end = (term | trunc) & ~done
        if end.any():
            success[end] = info["final_info"]["is_success"][end]
        done |= end
    return {"mean_return": float(ret.mean()), "std_return": float(ret.std()), "success_rate": float(success.mean()),
            "episodes": episodes}


def write_gif(model, kwargs: dict, path: Path, seed: int) -> None:
    """Render one deterministic episode of the trained policy to an animated GIF."""
    from PIL import Image
    from torchdyn_arm.envs import ForcedDoublePendulumEnv

    env = ForcedDoublePendulumEnv(render_mode="rgb_array", compile=False, **kwargs)
    obs, _ = env.reset(seed=seed)
    frames = [env.render()]
    for _ in range(kwargs.get("max_episode_steps", 200)):
        action, _ = model.predict(obs, deterministic=True)
        obs, _, term, trunc, _ = env.step(action)
        frames.append(env.render())
        if term or trunc:
            break
    imgs = [Image.fromarray(f).resize((250, 250)) for f in frames[::2]]
    imgs[0].save(path, save_all=True, append_images=imgs[1:], duration=int(2000 * env.core.dt), loop=0)


def plot_curve(out: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    ev = out / "evaluations.npz"
    if ev.exists():
        d = np.load(ev)
        ax.plot(d["timesteps"], d["results"].mean(1), "o-", label="eval mean return")
        if "successes" in d and d["successes"].size:
            ax2 = ax.twinx()
            ax2.plot(d["timesteps"], d["successes"].mean(1), "s--", color="tab:green", label="eval success")
            ax2.set_ylabel("success rate")
            ax2.set_ylim(-0.05, 1.05)
    prog = out / "progress.csv"
    if prog.exists():
        import csv

        with open(prog) as fh:
            rows = list(csv.DictReader(fh))
        xs = [float(r["time/total_timesteps"]) for r in rows if r.get("rollout/ep_rew_mean")]
        ys = [float(r["rollout/ep_rew_mean"]) for r in rows if r.get("rollout/ep_rew_mean")]
        ax.plot(xs, ys, label="train episode return", alpha=0.7)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("episode return")
    ax.set_title(title)
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(out / "learning_curve.png", dpi=100)
    plt.close(fig)


def train(algo: str, args, make_model) -> dict:
    from stable_baselines3.common.callbacks import EvalCallback
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import VecMonitor
    from torchdyn_arm.envs import SB3VecEnv

    torch.set_num_threads(args.threads)
    kwargs = env_kwargs(args)
    out = Path(args.out or f"runs/{algo}_{args.actuation}")
    out.mkdir(parents=True, exist_ok=True)
    config = {"algo": algo, "env_kwargs": kwargs, "seed": args.seed, "timesteps": args.timesteps,
              "num_envs": args.num_envs}
    (out / "config.json").write_text(json.dumps(config, indent=2))
    # only the training env is compiled (one batch shape, ~110 s cold); evaluation and the GIF run on the general
    # integrator (same numbers; each further batch size would cost another compile)
    env = VecMonitor(SB3VecEnv(args.num_envs, seed=args.seed, compile=False if args.no_compile else None,
                               **kwargs))
    eval_env = VecMonitor(SB3VecEnv(10, seed=10_000 + args.seed, compile=False, **kwargs))
    model = make_model(env, args)
    model.set_logger(configure(str(out), ["stdout", "csv"]))
    eval_cb = EvalCallback(eval_env, n_eval_episodes=10,
                           eval_freq=max(args.timesteps // max(args.evals, 1) // args.num_envs, 1),
                           log_path=str(out), best_model_save_path=None, deterministic=True, verbose=0)
    t0 = time.perf_counter()
    model.learn(args.timesteps, callback=eval_cb, progress_bar=not args.no_progress)
    wall = time.perf_counter() - t0
    model.save(out / "model.zip")
    result = evaluate(model, kwargs, args.eval_episodes, seed=20_000 + args.seed)
    summary = {"algo": algo, "timesteps": int(model.num_timesteps), "wall_time_s": round(wall, 1), **result,
               "env_kwargs": kwargs}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    plot_curve(out, f"{algo.upper()} on ForcedDoublePendulum-v0 ({args.actuation}, {args.task})")
    write_gif(model, kwargs, out / "rollout.gif", seed=30_000 + args.seed)
    print(json.dumps(summary, indent=2))
    return summary


def cli(algo: str, make_model, default_timesteps: int, default_envs: int, argv=None) -> dict:
    """Parse the shared flags, fill the algorithm's defaults, and train."""
    args = parser(algo).parse_args(argv)
    args.timesteps = args.timesteps or default_timesteps
    args.num_envs = args.num_envs or default_envs
    return train(algo, args, make_model)
