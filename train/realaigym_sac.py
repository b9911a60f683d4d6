"""SAC for the RealAIGym leaderboards: ``python -m train.realaigym_sac --robot acrobot`` (or ``pendubot``).

Trains on :class:`train.realaigym_env.RealAIGymVecEnv` — the robustness protocol's simulator with its
disturbances randomized per episode — for a wall-time budget (default 60 minutes), then scores the policy as the
leaderboards do: the performance score v2 on the nominal plant (:func:`train.realaigym.performance_score`) and the
robustness protocol v2 (:func:`train.robustness.run_protocol`), for the pure policy and for the policy with the
shipped swing-up's LQR taking over near the top (``eᵀ P_top e`` below :data:`train.mppi.CATCH`, the hand-off
of the global entry). Writes ``runs/realaigym_sac_<robot>/``: ``model.zip`` and ``config.json``
(:func:`torchdyn_arm.control.load_controller` reads the directory; ``hand_off=True`` adds the LQR),
``policy.npz`` (the actor alone, :class:`torchdyn_arm.control.MLPPolicy`), ``evaluations.npz``,
``progress.csv``, ``learning_curve.png``, ``swingup.png`` (the nominal swing-up), ``robustness.png`` and
``scores.json``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from .common import plot_curve, stop_after
from .realaigym import TORQUE_LIMIT, active_joint, performance_score

__all__ = ["make_model", "export_policy", "write_gif", "score", "main"]


def make_model(env, args):
    """SAC with the main job's network, learning rate, batch and target rate (:func:`train.sac.make_model`), a
    1M-step buffer, 10k random steps first, ``args.gamma`` and ``args.gradient_steps`` per vector step."""
    from stable_baselines3 import SAC

    return SAC("MlpPolicy", env, learning_rate=1e-3, buffer_size=1_000_000, batch_size=256, gamma=args.gamma,
               tau=0.01, train_freq=1, gradient_steps=args.gradient_steps, learning_starts=10_000,
               policy_kwargs={"net_arch": [256, 256]}, seed=args.seed, device="cpu", verbose=0)


def export_policy(model, path: Path, robot: str, dt: float) -> None:
    """The deterministic actor of an SB3 SAC ``model`` as an ``.npz`` of its layers (``W0, b0, W1, b1, ...``,
    the last one the action mean) and the ``robot``, its actuated ``joints``, ``torque_limit`` and control period
    ``dt`` (s): :func:`torchdyn_arm.control.load_controller` reads it as a shipped controller."""
    actor = model.policy.actor
    layers = [m for m in actor.latent_pi if isinstance(m, torch.nn.Linear)] + [actor.mu]
    arrays = {"robot": robot, "joints": np.array([active_joint(robot)]), "torque_limit": TORQUE_LIMIT, "dt": dt}
    for k, layer in enumerate(layers):
        arrays[f"W{k}"] = layer.weight.detach().cpu().numpy().astype(np.float32)
        arrays[f"b{k}"] = layer.bias.detach().cpu().numpy().astype(np.float32)
    np.savez(path, **arrays)


def write_gif(path: Path, x: np.ndarray, dt: float, every: int = 20, size: int = 250) -> None:
    """An animated GIF of a trajectory ``x (T, 4)`` sampled every ``dt`` s, one frame every ``every`` samples
    (links, joints and the tip's trail as the env renders them)."""
    from PIL import Image
    from torchdyn_arm.envs.rendering import draw_frame

    from .realaigym import ROBOT

    l1, l2 = ROBOT["length"]
    q1, q12 = x[::every, 0], x[::every, 0] + x[::every, 1]
    elbow = np.stack([l1 * np.sin(q1), -l1 * np.cos(q1)], -1)
    tip = elbow + np.stack([l2 * np.sin(q12), -l2 * np.cos(q12)], -1)
    frames = [Image.fromarray(draw_frame(np.stack([np.zeros(2), elbow[k], tip[k]]), list(tip[max(0, k - 25):k + 1]),
                                         np.zeros(2), l1 + l2, size)) for k in range(len(tip))]
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=round(1000 * every * dt), loop=0)


def score(controller, robot: str, out: Path, name: str, robust: bool = True) -> dict:
    """The performance score v2 (nominal plant) and, with ``robust``, the robustness protocol v2 of
    ``controller``; writes ``<name>_swingup.png``, ``<name>_swingup.gif`` and ``<name>_robustness.png`` to
    ``out``."""
    from tqdm import tqdm

    from . import robustness
    from .tvlqr import _plot

    _, t, x, u = robustness.simulate(controller, robustness.nominal_cases(1), robot, record=True)
    result = {"performance": performance_score(t, x[0], u[0])}
    _plot(out / f"{name}_swingup.png", t, x[0], u[0], robot, title=f"RealAIGym {robot}: {name} (nominal plant)")
    write_gif(out / f"{name}_swingup.gif", x[0], t[1] - t[0])
    if robust:
        bar = tqdm(total=5000, unit="step", desc=f"robustness {robot} {name}: 722 runs")
        rob = robustness.run_protocol(controller, robot, progress=lambda k, steps: bar.update(k - bar.n))
        bar.close()
        result["robustness"] = rob["scores"]
        robustness.plot(out / f"{name}_robustness.png", rob["cases"], rob["success"], title=f"{robot} {name}")
    return result


def _train(args, out: Path) -> dict:
    from stable_baselines3.common.callbacks import EvalCallback
    from stable_baselines3.common.logger import Logger, make_output_format
    from stable_baselines3.common.vec_env import VecMonitor

    from .realaigym_env import RealAIGymVecEnv

    config = {"algo": "sac", "robot": args.robot,
              "env_kwargs": {"actuation": args.robot, "torque_limit": TORQUE_LIMIT, "dt": args.period},
              "args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()}}
    (out / "config.json").write_text(json.dumps(config, indent=2))
    env = VecMonitor(RealAIGymVecEnv(args.robot, args.num_envs, args.period, args.p, seed=args.seed))
    eval_env = VecMonitor(RealAIGymVecEnv(args.robot, args.eval_episodes, args.period, args.p,
                                          seed=10_000 + args.seed))
    model = make_model(env, args)
    model.set_logger(Logger(str(out), [make_output_format("stdout", str(out)), make_output_format("csv", str(out))]))
    evaluations = EvalCallback(eval_env, n_eval_episodes=args.eval_episodes, log_path=str(out),
                               eval_freq=max(args.eval_every // args.num_envs, 1), deterministic=True, verbose=0)
    t0 = time.perf_counter()
    model.learn(args.timesteps, callback=[evaluations, stop_after(60 * args.minutes)],
                progress_bar=not args.no_progress)
    wall = time.perf_counter() - t0
    model.save(out / "model.zip")
    export_policy(model, out / "policy.npz", args.robot, args.period)
    plot_curve(out, f"SAC on the RealAIGym {args.robot} (disturbed protocol runs)")
    result = {"robot": args.robot, "timesteps": int(model.num_timesteps), "wall_time_s": round(wall, 1),
              "eval_success_during_training": [round(float(np.mean(s)), 3) for s in evaluations.evaluations_successes]}
    (out / "scores.json").write_text(json.dumps(result, indent=1))
    return result


def main(argv=None) -> dict:
    """``python -m train.realaigym_sac --robot R [--minutes M] [--seed S] [--out DIR] ...`` (module docstring)."""
    from torchdyn_arm.control import load_controller

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robot", choices=("acrobot", "pendubot"), required=True)
    ap.add_argument("--minutes", type=float, default=60.0, help="training wall-time budget (min)")
    ap.add_argument("--timesteps", type=int, default=20_000_000, help="environment steps (at most)")
    ap.add_argument("--num-envs", type=int, default=8)
    ap.add_argument("--period", type=float, default=0.02, help="control period (s), a multiple of 2 ms")
    ap.add_argument("--p", type=float, default=0.5, help="probability that an episode is disturbed (by one of the "
                    "protocol's disturbances)")
    ap.add_argument("--gamma", type=float, default=0.99)
    ap.add_argument("--gradient-steps", type=int, default=2, help="gradient steps per vector step")
    ap.add_argument("--eval-every", type=int, default=50_000, help="environment steps between evaluations")
    ap.add_argument("--eval-episodes", type=int, default=16, help="disturbed episodes per evaluation")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    ap.add_argument("--out", type=Path, default=None, help="output directory (default runs/realaigym_sac_<robot>)")
    ap.add_argument("--no-robustness", action="store_true", help="only the performance scores")
    ap.add_argument("--no-score", action="store_true", help="train only")
    ap.add_argument("--score-only", action="store_true", help="score the trained run in --out (no training)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    out = args.out or Path("runs") / f"realaigym_sac_{args.robot}"
    out.mkdir(parents=True, exist_ok=True)
    result = _train(args, out) if not args.score_only else json.loads((out / "scores.json").read_text())
    if args.no_score:
        return result
    for name, hand_off in (("sac", False), ("sac_lqr", True)):
        result[name] = score(load_controller(out, hand_off=hand_off), args.robot, out, name,
                             robust=not args.no_robustness)
        (out / "scores.json").write_text(json.dumps(result, indent=1))
    print(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
