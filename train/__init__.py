"""Training scripts (stable-baselines3) and the model-fitting CLI; run from the repository root."""
