"""SAC on the forced double pendulum: ``python -m train.sac [--timesteps N] [--actuation full] ...``.

The defaults are the README's main job (``make train``): the fully actuated swing-up with the default pushes,
8 batched envs, at most 120k environment steps (training stops once solved). ``--actuation acrobot`` /
``pendubot``: at most 2M steps or 30 minutes. Measured (2 CPU cores): see the README's Training section.
"""

from __future__ import annotations

from .common import cli

DEFAULT_ENVS = 8
# per actuation mode, the flags left out: the under-actuated swing-ups get a 30-minute budget, half the updates
# per step (more environment steps in it) and sparser evaluations
_UNDER = {"timesteps": 2_000_000, "time_limit": 30.0, "gradient_steps": 2, "eval_every": 20_000}
# the main job checks its stop rule every 2000 steps: an evaluation of 60 batched episodes costs ~1 % of the
# training between two checks, and a solved policy stops within 2000 steps of solving
DEFAULTS = {"full": {"timesteps": 120_000, "gradient_steps": 4, "eval_every": 2_000}, "acrobot": _UNDER,
            "pendubot": _UNDER}


def make_model(env, args):
    from stable_baselines3 import SAC

    # 4 gradient steps per vector step of 8 envs (update-to-data 0.5): the updates, not the env, set the pace
    return SAC("MlpPolicy", env, learning_rate=1e-3, buffer_size=500_000, batch_size=256, gamma=0.99, tau=0.01,
               train_freq=1, gradient_steps=args.gradient_steps, learning_starts=min(5000, args.timesteps // 2),
               policy_kwargs={"net_arch": [256, 256]}, seed=args.seed, device="cpu", verbose=0)


def flags(ap):
    ap.add_argument("--gradient-steps", type=int, default=None,
                    help="gradient steps per vector step (default 4; 2 for the under-actuated modes)")


def main(argv=None):
    return cli("sac", make_model, DEFAULTS, DEFAULT_ENVS, argv, extra=flags)


if __name__ == "__main__":
    main()
