"""The ICRA 2025 global-policy protocol of the RealAIGym simulation leaderboard: 60 s with 15 random resets.

The lab's protocol (``leaderboard/<robot>/simulation_v3`` of ``dfki-ric-underactuated-lab/double_pendulum``,
its ``GlobalPolicyTestingControllerV2`` and ``analysis.leaderboard.get_uptime``) starts the robot hanging at
rest and runs its simulator for :data:`T_FINAL` = 60 s (RK4 at 2 ms, the controller called every step). At
:data:`RESETS` = 15 times, spread evenly with ±1 s of jitter, the controller under test is switched off for
:data:`RESET_LENGTH` = 0.2 s while a PID controller with gravity compensation, on both joints (6 N·m each),
drives the robot toward a random configuration; then the controller has to swing it up again. The score is the
**uptime**: the time the tip spends above 0.9 (l1 + l2), divided by 60 s.

The reset schedule is drawn as the lab draws it, from NumPy's legacy generator seeded with the leaderboard
page's seed (:data:`SEEDS`: 777 for the acrobot, 333 for the pendubot); whether the published runs drew from
that seed's stream first is not recorded, so other seeds give the spread of the score.

From a shell, for a shipped controller, a ``python -m train.tvlqr`` run or a training run::

    python -m train.global_policy realaigym-acrobot [--seeds 777 0 1 2] [--out DIR]

writes ``global_policy.json`` (the score of each seed) and ``global_policy.png`` (the tip's height over the
60 s of the first seed, resets shaded).
"""

from __future__ import annotations

import argparse
import copy
import json
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch

from .realaigym import DT, ROBOT, TORQUE_LIMIT, tip_height
from .robustness import _Plant, _times, load_run, nominal_cases

__all__ = ["T_FINAL", "RESETS", "RESET_LENGTH", "PID_GAINS", "PID_DT", "SEEDS", "HEIGHT", "Schedule", "schedule",
           "uptime", "simulate", "run_protocol", "plot", "main"]

T_FINAL = 60.0  # s
RESETS = 15
RESET_LENGTH = 0.2  # s: the reset controller's time
PID_GAINS = (10.0, 0.1, 1.0)  # the reset PID's (Kp, Ki, Kd): GlobalPolicyTestingControllerV2's defaults
PID_DT = 0.001  # s: the reset PID's time step for its integral and derivative (its default, not the sim's)
SEEDS = {"acrobot": 777, "pendubot": 333}  # the leaderboard pages' seeds
HEIGHT = 0.9  # the uptime threshold, a fraction of l1 + l2


class Schedule(NamedTuple):
    """When the resets start (``times (RESETS + 1,)`` s, the last one ``inf``) and the configurations the reset
    controller aims for (``targets (10 RESETS + 1, 2)`` rad; the lab draws ten times more than it uses)."""

    times: np.ndarray
    targets: np.ndarray


def schedule(seed: int, resets: int = RESETS, t_final: float = T_FINAL) -> Schedule:
    """The lab's reset schedule for NumPy's legacy generator seeded with ``seed``: the targets uniform in
    [-π, π)² (drawn first, as four columns of which the velocities are zeroed), then the times
    ``linspace(T/(n+1), T - T/(n+1), n) + U(-1, 1)``."""
    rng = np.random.RandomState(seed)
    targets = rng.uniform(0.0, 2 * np.pi, (10 * resets + 1, 4)) - np.pi
    gap = t_final / float(resets + 1)
    times = np.linspace(gap, t_final - gap, resets) + 2.0 * (rng.rand(resets) - 0.5)
    return Schedule(np.append(times, np.inf), targets[:, :2].copy())


def uptime(t: np.ndarray, x: np.ndarray, length=ROBOT["length"], height: float = HEIGHT) -> float:
    """The lab's ``get_uptime(method="height")``: ``Σ Δt_k`` over the samples ``k`` with the tip above ``height
    (l1 + l2)``, ``Δt_k = t_k - t_{k-1}`` (``Δt_0 = t_0``); ``t (T,)`` s, ``x (T, ≥2)``."""
    t, x = np.asarray(t, dtype=np.float64), np.asarray(x, dtype=np.float64)
    if t.ndim != 1 or x.ndim != 2 or x.shape[0] != len(t) or x.shape[1] < 2:
        raise ValueError(f"t, x must have shapes (T,), (T, >=2), got {t.shape}, {x.shape}")
    up = tip_height(x[:, :2], length) > height * (length[0] + length[1])
    return float(np.diff(t, prepend=0.0)[up].sum())


class _ResetPID:
    """The reset controllers of a batch of runs: the lab's ``PointPIDController`` (no angle wrap; its error
    history, and so its integral and derivative, run on across resets) plus gravity compensation."""

    def __init__(self, n: int):
        self.total = np.zeros((n, 2))  # Σ of every error so far
        self.previous = np.zeros((n, 2))
        self.count = np.zeros(n, dtype=int)

    def __call__(self, rows: np.ndarray, goal: np.ndarray, q: np.ndarray, gravity: np.ndarray) -> np.ndarray:
        kp, ki, kd = PID_GAINS
        e = goal - q
        self.total[rows] += e
        self.count[rows] += 1
        d = np.where((self.count[rows] > 2)[:, None], kd * (e - self.previous[rows]) / PID_DT, 0.0)
        self.previous[rows] = e
        u = np.clip(kp * e + ki * self.total[rows] * PID_DT + d, -TORQUE_LIMIT, TORQUE_LIMIT)
        return u + gravity


def simulate(controller, seeds, resets: int = RESETS, t_final: float = T_FINAL, dt: float = DT, progress=None):
    """The protocol for each seed of ``seeds``, all in one batch of the plant: each run has its own copy of
    ``controller`` (``u = c(t, x)`` on one state, numpy ``(4,)`` → ``(2,)``, the lab's convention; ``reset()``
    called first if it has one), called only while no reset runs, as the lab's wrapper does. Returns ``t
    (steps + 1,)`` and the states ``x (len(seeds), steps + 1, 4)`` the lab records (the start, then after each
    step), and the reset intervals ``[(start, end), ...]`` of each run."""
    seeds = list(seeds)
    if not seeds:
        raise ValueError("seeds must name at least one seed, got none")
    n = len(seeds)
    plans = [schedule(s, resets, t_final) for s in seeds]
    runs = [copy.deepcopy(controller) for _ in seeds]
    for c in runs:
        if hasattr(c, "reset"):
            c.reset()
    plant = _Plant(nominal_cases(n), (TORQUE_LIMIT, TORQUE_LIMIT), torch.zeros((), dtype=torch.float64))
    ts = _times(dt, t_final)
    x = torch.zeros(n, 4, dtype=torch.float64)
    xs = np.zeros((n, len(ts) + 1, 4))
    pid = _ResetPID(n)
    counter, resetting = np.zeros(n, dtype=int), np.zeros(n, dtype=bool)
    timer, last_t = np.zeros(n), np.zeros(n)
    intervals: list[list] = [[] for _ in seeds]
    for k, t in enumerate(ts):
        state = x.numpy()
        begin = ~resetting & (t >= np.array([p.times[c] for p, c in zip(plans, counter, strict=True)]))
        for i in np.flatnonzero(begin):
            intervals[i].append([t, None])
        resetting |= begin
        timer[begin] = 0.0
        counter[begin] += 1
        end = resetting & (timer > RESET_LENGTH)
        for i in np.flatnonzero(end):
            intervals[i][-1][1] = t
        resetting &= ~end
        u = np.zeros((n, 2))
        rows = np.flatnonzero(resetting)
        if rows.size:
            goal = np.array([plans[i].targets[counter[i] - 1] for i in rows])
            gravity = plant.bias(x[:, :2], torch.zeros_like(x[:, 2:])).numpy()[rows]  # c(q, 0): holds q
            u[rows] = pid(rows, goal, state[rows, :2], gravity)
            timer[rows] += t - last_t[rows]
        for i in np.flatnonzero(~resetting):
            u[i] = np.asarray(runs[i](t, state[i].copy()), dtype=np.float64).reshape(2)
        last_t[:] = t
        x = plant.rk4(x, torch.from_numpy(np.clip(u, -TORQUE_LIMIT, TORQUE_LIMIT)), dt)
        if not torch.isfinite(x).all():
            raise FloatingPointError(f"the state stopped being finite at t = {t:.3f} s (seeds {seeds})")
        xs[:, k + 1] = x.numpy()
        if progress is not None and k % 100 == 0:
            progress(k, len(ts))
    times = np.array([0.0] + [t + dt for t in ts])  # the lab's clock after each step (``t += dt``)
    for row in intervals:
        for interval in row:
            interval[1] = t_final if interval[1] is None else interval[1]
    return times, xs, intervals


def run_protocol(controller, seeds, resets: int = RESETS, t_final: float = T_FINAL, progress=None) -> dict:
    """:func:`simulate` and the score of each seed: ``{"scores": {seed: uptime / t_final}, "t", "x",
    "intervals"}``."""
    t, x, intervals = simulate(controller, seeds, resets, t_final, progress=progress)
    scores = {int(s): uptime(t, xi) / t_final for s, xi in zip(seeds, x, strict=True)}
    return {"scores": scores, "t": t, "x": x, "intervals": intervals}


def plot(path, t: np.ndarray, x: np.ndarray, intervals, title: str = "") -> None:
    """Write the tip's height over time for one run (``x (T, 4)``), the resets shaded and the threshold drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    length = ROBOT["length"]
    fig, ax = plt.subplots(figsize=(12, 3.2))
    ax.plot(t, tip_height(x[:, :2]), lw=0.8)
    ax.axhline(HEIGHT * sum(length), color="k", ls="--", lw=0.8, label=f"{HEIGHT} (l1 + l2)")
    for start, end in intervals:
        ax.axvspan(start, end, color="tab:red", alpha=0.3, lw=0)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("tip height (m)")
    ax.set_xlim(t[0], t[-1])
    ax.legend(loc="lower right")
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None) -> dict:
    """``python -m train.global_policy RUN [--seeds S ...] [--seconds T] [--resets N] [--out DIR]`` (module
    docstring)."""
    from tqdm import tqdm

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run", help="a shipped controller, a python -m train.tvlqr run or a training run directory")
    ap.add_argument("--seeds", type=int, nargs="+", default=None,
                    help="reset schedules (default: the leaderboard page's seed, then 0-4)")
    ap.add_argument("--seconds", type=float, default=T_FINAL, help="run length (the protocol's: 60 s; shorter "
                    "runs are a quick check of the command, not scores)")
    ap.add_argument("--resets", type=int, default=RESETS, help="number of resets (the protocol's: 15)")
    ap.add_argument("--out", type=Path, default=None, help="output directory (default: the run's; runs/<name> "
                    "for a shipped controller)")
    args = ap.parse_args(argv)
    controller, robot, out = load_run(ap, args.run, args.out)
    seeds = args.seeds or [SEEDS[robot], 0, 1, 2, 3, 4]
    bar = tqdm(total=len(_times(t_final=args.seconds)), unit="step", desc=f"{robot}: {len(seeds)} runs")
    result = run_protocol(controller, seeds, args.resets, args.seconds, progress=lambda k, steps: bar.update(k - bar.n))
    bar.update(bar.total - bar.n)
    bar.close()
    scores = result["scores"]
    values = np.array(list(scores.values()))
    record = {"robot": robot, "seconds": args.seconds, "resets": args.resets, "scores": scores,
              "median": float(np.median(values)), "min": float(values.min()), "max": float(values.max())}
    (out / "global_policy.json").write_text(json.dumps(record, indent=1))
    plot(out / "global_policy.png", result["t"], result["x"][0], result["intervals"][0],
         title=f"{robot}, seed {seeds[0]}: uptime score {scores[seeds[0]]:.3f}")
    for seed, score in scores.items():
        print(f"seed {seed:>4}: {score:.3f}")
    print(f"median {record['median']:.3f} (range {record['min']:.3f}-{record['max']:.3f})")
    return scores


if __name__ == "__main__":
    main()
