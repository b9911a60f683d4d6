"""A stable-baselines3 ``VecEnv`` over the native batched environment.

SB3's API differs from Gymnasium's vector API: ``step`` returns ``dones`` and a list of per-env info dicts,
resets finished envs at once and puts the last observation in ``info["terminal_observation"]``, and marks
time-limit truncations with ``info["TimeLimit.truncated"]``.
"""

from __future__ import annotations

import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from .vector import ForcedDoublePendulumVectorEnv

__all__ = ["BatchVecEnv", "SB3VecEnv"]


class BatchVecEnv(VecEnv):
    """A ``VecEnv`` whose envs are one batched object (:attr:`batch`, by default the VecEnv itself): SB3's
    per-env attribute and method calls go to that object, once per index asked for."""

    @property
    def batch(self):
        """The object that holds every env."""
        return self

    def close(self):
        """Nothing to release."""

    def _indices(self, indices):
        if indices is None:
            return range(self.num_envs)
        return [indices] if isinstance(indices, int) else indices

    def get_attr(self, attr_name, indices=None):
        """The batch's attribute, once per index."""
        return [getattr(self.batch, attr_name) for _ in self._indices(indices)]

    def set_attr(self, attr_name, value, indices=None):
        """Set the batch's attribute (for every env at once)."""
        setattr(self.batch, attr_name, value)

    def env_method(self, method_name, *args, indices=None, **kwargs):
        """The batch's method called once per index."""
        return [getattr(self.batch, method_name)(*args, **kwargs) for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None):
        """No env is wrapped."""
        return [False for _ in self._indices(indices)]

    def get_images(self):
        """No images."""
        return []


class SB3VecEnv(BatchVecEnv):
    """``SB3VecEnv(num_envs, **env_kwargs)``: PPO/SAC train on the batched pendulum directly."""

    def __init__(self, num_envs: int = 8, seed: int | None = None, **env_kwargs):
        env_kwargs.pop("autoreset_mode", None)
        self.venv = ForcedDoublePendulumVectorEnv(num_envs, autoreset_mode=AutoresetMode.SAME_STEP, **env_kwargs)
        super().__init__(num_envs, self.venv.single_observation_space, self.venv.single_action_space)
        self.render_mode = None
        self._seed = seed
        self._actions = None

    def reset(self):
        obs, _ = self.venv.reset(seed=self._seed)
        self._seed = None  # later resets continue the seeded streams
        return obs

    def seed(self, seed: int | None = None):
        self._seed = seed
        return [None if seed is None else seed + i for i in range(self.num_envs)]

    def step_async(self, actions):
        a = np.asarray(actions)
        shape = (self.num_envs, *self.action_space.shape)
        if a.shape == shape[:1] and shape[1:] == (1,):  # one actuated joint: (N,) is unambiguous
            a = a[:, None]
        if a.shape != shape:  # never reshape: a transposed batch would silently swap envs and joints
            raise ValueError(f"actions must have shape {shape}, got {a.shape}")
        self._actions = a

    def step_wait(self):
        obs, rew, term, trunc, info = self.venv.step(self._actions)
        dones = term | trunc
        infos = []
        final = info.get("final_obs")
        for i in range(self.num_envs):
            d = {"push_force": info["push_force"][i], "is_success": bool(info["is_success"][i]),
                 "solver_failed": bool(info["solver_failed"][i])}
            if dones[i]:
                d["terminal_observation"] = final[i]
                d["TimeLimit.truncated"] = bool(trunc[i] and not term[i])
                fi = info["final_info"]
                d["is_success"] = bool(fi["is_success"][i])
                d["solver_failed"] = bool(fi["solver_failed"][i])
            infos.append(d)
        return obs, rew.astype(np.float32), dones, infos

    @property
    def batch(self):
        """The native batched env."""
        return self.venv

    def close(self):
        """Close the native batched env."""
        self.venv.close()
