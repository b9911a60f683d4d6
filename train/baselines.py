"""Model-based baselines for the forced double pendulum: ``python -m train.baselines [--actuation full] ...``.

:class:`LQRController` holds the pendulum upright: the discrete-time LQR of the dynamics linearized at the top
(the library's ``forward_dynamics`` differentiated by autograd, zero-order hold over the control period, as the
env holds an action), saturated at the env's torque limit. :class:`EnergySwingUp` adds an energy-pumping
swing-up (Åström–Furuta style, on the actuated joints) and hands over to the LQR inside its basin. Both have
SB3's ``predict(obs, deterministic)`` so :func:`train.common.evaluate` scores them like a trained policy, with
the env's own success rule, on the same seeds.

They are the reference a learned policy is judged against, and the check that a mode's defaults (torque limit,
pushes) make its task feasible at all.
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import torch

from .common import evaluate

__all__ = ["LQRController", "EnergySwingUp", "linearize_top", "hold_from_top", "main"]


def _core(kwargs: dict):
    from torchdyn_arm.envs.core import PendulumCore

    keep = {k: v for k, v in kwargs.items() if k not in ("max_episode_steps",)}
    return PendulumCore(1, compile=False, **keep)


def linearize_top(core) -> tuple[np.ndarray, np.ndarray]:
    """Continuous linearization ``ẋ = A x + B u`` at the upright rest ``q = (π, 0)``, ``x = (q - q_top, q̇)``
    (4,), ``u`` the torques (N·m) of the actuated joints (k,)."""
    chain = core.chain
    joints = core.joints

    def f(x, u):
        tau = torch.zeros(2, dtype=x.dtype)
        tau = tau.index_put((torch.tensor(joints),), u)
        q = x[:2] + torch.tensor([math.pi, 0.0], dtype=x.dtype)
        return torch.cat([x[2:], chain.forward_dynamics(q, x[2:], tau)])

    x0 = torch.zeros(4, dtype=torch.float64)
    u0 = torch.zeros(len(joints), dtype=torch.float64)
    A, B = torch.autograd.functional.jacobian(f, (x0, u0))
    return A.numpy(), B.numpy()


def _wrap(x):
    return (x + np.pi) % (2 * np.pi) - np.pi


def _state(obs: np.ndarray):
    """Joint angles (from hanging down) and velocities ``(N, 2)`` of observations ``(N, 6)``."""
    obs = np.asarray(obs, dtype=np.float64).reshape(-1, 6)
    q = np.stack([np.arctan2(obs[:, 1], obs[:, 0]), np.arctan2(obs[:, 3], obs[:, 2])], -1)
    return q, obs[:, 4:6]


class LQRController:
    """Saturated discrete LQR at the top: ``a = clip(-K x / torque_limit, -1, 1)``.

    ``x = (wrap(q1 - π), wrap(q2), q̇1, q̇2)``; ``K`` solves the discrete Riccati equation of the zero-order-hold
    discretization at the control period ``dt``, with state cost ``diag(Q)`` and torque cost ``R`` per (N·m)².
    """

    def __init__(self, env_kwargs: dict, Q=(10.0, 10.0, 1.0, 1.0), R: float = 0.1):
        from scipy.linalg import expm, solve_discrete_are

        core = _core(env_kwargs)
        A, B = linearize_top(core)
        n, k = B.shape
        M = np.zeros((n + k, n + k))
        M[:n, :n], M[:n, n:] = A, B
        E = expm(M * core.dt)
        Ad, Bd = E[:n, :n], E[:n, n:]
        Qm, Rm = np.diag(Q), R * np.eye(k)
        P = solve_discrete_are(Ad, Bd, Qm, Rm)
        self.K = np.linalg.solve(Rm + Bd.T @ P @ Bd, Bd.T @ P @ Ad)  # (k, 4)
        self.P = P  # cost-to-go x' P x: the basin test of EnergySwingUp uses it
        self.core, self.limit = core, core.torque_limit  # the model it was designed on (EnergySwingUp uses it)
        self.closed_loop_poles = np.linalg.eigvals(Ad - Bd @ self.K)

    def error(self, obs):
        q, qd = _state(obs)
        return np.concatenate([_wrap(q - np.array([np.pi, 0.0])), qd], -1)

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        u = -self.error(obs) @ self.K.T
        return np.clip(u / self.limit, -1.0, 1.0).astype(np.float32), None


class EnergySwingUp:
    """Energy pumping towards the upright energy, then the LQR of :class:`LQRController` near the top.

    Swing-up law: the shoulder, where actuated, pumps ``τ1 = k_E (E_top - E) q̇1`` (``Ė = τ · q̇``) while an
    actuated elbow is held straight, ``τ2 = -k_p q2 - k_d q̇2``; the acrobot pumps with the elbow,
    ``τ2 = k_E (E_top - E) q̇2``; saturated. The LQR takes over when ``x' P x`` of its cost-to-go falls below
    ``basin``.
    """

    def __init__(self, env_kwargs: dict, k_energy: float = 1.0, k_p: float = 10.0, k_d: float = 2.0,
                 basin: float = 200.0, **lqr):
        self.lqr = LQRController(env_kwargs, **lqr)
        core = self.lqr.core
        self.chain, self.joints, self.limit = core.chain, core.joints, core.torque_limit
        self.energy_top = core.energy_top
        self.k_energy, self.k_p, self.k_d, self.basin = k_energy, k_p, k_d, basin

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        q, qd = _state(obs)
        x = self.lqr.error(obs)
        with torch.no_grad():
            E = self.chain.energy(torch.as_tensor(q), torch.as_tensor(qd)).numpy()
        pump = self.k_energy * (self.energy_top - E)  # (N,): times q̇_j, the power of joint j's torque
        tau = np.zeros_like(qd)
        if 0 in self.joints:  # shoulder pumps; an actuated elbow is held straight (a single pendulum swings up)
            tau[:, 0] = pump * qd[:, 0]
            tau[:, 1] = -self.k_p * _wrap(q[:, 1]) - self.k_d * qd[:, 1]
        else:  # acrobot: only the elbow can pump
            tau[:, 1] = pump * qd[:, 1]
        a_swing = np.clip(tau[:, list(self.joints)] / self.limit, -1.0, 1.0)
        a_lqr, _ = self.lqr.predict(obs)
        near = np.einsum("ni,ij,nj->n", x, self.lqr.P, x) < self.basin
        return np.where(near[:, None], a_lqr, a_swing).astype(np.float32), None


def hold_from_top(controller, env_kwargs: dict, episodes: int, seed: int) -> dict:
    """Success of ``controller`` at holding the swing-up goal: each episode starts at the balance task's start
    (q = (π, 0) + U(-0.05, 0.05), q̇ = U(-0.05, 0.05)) with the mode's pushes, and succeeds by the swing-up
    task's rule (tip within 0.1 (l1 + l2) of the top for the last 2 s). No fall terminates an episode: an
    acrobot's recovery bends the elbow far enough to trip the balance task's 0.75 (l1 + l2) fall line."""
    from gymnasium.utils import seeding
    from torchdyn_arm.envs.core import PendulumCore

    from torchdyn_arm.calls import eager_code

    kw = {k: v for k, v in env_kwargs.items() if k not in ("task", "max_episode_steps")}
    steps = env_kwargs.get("max_episode_steps", 200)
    core = PendulumCore(episodes, task="swingup", max_episode_steps=steps, compile=False, **kw)
    rngs = [seeding.np_random(seed + i)[0] for i in range(episodes)]
    core.reset(np.arange(episodes), rngs)
    q0 = np.array([np.pi, 0.0]) + np.stack([r.uniform(-0.05, 0.05, 2) for r in rngs])
    qd0 = np.stack([r.uniform(-0.05, 0.05, 2) for r in rngs])
    tt = lambda x: torch.as_tensor(x, dtype=core.dtype, device=core.device)
    core.qc = tt(q0).t().contiguous()
    with eager_code():
        core.pc = core.integ.momentum(tt(q0), tt(qd0)).t().contiguous()
    obs, ret = core.observation(), np.zeros(episodes)
    for _ in range(steps):
        a, _ = controller.predict(obs, deterministic=True)
        obs, r, _, failed, info = core.step(np.asarray(a, dtype=np.float64).reshape(episodes, -1))
        ret += r
    return {"success_rate": float(info["is_success"].mean()), "mean_return": float(ret.mean()),
            "episodes": episodes}


def main(argv=None) -> dict:
    """Score the LQR hold (:func:`hold_from_top`) and the energy swing-up + LQR (the env's swing-up task) of one
    mode, with the env's success rule over ``--eval-episodes`` episodes; print and return them as JSON."""
    from .common import env_arguments, env_kwargs

    ap = env_arguments(argparse.ArgumentParser(description=__doc__.splitlines()[0]))
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    kwargs = env_kwargs(args)
    kwargs.pop("task")
    seed = 20_000 + args.seed
    lqr = LQRController(kwargs)
    result = {"lqr_hold": hold_from_top(lqr, kwargs, args.eval_episodes, seed),
              "energy_swingup_lqr": evaluate(EnergySwingUp(kwargs), {**kwargs, "task": "swingup"},
                                             args.eval_episodes, seed),
              "closed_loop_poles_abs": np.abs(lqr.closed_loop_poles).round(3).tolist(), "env_kwargs": kwargs}
    print(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
