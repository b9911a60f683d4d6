"""Native vector env: all N forced double pendulums advance in one batched integrator step."""

from __future__ import annotations

from collections import deque

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from torchdyn_arm.calls import eager_code

from .core import ACTUATION, MAX_SPEED, PendulumCore
from .rendering import draw_frame

__all__ = ["ForcedDoublePendulumVectorEnv"]


class ForcedDoublePendulumVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` copies of :class:`~torchdyn_arm.envs.ForcedDoublePendulumEnv` in one batched simulation.

    Created by ``gym.make_vec("torchdyn_arm/ForcedDoublePendulum-v1", num_envs=N,
    vectorization_mode="vector_entry_point", device="cpu", autoreset_mode=...)``; accepts the single env's
    arguments. ``reset(seed=s)`` seeds sub-env ``i`` with ``s + i`` like ``SyncVectorEnv``, so with the same
    seeds and actions it reproduces N single envs. Time limits are applied here (``max_episode_steps``).

    ``autoreset_mode``: ``AutoresetMode.NEXT_STEP`` (Gymnasium's default: the step after an episode ends
    returns the reset observation with zero reward) or ``AutoresetMode.SAME_STEP`` (reset at once; the last
    observation and info are in ``infos["final_obs"]`` / ``infos["final_info"]``).
    ``render()`` returns frames of the first ``min(N, 4)`` envs.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, max_episode_steps: int = 200, render_mode: str | None = None,
                 device="cpu", autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP, **kwargs):
        self.core = PendulumCore(num_envs, max_episode_steps=max_episode_steps, device=device, **kwargs)
        self.num_envs = num_envs
        self.max_episode_steps = max_episode_steps
        k = len(ACTUATION[self.core.actuation])
        self.single_action_space = spaces.Box(-1.0, 1.0, (k,), dtype=np.float32)
        high = np.array([1, 1, 1, 1, MAX_SPEED, MAX_SPEED], dtype=np.float32)
        self.single_observation_space = spaces.Box(-high, high, dtype=np.float32)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        mode = AutoresetMode(autoreset_mode)
        if mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP):
            raise ValueError(f"autoreset_mode must be NEXT_STEP or SAME_STEP, got {mode}")
        self.autoreset_mode = mode
        self.metadata = {**self.metadata, "autoreset_mode": mode, "render_fps": round(1.0 / self.core.dt)}
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.render_mode = render_mode
        self._rngs = [seeding.np_random()[0] for _ in range(num_envs)]
        self._prev_done = np.zeros(num_envs, dtype=bool)
        self._trails = [deque(maxlen=40) for _ in range(min(num_envs, 4))]

    def _reset_envs(self, idx: np.ndarray) -> None:
        self.core.reset(idx, [self._rngs[i] for i in idx])
        for i in idx:
            if i < len(self._trails):
                self._trails[i].clear()

    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        if seed is not None:
            seeds = [seed + i for i in range(self.num_envs)] if isinstance(seed, int) else list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"seed must be an int or a list of {self.num_envs} ints, got {len(seeds)}")
            self._rngs = [seeding.np_random(s)[0] for s in seeds]
        self._reset_envs(np.arange(self.num_envs))
        self._prev_done[:] = False
        n = self.num_envs
        info = {"push_force": np.zeros((n, 2)), "is_success": np.zeros(n, dtype=bool),
                "solver_failed": np.zeros(n, dtype=bool), "limit_exceeded": np.zeros(n, dtype=bool)}
        return self.core.observation(), self._masked(info)

    @staticmethod
    def _masked(info: dict) -> dict:
        out = dict(info)
        for k, v in info.items():
            out[f"_{k}"] = np.ones(len(v), dtype=bool)
        return out

    def step(self, actions):
        a = self.core.check_action(actions, self.action_space.shape)
        obs, reward, terminated, failed, info = self.core.step(a)
        truncated = failed | (self.core.t >= self.max_episode_steps)
        info.pop("tip")
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            restart = np.flatnonzero(self._prev_done)
            if len(restart):
                self._reset_envs(restart)
                reward[restart] = 0.0
                terminated[restart] = False
                truncated[restart] = False
                for v in info.values():
                    v[restart] = 0
                obs[restart] = self.core.observation(restart)
            self._prev_done = terminated | truncated
        else:
            done = np.flatnonzero(terminated | truncated)
            if len(done):
                final_obs, final_info = obs.copy(), self._masked({k: v.copy() for k, v in info.items()})
                self._reset_envs(done)
                obs[done] = self.core.observation(done)
                info["final_obs"] = final_obs
                info["final_info"] = final_info
                mask = np.zeros(self.num_envs, dtype=bool)
                mask[done] = True
                info = self._masked(info)
                info["_final_obs"] = mask
                info["_final_info"] = mask
                return obs, reward, terminated, truncated, info
        return obs, reward, terminated, truncated, self._masked(info)

    def render(self):
        if self.render_mode is None:
            return None
        frames = []
        for i, trail in enumerate(self._trails):
            with eager_code():  # a render frame never waits for a compiler
                joints = self.core.chain.joint_positions(self.core.q[i]).cpu().numpy()
            trail.append(joints[-1])
            frames.append(draw_frame(joints, list(trail), self.core.last_force[i].cpu().numpy(), self.core.length))
        return tuple(frames)
