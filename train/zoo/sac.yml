# rl-baselines3-zoo hyperparameters: the main job's SAC recipe (train/sac.py) on the fully actuated swing-up.
#   pip install -e ".[rl,zoo]"
#   python -m rl_zoo3.train --algo sac --env torchdyn_arm/ForcedDoublePendulum-v1 --gym-packages torchdyn_arm \
#       -conf train/zoo/sac.yml
# The zoo steps n_envs single envs (gym.make, DummyVecEnv) rather than the native batched env.
torchdyn_arm/ForcedDoublePendulum-v1:
  n_timesteps: !!float 1.2e5
  policy: 'MlpPolicy'
  n_envs: 8
  learning_rate: !!float 1e-3
  buffer_size: 500000
  batch_size: 256
  gamma: 0.99
  tau: 0.01
  train_freq: 1
  gradient_steps: 4
  learning_starts: 5000
  policy_kwargs: "dict(net_arch=[256, 256])"
