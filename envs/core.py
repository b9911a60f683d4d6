"""Batched physics and task logic of the forced double pendulum, shared by the single and the vector env.

Everything here is vectorized over N environments (torch, float64 inside); the Gymnasium classes only add the
API (spaces, seeding, autoreset, rendering). One home for the physics keeps single ≡ vector by construction.
"""

from __future__ import annotations

import math

import numpy as np
import torch

import torchdyn_arm as tda
from torchdyn_arm import aot, kernels, structure
from torchdyn_arm._batch import check_number
from torchdyn_arm.calls import eager_code
from torchdyn_arm.solver import DEFAULT_ITERS, default_tolerance

from .step import MAX_SPEED, EnvConfig, EnvNumbers, compiled_env_step, env_step, joint_torques

__all__ = ["PendulumCore", "EnvConfig", "EnvNumbers", "env_step", "ACTUATION", "TASKS", "MODE_DEFAULTS", "START",
           "MAX_SPEED", "checked_limits"]

ACTUATION = {"full": (0, 1), "acrobot": (1,), "pendubot": (0,)}
# Each actuation mode's defaults for the arguments left None. The under-actuated modes have their own so that
# their task is feasible. With the full mode's 3 N pushes a saturated LQR at the top (train.baselines, 40-50
# episodes) holds the acrobot of uniform rods in 10-13 % and the pendubot in 32-74 % of episodes at 6-20 N·m; the
# uniform-rod acrobot is held in only ~40 % even without pushes (its LQR basin is < 0.03 rad in q1, unsaturated).
# With Acrobot-v1's link inertias (1 kg·m²) for the acrobot, 10 N·m and the pushes scaled down, the LQR holds
# 98-100 % of 100 episodes (two seeds) in both modes.
MODE_DEFAULTS = {
    "full": {"torque_limit": 4.0, "push_magnitude": 3.0, "inertia": None, "hold_bonus": 1.0},
    "acrobot": {"torque_limit": 10.0, "push_magnitude": 0.75, "inertia": (1.0, 1.0), "hold_bonus": 0.0},
    "pendubot": {"torque_limit": 10.0, "push_magnitude": 1.5, "inertia": None, "hold_bonus": 0.0},
}
TASKS = ("swingup", "balance")
#: the start state of each task, its centre angles in rad and the half width of its uniform draw (rad for q,
#: rad/s for q̇)
START = {"swingup": ((0.0, 0.0), 0.1), "balance": ((math.pi, 0.0), 0.05)}


def checked_limits(limits, task: str, torque_limit: float, joints: tuple) -> dict:
    """The chain's joint limits (as :class:`torchdyn_arm.JointLimits` fields): the position and velocity ones
    given (``limits``, a mapping with any of ``lower``, ``upper``, ``velocity``: 2 numbers each, or one for both
    joints), the effort ones ``torque_limit`` (N·m) on the actuated ``joints`` (none on a passive one). The
    position and velocity limits must leave room for the task's start states; ``ValueError`` naming them
    otherwise."""
    given = {} if limits is None else limits
    if not isinstance(given, dict):
        raise ValueError(f"limits must be a mapping with any of 'lower', 'upper', 'velocity', got {limits!r}")
    if "effort" in given:
        raise ValueError("limits must not give 'effort': the env's effort limit is torque_limit (N·m on the "
                         f"actuated joints), got limits['effort'] = {given['effort']!r}")
    unknown = sorted(set(given) - {"lower", "upper", "velocity"})
    if unknown:
        raise ValueError(f"limits must have keys among ['lower', 'upper', 'velocity'], got {unknown}")
    inf = math.inf
    effort = [torque_limit if j in joints else inf for j in range(2)]
    checked = tda.JointLimits.of({**given, "effort": effort}, 2)
    # the start states of reset
    centre, w = START[task]
    centre = torch.tensor(centre, dtype=torch.float64)
    if bool(((checked.lower > centre - w) | (checked.upper < centre + w)).any()):
        raise ValueError(f"limits.lower and limits.upper must contain the {task} task's start angles "
                         f"{(centre - w).tolist()} to {(centre + w).tolist()} rad, got {checked.lower.tolist()} "
                         f"and {checked.upper.tolist()}")
    if bool((checked.velocity <= w).any()):
        raise ValueError(f"limits.velocity must exceed the {task} task's start speeds ({w} rad/s), got "
                         f"{checked.velocity.tolist()}")
    return checked._asdict()


class PendulumCore:
    """N forced double pendulums; one control step (substeps, pushes, reward, bookkeeping, observation) is one
    call of :func:`~torchdyn_arm.envs.step.env_step`: compiled with the DEL step's kernel by default, or eager on
    the library's general integrator (``compile=False``, or ``TORCHDYN_ARM_COMPILE=0``; same numbers to ~1e-12).

    Units: SI. Joint angles q (rad) from hanging down, counter-clockwise; the tip is the end of link 2.
    """

    def __init__(self, num_envs: int, *, masses=(1.0, 1.0), lengths=(1.0, 1.0), com=None, inertia=None,
                 gravity=9.81, damping=(0.0, 0.0), dt=0.05, substeps=4, actuation="full", task="swingup",
                 torque_limit=None, push_magnitude=None, push_duration=0.2, push_rate=0.2,
                 max_episode_steps=200, ctrl_cost=0.01, energy_cost=1.0, hold_bonus=None, limits=None, compile=None,
                 device="cpu"):
        if actuation not in ACTUATION:
            raise ValueError(f"actuation must be one of {sorted(ACTUATION)}, got {actuation!r}")
        if task not in TASKS:
            raise ValueError(f"task must be one of {TASKS}, got {task!r}")
        defaults = MODE_DEFAULTS[actuation]
        push_magnitude = defaults["push_magnitude"] if push_magnitude is None else push_magnitude
        inertia = defaults["inertia"] if inertia is None else inertia
        # each a real, finite number, never a bool
        dt = check_number(dt, "dt", minimum=0, strict=True)
        push_duration = check_number(push_duration, "push_duration", minimum=0, strict=True)
        push_magnitude = check_number(push_magnitude, "push_magnitude", minimum=0)
        push_rate = check_number(push_rate, "push_rate", minimum=0)
        ctrl_cost = check_number(ctrl_cost, "ctrl_cost", minimum=0)
        substeps = check_number(substeps, "substeps", integer=True, minimum=1)
        num_envs = check_number(num_envs, "num_envs", integer=True, minimum=1)
        max_episode_steps = check_number(max_episode_steps, "max_episode_steps", integer=True, minimum=1)
        if torque_limit is not None:
            torque_limit = check_number(torque_limit, "torque_limit", minimum=0, strict=True)
        check_number(gravity, "gravity")
        if compile not in (None, True, False):
            raise ValueError(f"compile must be None, True or False, got {compile!r}")
        self.n = num_envs
        self.device = torch.device(device)
        self.dtype = torch.float64
        self.joints = ACTUATION[actuation]
        self.torque_limit = float(defaults["torque_limit"] if torque_limit is None else torque_limit)
        limits = checked_limits(limits, task, self.torque_limit, self.joints)
        self.chain = tda.double_pendulum(masses, lengths, com=com, inertia=inertia, gravity=gravity,
                                         damping=damping, limits=limits).to(device=self.device)
        self.length = float(sum(lengths))
        self.dt, self.substeps = float(dt), substeps
        # the general integrator: the eager path, and the fallback for envs whose fixed iterations missed tol
        self.integ = tda.VariationalIntegrator(self.chain, self.dt / substeps, on_failure="flag", compile=False)
        self.compile = compile
        self.actuation, self.task = actuation, task
        self.push_magnitude, self.push_duration, self.push_rate = push_magnitude, push_duration, push_rate
        self.max_episode_steps = max_episode_steps
        self.ctrl_cost = ctrl_cost
        self.energy_cost = check_number(energy_cost, "energy_cost", minimum=0)
        hold_bonus = defaults["hold_bonus"] if hold_bonus is None else hold_bonus
        self.hold_bonus = check_number(hold_bonus, "hold_bonus", minimum=0)
        # swing-up shaping: the energy of resting upright and the energy gap from hanging at rest to it
        z2 = torch.zeros(2, dtype=self.dtype, device=self.device)
        up = torch.tensor([math.pi, 0.0], dtype=self.dtype, device=self.device)
        self.energy_top = float(self.chain.energy(up, z2))
        self.energy_gap = self.energy_top - float(self.chain.energy(z2, z2))
        # at most K pushes per episode are drawn (the expected count is rate * T; K covers it with margin)
        T = max_episode_steps * self.dt
        self.K = int(push_rate * T + 6 * math.sqrt(push_rate * T + 1) + 2) if push_rate > 0 else 1
        z = lambda *s, dtype=self.dtype: torch.zeros(*s, dtype=dtype, device=self.device)
        self.qc, self.pc = z(2, num_envs), z(2, num_envs)  # column layout (the fused kernels' own)
        self._t = z(num_envs, dtype=torch.int64)  # control steps since reset (device)
        self._on_target = z(num_envs, dtype=torch.int64)  # consecutive steps with the tip near the top
        self.t = np.zeros(num_envs, dtype=np.int64)  # host copy, refreshed from each step's one transfer
        self.push_start, self.push_end = z(self.K, num_envs), z(self.K, num_envs)  # column layout
        self.push_force = z(self.K, 2, num_envs)
        self.tip_point = self.chain.b[1].to(self.device)  # COM of link 2 -> tip, in link 2's frame
        self.success_steps = round(2.0 / self.dt)
        self._packed = z(17, num_envs)  # the last step's packed output (device, column layout)
        self.st = structure.structure_of(self.chain, [tda.Wrench(1, self.tip_point, point=self.tip_point)], z2)
        self.P = kernels.kernel_params(self.chain, z2)
        # 3 fixed iterations at h = 12.5 ms; an env that misses tol is redone by the adaptive solver
        self.cfg = EnvConfig(substeps, DEFAULT_ITERS, task, self.joints)
        lim = self.chain.limits
        self.numbers = EnvNumbers(self.dt, self.torque_limit, float(ctrl_cost), self.energy_cost, self.energy_top,
                                  self.energy_gap, self.hold_bonus, self.length, self.success_steps,
                                  *(tuple(x.tolist()) for x in (lim.lower, lim.upper, lim.velocity))
                                  ).tensor(self.dtype, self.device)
        # the fast path's tolerance (the integrator's default), a tensor so that changing it does not recompile
        self.fast_tol = torch.tensor(default_tolerance(self.dtype), dtype=self.dtype, device=self.device)
        self._kernel = None  # the compiled env step (a function of the flat tensor arguments), set at first step

    @property
    def q(self) -> torch.Tensor:
        """Joint angles ``(N, 2)`` (a view of the column-layout state)."""
        return self.qc.t()

    @property
    def last_force(self) -> torch.Tensor:
        """The push force ``(N, 2)`` (N, world frame) on each tip during the last step (zero after a reset)."""
        return self._packed[10:12].t()

    @property
    def p(self) -> torch.Tensor:
        """Discrete momenta ``(N, 2)``."""
        return self.pc.t()

    # -- state ------------------------------------------------------------------------------------------------

    def reset(self, idx: np.ndarray, rngs: list) -> None:
        """Reset environments ``idx`` with their generators ``rngs`` (one per index, same order)."""
        n, K = len(idx), self.K
        T = self.max_episode_steps * self.dt
        pushes = self.push_rate > 0 and self.push_magnitude > 0
        # Each env draws from its own generator (a vector env's env i equals the single env of its seed), in
        # the order the per-env draws always had: uniform(a, b, m) is a + (b - a) * random(m) in numpy, so the
        # start state's 4 uniforms and the pushes' 2K are one call each, and the rest is done for all at once.
        u0, gaps, u1 = np.zeros((n, 4)), np.full((n, K), np.inf), np.zeros((n, 2 * K))
        for k, rng in enumerate(rngs):
            u0[k] = rng.random(4)
            if pushes:
                gaps[k] = rng.exponential(1.0 / self.push_rate, K)
                u1[k] = rng.random(2 * K)
        centre, w = START[self.task]
        x = -w + (w - -w) * u0  # as rng.uniform(-w, w, 4) computes it
        q0 = x[:, :2] + np.array(centre)
        qd0 = x[:, 2:]
        starts = np.cumsum(gaps, -1)
        angle = 0.0 + (2 * math.pi - 0.0) * u1[:, :K]
        mag = self.push_magnitude * (0.5 + (1.0 - 0.5) * u1[:, K:])
        forces = np.stack([mag * np.cos(angle), mag * np.sin(angle)], -1) if pushes else np.zeros((n, K, 2))
        starts[starts > T] = np.inf
        ti = torch.as_tensor(idx, device=self.device)
        tt = lambda x: torch.as_tensor(x, dtype=self.dtype, device=self.device)
        self.q[ti] = tt(q0)
        with eager_code():  # off the hot path: a reset never waits for a compiler (calls.COMPILE_AFTER_S)
            self.p[ti] = self.integ.momentum(tt(q0), tt(qd0))
        self.push_start[:, ti] = tt(starts).t()
        self.push_end[:, ti] = tt(starts + self.push_duration).t()
        self.push_force[..., ti] = tt(forces).permute(1, 2, 0)
        self._packed[10:12, ti] = 0.0
        self.t[idx] = 0
        self._t[ti] = 0
        self._on_target[ti] = 0

    def velocity(self) -> torch.Tensor:
        """``(N, 2)`` joint velocities (rad/s) of the current state, from its momenta."""
        with eager_code():
            return self.integ.velocity(self.q, self.p)

    def tip(self, q=None) -> torch.Tensor:
        """``(N, 2)`` world position of the tip (m) at ``q`` (default: the current state)."""
        with eager_code():
            return self.chain.joint_positions(self.q if q is None else q)[..., -1, :]

    def observation(self, idx=None) -> np.ndarray:
        """Observations ``(N, 6)`` float32 (or of the envs ``idx``), from the current state."""
        q, p = (self.q, self.p) if idx is None else (self.q[torch.as_tensor(idx, device=self.device)],
                                                     self.p[torch.as_tensor(idx, device=self.device)])
        with eager_code():
            qd = self.integ.velocity(q, p).clamp(-MAX_SPEED, MAX_SPEED)
        c, s = torch.cos(q), torch.sin(q)
        obs = torch.stack([c[:, 0], s[:, 0], c[:, 1], s[:, 1], qd[:, 0], qd[:, 1]], dim=-1)
        return obs.to(torch.float32).cpu().numpy()

    # -- dynamics ---------------------------------------------------------------------------------------------

    def check_action(self, action, shape) -> np.ndarray:
        """The action as a float64 array of ``shape`` (clipped to [-1, 1] later, in the step); a non-numeric,
        non-finite or wrongly shaped action raises ``ValueError``."""
        try:
            a = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"action must be an array of real numbers of shape {shape}, got {action!r}") from None
        if a.shape != shape:
            raise ValueError(f"action must have shape {shape}, got {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError(f"action must be finite, got {action!r}")
        return a  # out-of-bound actions are clipped in the step (on the device)

    def torques(self, a: np.ndarray) -> torch.Tensor:
        """Joint torques ``(N, 2)`` of clipped actions ``a (N, k)``."""
        a = torch.as_tensor(a, dtype=self.dtype, device=self.device)
        return joint_torques(a.t(), self.joints, self.torque_limit).t()

    def _general_physics(self, q, p, tau, wv):
        """A substep on the library's general integrator (adaptive Newton): rows in and out."""
        wrench = [tda.Wrench(1, wv[0].t(), point=wv[1])]
        q1, p1, info = self.integ.step(torch.stack(q, -1), torch.stack(p, -1), tau.t(), wrench, return_info=True)
        return list(q1.unbind(-1)), list(p1.unbind(-1)), info.converged

    def _compiled(self) -> bool:
        return self.compile is not False and aot.compile_enabled()

    def step(self, a: np.ndarray):
        """Advance all envs by one control step with actions ``a (N, n_act)`` (validated by
        :meth:`PendulumCore.check_action`; clipped to [-1, 1] in the step).

        Returns obs ``(N, 6)`` float32, reward, terminated, failed (solver failure or blow-up), info dict of
        arrays. One call of :func:`env_step` (compiled by default) and one device→host copy; envs whose fixed
        Newton iterations missed the tolerance in some substep are redone on the general adaptive solver.
        """
        a = np.ascontiguousarray(np.asarray(a, dtype=np.float64).T)  # (k, N): column layout
        a = torch.from_numpy(a) if self.device.type == "cpu" else torch.as_tensor(a, device=self.device)
        state = (self.qc, self.pc, a, self._t, self._on_target, self.push_start, self.push_end, self.push_force,
                 self.tip_point)
        if self._kernel is None:  # decided at the first step: the compiled package, or False (eager)
            self._kernel = self._compiled() and aot.compiled(compiled_env_step, ("env_step", self.cfg), self.cfg,
                                                             self.numbers, self.st, self.P, self.fast_tol, *state,
                                                             batch=self.n) or False
        if self._kernel:
            # the flat tensor arguments, in argument order
            out = self._kernel([self.numbers, *self.P, self.fast_tol, *state])
            packed = out[4].cpu().numpy().T  # (N, 16) view
            if packed[:, 8].any():  # failed in the fast path: redo those envs on the general solver
                ti = torch.as_tensor(np.flatnonzero(packed[:, 8] > 0), device=self.device)
                sub = env_step(self.cfg, self.numbers, self.st, self.P, self._general_physics, self.qc[:, ti],
                               self.pc[:, ti], *(x[..., ti] for x in state[2:8]), self.tip_point)
                out = [x.clone() for x in out]
                for k in range(5):
                    out[k][..., ti] = sub[k]
                packed = out[4].cpu().numpy().T
        else:
            out = env_step(self.cfg, self.numbers, self.st, self.P, self._general_physics, *state)
            packed = out[4].cpu().numpy().T
        self.qc, self.pc, self._t, self._on_target = out[:4]
        self.t = packed[:, 14].astype(np.int64)
        self._packed = out[4]
        failed = packed[:, 8] > 0
        terminated = packed[:, 7] > 0
        info = {
            "push_force": packed[:, 10:12].copy(),
            "tip": packed[:, 12:14].copy(),
            "is_success": packed[:, 9] > 0,
            "solver_failed": failed,
            "limit_exceeded": packed[:, 16] > 0,
        }
        return packed[:, :6].astype(np.float32), packed[:, 6].copy(), terminated, failed, info

    def energy(self) -> np.ndarray:
        """``(N,)`` mechanical energy (J) of the current state."""
        return self.chain.energy(self.q, self.velocity()).cpu().numpy()
