"""The RealAIGym benchmark of the DFKI underactuated-robotics lab: its robot and its performance score v2.

The leaderboards (simulation and real hardware) score a 10 s swing-up of the acrobot or pendubot from hanging
down. These functions are the lab's definitions (``double_pendulum.analysis.leaderboard``, ``score_version="v2"``)
written for numpy arrays: the state ``x = (q1, q2, q̇1, q̇2)`` with q = 0 hanging down (the library's convention),
``u = (u1, u2)`` the commanded joint torques (N·m), ``t`` the sample times (s).

- success: the tip rises above 0.9 (l1 + l2) and stays there to the end (the last sample excepted, as in the
  lab's loop), in a trajectory that reaches 0.99 t_final;
- costs: swing-up time, energy ``Σ |Δq · u|``, torque cost ``Σ uᵀu Δt``, torque smoothness ``std(Δu1) +
  std(Δu2)``, velocity cost ``Σ q̇ᵀq̇ Δt``;
- score: ``success · (1 − ⅕ Σ tanh(π c_i / n_i))`` with the normalizations ``n`` of the leaderboard
  (:data:`SIMULATION_V2`, :data:`REAL_HARDWARE_V2`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["ROBOT", "TORQUE_LIMIT", "DT", "T_FINAL", "Normalization", "SIMULATION_V2", "REAL_HARDWARE_V2",
           "model_kwargs", "chain", "active_joint", "env_kwargs", "tip_height", "swingup_time", "costs",
           "performance_score"]

#: design C.1, model 1.1 (the leaderboards' simulation: no damping, friction or motor inertia): masses (kg),
#: lengths (m), joint → COM distances (m), inertias about the joint axes (kg·m²), gravity (m/s²)
ROBOT = {"mass": (0.5234602302310271, 0.6255677234174437), "length": (0.2, 0.3),
         "com": (0.2, 0.25569305436052964), "inertia": (0.031887199591513114, 0.05086984812807257), "gravity": 9.81}
TORQUE_LIMIT = 6.0  # N·m on the active joint (acrobot: elbow, pendubot: shoulder), 0 on the passive one
DT = 0.002  # s: the simulation leaderboards' RK4 step, the controller called every step
T_FINAL = 10.0  # s


def model_kwargs() -> dict:
    """The robot as keyword arguments of :func:`torchdyn_arm.double_pendulum` (and of the env): the inertias
    about the COMs are the joint-axis ones less ``m r²``."""
    m, r, inertia = ROBOT["mass"], ROBOT["com"], ROBOT["inertia"]
    return {"masses": m, "lengths": ROBOT["length"], "com": r, "gravity": ROBOT["gravity"],
            "inertia": tuple(i - mi * ri**2 for i, mi, ri in zip(inertia, m, r, strict=True))}


def chain():
    """The robot as a :class:`~torchdyn_arm.PlanarChain` (q = 0 hanging down)."""
    import torchdyn_arm as tda

    return tda.double_pendulum(**model_kwargs())


def active_joint(robot: str) -> int:
    """The actuated joint of ``robot``: 1 (the elbow) for ``"acrobot"``, 0 (the shoulder) for ``"pendubot"``;
    any other name is a ``ValueError``."""
    if robot not in ("acrobot", "pendubot"):
        raise ValueError(f"robot must be 'acrobot' or 'pendubot', got {robot!r}")
    return 1 if robot == "acrobot" else 0


def env_kwargs(robot: str, dt: float = DT) -> dict:
    """Arguments of ``ForcedDoublePendulum-v1`` for the benchmark's ``robot`` (``"acrobot"`` or ``"pendubot"``):
    its model, 6 N·m on the active joint, no pushes, a 10 s episode at control period ``dt`` (s), one DEL
    step per control step."""
    active_joint(robot)
    return {"actuation": robot, **model_kwargs(), "torque_limit": TORQUE_LIMIT, "push_magnitude": 0.0, "dt": dt,
            "substeps": 1, "max_episode_steps": round(T_FINAL / dt)}


class Normalization(NamedTuple):
    """The score's normalization of each cost (units of the cost)."""

    swingup_time: float
    energy: float
    tau_cost: float
    tau_smoothness: float
    velocity_cost: float


SIMULATION_V2 = Normalization(20.0, 60.0, 20.0, 0.1, 400.0)
REAL_HARDWARE_V2 = Normalization(20.0, 60.0, 100.0, 4.0, 400.0)


def tip_height(q: np.ndarray, length=ROBOT["length"]) -> np.ndarray:
    """Height of the tip above the shoulder (m) for angles ``q (..., 2)`` (q = 0 hanging down)."""
    return -length[0] * np.cos(q[..., 0]) - length[1] * np.cos(q[..., 0] + q[..., 1])


def swingup_time(t: np.ndarray, x: np.ndarray, length=ROBOT["length"], height: float = 0.9,
                 t_final: float = T_FINAL) -> float:
    """The time from which the tip stays above ``height · (l1 + l2)``: ``t[-1]`` if it is not up at the end,
    ``inf`` for a trajectory shorter than 0.99 ``t_final``."""
    if t[-1] < 0.99 * t_final:
        return float("inf")
    up = tip_height(x[:, :2], length) > height * (length[0] + length[1])
    # the lab scans from the second-to-last sample down to index 1 while the tip is up
    index = len(t) - 1
    if len(up) > 2 and up[-2]:
        down = np.flatnonzero(~up[1:-1])
        index = int(down[-1]) + 2 if down.size else 1
    return float(t[index])


def costs(t: np.ndarray, x: np.ndarray, u: np.ndarray) -> dict:
    """The trajectory's costs: energy (J), torque cost (N²·m²·s), torque smoothness (N·m), velocity cost
    (rad²/s)."""
    dt = np.diff(t)
    return {"energy": float(np.abs(np.diff(x[:, :2], axis=0) * u[:-1]).sum()),
            "tau_cost": float((u[:-1] ** 2 * dt[:, None]).sum()),
            "tau_smoothness": float(np.diff(u, axis=0).std(axis=0).sum()),
            "velocity_cost": float((x[:-1, 2:] ** 2 * dt[:, None]).sum())}


def performance_score(t, x, u, normalization: Normalization = SIMULATION_V2, length=ROBOT["length"],
                      t_final: float = T_FINAL) -> dict:
    """The performance score v2 of one trajectory (``t (T,)``, ``x (T, 4)``, ``u (T, 2)``): ``{"success",
    "swingup_time", "energy", "tau_cost", "tau_smoothness", "velocity_cost", "score"}``."""
    t, x, u = (np.asarray(a, dtype=np.float64) for a in (t, x, u))
    if t.ndim != 1 or x.shape != (len(t), 4) or u.shape != (len(t), 2) or len(t) < 2:
        raise ValueError(f"t, x, u must have shapes (T,), (T, 4), (T, 2) with T >= 2, got {t.shape}, {x.shape}, "
                         f"{u.shape}")
    if not (np.isfinite(t).all() and np.isfinite(x).all() and np.isfinite(u).all()):
        raise ValueError("t, x and u must be finite")
    out = {"swingup_time": swingup_time(t, x, length, t_final=t_final), **costs(t, x, u)}
    out["success"] = float(out["swingup_time"] < t[-1])
    penalty = sum(np.tanh(np.pi * out[name] / scale) for name, scale in normalization._asdict().items())
    out["score"] = out["success"] * (1.0 - penalty / len(normalization))
    return out
