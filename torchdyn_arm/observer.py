"""A state observer for the double pendulum's controllers: joint angles and velocities estimated from noisy
measurements with the robot's model (:class:`StateObserver`), as :class:`~torchdyn_arm.control.TVLQRController`
uses it."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["StateObserver"]


def _wrap(a):
    """Angles wrapped to [-π, π) (numpy arrays or torch tensors alike)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


def _model(model: dict) -> dict:
    """A double pendulum's :func:`~torchdyn_arm.planar.double_pendulum` arguments as plain floats (JSON-ready)."""
    return {k: (tuple(float(a) for a in v) if isinstance(v, (tuple, list, np.ndarray)) else float(v))
            for k, v in model.items()}


class StateObserver:
    """A steady-state Kalman filter on a double pendulum's model: the estimate of ``x = (q1, q2, q̇1, q̇2)`` from
    measurements whose velocities are noisy and whose angles are nearly exact (encoders).

    Each call predicts the estimate over the time since the last call with the model's acceleration under the
    torque applied meanwhile, ``q ← q + Δt q̇ + ½ Δt² q̈``, ``q̇ ← q̇ + Δt q̈``, and corrects it with the
    innovation ``y - x̂`` (angle errors wrapped to [-π, π)) through each joint's steady-state Kalman gain for a
    double integrator driven by white acceleration noise: the model's error. On a noiseless measurement of the
    model's own motion the estimate follows it to the prediction's error (O(Δt²) per call); noise on the
    velocities is averaged out over the calls in which the angles and the model agree. The batch of rows is
    estimated row by row; an estimate that stops being finite restarts from its measurement.

    Args:
        model: the keyword arguments of :func:`~torchdyn_arm.planar.double_pendulum` (masses, lengths, com, inertia
            about the COMs, gravity).
        position_noise: σ of the measured angles, rad. velocity_noise: σ of the measured velocities, rad/s.
        acceleration_noise: σ of the model's acceleration error, rad/s²: larger trusts the measurement more.
    """

    def __init__(self, model: dict, position_noise: float = 1e-4, velocity_noise: float = 0.3,
                 acceleration_noise: float = 30.0):
        from .planar import double_pendulum

        for name, value in (("position_noise", position_noise), ("velocity_noise", velocity_noise),
                            ("acceleration_noise", acceleration_noise)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        self.model = _model(model)
        self.noise = (float(position_noise), float(velocity_noise), float(acceleration_noise))
        self._chain = double_pendulum(**self.model)
        self._gains: dict[float, np.ndarray] = {}
        self.reset()

    def reset(self) -> None:
        """Forget the estimate (call before a new episode): the next measurement is taken as it is."""
        self._t, self._x = None, None

    def gain(self, dt: float) -> np.ndarray:
        """The steady-state Kalman gain ``L (2, 2)`` of one joint for a step of ``dt`` s: ``(q, q̇) ← (q, q̇) +
        L (y - (q, q̇))``."""
        key = round(float(dt), 12)
        if key not in self._gains:
            sq, sv, sa = self.noise
            A = np.array([[1.0, dt], [0.0, 1.0]])
            g = np.array([0.5 * dt * dt, dt])
            W, V = sa**2 * np.outer(g, g), np.diag([sq**2, sv**2])
            P = W.copy()
            for _ in range(100000):  # the Riccati recursion of the prior's covariance, to its fixed point
                L = P @ np.linalg.inv(P + V)
                P_next = A @ ((np.eye(2) - L) @ P) @ A.T + W
                if np.abs(P_next - P).max() <= 1e-15 * max(np.abs(P).max(), 1e-300):
                    break
                P = P_next
            self._gains[key] = P_next @ np.linalg.inv(P_next + V)
        return self._gains[key]

    def __call__(self, t: float, y: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The estimate ``(N, 4)`` at time ``t`` (s) from the measurement ``y (N, 4)``, given the torques ``u (N,
        2)`` (N·m) applied since the last call."""
        import torch

        if self._x is None or self._x.shape != y.shape or t <= self._t:
            self._t, self._x = t, y.copy()
            return self._x.copy()
        dt, x = t - self._t, self._x
        with torch.no_grad(), np.errstate(all="ignore"):
            a = self._chain.forward_dynamics(torch.from_numpy(x[:, :2]), torch.from_numpy(x[:, 2:]),
                                             torch.from_numpy(np.ascontiguousarray(u))).numpy()
        q, v = x[:, :2] + dt * x[:, 2:] + 0.5 * dt * dt * a, x[:, 2:] + dt * a
        L = self.gain(dt)
        eq, ev = _wrap(y[:, :2] - q), y[:, 2:] - v
        x = np.concatenate([q + L[0, 0] * eq + L[0, 1] * ev, v + L[1, 0] * eq + L[1, 1] * ev], -1)
        lost = ~np.isfinite(x).all(-1)  # an estimate that ran away (a plant that blew up) restarts from y
        x[lost] = y[lost]
        self._t, self._x = t, x
        return x.copy()
