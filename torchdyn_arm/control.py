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

from .observer import StateObserver, _model, _wrap

__all__ = ["policy_observation", "MLPPolicy", "PolicyController", "StateObserver", "TVLQRController", "SHIPPED",
           "load_controller"]

#: the controllers that ship with the package, by name, and their files under ``torchdyn_arm/controllers/``: the
#: RealAIGym swing-ups (``python -m train.tvlqr``), their global versions with MPPI (``python -m train.mppi``) and
#: the SAC policies trained on the disturbed protocol (``python -m train.realaigym_sac``), alone and with the
#: global entry's LQR near the top (``-sac-lqr``)
SHIPPED = {"realaigym-acrobot": "realaigym_acrobot_tvlqr.npz", "realaigym-pendubot": "realaigym_pendubot_tvlqr.npz",
           "realaigym-acrobot-global": "realaigym_acrobot_global.npz",
           "realaigym-pendubot-global": "realaigym_pendubot_global.npz",
           **{f"realaigym-{robot}-sac{lqr}": f"realaigym_{robot}_sac.npz" for robot in ("acrobot", "pendubot")
              for lqr in ("", "-lqr")}}
_SHIPPED_DIR = Path(__file__).parent / "controllers"


def _states(x) -> np.ndarray:
    """``x`` as a finite float64 array of shape ``(4,)`` or ``(N, 4)``, else a ``ValueError``."""
    x = np.asarray(x, dtype=np.float64)
    if x.ndim not in (1, 2) or x.shape[-1] != 4 or not np.isfinite(x).all():
        got = f"shape {x.shape}" if x.ndim not in (1, 2) or x.shape[-1] != 4 else "non-finite values"
        raise ValueError(f"x must be 4 finite numbers (q1, q2, q̇1, q̇2) or a batch (N, 4) of them, got {got}")
    return x


def policy_observation(x, max_speed: float = 8 * math.pi) -> np.ndarray:
    """The environment's observation ``[cos q1, sin q1, cos q2, sin q2, q̇1, q̇2]`` (float32, velocities clipped
    to ``±max_speed`` rad/s) of states ``x (..., 4)``: what a trained policy sees."""
    x = np.asarray(x, dtype=np.float64)
    v = np.clip(x[..., 2:], -max_speed, max_speed)
    return np.stack([np.cos(x[..., 0]), np.sin(x[..., 0]), np.cos(x[..., 1]), np.sin(x[..., 1]), v[..., 0],
                     v[..., 1]], -1).astype(np.float32)


class MLPPolicy:
    """A SAC actor's deterministic action ``tanh(W_L relu(... relu(W_0 obs + b_0) ...) + b_L)`` in numpy, from the
    ``.npz`` of its layers (``W0, b0, W1, b1, ...``; ``train.realaigym_sac.export_policy`` writes them, with the
    ``robot``, ``joints``, ``torque_limit`` and control period ``dt`` it was trained for): the ``predict`` of an
    SB3 model, without SB3 or torch."""

    def __init__(self, path):
        d = np.load(path)
        self.layers = [(d[f"W{k}"], d[f"b{k}"]) for k in range(sum(1 for name in d.files if name.startswith("W")))]

    def predict(self, obs, deterministic: bool = True):
        """``(actions (..., k), None)`` for observations ``obs (..., 6)`` (SB3's ``predict``; the action is the
        deterministic one whatever ``deterministic`` says)."""
        h = np.asarray(obs, dtype=np.float32)
        for k, (W, b) in enumerate(self.layers):
            h = h @ W.T + b
            if k < len(self.layers) - 1:
                h = np.maximum(h, 0.0)
        return np.tanh(h), None


def _hold(X: np.ndarray, K_top: np.ndarray, P_top: np.ndarray, cut: float):
    """The top's LQR ``K_top e`` for states ``X (N, 4)`` (``e = X - (π, 0, 0, 0)``, angles wrapped) and where
    its cost-to-go ``eᵀ P_top e`` exceeds ``cut`` (``(N,)`` bools)."""
    e = X - np.array([math.pi, 0.0, 0.0, 0.0])
    e[:, :2] = _wrap(e[:, :2])
    return e @ K_top, np.einsum("ni,ij,nj->n", e, P_top, e) > cut


class PolicyController:
    """A trained stable-baselines3 policy as ``u = c(t, x)``: observation :func:`policy_observation`,
    deterministic action in [-1, 1] scaled by ``torque_limit`` on the ``joints`` it actuates, held for ``dt``
    seconds of ``t``. With a ``hand_off = (K_top, P_top, cut)`` the top's LQR ``u_j = K_top e`` acts instead
    at every call wherever its cost-to-go ``eᵀ P_top e`` is below ``cut`` (``e = x - (π, 0, 0, 0)``, angles
    wrapped; one actuated joint), the hand-off of :class:`TVLQRController`.

    Args:
        model: an object with ``predict(obs, deterministic=True) -> (action, state)`` (an SB3 model, an
            :class:`MLPPolicy`).
        joints: the actuated joints (0: shoulder, 1: elbow).
        torque_limit: N·m per unit of action.
        dt: control period, s (the env's); ``t`` in calls is in s.
        max_speed: the observation's velocity bound, rad/s.
        hand_off: ``(K_top (4,), P_top (4, 4), cut)`` or None.
    """

    def __init__(self, model, joints, torque_limit: float, dt: float, max_speed: float = 8 * math.pi,
                 hand_off=None):
        self.model, self.joints, self.torque_limit, self.dt = model, tuple(joints), float(torque_limit), float(dt)
        self.max_speed = float(max_speed)
        if hand_off is not None:
            if len(self.joints) != 1:
                raise ValueError(f"hand_off needs one actuated joint, got joints {self.joints}")
            K, P, cut = hand_off
            hand_off = (np.asarray(K, dtype=np.float64).reshape(4), np.asarray(P, dtype=np.float64).reshape(4, 4),
                        float(cut))
        self.hand_off = hand_off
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
            action, _ = self.model.predict(policy_observation(x, self.max_speed), deterministic=True)
            u = np.zeros(x.shape[:-1] + (2,))
            u[..., list(self.joints)] = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0).reshape(
                *x.shape[:-1], len(self.joints))
            self._u = u * self.torque_limit
            self._next = (t if self._next == -math.inf else self._next) + self.dt
            while self._next <= t + 1e-9:  # a caller that skipped periods
                self._next += self.dt
        if self.hand_off is None:
            return self._u.copy()
        X, u = np.atleast_2d(x), np.atleast_2d(self._u).copy()
        lqr, far = _hold(X, *self.hand_off)
        j = self.joints[0]
        u[:, j] = np.where(far, u[:, j], np.clip(lqr, -self.torque_limit, self.torque_limit))
        return u[0] if x.ndim == 1 else u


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
            lqr, far = _hold(X, self.K_top, self.P_top, self.hold_cut)
            u[:, self.joint] = np.where(far, 0.0, lqr)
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


def _hand_off(robot: str) -> tuple:
    """The global entry's LQR hold for ``robot``: ``(K_top, P_top, hold_cut)``."""
    top = TVLQRController.load(_SHIPPED_DIR / SHIPPED[f"realaigym-{robot}-global"])
    return top.K_top, top.P_top, top.hold_cut


def load_controller(run_dir, hand_off: bool = False):
    """A shipped controller by name (:data:`SHIPPED`): ``"realaigym-acrobot"``, ``"realaigym-pendubot"``, each a
    :class:`TVLQRController` made by ``python -m train.tvlqr``; ``"realaigym-acrobot-global"``,
    ``"realaigym-pendubot-global"``, the same with MPPI beyond the hold's reach, made by ``python -m
    train.mppi``; ``"realaigym-acrobot-sac"``, ``"realaigym-pendubot-sac"``, the :class:`PolicyController` of a
    policy trained by ``python -m train.realaigym_sac`` (numpy only, :class:`MLPPolicy`), and their ``-sac-lqr``
    versions with the global entry's LQR near the top. Else the controller of a ``python -m train.tvlqr`` or
    ``train.mppi`` run (a directory with ``controller.npz``), or the policy of a training run (``runs/<name>/``
    as ``python -m train.sac`` writes it: ``config.json`` and ``model.zip``) as a :class:`PolicyController` with
    the run's actuation, torque limit and control period; ``hand_off=True`` adds the global entry's LQR near the
    top (a run of the acrobot or pendubot)."""
    if isinstance(run_dir, str) and run_dir in SHIPPED:
        path = _SHIPPED_DIR / SHIPPED[run_dir]
        if "-sac" not in run_dir:
            return TVLQRController.load(path)
        d = np.load(path)
        joints = tuple(int(j) for j in d["joints"])
        lqr = _hand_off(str(d["robot"])) if run_dir.endswith("-lqr") or hand_off else None
        return PolicyController(MLPPolicy(path), joints, float(d["torque_limit"]), float(d["dt"]), hand_off=lqr)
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
    lqr = None
    if hand_off:
        if actuation not in ("acrobot", "pendubot"):
            raise ValueError(f"hand_off needs a run of the acrobot or pendubot, {run_dir} trained {actuation!r}")
        lqr = _hand_off(actuation)
    return PolicyController(model, ACTUATION[actuation], limit, env.get("dt", 0.05), hand_off=lqr)
