"""Shared training loop in the stable-baselines3 shape: native batched env, EvalCallback, CSV logs, progress bar.

Each run writes to ``runs/<name>/``: ``model.zip``, ``config.json``, ``progress.csv`` (SB3 logger),
``evaluations.npz`` (EvalCallback), ``learning_curve.png``, ``rollout.gif`` and ``summary.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np
import torch

ENV_ARGS = ("actuation", "task", "push_magnitude", "push_rate", "push_duration", "torque_limit", "hold_bonus", "dt",
            "substeps", "max_episode_steps")
# the stop rule: a one-sided 95 % Wilson bound on the success rate over the last 60 evaluation episodes (by
# default one evaluation's) >= 0.9
SOLVED_TARGET, SOLVED_WINDOW, WILSON_Z = 0.9, 60, 1.645


def env_arguments(ap: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The env's flags (``None`` leaves the env's default, which may depend on the actuation mode)."""
    ap.add_argument("--actuation", choices=["full", "acrobot", "pendubot"], default="full")
    ap.add_argument("--task", choices=["swingup", "balance"], default="swingup")
    ap.add_argument("--push-magnitude", type=float, default=None, help="N; 0 disables the pushes (default: the "
                    "mode's, 3 for full)")
    ap.add_argument("--push-rate", type=float, default=None, help="pushes per second (default 0.2)")
    ap.add_argument("--push-duration", type=float, default=None, help="s (default 0.2)")
    ap.add_argument("--torque-limit", type=float, default=None, help="N·m (default: the mode's, 4 for full)")
    ap.add_argument("--hold-bonus", type=float, default=None, help="weight of the swing-up reward's bonus for "
                    "holding the tip close to the top (default: the mode's, 1 for full, 0 under-actuated)")
    ap.add_argument("--dt", type=float, default=None, help="control period, s (default 0.05)")
    ap.add_argument("--substeps", type=int, default=None, help="integrator steps per control step (default 4)")
    ap.add_argument("--max-episode-steps", type=int, default=200, help="episode length in control steps")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--eval-episodes", type=int, default=50, help="final evaluation episodes")
    ap.add_argument("--threads", type=int, default=2, help="torch threads")
    return ap


def parser(algo: str) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=f"Train {algo.upper()} on torchdyn_arm/ForcedDoublePendulum-v1")
    ap.add_argument("--timesteps", type=int, default=None, help="total environment steps (at most)")
    ap.add_argument("--time-limit", type=float, default=None, metavar="MIN",
                    help="stop training after MIN minutes of wall time (the final evaluation still runs)")
    ap.add_argument("--num-envs", type=int, default=None, help="parallel envs in the native batched env")
    ap.add_argument("--out", type=str, default=None, help="output directory (default runs/<algo>_<actuation>)")
    env_arguments(ap)
    ap.add_argument("--eval-every", type=int, default=None,
                    help="environment steps between evaluations during training (default: timesteps / 20)")
    ap.add_argument("--eval-episodes-during", type=int, default=SOLVED_WINDOW,
                    help="episodes per evaluation during training (default: the stop rule's window, so that each "
                         "check judges the current policy alone)")
    ap.add_argument("--solved-target", type=float, default=SOLVED_TARGET,
                    help="stop once the 95%% Wilson lower bound on the success rate over the last --solved-window "
                         "evaluation episodes reaches this (0: never stop early)")
    ap.add_argument("--solved-window", type=int, default=SOLVED_WINDOW,
                    help="evaluation episodes the stop rule pools (the most recent ones)")
    ap.add_argument("--tensorboard", type=str, default=None, metavar="DIR",
                    help="also log to TensorBoard in DIR (needs the tensorboard package)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    ap.add_argument("--no-compile", action="store_true",
                    help="run the training env's step on the general integrator instead of the compiled fused "
                         "step (which compiles once, ~2.5 min on a fresh cache)")
    return ap


def env_kwargs(args) -> dict:
    kw = {k: getattr(args, k) for k in ENV_ARGS}
    return {k: v for k, v in kw.items() if v is not None}


def evaluate(model, kwargs: dict, episodes: int, seed: int, compile=None) -> dict:
    """Deterministic evaluation on ``episodes`` batched envs at once: mean return and success rate."""
    from torchdyn_arm.envs import ForcedDoublePendulumVectorEnv

    venv = ForcedDoublePendulumVectorEnv(episodes, autoreset_mode="SameStep", compile=compile, **kwargs)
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


def wilson_lower_bound(successes: int, n: int, z: float = WILSON_Z) -> float:
    """The Wilson score lower bound on a success probability after ``successes`` of ``n`` Bernoulli trials
    (one-sided; ``z = 1.645`` is 95 % confidence). 0 for ``n = 0``."""
    if n == 0:
        return 0.0
    p = successes / n
    centre = p + z * z / (2 * n)
    spread = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return (centre - spread) / (1 + z * z / n)


def stop_probability(rate: float, target: float = SOLVED_TARGET, window: int = SOLVED_WINDOW,
                     z: float = WILSON_Z) -> float:
    """The probability that one check of :func:`stop_when_solved` stops a policy whose true success rate is
    ``rate``: the binomial mass of the success counts whose Wilson bound reaches ``target``. For ``rate`` below
    ``target`` this is the false-stop rate of one check."""
    return sum(math.comb(window, k) * rate ** k * (1 - rate) ** (window - k)
               for k in range(window + 1) if wilson_lower_bound(k, window, z) >= target)


def stop_when_solved(target: float = SOLVED_TARGET, window: int = SOLVED_WINDOW, z: float = WILSON_Z):
    """An EvalCallback ``callback_after_eval`` that ends training once the evidence says the policy is solved:
    the Wilson lower bound (confidence set by ``z``) on the success rate over the last ``window`` evaluation
    episodes (pooled over the most recent evaluations) reaches ``target``. With the defaults (0.9, 60 episodes,
    95 %) a check stops when at least 58 of the last 60 episodes succeeded; :func:`stop_probability` gives the
    chance of that for a given true success rate (the false-stop rate below the target)."""
    from stable_baselines3.common.callbacks import BaseCallback

    class StopWhenSolved(BaseCallback):
        def _on_step(self) -> bool:
            recent = np.concatenate([np.ravel(s) for s in self.parent.evaluations_successes] or [np.zeros(0)])
            recent = recent[-window:]
            return not (recent.size == window and wilson_lower_bound(int(recent.sum()), window, z) >= target)

    return StopWhenSolved()


def stop_after(seconds: float):
    """A callback that ends training once ``seconds`` of wall time have passed since training started."""
    from stable_baselines3.common.callbacks import BaseCallback

    class StopAfter(BaseCallback):
        def _on_training_start(self) -> None:
            self.t0 = time.perf_counter()

        def _on_step(self) -> bool:
            return time.perf_counter() - self.t0 < seconds

    return StopAfter()


def eval_when_compiled(*args, **kwargs):
    """SB3's ``EvalCallback(*args, **kwargs)``, except that a scheduled evaluation is skipped while a compiled
    package is still being built in the background (:func:`torchdyn_arm.aot.pending`): the envs would run on
    their eager code meanwhile (~250x slower at these batch sizes), and a policy that early in training is not
    solved. The first evaluation after the build runs as scheduled."""
    from stable_baselines3.common.callbacks import EvalCallback

    from torchdyn_arm import aot

    class EvalWhenCompiled(EvalCallback):
        def _on_step(self) -> bool:
            if self.eval_freq > 0 and self.n_calls % self.eval_freq == 0 and aot.pending():
                return True
            return super()._on_step()

    return EvalWhenCompiled(*args, **kwargs)


def train(algo: str, args, make_model) -> dict:
    from stable_baselines3.common.logger import Logger, make_output_format
    from stable_baselines3.common.vec_env import VecMonitor
    from torchdyn_arm.envs import SB3VecEnv

    torch.set_num_threads(args.threads)
    kwargs = env_kwargs(args)
    out = Path(args.out or f"runs/{algo}_{args.actuation}")
    out.mkdir(parents=True, exist_ok=True)
    config = {"algo": algo, "env_kwargs": kwargs, "seed": args.seed, "timesteps": args.timesteps,
              "num_envs": args.num_envs, "args": vars(args)}
    (out / "config.json").write_text(json.dumps(config, indent=2))
    # the training and evaluation envs share one compiled package (every batch size > 1; ~2.5 min cold, seconds
    # from the disk cache); the GIF's single env runs on the general integrator (batch 1 would be another compile)
    compile = False if args.no_compile else None
    env = VecMonitor(SB3VecEnv(args.num_envs, seed=args.seed, compile=compile, **kwargs))
    eval_env = VecMonitor(SB3VecEnv(args.eval_episodes_during, seed=10_000 + args.seed, compile=compile, **kwargs))
    model = make_model(env, args)
    formats = [make_output_format("stdout", str(out)), make_output_format("csv", str(out))]
    if args.tensorboard:  # the events go to DIR, the CSV stays in the run directory
        formats.append(make_output_format("tensorboard", args.tensorboard))
    model.set_logger(Logger(str(out), formats))
    every = args.eval_every or max(args.timesteps // 20, 1)
    eval_cb = eval_when_compiled(eval_env, n_eval_episodes=args.eval_episodes_during,
                                 eval_freq=max(every // args.num_envs, 1), log_path=str(out),
                                 best_model_save_path=None, deterministic=True, verbose=0,
                                 callback_after_eval=(stop_when_solved(args.solved_target, args.solved_window)
                                                      if args.solved_target > 0 else None))
    t0 = time.perf_counter()
    callbacks = [eval_cb] + ([stop_after(60 * args.time_limit)] if args.time_limit else [])
    model.learn(args.timesteps, callback=callbacks, progress_bar=not args.no_progress)
    wall = time.perf_counter() - t0
    model.save(out / "model.zip")
    result = evaluate(model, kwargs, args.eval_episodes, seed=20_000 + args.seed, compile=compile)
    history = [round(float(np.mean(s)), 3) for s in eval_cb.evaluations_successes]
    summary = {"algo": algo, "seed": args.seed, "timesteps": int(model.num_timesteps), "wall_time_s": round(wall, 1),
               "stopped_early": int(model.num_timesteps) < args.timesteps, "time_limit_min": args.time_limit,
               **result,
               "eval_success_during_training": history, "eval_every": every, "env_kwargs": kwargs}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    plot_curve(out, f"{algo.upper()} on ForcedDoublePendulum-v1 ({args.actuation}, {args.task})")
    write_gif(model, kwargs, out / "rollout.gif", seed=30_000 + args.seed)
    print(json.dumps(summary, indent=2))
    return summary


def cli(algo: str, make_model, defaults: dict, default_envs: int, argv=None, extra=None) -> dict:
    """Parse the shared flags (and the algorithm's, ``extra(parser)``), fill the flags left out from
    ``defaults[actuation]`` (a dict of flag values per actuation mode), train."""
    ap = parser(algo)
    if extra is not None:
        extra(ap)
    args = ap.parse_args(argv)
    if args.tensorboard:
        import importlib.util

        if importlib.util.find_spec("tensorboard") is None:
            ap.error("--tensorboard needs the tensorboard package: pip install tensorboard "
                     "(or pip install -e '.[zoo]')")
    for name, value in defaults[args.actuation].items():
        if getattr(args, name) is None:
            setattr(args, name, value)
    args.num_envs = args.num_envs or default_envs
    return train(algo, args, make_model)
