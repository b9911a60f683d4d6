"""Batched physics and task logic of the forced double pendulum, shared by the single and the vector env.

Everything here is vectorized over N environments (torch, float64 inside); the Gymnasium classes only add the
API (spaces, seeding, autoreset, rendering). One home for the physics keeps single ≡ vector by construction.
"""

from __future__ import annotations

import math

import numpy as np
import torch

import torchdyn_arm as tda

__all__ = ["PendulumCore", "ACTUATION", "TASKS"]

ACTUATION = {"full": (0, 1), "acrobot": (1,), "pendubot": (0,)}
TASKS = ("swingup", "balance")
MAX_SPEED = 8 * math.pi  # rad/s: observation bound; beyond 4x this the state is treated as blown up


class PendulumCore:
    """N forced double pendulums stepped by one batched variational-integrator call per substep.

    Units: SI. Joint angles q (rad) from hanging down, counter-clockwise; the tip is the end of link 2.
    """

    def __init__(self, num_envs: int, *, masses=(1.0, 1.0), lengths=(1.0, 1.0), com=None, inertia=None,
                 gravity=9.81, damping=(0.0, 0.0), dt=0.05, substeps=4, actuation="full", task="swingup",
                 torque_limit=None, push_magnitude=3.0, push_duration=0.2, push_rate=0.2,
                 max_episode_steps=200, ctrl_cost=0.01, energy_cost=1.0, compile=False, device="cpu"):
        if actuation not in ACTUATION:
            raise ValueError(f"actuation must be one of {sorted(ACTUATION)}, got {actuation!r}")
        if task not in TASKS:
            raise ValueError(f"task must be one of {TASKS}, got {task!r}")
        for name, v in (("dt", dt), ("push_duration", push_duration)):
            if not (isinstance(v, (int, float)) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v!r}")
        for name, v in (("push_magnitude", push_magnitude), ("push_rate", push_rate)):
            if not (isinstance(v, (int, float)) and v >= 0):
                raise ValueError(f"{name} must be a non-negative number, got {v!r}")
        if not (isinstance(substeps, int) and substeps >= 1):
            raise ValueError(f"substeps must be a positive int, got {substeps!r}")
        if not (isinstance(num_envs, int) and num_envs >= 1):
            raise ValueError(f"num_envs must be a positive int, got {num_envs!r}")
        self.n = num_envs
        self.device = torch.device(device)
        self.dtype = torch.float64
        self.chain = tda.double_pendulum(masses, lengths, com=com, inertia=inertia, gravity=gravity,
                                         damping=damping).to(device=self.device)
        self.length = float(sum(lengths))
        self.dt, self.substeps = float(dt), substeps
        # compile (training): a fixed-iteration Newton step, torch.compile'd (3 iterations from the O(h³) warm
        # start meet the tolerance in practice; a batch where some env does not is re-solved adaptively).
        # Eager, the adaptive solver was measured faster, so the fixed path is used only compiled.
        self.integ = tda.VariationalIntegrator(self.chain, self.dt / substeps, on_failure="flag",
                                               fast_iters=3 if compile else None, compile=compile)
        self.actuation, self.task = actuation, task
        self.joints = ACTUATION[actuation]
        if torque_limit is None:
            torque_limit = {"full": 4.0, "acrobot": 6.0, "pendubot": 6.0}[actuation]
        self.torque_limit = float(torque_limit)
        self.push_magnitude, self.push_duration, self.push_rate = push_magnitude, push_duration, push_rate
        self.max_episode_steps = max_episode_steps
        self.ctrl_cost = ctrl_cost
        if not (isinstance(energy_cost, (int, float)) and energy_cost >= 0):
            raise ValueError(f"energy_cost must be a non-negative number, got {energy_cost!r}")
        self.energy_cost = float(energy_cost)
        # swing-up shaping: the energy of resting upright and the energy gap from hanging at rest to it
        z2 = torch.zeros(2, dtype=self.dtype, device=self.device)
        up = torch.tensor([math.pi, 0.0], dtype=self.dtype, device=self.device)
        self.energy_top = float(self.chain.energy(up, z2))
        self.energy_gap = self.energy_top - float(self.chain.energy(z2, z2))
        # at most K pushes per episode are drawn (the expected count is rate * T; K covers it with margin)
        T = max_episode_steps * self.dt
        self.K = int(push_rate * T + 6 * math.sqrt(push_rate * T + 1) + 2) if push_rate > 0 else 1
        z = lambda *s, dtype=self.dtype: torch.zeros(*s, dtype=dtype, device=self.device)
        self.q, self.p = z(num_envs, 2), z(num_envs, 2)
        self.t = np.zeros(num_envs, dtype=np.int64)  # control steps since reset
        self.on_target = np.zeros(num_envs, dtype=np.int64)  # consecutive steps with the tip near the top
        self.push_start, self.push_end = z(num_envs, self.K), z(num_envs, self.K)
        self.push_force = z(num_envs, self.K, 2)
        self.tip_point = self.chain.b[1].to(self.device)  # COM of link 2 -> tip, in link 2's frame
        self.success_steps = round(2.0 / self.dt)
        self.last_force = z(num_envs, 2)

    # -- state ------------------------------------------------------------------------------------------------

    def reset(self, idx: np.ndarray, rngs: list) -> None:
        """Reset environments ``idx`` with their generators ``rngs`` (one per index, same order)."""
        q0 = np.zeros((len(idx), 2))
        qd0 = np.zeros((len(idx), 2))
        T = self.max_episode_steps * self.dt
        starts = np.full((len(idx), self.K), np.inf)
        forces = np.zeros((len(idx), self.K, 2))
        for k, rng in enumerate(rngs):
            if self.task == "swingup":
                q0[k] = rng.uniform(-0.1, 0.1, 2)
                qd0[k] = rng.uniform(-0.1, 0.1, 2)
            else:
                q0[k] = np.array([math.pi, 0.0]) + rng.uniform(-0.05, 0.05, 2)
                qd0[k] = rng.uniform(-0.05, 0.05, 2)
            if self.push_rate > 0 and self.push_magnitude > 0:
                gaps = rng.exponential(1.0 / self.push_rate, self.K)
                starts[k] = np.cumsum(gaps)
                angle = rng.uniform(0, 2 * math.pi, self.K)
                mag = self.push_magnitude * rng.uniform(0.5, 1.0, self.K)
                forces[k] = np.stack([mag * np.cos(angle), mag * np.sin(angle)], -1)
        starts[starts > T] = np.inf
        ti = torch.as_tensor(idx, device=self.device)
        tt = lambda x: torch.as_tensor(x, dtype=self.dtype, device=self.device)
        self.q[ti] = tt(q0)
        self.p[ti] = self.integ.momentum(tt(q0), tt(qd0))
        self.push_start[ti] = tt(starts)
        self.push_end[ti] = tt(starts + self.push_duration)
        self.push_force[ti] = tt(forces)
        self.last_force[ti] = 0.0
        self.t[idx] = 0
        self.on_target[idx] = 0

    def velocity(self) -> torch.Tensor:
        return self.integ.velocity(self.q, self.p)

    def tip(self, q=None) -> torch.Tensor:
        return self.chain.joint_positions(self.q if q is None else q)[..., -1, :]

    def observation(self) -> np.ndarray:
        qd = self.velocity().clamp(-MAX_SPEED, MAX_SPEED)
        c, s = torch.cos(self.q), torch.sin(self.q)
        obs = torch.stack([c[:, 0], s[:, 0], c[:, 1], s[:, 1], qd[:, 0], qd[:, 1]], dim=-1)
        return obs.to(torch.float32).cpu().numpy()

    # -- dynamics ---------------------------------------------------------------------------------------------

    def check_action(self, action, shape) -> np.ndarray:
        a = np.asarray(action, dtype=np.float64)
        if a.shape != shape:
            raise ValueError(f"action must have shape {shape}, got {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError(f"action must be finite, got {action!r}")
        return np.clip(a, -1.0, 1.0)  # out-of-bound actions are clipped, as Gymnasium users expect

    def torques(self, a: np.ndarray) -> torch.Tensor:
        tau = torch.zeros(self.n, 2, dtype=self.dtype, device=self.device)
        tau[:, list(self.joints)] = torch.as_tensor(a, dtype=self.dtype, device=self.device) * self.torque_limit
        return tau

    def push(self) -> torch.Tensor:
        """World force on the tip now: the sum of the active pulses, ``(N, 2)``."""
        time = torch.as_tensor(self.t * self.dt, dtype=self.dtype, device=self.device)[:, None]
        active = (self.push_start <= time + 1e-9) & (time + 1e-9 < self.push_end)
        return (self.push_force * active.unsqueeze(-1)).sum(-2)

    def step(self, a: np.ndarray):
        """Advance all envs by one control step with clipped actions ``a (N, n_act)``.

        Returns reward, terminated, failed (solver failure or blow-up), info dict of arrays.
        """
        tau = self.torques(a)
        force = self.push()
        wrench = [tda.Wrench(1, force, point=self.tip_point)]
        q, p = self.q, self.p
        ok = torch.ones(self.n, dtype=torch.bool, device=self.device)
        with torch.no_grad():
            for _ in range(self.substeps):
                q, p, info = self.integ.step(q, p, tau, wrench, return_info=True)
                ok &= info.converged
            qd = self.integ.velocity(q, p)
            ok &= torch.isfinite(q).all(-1) & torch.isfinite(p).all(-1) & (qd.abs() < 4 * MAX_SPEED).all(-1)
        okc = ok.unsqueeze(-1)
        self.q = torch.where(okc, q, self.q)  # a failed env keeps its last good state (its episode is truncated)
        self.p = torch.where(okc, p, self.p)
        self.last_force = force
        self.t += 1
        tip = self.tip()
        height = (tip[:, 1] / self.length).cpu().numpy()  # in [-1, 1], 1 = straight up
        dist = torch.linalg.vector_norm(tip - torch.tensor([0.0, self.length], dtype=self.dtype,
                                                           device=self.device), dim=-1).cpu().numpy()
        near = dist < 0.1 * self.length
        self.on_target = np.where(near, self.on_target + 1, 0)
        ctrl = self.ctrl_cost * (np.asarray(a) ** 2).sum(-1)
        if self.task == "swingup":
            reward = 0.5 * (1.0 + height) + near.astype(np.float64) - ctrl
            if self.energy_cost > 0 and self.energy_gap > 0:  # pumping towards the upright energy pays (no g: off)
                gap = np.abs(self.energy() - self.energy_top) / self.energy_gap
                reward = reward - self.energy_cost * np.minimum(gap, 2.0)
            terminated = np.zeros(self.n, dtype=bool)
        else:
            terminated = height < 0.75
            reward = 1.0 - ctrl
        failed = ~ok.cpu().numpy()
        reward = np.where(failed, 0.0, reward)
        info = {
            "push_force": force.cpu().numpy(),
            "tip": tip.cpu().numpy(),
            "is_success": self.on_target >= self.success_steps if self.task == "swingup" else ~terminated,
            "solver_failed": failed,
        }
        return reward, terminated, failed, info

    def energy(self) -> np.ndarray:
        return self.chain.energy(self.q, self.velocity()).cpu().numpy()
