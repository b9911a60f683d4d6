"""PPO on the forced double pendulum: ``python -m train.ppo [--timesteps N] [--actuation full] ...``.

PPO with 64 batched envs; the main job is SAC (train/sac.py), which learned the swing-up in far fewer steps.
"""

from __future__ import annotations

from .common import cli

DEFAULT_ENVS = 64
DEFAULTS = {mode: {"timesteps": 3_000_000} for mode in ("full", "acrobot", "pendubot")}


def make_model(env, args):
    from stable_baselines3 import PPO

    return PPO("MlpPolicy", env, n_steps=128, batch_size=2048, n_epochs=10, learning_rate=3e-4, gamma=0.99,
               gae_lambda=0.95, clip_range=0.2, ent_coef=0.0, max_grad_norm=0.5,
               policy_kwargs={"net_arch": [128, 128], "log_std_init": -0.5}, seed=args.seed, device="cpu", verbose=0)


def main(argv=None):
    return cli("ppo", make_model, DEFAULTS, DEFAULT_ENVS, argv)


if __name__ == "__main__":
    main()
