"""SAC on the forced double pendulum: ``python -m train.sac [--timesteps N] [--actuation full] ...``.

The defaults are the README's main job (``make train``): the fully actuated swing-up with the default pushes,
8 batched envs, 120k environment steps. Measured (2 CPU cores): see the README's Training section.
"""

from __future__ import annotations

from .common import cli

DEFAULT_TIMESTEPS, DEFAULT_ENVS = 120_000, 8


def make_model(env, args):
    from stable_baselines3 import SAC

    # 4 gradient steps per vector step of 8 envs (update-to-data 0.5): the updates, not the env, set the pace
    return SAC("MlpPolicy", env, learning_rate=1e-3, buffer_size=500_000, batch_size=256, gamma=0.99, tau=0.01,
               train_freq=1, gradient_steps=4, learning_starts=min(5000, args.timesteps // 2),
               policy_kwargs={"net_arch": [256, 256]}, seed=args.seed, device="cpu", verbose=0)


def main(argv=None):
    return cli("sac", make_model, DEFAULT_TIMESTEPS, DEFAULT_ENVS, argv)


if __name__ == "__main__":
    main()
