"""Controllers usable outside Gymnasium: ``u = controller(t, x)`` with numpy in and out.

The state is ``x = (q1, q2, q̇1, q̇2)`` (rad, rad/s) with q = 0 hanging straight down and angles
counter-clockwise — the convention of the library, and of the RealAIGym double pendulum (its forward kinematics
``(l1 sin q1, -l1 cos q1)`` is the library's). ``u = (u1, u2)`` are the joint torques (N·m), 0 on a passive
joint. A policy trained on the environment is loaded from its run directory; it acts at the control period it
was trained with and holds its output in between (zero-order hold), so a simulator may call it at any rate.

Wrapped for the lab's own simulator and scorer (``double_pendulum.controller.abstract_controller``)::

    class TrainedController(AbstractController):
        def __init__(self, run_dir):
            super().__init__()
            self.policy = load_controller(run_dir)

        def get_control_output_(self, x, t=None):
            return self.policy(t, x)
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

__all__ = ["PolicyController", "load_controller"]


class PolicyController:
    """A trained stable-baselines3 policy as ``u = c(t, x)``: observation ``[cos q1, sin q1, cos q2, sin q2, q̇1,
    q̇2]`` (velocities clipped to the env's bound), deterministic action in [-1, 1] scaled by ``torque_limit`` on
    the ``joints`` it actuates, held for ``dt`` seconds of ``t``.

    Args:
        model: an object with ``predict(obs, deterministic=True) -> (action, state)`` (an SB3 model).
        joints: the actuated joints (0: shoulder, 1: elbow).
        torque_limit: N·m per unit of action.
        dt: control period, s (the env's); ``t`` in calls is in s.
        max_speed: the observation's velocity bound, rad/s.
    """

    def __init__(self, model, joints, torque_limit: float, dt: float, max_speed: float = 8 * math.pi):
        self.model, self.joints, self.torque_limit, self.dt = model, tuple(joints), float(torque_limit), float(dt)
        self.max_speed = float(max_speed)
        self.reset()

    def reset(self) -> None:
        """Forget the held output (call before a new episode)."""
        self._next, self._u = -math.inf, np.zeros(2)

    def __call__(self, t, x) -> np.ndarray:
        """The torques ``(2,)`` (N·m) at time ``t`` (s) in state ``x (4,)``; or, for a batch of runs that share
        the clock, ``(N, 2)`` for states ``x (N, 4)``."""
        x = np.asarray(x, dtype=np.float64)
        if x.ndim not in (1, 2) or x.shape[-1] != 4 or not np.isfinite(x).all():
            got = f"shape {x.shape}" if x.ndim not in (1, 2) or x.shape[-1] != 4 else "non-finite values"
            raise ValueError(f"x must be 4 finite numbers (q1, q2, q̇1, q̇2) or a batch (N, 4) of them, got {got}")
        t = 0.0 if t is None else float(t)
        if t + 1e-9 >= self._next or self._u.shape[:-1] != x.shape[:-1]:  # a new control period: act
            v = np.clip(x[..., 2:], -self.max_speed, self.max_speed)
            obs = np.stack([np.cos(x[..., 0]), np.sin(x[..., 0]), np.cos(x[..., 1]), np.sin(x[..., 1]),
                            v[..., 0], v[..., 1]], -1).astype(np.float32)
            action, _ = self.model.predict(obs, deterministic=True)
            u = np.zeros(x.shape[:-1] + (2,))
            u[..., list(self.joints)] = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0).reshape(
                *x.shape[:-1], len(self.joints))
            self._u = u * self.torque_limit
            self._next = (t if self._next == -math.inf else self._next) + self.dt
            while self._next <= t + 1e-9:  # a caller that skipped periods
                self._next += self.dt
        return self._u.copy()


def load_controller(run_dir) -> PolicyController:
    """The policy of a training run (``runs/<name>/`` as ``python -m train.sac`` writes it: ``config.json`` and
    ``model.zip``) as a :class:`PolicyController` with the run's actuation, torque limit and control period."""
    run_dir = Path(run_dir)
    config_path, model_path = run_dir / "config.json", run_dir / "model.zip"
    for path in (config_path, model_path):
        if not path.is_file():
            raise ValueError(f"run_dir must hold a training run (config.json and model.zip), {path} not found")
    from stable_baselines3 import PPO, SAC

    from .envs.core import ACTUATION, MODE_DEFAULTS

    config = json.loads(config_path.read_text())
    algos = {"sac": SAC, "ppo": PPO}
    if config.get("algo") not in algos:
        raise ValueError(f"config.json's algo must be one of {sorted(algos)}, got {config.get('algo')!r}")
    env = config.get("env_kwargs", {})
    actuation = env.get("actuation", "full")
    limit = env.get("torque_limit", MODE_DEFAULTS[actuation]["torque_limit"])
    import torch

    default = torch.get_default_dtype()
    torch.set_default_dtype(torch.float32)  # the policy's layers are built in the default dtype: SB3's float32
    try:
        model = algos[config["algo"]].load(str(model_path), device="cpu")
    finally:
        torch.set_default_dtype(default)
    return PolicyController(model, ACTUATION[actuation], limit, env.get("dt", 0.05))
