"""SAC on the forced double pendulum: ``python -m train.sac [--timesteps N] [--actuation full] ...``."""

from __future__ import annotations

from .common import cli

DEFAULT_TIMESTEPS, DEFAULT_ENVS = 200_000, 4


def make_model(env, args):
    from stable_baselines3 import SAC

    return SAC("MlpPolicy", env, learning_rate=1e-3, buffer_size=300_000, batch_size=256, gamma=0.99, tau=0.01,
               train_freq=1, gradient_steps=2, learning_starts=min(2000, args.timesteps // 2),
               policy_kwargs={"net_arch": [256, 256]}, seed=args.seed, device="cpu", verbose=0)


def main(argv=None):
    return cli("sac", make_model, DEFAULT_TIMESTEPS, DEFAULT_ENVS, argv)


if __name__ == "__main__":
    main()
