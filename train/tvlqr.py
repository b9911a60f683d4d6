"""A model-based RealAIGym entry: an iLQR swing-up, TVLQR tracking of it, LQR at the top.

``python -m train.tvlqr --robot pendubot`` computes the swing-up of the RealAIGym robot
(:data:`train.realaigym.ROBOT`, 6 N·m on the active joint) from hanging at rest, scores it with the leaderboard's
performance score v2 (the lab's simulation: RK4 at 2 ms, 10 s) and its robustness protocol v2
(:mod:`train.robustness`), and writes ``runs/tvlqr_<robot>/``: ``controller.npz``
(:meth:`torchdyn_arm.control.TVLQRController.load` reads it), ``scores.json`` and ``swingup.png`` (angles and
torque of the nominal swing-up) and ``robustness.png`` (:func:`train.robustness.plot`).

- **iLQR** (Li & Todorov 2004; Tassa et al. 2012) optimizes the active joint's torque, held over knots of
  :data:`KNOT` = 10 ms, of the library's model stepped by :class:`torchdyn_arm.RK4` at 2 ms (the benchmark's
  integration), for the cost ``Σ (eᵀ Q e + R u²) Δt + R_d Σ (Δu)² + e_Tᵀ Q_f e_T`` with
  ``e = x - (π, 0, 0, 0)`` and ``Δu`` the torque's change between knots. The linearizations come from central
  differences of the step, all knots in one batch. Controls are clipped to the limit; a knot at the limit whose
  update pushes further into it gets no update and no feedback.
- **TVLQR** along the optimized trajectory (the discrete Riccati recursion of its linearizations, ending in the
  top's LQR cost-to-go) gives the feedback ``u = u*(t) + K(t) (x - x*(t))``, with the knots' states, torques
  and gains interpolated linearly in time (:class:`~torchdyn_arm.control.TVLQRController`); its weights are
  :data:`FEEDBACK`.
- **LQR** at the top (the 2 ms discretization) takes over at the end of the trajectory.
- The acrobot's feedback acts on a :class:`~torchdyn_arm.control.StateObserver`'s estimate of the state
  (:data:`OBSERVED`).
- Far outside the hold's reach (:data:`HOLD_CUT`) an energy pump (:data:`RECOVERY_GAIN`) brings the robot's
  energy to the top's, so that it swings back into the hold's reach.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import torch

from torchdyn_arm.control import TVLQRController

from .realaigym import DT, TORQUE_LIMIT, active_joint, chain, performance_score

__all__ = ["KNOT", "RECIPES", "FEEDBACK", "OBSERVED", "HOLD_CUT", "RECOVERY_GAIN", "GOAL", "step_model", "linearize",
           "ilqr", "tvlqr_gains", "lqr_top", "controller", "capture_rates", "main"]

KNOT = 0.01  # s: the torque is held over a knot
#: the iLQR stages of each robot's swing-up, each warm-started from the last one's torques: a short swing-up
#: from a sinusoid, then a longer horizon (so the trajectory ends at rest on top) with a larger torque cost; the
#: pendubot's third stage weighs the velocities more and smooths the torque (``Rd``)
RECIPES = {
    "pendubot": ({"horizon": 1.5, "iterations": 100, "Q": (0.0, 0.0, 0.02, 0.02), "R": 1.0, "guess": (2.0, 0.6, 0.6)},
                 {"horizon": 2.0, "iterations": 150, "Q": (0.0, 0.0, 0.05, 0.05), "R": 2.5},
                 {"horizon": 2.0, "iterations": 100, "Q": (0.0, 0.0, 0.08, 0.08), "R": 2.5, "Rd": 3.0}),
    "acrobot": ({"horizon": 1.5, "iterations": 100, "Q": (0.0, 0.0, 0.02, 0.02), "R": 1.0, "guess": (2.0, 0.6, 0.6)},
                {"horizon": 2.0, "iterations": 150, "Q": (0.0, 0.0, 0.05, 0.05), "R": 2.5}),
}
GOAL = np.array([math.pi, 0.0, 0.0, 0.0])


def step_model(robot: str, dt: float = KNOT, substep: float = DT):
    """``f(X (B, 4), U (B,)) -> X (B, 4)``: the robot's state after ``dt`` with the active joint's torque ``U``
    (N·m) held, ``dt / substep`` steps of :class:`torchdyn_arm.RK4`."""
    import torchdyn_arm as tda

    j, model = active_joint(robot), tda.RK4(chain(), substep)
    n = round(dt / substep)

    def f(X: torch.Tensor, U: torch.Tensor) -> torch.Tensor:
        q, v = X[:, :2], X[:, 2:]
        tau = torch.zeros_like(q)
        tau[:, j] = U
        for _ in range(n):
            q, v = model.step(q, v, tau)
        return torch.cat([q, v], -1)

    return f


def linearize(f, xs: np.ndarray, us: np.ndarray, eps: float = 1e-6):
    """``A (T, 4, 4)``, ``B (T, 4, 1)`` of ``x' = f(x, u)`` at the knots ``xs (T, 4)``, ``us (T,)`` by central
    differences, all ``10 T`` evaluations in one batch."""
    T = len(us)
    X, U = np.repeat(xs[:, None], 10, 1), np.repeat(us[:, None], 10, 1)
    for i in range(4):
        X[:, 2 * i, i] += eps
        X[:, 2 * i + 1, i] -= eps
    U[:, 8] += eps
    U[:, 9] -= eps
    with torch.no_grad():
        out = f(torch.from_numpy(X.reshape(-1, 4)), torch.from_numpy(U.reshape(-1))).numpy().reshape(T, 10, 4)
    A = np.stack([(out[:, 2 * i] - out[:, 2 * i + 1]) / (2 * eps) for i in range(4)], -1)
    return A, ((out[:, 8] - out[:, 9]) / (2 * eps))[:, :, None]


def _rollout(f, us, limit, ref=None, k=None, K=None, alpha=1.0):
    x = torch.zeros(1, 4, dtype=torch.float64)
    xs, applied = [x[0].numpy()], np.zeros(len(us))
    with torch.no_grad():
        for t in range(len(us)):
            if k is None:
                u = us[t]
            else:  # K acts on (x, u_{t-1}) against the reference's (x*, u*_{t-1})
                dw = (applied[t - 1] - us[t - 1]) if t else 0.0
                u = us[t] + alpha * k[t] + K[t] @ np.append(xs[t] - ref[t], dw)
            applied[t] = min(max(u, -limit), limit)
            x = f(x, torch.tensor([applied[t]], dtype=torch.float64))
            xs.append(x[0].numpy())
    return np.array(xs), applied


def ilqr(robot: str, horizon: float = 3.0, iterations: int = 150, Q=(1.0, 1.0, 0.05, 0.05), R: float = 0.05,
         Qf=(2000.0, 2000.0, 100.0, 100.0), guess=(2.0, 0.9, 1.5), init=None, progress=None, Rd: float = 0.0):
    """The iLQR swing-up from rest (module docstring) over ``horizon`` seconds: ``(x (T + 1, 4), u (T,),
    cost)``. The first guess is a sinusoid ``guess = (amplitude N·m, period s, duration s)`` (rest is a
    stationary point: no gradient leaves it), or the torques ``init`` (N·m per knot; cut or padded with zeros to
    the horizon). ``Rd`` (per N²·m²) weighs the torque's change between knots, ``Rd Σ (u_k - u_{k-1})²`` from
    ``u_{-1} = 0`` (the score's torque smoothness): the previous torque joins the state of the backward pass.
    ``progress(iteration, cost)`` after each iteration."""
    f, T, limit = step_model(robot), round(horizon / KNOT), TORQUE_LIMIT
    Qm, Qfm = np.diag(Q), np.diag(Qf)
    t = np.arange(T) * KNOT

    def cost(xs, us):
        e = xs - GOAL
        du = np.diff(us, prepend=0.0)
        return float(KNOT * (np.einsum("ti,ij,tj->", e[:-1], Qm, e[:-1]) + R * (us**2).sum()) + Rd * (du**2).sum()
                     + e[-1] @ Qfm @ e[-1])

    if init is None:
        amplitude, period, duration = guess
        first = amplitude * np.sin(2 * math.pi * t / period) * (t < duration)
    else:
        first = np.zeros(T)
        first[: min(T, len(init))] = np.asarray(init, dtype=np.float64)[:T]
    xs, us = _rollout(f, first, limit)
    J, mu = cost(xs, us), 1e-2
    # the backward pass runs on s = (x, u_{k-1}): s' = (A x + B u, u); the torque-rate cost couples u and u_{k-1}
    Qs, coupling = np.zeros((5, 5)), np.zeros(5)  # the stage cost's ∂²/∂s² and ∂²/∂u∂s
    Qs[:4, :4], Qs[4, 4], coupling[4] = 2 * KNOT * Qm, 2 * Rd, -2 * Rd
    for it in range(iterations):
        A, B = linearize(f, xs[:-1], us)
        As = np.zeros((T, 5, 5))
        As[:, :4, :4] = A
        Bs = np.concatenate([B[:, :, 0], np.ones((T, 1))], -1)
        du = np.diff(us, prepend=0.0)
        Vx, Vxx = np.append(2 * Qfm @ (xs[-1] - GOAL), 0.0), np.pad(2 * Qfm, ((0, 1), (0, 1)))
        k, K = np.zeros(T), np.zeros((T, 5))
        for n in reversed(range(T)):
            ls = np.append(2 * KNOT * Qm @ (xs[n] - GOAL), -2 * Rd * du[n])
            Qx = ls + As[n].T @ Vx
            Qu = 2 * KNOT * R * us[n] + 2 * Rd * du[n] + Bs[n] @ Vx
            Qxx = Qs + As[n].T @ Vxx @ As[n]
            Quu = 2 * KNOT * R + 2 * Rd + Bs[n] @ Vxx @ Bs[n] + mu  # Levenberg–Marquardt on the control
            Qux = Bs[n] @ Vxx @ As[n] + coupling
            k[n], K[n] = -Qu / Quu, -Qux / Quu
            if abs(us[n]) >= limit - 1e-9 and np.sign(k[n]) == np.sign(us[n]):  # pushing into the clip
                k[n], K[n] = 0.0, 0.0
            Vx = Qx + K[n] * Quu * k[n] + K[n] * Qu + Qux * k[n]
            Vxx = Qxx + Quu * np.outer(K[n], K[n]) + np.outer(K[n], Qux) + np.outer(Qux, K[n])
            Vxx = 0.5 * (Vxx + Vxx.T)
        for alpha in (1.0, 0.5, 0.25, 0.1, 0.03):
            xn, un = _rollout(f, us, limit, xs, k, K, alpha)
            if (Jn := cost(xn, un)) < J:
                xs, us, J = xn, un, Jn
                mu = max(mu / 3, 1e-4)
                break
        else:
            mu *= 4
        if progress is not None:
            progress(it, J)
        if mu > 1e8:
            break
    return xs, us, J


def tvlqr_gains(A, B, P_final, Q=(10.0, 10.0, 0.5, 0.5), R: float = 0.1) -> np.ndarray:
    """``K (T, 4)`` of the discrete Riccati recursion ``P ← Q + Aᵀ P A - Aᵀ P B (R + Bᵀ P B)⁻¹ Bᵀ P A``
    backwards from ``P_final``, with ``u = u* + K (x - x*)``; ``A (T, 4, 4)``, ``B (T, 4, 1)``."""
    P, Qm, K = P_final, np.diag(Q), np.zeros((len(A), 4))
    for n in reversed(range(len(A))):
        b = B[n, :, 0]
        K[n] = -(b @ P @ A[n]) / (R + b @ P @ b)
        Acl = A[n] + np.outer(b, K[n])
        P = Qm + R * np.outer(K[n], K[n]) + Acl.T @ P @ Acl
    return K


def lqr_top(robot: str, dt: float, Q=(10.0, 10.0, 0.5, 0.5), R: float = 0.1):
    """The discrete LQR at the top for a torque held over ``dt``: ``(K (4,), P (4, 4))`` with ``u = K (x - x_top)``."""
    from scipy.linalg import solve_discrete_are

    A, B = linearize(step_model(robot, dt, min(dt, DT)), GOAL[None], np.zeros(1))
    A, b = A[0], B[0]
    P = solve_discrete_are(A, b, np.diag(Q), np.array([[R]]))
    return -((b.T @ P @ A) / (R + b.T @ P @ b))[0], P


#: the feedback's weights ``(Q, R)`` of the TVLQR and the top's LQR: a torque weight well above the state's
#: keeps the gains soft enough for the robustness protocol's measurement delays and velocity noise
FEEDBACK = ((10.0, 10.0, 0.5, 0.5), 3.0)


#: the robots whose controller estimates the state with a :class:`~torchdyn_arm.control.StateObserver`: the
#: acrobot's feedback fails the velocity-noise test without one; the pendubot's passes it, and its observer
#: would cost it delay margin
OBSERVED = {"acrobot": True, "pendubot": False}


#: the hold's cost-to-go (``eᵀ P e`` of the top's LQR at :data:`FEEDBACK`) above which it stops pushing: from
#: there up :func:`capture_rates` catches at most 1 % of the sampled states of either robot (levels
#: ``logspace(2, 7, 21)``, 200 states each: all at 600 and below, 14-19 % at 1e4); the protocol's successful
#: runs stay below 7.1e3
HOLD_CUT = 2e5
#: the energy pump's gain beyond the hold's cut (N·m per J per rad/s;
#: :class:`~torchdyn_arm.control.TVLQRController`): 1 and 5 scored within 0.003 of each other on the protocol
RECOVERY_GAIN = 1.0


def controller(robot: str, xs: np.ndarray, us: np.ndarray, Q=FEEDBACK[0], R: float = FEEDBACK[1],
               observed: bool | None = None, hold_cut: float = HOLD_CUT,
               energy_gain: float = RECOVERY_GAIN) -> TVLQRController:
    """The :class:`~torchdyn_arm.control.TVLQRController` of a swing-up ``xs (T + 1, 4)``, ``us (T,)`` on knots
    of :data:`KNOT`: TVLQR gains along it (ending in the top's LQR cost-to-go at the knot's hold) and the top's
    LQR at 2 ms, both with the weights ``Q``, ``R``, the hold cut at ``hold_cut`` of its cost-to-go and an energy
    pump of gain ``energy_gain`` beyond it; with a :class:`~torchdyn_arm.control.StateObserver` of the robot's
    model where ``observed`` (default :data:`OBSERVED`)."""
    from torchdyn_arm.control import StateObserver

    from .realaigym import model_kwargs

    A, B = linearize(step_model(robot), xs[:-1], us)
    K_top, P_top = lqr_top(robot, DT, Q, R)
    _, P_knot = lqr_top(robot, KNOT, Q, R)
    observer = StateObserver(model_kwargs()) if (OBSERVED[robot] if observed is None else observed) else None
    return TVLQRController(active_joint(robot), xs, us, tvlqr_gains(A, B, P_knot, Q, R), K_top, KNOT, TORQUE_LIMIT,
                           observer, P_top, hold_cut, model_kwargs(), energy_gain)


def capture_rates(robot: str, K_top: np.ndarray, P_top: np.ndarray, levels, samples: int = 200,
                  seconds: float = 3.0, seed: int = 0) -> np.ndarray:
    """The fraction of states at each cost-to-go level ``eᵀ P_top e`` (``levels (L,)``; ``samples`` random
    directions each) that the hold ``u = K_top e`` (saturated at the torque limit) brings within the
    robustness protocol's tolerance of the top in ``seconds`` on the nominal plant (RK4 at 2 ms): ``(L,)``."""
    from . import robustness

    levels = np.asarray(levels, dtype=np.float64)
    rng = np.random.default_rng(seed)
    d = rng.standard_normal((len(levels) * samples, 4))
    L = np.linalg.cholesky(P_top)
    e = np.linalg.solve(L.T, (d / np.linalg.norm(d, axis=1, keepdims=True)).T).T  # eᵀ P e = 1
    e *= np.sqrt(np.repeat(levels, samples))[:, None]
    cases = robustness.protocol_cases()
    nominal = cases.select(np.repeat(np.flatnonzero(cases.test == "delay")[:1], len(e)))
    # a controller whose swing-up is empty: the hold from the first call on, no cut
    hold = TVLQRController(active_joint(robot), GOAL[None], np.zeros(0), np.zeros((0, 4)), K_top, KNOT, TORQUE_LIMIT)
    final = robustness.simulate(hold, nominal, robot, t_final=seconds, start=e + GOAL)
    return robustness.success(final).reshape(len(levels), samples).mean(1)


def _plot(path, t, x, u, robot, title=None):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 1, figsize=(7, 4.5), sharex=True)
    ax[0].plot(t, x[:, 0], label="q1")
    ax[0].plot(t, x[:, 1], label="q2")
    ax[0].axhline(math.pi, color="gray", lw=0.5)
    ax[0].set_ylabel("angle (rad)")
    ax[0].legend(loc="lower right")
    ax[1].plot(t, u[:, active_joint(robot)], color="C3")
    ax[1].set_ylabel("torque (N·m)")
    ax[1].set_xlabel("time (s)")
    ax[0].set_title(title or f"RealAIGym {robot}: iLQR swing-up, TVLQR, LQR (nominal plant, 2 ms RK4)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> dict:
    """``python -m train.tvlqr --robot R [--out DIR] [--no-robustness]``: module docstring (the stages of
    :data:`RECIPES`)."""
    from tqdm import tqdm

    from . import robustness

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robot", choices=["acrobot", "pendubot"], default="pendubot")
    ap.add_argument("--out", type=Path, default=None, help="output directory (default runs/tvlqr_<robot>)")
    ap.add_argument("--no-robustness", action="store_true", help="only the performance score")
    args = ap.parse_args(argv)
    out = args.out or Path("runs") / f"tvlqr_{args.robot}"
    out.mkdir(parents=True, exist_ok=True)
    us, J = None, None
    for n, stage in enumerate(RECIPES[args.robot]):
        bar = tqdm(total=stage["iterations"], desc=f"iLQR {args.robot}, stage {n + 1}")
        xs, us, J = ilqr(args.robot, **stage, init=us,
                         progress=lambda it, cost, bar=bar: (bar.update(1), bar.set_postfix(cost=f"{cost:.4g}")))
        bar.close()
    policy = controller(args.robot, xs, us)
    policy.save(out / "controller.npz")
    cases = robustness.protocol_cases()
    nominal = cases.select(np.flatnonzero(cases.test == "delay")[:1])  # delay 0: the nominal plant
    _, t, x, u = robustness.simulate(policy, nominal, args.robot, record=True)
    performance = performance_score(t, x[0], u[0])
    _plot(out / "swingup.png", t, x[0], u[0], args.robot)
    result = {"robot": args.robot, "ilqr_cost": J, "performance": performance}
    if not args.no_robustness:
        bar = tqdm(total=5000, unit="step", desc=f"robustness {args.robot}: 722 runs")
        rob = robustness.run_protocol(policy, args.robot, progress=lambda k, steps: bar.update(k - bar.n))
        bar.close()
        result["robustness"] = rob["scores"]
        robustness.plot(out / "robustness.png", rob["cases"], rob["success"], title=args.robot)
    (out / "scores.json").write_text(json.dumps(result, indent=1))
    print(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
