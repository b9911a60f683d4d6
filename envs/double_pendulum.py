"""ForcedDoublePendulumEnv: a single Gymnasium environment over the library's variational integrator."""

from __future__ import annotations

from collections import deque

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from torchdyn_arm.calls import eager_code

from .core import ACTUATION, MAX_SPEED, PendulumCore
from .rendering import HumanViewer, draw_frame

__all__ = ["ForcedDoublePendulumEnv"]


class ForcedDoublePendulumEnv(gym.Env):
    """
    ## Description

    A double pendulum (two links joined by revolute joints, hanging from a fixed pivot) simulated with
    torchdyn_arm's variational integrator (discrete Euler–Lagrange equations of the midpoint discrete Lagrangian,
    float64), driven by joint torques and disturbed by random force pulses on the tip of the second link.
    The goal of the ``"swingup"`` task is to swing the tip up from hanging down and hold it upright despite the
    pushes; the ``"balance"`` task starts near upright and must not fall. The torque limits are low enough that
    the swing-up requires pumping energy.

    ## Action Space

    ``Box(-1, 1, (k,), float32)`` scaled by ``torque_limit`` (N·m): ``k = 2`` for ``actuation="full"`` (both
    joints), ``1`` for ``"acrobot"`` (elbow only) and ``"pendubot"`` (shoulder only). Out-of-bound actions are
    clipped; NaN/inf or wrongly shaped actions raise ``ValueError``.

    ## Observation Space

    ``Box((6,), float32)``, Acrobot-v1's layout:

    | Num | Observation | Min | Max |
    |-----|-------------|-----|-----|
    | 0 | cos q1 | -1 | 1 |
    | 1 | sin q1 | -1 | 1 |
    | 2 | cos q2 (relative to link 1) | -1 | 1 |
    | 3 | sin q2 | -1 | 1 |
    | 4 | angular velocity of joint 1 (rad/s) | -8π | 8π |
    | 5 | angular velocity of joint 2 (rad/s) | -8π | 8π |

    q = 0 is hanging straight down; angles are counter-clockwise. Velocities are clipped to the bounds.

    ## Rewards

    ``"swingup"``: ``0.5 (1 + h) + 1[d < ρ] + hold_bonus · max(1 - d / ρ, 0) - energy_cost · min(|E - E_top| / ΔE,
    2) - ctrl_cost · Σ a²`` with ``h = y_tip / (l1 + l2)`` in [-1, 1], ``d`` the tip's distance from the top,
    ``ρ = 0.1 (l1 + l2)`` the target radius, ``E`` the mechanical energy, ``E_top`` that of resting upright and
    ``ΔE = E_top - E_bottom`` (39.2 J by default). The energy term is zero at the goal; it rewards pumping at every
    step, which the height term alone does not (without it SAC and PPO learned to swing, not to swing up, in the
    training budget). The hold bonus (v1) pays for holding the tip close to the top rather than anywhere inside
    the target circle, where the indicator is flat: under v0's reward one of three SAC seeds held the tip a median
    0.11 m from the top (ρ = 0.2 m) and pushes knocked it out (86 % success); see the docs' Training page.
    ``"balance"``: ``1 - ctrl_cost · Σ a²`` per step.

    ## Starting State

    ``"swingup"``: q and q̇ uniform in [-0.1, 0.1] (hanging down). ``"balance"``: q = (π, 0) + U(-0.05, 0.05),
    q̇ uniform in [-0.05, 0.05].

    ## Episode End

    Truncation after ``max_episode_steps`` (200 steps = 10 s by default, registered) or when the solver fails
    to converge or the state blows up (``info["solver_failed"]``; the observation stays the last good one).
    ``"balance"`` terminates when the tip falls below 0.75 (l1 + l2). Both tasks terminate when a joint leaves
    the model's position or velocity limits (``limits``; a robot's safety stop, ``info["limit_exceeded"]``).
    ``info["is_success"]``: swing-up: the tip has been within 0.1 (l1 + l2) of the top for the last 2 s;
    balance: not fallen (neither: not at a limit).

    ## Arguments

    ``gym.make("torchdyn_arm/ForcedDoublePendulum-v1", actuation="full", task="swingup", masses=(1, 1),
    lengths=(1, 1), com=None, inertia=None, gravity=9.81, damping=(0, 0), dt=0.05, substeps=4,
    torque_limit=None, push_magnitude=None, push_duration=0.2, push_rate=0.2, ctrl_cost=0.01, energy_cost=1.0,
    hold_bonus=None, limits=None, compile=None, render_mode=None)``

    - physics: the ``tda.double_pendulum`` preset (COM mid-link, inertia: see the mode table below), ``dt`` the
      control period (s), ``substeps`` integrator steps per control step;
    - each actuation mode has its own defaults for ``torque_limit`` (N·m), ``push_magnitude`` (N) and, for the
      acrobot, the link inertias, chosen so that its task is feasible (a saturated LQR at the top, ``python -m
      train.baselines --actuation MODE``, holds 96-100 % of 50-100 pushed episodes with them), and for
      ``hold_bonus`` (the under-actuated modes' training figures were measured without it):

      | actuation | torque_limit | push_magnitude | inertia (kg·m²) | hold_bonus |
      |-----------|--------------|----------------|-----------------|------------|
      | ``"full"`` | 4 | 3 | uniform rods, ``m l² / 12`` | 1 |
      | ``"acrobot"`` | 10 | 0.75 | Acrobot-v1's, (1, 1) | 0 |
      | ``"pendubot"`` | 10 | 1.5 | uniform rods | 0 |

      (with uniform rods the acrobot's LQR basin at the top is < 0.03 rad: it is not held even without pushes);
    - ``limits``: the joints' position and velocity limits, a mapping with any of ``lower``, ``upper`` (rad) and
      ``velocity`` (rad/s), two numbers each (or one for both joints; none by default). They are data of the
      env's model (``env.unwrapped.core.chain.limits``, with the effort limit ``torque_limit`` on the actuated
      joints, written by ``to_urdf`` / ``to_mjcf``), and the step terminates an episode that leaves them. They
      must contain the task's start states;
    - pushes: pulses of ``push_magnitude · U(0.5, 1)`` N in a random direction, ``push_duration`` s long, arriving
      as a Poisson process of ``push_rate`` per second (0 disables); the current push is ``info["push_force"]``.
    - ``compile``: ``None`` (default) runs each step as one compiled call (fused DEL kernels); ``False`` runs
      the same step eagerly on the library's general integrator (also with ``TORCHDYN_ARM_COMPILE=0``).

    ## Version History

    * v0: Initial version (swing-up reward with the energy term). Later in v0, same dynamics and rewards: the
      whole step is one compiled call by default (``compile=None``: fused DEL kernels, pushes, reward and
      observation; the first step of a configuration compiles it, announced on stderr); ``compile=False`` runs
      the same step eagerly on the general integrator (equal to ~1e-9 in rewards, tested). Later still, same
      dynamics and rewards: the compiled step is an AOTInductor package kept on disk (a later process loads
      it), and every numeric argument is validated (a bool, NaN, inf or out-of-range value raises
      ``ValueError`` naming it). Later, same dynamics and rewards: the compiled step runs in column layout
      (vectorized over the envs; ~3.5x faster for the vector env). Later, full mode unchanged: the
      under-actuated modes got their own defaults (table above; before: 6 N·m, 3 N pushes, uniform rods, under
      which the acrobot and the pendubot could not hold the top).
    * v1: the swing-up reward of the full mode adds the hold bonus (``hold_bonus=1``; same dynamics, same
      success rule). v0 stays registered: ``gym.make("torchdyn_arm/ForcedDoublePendulum-v0")`` is v1 with
      ``hold_bonus=0``. Later in both, same dynamics and rewards by default: the model carries joint limits
      (``limits``; none unless given) and an episode that leaves them terminates (``info["limit_exceeded"]``).
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 20}

    def __init__(self, render_mode: str | None = None, max_episode_steps: int = 200, **kwargs):
        self.core = PendulumCore(1, max_episode_steps=max_episode_steps, **kwargs)
        k = len(ACTUATION[self.core.actuation])
        self.action_space = spaces.Box(-1.0, 1.0, (k,), dtype=np.float32)
        high = np.array([1, 1, 1, 1, MAX_SPEED, MAX_SPEED], dtype=np.float32)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self.core.dt)}
        self._trail: deque = deque(maxlen=40)
        self._viewer = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.core.reset(np.array([0]), [self.np_random])
        self._trail.clear()
        self._trail.append(self.core.tip()[0].cpu().numpy())
        if self.render_mode == "human":
            self.render()
        return self.core.observation()[0], self._info(None)

    def _info(self, info):
        if info is None:
            return {"push_force": np.zeros(2), "is_success": False, "solver_failed": False, "limit_exceeded": False}
        return {k: v[0] for k, v in info.items()}

    def step(self, action):
        a = self.core.check_action(action, self.action_space.shape)
        obs, reward, terminated, failed, info = self.core.step(a[None])
        self._trail.append(info["tip"][0])
        if self.render_mode == "human":
            self.render()
        return (obs[0], float(reward[0]), bool(terminated[0]), bool(failed[0]),
                self._info(info))

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' to gym.make")
            return None
        with eager_code():  # a render frame never waits for a compiler
            joints = self.core.chain.joint_positions(self.core.q[0]).cpu().numpy()
        frame = draw_frame(joints, list(self._trail), self.core.last_force[0].cpu().numpy(), self.core.length)
        if self.render_mode == "rgb_array":
            return frame
        if self._viewer is None:
            self._viewer = HumanViewer(self.metadata["render_fps"])
        self._viewer.show(frame)
        return None

    def close(self):
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None
