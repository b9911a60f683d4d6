"""A batched training env on the RealAIGym robustness protocol's own simulator, its disturbances randomized.

Each episode is the protocol's 10 s swing-up from hanging at rest (:class:`train.robustness.Loop`: RK4 at 2 ms,
the lab's plant with motor inertia and friction, the measurement delayed and noisy, the commanded torque
filtered, noisy and perturbed), with the policy acting every ``period`` seconds and its torque held in between,
as :class:`~torchdyn_arm.control.PolicyController` holds it when scored. Every env of every episode draws its
own disturbance (:func:`random_cases`): with probability ``p`` one of the protocol's varied quantities (or a
perturbation profile), uniformly over the range the protocol tests, as each run of the protocol varies one; so
the policy trains on the conditions it is scored on.

Observation ``[cos q1, sin q1, cos q2, sin q2, q̇1, q̇2]`` of the *measured* state (velocities clipped to
±8π rad/s), action in [-1, 1] × 6 N·m on the active joint. The reward at the end of each control period, on the
true state, is the library env's swing-up shaping with a penalty on the change of the action:
``½ (1 + y / L) + [d < 0.1 L] - energy_cost · min(|E - E_top| / (E_top - E_bottom), 2) - ctrl_cost a² -
smooth_cost (a - a_prev)²`` (``y`` the tip's height, ``d`` its distance from the top, ``E`` the nominal
robot's energy). Episodes end together after 10 s (a time limit) and report ``is_success``: the protocol's
final-state test (:func:`train.robustness.success`).
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import torch
from torchdyn_arm.envs.sb3 import BatchVecEnv

from torchdyn_arm.control import policy_observation

from . import robustness
from .realaigym import DT, ROBOT, T_FINAL, TORQUE_LIMIT, active_joint, chain, tip_height

__all__ = ["RANGES", "random_cases", "RealAIGymVecEnv"]

#: the ranges the protocol tests (:func:`train.robustness.protocol_cases`): model parameters relative to the
#: nominal (``m1r1``, ``I1``, ``m2r2``, ``m2``, ``I2``) or absolute (``Ir`` kg·m², ``b`` N·m·s/rad, ``cf`` N·m),
#: then velocity noise σ (rad/s), torque noise σ (N·m), responsiveness and delay (s)
RANGES = {"Ir": (0.0, 1e-4), "m1r1": (0.75, 1.25), "I1": (0.75, 1.25), "b1": (-0.1, 0.1), "cf1": (-0.2, 0.2),
          "m2r2": (0.75, 1.25), "m2": (0.75, 1.25), "I2": (0.75, 1.25), "b2": (-0.1, 0.1), "cf2": (-0.2, 0.2),
          "velocity_noise": (0.0, 0.5), "torque_noise": (0.0, 1.1), "response": (0.1, 2.0), "delay": (0.0, 0.04)}


def random_cases(rng: np.random.Generator, n: int, p: float) -> robustness.Cases:
    """``n`` runs, each disturbed with probability ``p`` as a run of the protocol is: one of :data:`RANGES`'
    quantities, or a perturbation profile of the protocol's kind, picked uniformly and drawn uniformly over its
    range, the rest nominal."""
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"p must be a probability in [0, 1], got {p!r}")
    c = robustness.nominal_cases(n)
    c.perturbation = np.zeros((n, 2, len(np.arange(0.0, T_FINAL, DT))))
    names = (*RANGES, "perturbation")
    for i in np.flatnonzero(rng.random(n) < p):
        name = names[rng.integers(len(names))]
        if name == "perturbation":
            c.perturbation[i] = robustness._perturbations(rng, DT, T_FINAL)
            continue
        v = rng.uniform(*RANGES[name])
        field, j = robustness.MODEL_FIELDS.get(name, (name, None))
        target = getattr(c, field)
        if name in ("m1r1", "I1", "m2r2", "m2", "I2"):  # relative to the nominal value
            target[i, j] *= v
        elif j is None:
            target[i] = v
        else:
            target[i, j] = v
    return c


class RealAIGymVecEnv(BatchVecEnv):
    """``RealAIGymVecEnv("acrobot" | "pendubot", num_envs, period=0.02, p=0.5, seed=0)``: a stable-baselines3
    ``VecEnv`` of ``num_envs`` disturbed protocol runs (module docstring); ``p = 0``: the nominal plant."""

    def __init__(self, robot: str, num_envs: int = 8, period: float = 0.02, p: float = 0.5, seed: int = 0,
                 ctrl_cost: float = 0.01, energy_cost: float = 1.0, smooth_cost: float = 0.1,
                 t_final: float = T_FINAL):
        self.robot, self.joint = robot, active_joint(robot)
        self.hold = round(period / DT)
        if self.hold < 1 or abs(self.hold * DT - period) > 1e-9:
            raise ValueError(f"period must be a positive multiple of {DT} s, got {period!r}")
        self.period, self.p = period, p
        self.steps = round(t_final / period)  # control periods per episode
        ts = robustness._times(DT, t_final)  # the protocol's clock, step by step
        self.times = ts + [k * DT for k in range(len(ts), self.steps * self.hold)]
        self.ctrl_cost, self.energy_cost, self.smooth_cost = ctrl_cost, energy_cost, smooth_cost
        self.rng = np.random.default_rng(seed)
        self.length = float(sum(ROBOT["length"]))
        self.chain = chain()
        z = torch.zeros(2, dtype=torch.float64)
        self.energy_top = float(self.chain.energy(torch.tensor([math.pi, 0.0], dtype=torch.float64), z))
        self.energy_gap = self.energy_top - float(self.chain.energy(z, z))
        obs = gym.spaces.Box(-np.inf, np.inf, (6,), np.float32)
        self.render_mode = None
        super().__init__(num_envs, obs, gym.spaces.Box(-1.0, 1.0, (1,), np.float32))
        self._actions = None
        self.loop = None

    def _begin(self) -> np.ndarray:
        cases = random_cases(self.rng, self.num_envs, self.p)
        self.loop = robustness.Loop(cases, self.robot, seed=int(self.rng.integers(2**31)))
        self.i, self.prev = 0, np.zeros(self.num_envs)
        return policy_observation(self.loop.measure())

    def reset(self):
        return self._begin()

    def step_async(self, actions):
        a = np.asarray(actions, dtype=np.float64).reshape(-1)
        if a.shape != (self.num_envs,):
            raise ValueError(f"actions must have shape ({self.num_envs}, 1), got {np.shape(actions)}")
        self._actions = np.clip(a, -1.0, 1.0)

    def reward(self, x: np.ndarray, a: np.ndarray) -> np.ndarray:
        """The reward (module docstring) of true states ``x (N, 4)`` after actions ``a (N,)``."""
        l1, l2 = ROBOT["length"]
        height = tip_height(x[:, :2])
        across = l1 * np.sin(x[:, 0]) + l2 * np.sin(x[:, 0] + x[:, 1])
        near = np.hypot(across, height - self.length) < 0.1 * self.length
        with torch.no_grad():
            t = torch.from_numpy(x)
            energy = self.chain.energy(t[:, :2], t[:, 2:]).numpy()
        gap = np.minimum(np.abs(energy - self.energy_top) / self.energy_gap, 2.0)
        return (0.5 * (1.0 + height / self.length) + near - self.energy_cost * gap - self.ctrl_cost * a**2
                - self.smooth_cost * (a - self.prev) ** 2)

    def step_wait(self):
        a = self._actions
        u = np.zeros((self.num_envs, 2))
        u[:, self.joint] = a * TORQUE_LIMIT
        for j in range(self.hold):
            if j:
                self.loop.measure()  # the protocol's loop measures (and draws its noise) every step
            self.loop.advance(u, self.times[self.loop.k])
        self.i += 1
        x = self.loop.x.numpy().copy()
        reward = self.reward(x, a).astype(np.float32)
        self.prev = a
        obs = policy_observation(self.loop.measure())
        if self.i < self.steps:
            return obs, reward, np.zeros(self.num_envs, dtype=bool), [{} for _ in range(self.num_envs)]
        ok = robustness.success(self.loop.final())
        infos = [{"terminal_observation": obs[k], "TimeLimit.truncated": True, "is_success": bool(ok[k])}
                 for k in range(self.num_envs)]
        return self._begin(), reward, np.ones(self.num_envs, dtype=bool), infos

    def seed(self, seed=None):
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        return [seed] * self.num_envs
