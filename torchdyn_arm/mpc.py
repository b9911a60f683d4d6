"""Model predictive path-integral control (MPPI) of an under-actuated double pendulum on the library's batched
steppers.

Each replanning samples ``samples`` torque sequences around the current plan, rolls all of them out in one batch
of the robot's model (:class:`~torchdyn_arm.RK4` or :class:`~torchdyn_arm.VariationalIntegrator`), and moves the
plan by the cost-weighted average of the perturbations (Williams et al. 2017, "Information theoretic MPC for
model-based reinforcement learning"): the weights are ``softmax(-(S - min S) / temperature)`` of the sampled costs
``S``. The cost, like the lab's VIMPPI entry's, is quadratic in the links' absolute angles from upright (so a
full turn of either link costs nothing) and in the joint velocities, with a heavier terminal term. Given the
region where another controller takes over (a hold's cost-to-go ``eᵀ P e`` below a cut), a sample ends where it
first enters that region, as the robot's controller would hand over there. Samples whose rollout stops being
finite or exceeds :data:`~torchdyn_arm.mpc.MAX_SPEED` are discarded.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from .control import _wrap

__all__ = ["MAX_SPEED", "MPPIController"]

#: the speed (rad/s) beyond which a sampled rollout has left the model's useful range and is discarded
MAX_SPEED = 1e3
_UPRIGHT = torch.tensor([math.pi, 0.0], dtype=torch.float64)


class MPPIController:
    """MPPI on the active joint of a double pendulum, as ``u = c(t, x)`` for one state.

    Every ``replan`` seconds (of ``t``) the plan — ``horizon`` torques, each held for ``dt`` — is shifted to the
    current time and improved by one MPPI update from the measured state; in between, the plan's current torque
    is returned. The cost of a rollout is ``Σ_k (aᵀ diag(w_a) a + q̇ᵀ diag(w_v) q̇ + torque_weight u²) dt +
    terminal_weight (a_Tᵀ diag(p_a) a_T + q̇_Tᵀ diag(p_v) q̇_T)`` with ``a = (q1, q1 + q2) - π`` wrapped to [-π, π)
    (the links' angles from upright). With a ``hold_matrix`` ``P`` a rollout whose state enters ``eᵀ P e <
    hold_cut`` (``e = (q1 - π, q2, q̇1, q̇2)``, the angle errors wrapped to [-π, π): the hold's coordinates) costs
    instead the stage terms up to the first knot inside plus ``hold_weight eᵀ P e`` there: the hold takes the
    robot from there, so the sooner and the deeper a sample enters, the cheaper. The perturbations are Gaussian
    (``noise`` N·m) and the update is smoothed by a moving average over ``smoothing`` knots. The sampled sequence
    without perturbation is always among the samples.

    Args:
        model: the robot as :func:`~torchdyn_arm.planar.double_pendulum` arguments.
        joint: the active joint (0: shoulder, the pendubot; 1: elbow, the acrobot).
        torque_limit: N·m. samples: rollouts per update. horizon: knots. dt: s per knot (the rollout's step).
        noise: N·m. temperature: in cost units. replan: s between updates. weights: ``(w_a1, w_a2, w_v1, w_v2)``.
        torque_weight: per N²·m². terminal: ``(p_a1, p_a2, p_v1, p_v2)``. terminal_weight: its factor.
        smoothing: knots (1: none). seed: of the perturbations. integrator: ``"rk4"`` or ``"del"``.
        hold_matrix: ``(4, 4)`` the hold's cost-to-go matrix (None: no hold region). hold_cut: its region's
            bound. hold_weight: the factor of its cost-to-go where a sample enters.
    """

    def __init__(self, model: dict, joint: int, torque_limit: float, samples: int = 1024, horizon: int = 20,
                 dt: float = 0.02, noise: float = 0.5, temperature: float = 1.0, replan: float = 0.004,
                 weights=(10.0, 1.0, 0.1, 0.1), torque_weight: float = 0.1, terminal=(5.0, 5.0, 2.0, 2.0),
                 terminal_weight: float = 1e3, smoothing: int = 10, seed: int = 0, integrator: str = "rk4",
                 hold_matrix=None, hold_cut: float = 2000.0, hold_weight: float = 1.0):
        from .integrators import VariationalIntegrator
        from .planar import double_pendulum
        from .rk4 import RK4

        if joint not in (0, 1):
            raise ValueError(f"joint must be 0 or 1, got {joint!r}")
        if integrator not in ("rk4", "del"):
            raise ValueError(f"integrator must be 'rk4' or 'del', got {integrator!r}")
        for name, value in (("torque_limit", torque_limit), ("dt", dt), ("noise", noise),
                            ("temperature", temperature), ("replan", replan)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a number > 0, got {value!r}")
        for name, value in (("samples", samples), ("horizon", horizon), ("smoothing", smoothing)):
            if not (isinstance(value, int) and value >= 1):
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        hold = None if hold_matrix is None else np.asarray(hold_matrix, dtype=np.float64)
        if hold is not None and (hold.shape != (4, 4) or not np.isfinite(hold).all()):
            raise ValueError(f"hold_matrix must be a finite (4, 4) matrix, got shape {hold.shape}")
        for name, value in (("hold_cut", hold_cut), ("hold_weight", hold_weight)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a number >= 0, got {value!r}")
        self.settings = {"samples": samples, "horizon": horizon, "dt": float(dt), "noise": float(noise),
                         "temperature": float(temperature), "replan": float(replan),
                         "weights": [float(w) for w in weights], "torque_weight": float(torque_weight),
                         "terminal": [float(w) for w in terminal], "terminal_weight": float(terminal_weight),
                         "smoothing": smoothing, "seed": seed, "integrator": integrator,
                         "hold_matrix": None if hold is None else hold.tolist(), "hold_cut": float(hold_cut),
                         "hold_weight": float(hold_weight)}
        self.model, self.joint, self.torque_limit = dict(model), int(joint), float(torque_limit)
        chain = double_pendulum(**self.model)
        self._stepper = RK4(chain, dt) if integrator == "rk4" else VariationalIntegrator(chain, dt, on_failure="flag")
        self._weights = torch.tensor(weights, dtype=torch.float64)
        self._terminal = torch.tensor(terminal, dtype=torch.float64)
        self._hold = None if hold is None else torch.from_numpy(hold)
        self.reset()

    def arguments(self) -> dict:
        """The construction arguments (JSON-ready): ``MPPIController(**c.arguments())`` is the same controller."""
        return {"model": self.model, "joint": self.joint, "torque_limit": self.torque_limit, **self.settings}

    def reset(self) -> None:
        """Forget the plan and restart the perturbations' generator (before a new episode)."""
        self.plan = np.zeros(self.settings["horizon"])
        self._t_plan: float | None = None
        self._generator = torch.Generator().manual_seed(self.settings["seed"])

    def _cost(self, q: torch.Tensor, v: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        a = torch.stack([q[..., 0], q[..., 0] + q[..., 1]], -1)
        a = torch.remainder(a, 2 * math.pi) - math.pi  # from upright, in [-π, π)
        return (a**2 * w[:2]).sum(-1) + (v**2 * w[2:]).sum(-1)

    def _rollouts(self, q: torch.Tensor, v: torch.Tensor, U: torch.Tensor):
        """The states after each knot, ``q, v (S, T, 2)``, and which samples are discarded, ``(S,)``."""
        S, T = U.shape
        tau = torch.zeros(S, T, 2, dtype=torch.float64)
        tau[..., self.joint] = U
        if self.settings["integrator"] == "rk4":  # one rollout call: the same steps as one call per knot
            trajectory = self._stepper.rollout(q, v, tau)
            qs, vs, bad = trajectory.q[:, 1:], trajectory.qd[:, 1:], torch.zeros(S, dtype=torch.bool)
        else:  # step by step: a sample whose solve fails is frozen, so the next step's inputs stay finite
            p, bad, qs, vs = self._stepper.momentum(q, v), torch.zeros(S, dtype=torch.bool), [], []
            for k in range(T):
                q1, p1, info = self._stepper.step(q, p, tau[:, k], return_info=True)
                bad = bad | ~info.converged.reshape(-1) | ~(torch.isfinite(q1).all(-1) & torch.isfinite(p1).all(-1))
                q, p = torch.where(bad[:, None], q, q1), torch.where(bad[:, None], p, p1)
                qs.append(q)
                vs.append(self._stepper.velocity(q, p))
            qs, vs = torch.stack(qs, 1), torch.stack(vs, 1)
        bad |= (~(torch.isfinite(qs).all(-1) & torch.isfinite(vs).all(-1)) | (vs.abs() > MAX_SPEED).any(-1)).any(-1)
        return qs, vs, bad

    def rollout_costs(self, x: np.ndarray, U: torch.Tensor) -> torch.Tensor:
        """The cost ``(S,)`` of each torque sequence ``U (S, horizon)`` (N·m on the active joint) from the state
        ``x (4,)``; ``inf`` for a discarded sample."""
        s, S = self.settings, U.shape[0]
        q = torch.from_numpy(np.ascontiguousarray(x[:2], dtype=np.float64)).expand(S, 2).contiguous()
        v = torch.from_numpy(np.ascontiguousarray(x[2:], dtype=np.float64)).expand(S, 2).contiguous()
        with torch.no_grad():
            qs, vs, bad = self._rollouts(q, v, U)
            qs, vs = torch.where(bad[:, None, None], 0.0, qs), torch.where(bad[:, None, None], 0.0, vs)
            stage = (self._cost(qs, vs, self._weights) + s["torque_weight"] * U**2) * s["dt"]
            terminal = s["terminal_weight"] * self._cost(qs[:, -1], vs[:, -1], self._terminal)
            if self._hold is not None:  # a sample ends at its first knot inside the hold's region
                e = torch.cat([_wrap(qs - _UPRIGHT), vs], -1)  # the hold's coordinates, as TVLQRController's
                held = torch.einsum("ski,ij,skj->sk", e, self._hold, e)
                inside = held < s["hold_cut"]
                entered = inside.any(1)
                first = torch.where(entered, inside.to(torch.float64).argmax(1), U.shape[1] - 1)
                stage = torch.where(torch.arange(U.shape[1]) <= first[:, None], stage, 0.0)
                terminal = torch.where(entered, s["hold_weight"] * held.gather(1, first[:, None])[:, 0], terminal)
            J = torch.zeros(S, dtype=torch.float64)
            for k in range(U.shape[1]):  # summed knot by knot, in time order
                J += stage[:, k]
            J += terminal
        return torch.where(bad, math.inf, J)

    def update(self, x: np.ndarray) -> None:
        """One MPPI update of the plan from the state ``x (4,)``."""
        s = self.settings
        plan = torch.from_numpy(self.plan)
        eps = s["noise"] * torch.randn(s["samples"], s["horizon"], generator=self._generator, dtype=torch.float64)
        eps[0] = 0.0
        U = torch.clamp(plan + eps, -self.torque_limit, self.torque_limit)
        J = self.rollout_costs(x, U)
        if not torch.isfinite(J).any():
            return
        w = torch.softmax(-(J - J.min()) / s["temperature"], 0)
        du = (w[:, None] * (U - plan)).sum(0).numpy()
        n = s["smoothing"]
        if n > 1:  # a causal moving average, the first knot repeated before the start
            du = np.convolve(np.concatenate([np.full(n - 1, du[0]), du]), np.ones(n) / n, "valid")
        self.plan = np.clip(self.plan + du, -self.torque_limit, self.torque_limit)

    def __call__(self, t, x) -> np.ndarray:
        """The torques ``(2,)`` (N·m) at time ``t`` (s) in state ``x (4,)`` (or ``(1, 4)``: then ``(1, 2)``)."""
        x = np.asarray(x, dtype=np.float64)
        if x.shape not in ((4,), (1, 4)):
            raise ValueError(f"x must have shape (4,) or (1, 4) (MPPI plans for one state), got {x.shape}")
        state = x.reshape(4)
        t = 0.0 if t is None else float(t)
        s = self.settings
        if self._t_plan is None or t - self._t_plan >= s["replan"] - 1e-9:
            shift = 0 if self._t_plan is None else int((t - self._t_plan) / s["dt"] + 1e-9)
            if self._t_plan is None or shift >= s["horizon"]:
                self.plan[:], self._t_plan = 0.0, t
            elif shift:
                self.plan = np.concatenate([self.plan[shift:], np.zeros(shift)])
                self._t_plan += shift * s["dt"]
            self.update(state)
        u = np.zeros(2)
        u[self.joint] = self.plan[min(int((t - self._t_plan) / s["dt"] + 1e-9), s["horizon"] - 1)]
        return u.reshape(x.shape[:-1] + (2,))
