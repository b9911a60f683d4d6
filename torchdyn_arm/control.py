"""Controllers usable outside Gymnasium: ``u = controller(t, x)`` with numpy in and out.

The state is ``x = (q1, q2, q̇1, q̇2)`` (rad, rad/s) with q = 0 hanging straight down and angles
counter-clockwise — the convention of the library, and of the RealAIGym double pendulum (its forward kinematics
``(l1 sin q1, -l1 cos q1)`` is the library's). ``u = (u1, u2)`` are the joint torques (N·m), 0 on a passive
joint. A policy trained on the environment is loaded from its run directory; it acts at the control period it
was trained with and holds its output in between (zero-order hold), so a simulator may call it at any rate.

Wrapped for the lab's own simulator and scorer (``double_pendulum.controller.abstract_controller``)::

    class TrainedController(AbstractController):
        def __init__(self, run_dir):
            super().__init__()
            self.policy = load_controller(run_dir)

        def get_control_output_(self, x, t=None):
            return self.policy(t, x)
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

__all__ = ["PolicyController", "StateObserver", "TVLQRController", "SHIPPED", "load_controller"]

#: the controllers that ship with the package, by name, and their files under ``torchdyn_arm/controllers/``: the
#: RealAIGym swing-ups (``python -m train.tvlqr``) and their global versions with MPPI (``python -m train.mppi``)
SHIPPED = {"realaigym-acrobot": "realaigym_acrobot_tvlqr.npz", "realaigym-pendubot": "realaigym_pendubot_tvlqr.npz",
           "realaigym-acrobot-global": "realaigym_acrobot_global.npz",
           "realaigym-pendubot-global": "realaigym_pendubot_global.npz"}


def _states(x) -> np.ndarray:
    """``x`` as a finite float64 array of shape ``(4,)`` or ``(N, 4)``, else a ``ValueError``."""
    x = np.asarray(x, dtype=np.float64)
    if x.ndim not in (1, 2) or x.shape[-1] != 4 or not np.isfinite(x).all():
        got = f"shape {x.shape}" if x.ndim not in (1, 2) or x.shape[-1] != 4 else "non-finite values"
        raise ValueError(f"x must be 4 finite numbers (q1, q2, q̇1, q̇2) or a batch (N, 4) of them, got {got}")
    return x


class PolicyController:
    """A trained stable-baselines3 policy as ``u = c(t, x)``: observation ``[cos q1, sin q1, cos q2, sin q2, q̇1,
    q̇2]`` (velocities clipped to the env's bound), deterministic action in [-1, 1] scaled by ``torque_limit`` on
    the ``joints`` it actuates, held for ``dt`` seconds of ``t``.

    Args:
        model: an object with ``predict(obs, deterministic=True) -> (action, state)`` (an SB3 model).
        joints: the actuated joints (0: shoulder, 1: elbow).
        torque_limit: N·m per unit of action.
        dt: control period, s (the env's); ``t`` in calls is in s.
        max_speed: the observation's velocity bound, rad/s.
    """

    def __init__(self, model, joints, torque_limit: float, dt: float, max_speed: float = 8 * math.pi):
        self.model, self.joints, self.torque_limit, self.dt = model, tuple(joints), float(torque_limit), float(dt)
        self.max_speed = float(max_speed)
        self.reset()

    def reset(self) -> None:
        """Forget the held output (call before a new episode)."""
        self._next, self._u = -math.inf, np.zeros(2)

    def __call__(self, t, x) -> np.ndarray:
        """The torques ``(2,)`` (N·m) at time ``t`` (s) in state ``x (4,)``; or, for a batch of runs that share
        the clock, ``(N, 2)`` for states ``x (N, 4)``."""
        x = _states(x)
        t = 0.0 if t is None else float(t)
        if t + 1e-9 >= self._next or self._u.shape[:-1] != x.shape[:-1]:  # a new control period: act
            v = np.clip(x[..., 2:], -self.max_speed, self.max_speed)
            obs = np.stack([np.cos(x[..., 0]), np.sin(x[..., 0]), np.cos(x[..., 1]), np.sin(x[..., 1]),
                            v[..., 0], v[..., 1]], -1).astype(np.float32)
            action, _ = self.model.predict(obs, deterministic=True)
            u = np.zeros(x.shape[:-1] + (2,))
            u[..., list(self.joints)] = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0).reshape(
                *x.shape[:-1], len(self.joints))
            self._u = u * self.torque_limit
            self._next = (t if self._next == -math.inf else self._next) + self.dt
            while self._next <= t + 1e-9:  # a caller that skipped periods
                self._next += self.dt
        return self._u.copy()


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


class TVLQRController:
    """A swing-up trajectory tracked by time-varying LQR, then LQR at the top (``python -m train.tvlqr`` makes
    them), as ``u = c(t, x)``.

    Along the trajectory ``u_j = u*(t) + K(t) (x - x*(t))`` on the active joint ``j``, with the knot states
    ``x*``, torques ``u*`` and gains ``K`` (every ``knot`` seconds) interpolated linearly in time, so that the
    torque changes smoothly from call to call; after its end ``u_j = K_top e`` with ``e = x - (π, 0, 0, 0)``
    (both angle errors wrapped to [-π, π)). Where the hold's cost-to-go ``eᵀ P_top e`` exceeds ``hold_cut``
    (far outside the region the hold can catch, where the saturated LQR would only spin the robot up; the lab's
    LQR controllers cut the same way) the hold gives way to an energy pump, ``u_j = energy_gain (E_top - E)
    q̇_j`` with ``E`` the energy of the ``model`` (J) and ``E_top`` its energy at rest upright: its power
    ``energy_gain (E_top - E) q̇_j²`` drives the energy to the top's, on whose orbit the robot swings back into
    the hold's reach (``energy_gain = 0``: no torque there), or, given a ``recovery`` controller (such as
    :class:`~torchdyn_arm.mpc.MPPIController`), that controller's torque. Clipped to ``±torque_limit``. Every call acts
    (no hold). With an ``observer`` the feedback acts on its estimate of the state (given the torques this
    controller commanded) instead of the measurement; call :meth:`reset` before each episode.

    Args:
        joint: the active joint (0: shoulder, the pendubot; 1: elbow, the acrobot).
        x: knot states ``(T + 1, 4)``; u: knot torques ``(T,)`` (N·m); K: gains ``(T, 4)``; K_top ``(4,)``.
        knot: s; torque_limit: N·m. observer: an optional :class:`StateObserver`. P_top: ``(4, 4)`` the hold's
            cost-to-go matrix; hold_cut: its cut (``inf``: none). model: the robot as
            :func:`~torchdyn_arm.planar.double_pendulum` arguments (needed for ``energy_gain > 0``);
            energy_gain: N·m per J per rad/s. recovery: ``u = recovery(t, x)`` beyond the cut instead of the
            pump (a :class:`~torchdyn_arm.mpc.MPPIController`: then one state per call).
    """

    def __init__(self, joint: int, x, u, K, K_top, knot: float, torque_limit: float,
                 observer: StateObserver | None = None, P_top=None, hold_cut: float = math.inf,
                 model: dict | None = None, energy_gain: float = 0.0, recovery=None):
        if not (math.isfinite(energy_gain) and energy_gain >= 0):
            raise ValueError(f"energy_gain must be a number >= 0, got {energy_gain!r}")
        if energy_gain > 0 and model is None:
            raise ValueError("energy_gain > 0 needs the model (double_pendulum arguments) for the energy, got none")
        self.joint, self.knot, self.torque_limit = int(joint), float(knot), float(torque_limit)
        self.x, self.u, self.K, self.K_top = (np.asarray(a, dtype=np.float64) for a in (x, u, K, K_top))
        self.observer = observer
        self.P_top = np.zeros((4, 4)) if P_top is None else np.asarray(P_top, dtype=np.float64).reshape(4, 4)
        self.hold_cut = float(hold_cut)
        self.model, self.energy_gain = (None if model is None else _model(model)), float(energy_gain)
        self.recovery = recovery
        if self.model is not None:
            import torch

            from .planar import double_pendulum

            self._chain = double_pendulum(**self.model)
            self._E_top = float(self._chain.energy(torch.tensor([math.pi, 0.0], dtype=torch.float64),
                                                   torch.zeros(2, dtype=torch.float64)))
        self.reset()

    def reset(self) -> None:
        """Forget the last command and the observer's estimate (before a new episode)."""
        self._last = None
        for part in (self.observer, self.recovery):
            if part is not None and hasattr(part, "reset"):
                part.reset()

    def __call__(self, t, x) -> np.ndarray:
        """The torques ``(2,)`` (N·m) at time ``t`` (s) in state ``x (4,)``, or ``(N, 2)`` for ``x (N, 4)``."""
        x = _states(x)
        X, u = np.atleast_2d(x), np.zeros((len(np.atleast_2d(x)), 2))
        if self.observer is not None:
            last = self._last if self._last is not None and self._last.shape == u.shape else u
            X = self.observer(0.0 if t is None else float(t), X, last)
        s = (0.0 if t is None else float(t)) / self.knot
        k = int(s + 1e-9)
        if k < len(self.u):
            w = min(max(s - k, 0.0), 1.0)  # between knots k and k + 1: the reference and gains interpolated
            nxt = min(k + 1, len(self.u) - 1)
            x_ref = (1 - w) * self.x[k] + w * self.x[k + 1]
            u_ref = (1 - w) * self.u[k] + w * self.u[nxt]
            u[:, self.joint] = u_ref + (X - x_ref) @ ((1 - w) * self.K[k] + w * self.K[nxt])
        else:
            e = X - np.array([math.pi, 0.0, 0.0, 0.0])
            e[:, :2] = _wrap(e[:, :2])
            far = np.einsum("ni,ij,nj->n", e, self.P_top, e) > self.hold_cut
            u[:, self.joint] = np.where(far, 0.0, e @ self.K_top)
            if self.recovery is not None and far.any():
                u[far] = self.recovery(t, X[far])
            elif self.energy_gain > 0 and far.any():
                u[far, self.joint] = self._pump(X[far])
        u = np.clip(u, -self.torque_limit, self.torque_limit)
        self._last = u
        return u[0] if x.ndim == 1 else u.copy()

    def _pump(self, X: np.ndarray) -> np.ndarray:
        """The energy pump's torque on the active joint for states ``X (M, 4)``."""
        import torch

        with torch.no_grad():
            E = self._chain.energy(torch.from_numpy(X[:, :2].copy()), torch.from_numpy(X[:, 2:].copy())).numpy()
        with np.errstate(all="ignore"):  # a state run away to huge speeds: the clip below bounds it
            u = self.energy_gain * (self._E_top - E) * X[:, 2 + self.joint]
        return np.clip(np.nan_to_num(u), -self.torque_limit, self.torque_limit)

    def save(self, path) -> None:
        """Write the controller to an ``.npz`` file (:meth:`load` reads it)."""
        extra = {}
        if self.observer is not None:
            extra = {"observer_model": json.dumps(self.observer.model), "observer_noise": self.observer.noise}
        if self.model is not None:
            extra.update(model=json.dumps(self.model), energy_gain=self.energy_gain)
        if self.recovery is not None:  # an MPPIController
            extra["recovery"] = json.dumps(self.recovery.arguments())
        np.savez(path, joint=self.joint, x=self.x, u=self.u, K=self.K, K_top=self.K_top, knot=self.knot,
                 torque_limit=self.torque_limit, P_top=self.P_top, hold_cut=self.hold_cut, **extra)

    @classmethod
    def load(cls, path) -> TVLQRController:
        """The controller :meth:`save` wrote to ``path``."""
        d = np.load(path)
        observer = None
        if "observer_model" in d:
            observer = StateObserver(json.loads(str(d["observer_model"])), *(float(a) for a in d["observer_noise"]))
        cut = {"P_top": d["P_top"], "hold_cut": float(d["hold_cut"])} if "P_top" in d else {}
        if "model" in d:
            cut.update(model=json.loads(str(d["model"])), energy_gain=float(d["energy_gain"]))
        if "recovery" in d:
            from .mpc import MPPIController

            cut["recovery"] = MPPIController(**json.loads(str(d["recovery"])))
        return cls(int(d["joint"]), d["x"], d["u"], d["K"], d["K_top"], float(d["knot"]), float(d["torque_limit"]),
                   observer, **cut)


def load_controller(run_dir):
    """A shipped controller by name (:data:`SHIPPED`: ``"realaigym-acrobot"``, ``"realaigym-pendubot"``, each a
    :class:`TVLQRController` made by ``python -m train.tvlqr``, and ``"realaigym-acrobot-global"``,
    ``"realaigym-pendubot-global"``, the same with MPPI beyond the hold's reach, made by ``python -m
    train.mppi``), the controller of a ``python -m train.tvlqr`` or ``train.mppi`` run (a directory with
    ``controller.npz``), or the policy of a training run (``runs/<name>/`` as ``python -m
    train.sac`` writes it: ``config.json`` and ``model.zip``) as a :class:`PolicyController` with the run's
    actuation, torque limit and control period."""
    if isinstance(run_dir, str) and run_dir in SHIPPED:
        return TVLQRController.load(Path(__file__).parent / "controllers" / SHIPPED[run_dir])
    if isinstance(run_dir, str) and run_dir.startswith("realaigym-"):
        raise ValueError(f"run_dir: no shipped controller named {run_dir!r}; shipped: {sorted(SHIPPED)}")
    run_dir = Path(run_dir)
    if (run_dir / "controller.npz").is_file():
        return TVLQRController.load(run_dir / "controller.npz")
    config_path, model_path = run_dir / "config.json", run_dir / "model.zip"
    for path in (config_path, model_path):
        if not path.is_file():
            raise ValueError(f"run_dir must hold a training run (config.json and model.zip) or a controller.npz, "
                             f"{path} not found")
    from stable_baselines3 import PPO, SAC

    from .envs.core import ACTUATION, MODE_DEFAULTS

    config = json.loads(config_path.read_text())
    algos = {"sac": SAC, "ppo": PPO}
    if config.get("algo") not in algos:
        raise ValueError(f"config.json's algo must be one of {sorted(algos)}, got {config.get('algo')!r}")
    env = config.get("env_kwargs", {})
    actuation = env.get("actuation", "full")
    limit = env.get("torque_limit", MODE_DEFAULTS[actuation]["torque_limit"])
    import torch

    default = torch.get_default_dtype()
    torch.set_default_dtype(torch.float32)  # the policy's layers are built in the default dtype: SB3's float32
    try:
        model = algos[config["algo"]].load(str(model_path), device="cpu")
    finally:
        torch.set_default_dtype(default)
    return PolicyController(model, ACTUATION[actuation], limit, env.get("dt", 0.05))
