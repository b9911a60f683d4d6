"""One control step of N forced double pendulums as one function of tensors (:func:`env_step`), the unit the
env compiles: the substeps of the DEL step, the pushes, the reward, the termination and the observation, in
column layout; with the numbers that configure it (:class:`EnvNumbers`) as runtime inputs and the settings that
shape its code (:class:`EnvConfig`) as constants."""

from __future__ import annotations

import math
from typing import NamedTuple

import torch

from torchdyn_arm import kernels

__all__ = ["EnvConfig", "EnvNumbers", "env_step", "joint_torques", "kernel_physics", "compiled_env_step", "MAX_SPEED"]

MAX_SPEED = 8 * math.pi  # rad/s: observation bound; beyond 4x this the state is treated as blown up


class EnvConfig(NamedTuple):
    """The static settings the compiled env step is specialized on (hashable): what changes its code."""

    substeps: int
    iters: int
    task: str
    joints: tuple


class EnvNumbers(NamedTuple):
    """The numbers that configure an env's step, runtime inputs of the compiled step (one package serves every
    torque limit, cost, bonus, time step and joint limit): :meth:`tensor` packs them, :meth:`of` unpacks them."""

    dt: float  # control period, s
    torque_limit: float  # N·m
    ctrl_cost: float
    energy_cost: float
    energy_top: float  # J, the energy of resting upright
    energy_gap: float  # J, from hanging at rest to upright (0 without gravity: no energy term)
    hold_bonus: float
    length: float  # m, l1 + l2
    success_steps: float  # control steps near the top that make a success
    lower: tuple  # rad, per joint: the position limits (the chain's, -inf: none)
    upper: tuple  # rad, per joint (inf: none)
    max_velocity: tuple  # rad/s, per joint: the velocity limits (inf: none)

    def tensor(self, dtype: torch.dtype, device) -> torch.Tensor:
        """``(15,)`` tensor of the fields, in order (a per-joint field: its two entries)."""
        flat = [float(v) for x in self for v in (x if isinstance(x, tuple) else (x,))]
        return torch.tensor(flat, dtype=dtype, device=device)

    @classmethod
    def of(cls, numbers: torch.Tensor) -> EnvNumbers:
        """The fields of a :meth:`tensor` ``(15,)``: 0-d tensors, and ``(2, 1)`` columns for the per-joint ones
        (they broadcast against column-layout ``(2, N)`` states)."""
        x = numbers.unbind(0)
        return cls(*x[:9], numbers[9:11, None], numbers[11:13, None], numbers[13:15, None])


def joint_torques(a: torch.Tensor, joints: tuple, limit: float) -> torch.Tensor:
    """Joint torques ``(2, N)`` (N·m, column layout) of actions ``a (k, N)`` (column layout) in [-1, 1] on the
    actuated joints."""
    zero = torch.zeros_like(a[0])
    return torch.stack([a[joints.index(j)] * limit if j in joints else zero for j in range(2)])


def env_step(cfg: EnvConfig, numbers, st, P, physics, q, p, a, t, on_target, push_start, push_end, push_force,
             tip_point):
    """One control step of N envs, all on the device, as one function of tensors (the compiled unit).

    Everything is in column layout (the env index last), so that the compiled step is one vectorized loop
    over the envs: ``numbers (9,)`` the :class:`EnvNumbers` as a tensor; ``q, p (2, N)``; ``a (k, N)``
    actions (clipped to [-1, 1] here); ``t, on_target (N,)`` int64 counters; pushes ``(K, N)`` start and end
    times and ``(K, 2, N)`` forces;
    ``physics(q, p, tau, (force, point)) -> (q, p, ok)`` advances one substep, with q and p as lists of
    ``(N,)`` rows. Returns ``(q, p, t, on_target, packed (17, N))`` with packed = [obs (6), reward, terminated,
    failed, is_success, push force (2), tip (2), t, on_target, limit_exceeded] (float64): the one device→host
    copy of a step. An env whose joints leave their position or velocity limits terminates (a robot's safety
    stop).
    """
    n = EnvNumbers.of(numbers)
    a = a.clamp(-1.0, 1.0)  # out-of-bound actions are clipped, as Gymnasium users expect
    tau = joint_torques(a, cfg.joints, n.torque_limit)
    time = (t * n.dt).to(q.dtype)[None, :]
    active = (push_start <= time + 1e-9) & (time + 1e-9 < push_end)  # (K, N)
    force = (push_force * active.unsqueeze(1)).sum(0)  # (2, N) world force on the tip
    q1, p1 = list(q), list(p)  # rows: nothing is materialized between the substeps
    ok = torch.ones_like(q[0], dtype=torch.bool)
    for _ in range(cfg.substeps):
        q1, p1, good = physics(q1, p1, tau, (force, tip_point))
        ok = ok & good
    qd = kernels.velocity_kernel(st, P, q1, p1, stack=False)
    for x in (*q1, *p1, *qd):
        ok = ok & torch.isfinite(x)
    for x in qd:
        ok = ok & (x.abs() < 4 * MAX_SPEED)
    q1 = torch.where(ok, torch.stack(q1), q)  # a failed env keeps its last good state
    p1 = torch.where(ok, torch.stack(p1), p)
    qd = torch.where(ok, torch.stack(qd), kernels.velocity_kernel(st, P, q1, p1))
    t = t + 1
    energy, tip = kernels.energy_kernel(st, P, q1, qd)
    height = tip[1] / n.length  # in [-1, 1], 1 = straight up
    dist = torch.sqrt(tip[0] * tip[0] + (tip[1] - n.length) ** 2)
    near = dist < 0.1 * n.length
    on_target = torch.where(near, on_target + 1, torch.zeros_like(on_target))
    ctrl = n.ctrl_cost * (a * a).sum(0)
    if cfg.task == "swingup":
        reward = 0.5 * (1.0 + height) + near.to(q.dtype) - ctrl
        # pumping towards the upright energy pays (without gravity there is no gap and no term)
        gap = (energy - n.energy_top).abs() / torch.clamp(n.energy_gap, min=1e-12)
        reward = reward - torch.where(n.energy_gap > 0, n.energy_cost * torch.clamp(gap, max=2.0), 0.0)
        # inside the target circle, closer to the top pays more (the indicator is flat)
        reward = reward + n.hold_bonus * torch.clamp(1.0 - dist / (0.1 * n.length), min=0.0)
        terminated = torch.zeros_like(near)
        success = on_target >= n.success_steps
    else:
        terminated = height < 0.75
        reward = 1.0 - ctrl
        success = ~terminated
    exceeded = ((q1 < n.lower) | (q1 > n.upper) | (qd.abs() > n.max_velocity)).any(0)
    terminated = terminated | exceeded
    success = success & ~exceeded
    failed = ~ok
    reward = torch.where(failed, torch.zeros_like(reward), reward)
    v = qd.clamp(-MAX_SPEED, MAX_SPEED)
    c, s = torch.cos(q1), torch.sin(q1)
    f = lambda x: x.to(q.dtype)
    packed = torch.stack([c[0], s[0], c[1], s[1], v[0], v[1], reward, f(terminated), f(failed), f(success),
                          force[0], force[1], tip[0], tip[1], f(t), f(on_target), f(exceeded)], 0)
    return q1, p1, t, on_target, packed


def kernel_physics(st, P, h: float, iters: int, tol: float):
    """The substep of the compiled env: the DEL step's kernel (:func:`torchdyn_arm.kernels.step_kernel`), ``ok``
    where the fixed iterations met ``tol``."""

    def physics(q, p, tau, wv):
        q1, p1, err = kernels.step_kernel(st, h, iters, P, q, p, tau, wv, stack=False)
        return q1, p1, err <= tol

    return physics


def compiled_env_step(cfg, numbers, st, P, tol, q, p, a, t, on_target, push_start, push_end, push_force,
                       tip_point):
    """:func:`env_step` with :func:`kernel_physics` at the substep ``numbers[0] / substeps`` and tolerance
    ``tol``: the function of tensors that the env compiles (its arguments flattened by
    :func:`torchdyn_arm.aot.compiled`)."""
    h = numbers[0] / cfg.substeps
    return env_step(cfg, numbers, st, P, kernel_physics(st, P, h, cfg.iters, tol), q, p, a, t, on_target,
                    push_start, push_end, push_force, tip_point)
