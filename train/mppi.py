"""The global RealAIGym entry: the shipped swing-up and hold, with MPPI wherever the hold cannot catch the robot.

``python -m train.mppi --robot acrobot`` builds the controller for the ICRA 2025 global-policy protocol
(:mod:`train.global_policy`: 60 s, 15 random resets, uptime score) and scores it: from hanging at rest the
shipped iLQR swing-up is tracked by TVLQR (:mod:`train.tvlqr`); the top's LQR holds the robot where its
cost-to-go is below :data:`CATCH` (where :func:`train.tvlqr.capture_rates` catches every sampled state);
everywhere else an :class:`~torchdyn_arm.mpc.MPPIController` on the library's batched RK4 step (:data:`RECIPES`)
swings it back. No state observer (the protocol has no noise). Writes ``runs/mppi_<robot>/``: ``controller.npz``
(:func:`torchdyn_arm.control.load_controller` reads the directory), ``global_policy.json`` and
``global_policy.png`` (:func:`train.global_policy.main`), and ``timing.json`` (the MPPI update's compute).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from torchdyn_arm.control import TVLQRController
from torchdyn_arm.mpc import MPPIController

from .realaigym import TORQUE_LIMIT, active_joint, model_kwargs

__all__ = ["CATCH", "RECIPES", "controller", "update_time", "main"]

#: the hold's cost-to-go ``eᵀ P_top e`` below which the LQR acts: 2000 scored above 600 (where every sampled state
#: is caught), 1000 and 5000 on the 20 s, 5-reset version of the protocol (seeds 0-2)
CATCH = 2000.0
#: the MPPI settings (:class:`~torchdyn_arm.mpc.MPPIController` arguments) of both robots, from the same
#: short-protocol runs: a 0.4 s horizon (0.3 s and 0.5-0.6 s scored lower), a terminal weight of 1e4 (1e2, 1e3,
#: 1e5 lower) and 0.7 N·m of noise (0.3, 0.5, 1.0 lower or equal); on the whole protocol, samples that end in the
#: hold's region at its weighted cost-to-go (weight 1) scored above the same without (and weight 0 below)
RECIPES = {robot: {"samples": 1024, "horizon": 20, "dt": 0.02, "noise": 0.7, "temperature": 1.0, "replan": 0.004,
                   "terminal_weight": 1e4, "hold_cut": CATCH, "hold_weight": 1.0} for robot in ("acrobot", "pendubot")}

def controller(robot: str, **settings) -> TVLQRController:
    """The shipped ``realaigym-<robot>`` swing-up and hold (no observer), its hold cut at :data:`CATCH`, and MPPI
    (:data:`RECIPES`, updated by ``settings``) beyond it, whose samples end where they enter the hold's region
    (the hold's cost-to-go matrix)."""
    from torchdyn_arm.control import load_controller

    base = load_controller(f"realaigym-{robot}")
    mppi = MPPIController(model_kwargs(), active_joint(robot), TORQUE_LIMIT,
                          **{"hold_matrix": base.P_top.tolist(), **RECIPES[robot], **settings})
    return TVLQRController(base.joint, base.x, base.u, base.K, base.K_top, base.knot, base.torque_limit,
                           P_top=base.P_top, hold_cut=CATCH, recovery=mppi)


def update_time(mppi: MPPIController, updates: int = 100, seed: int = 0) -> dict:
    """The median and 90th percentile of one MPPI update's wall time (s) from random states."""
    rng = np.random.default_rng(seed)
    times = []
    for _ in range(updates):
        x = np.concatenate([rng.uniform(-np.pi, np.pi, 2), rng.normal(0.0, 3.0, 2)])
        start = time.perf_counter()
        mppi.update(x)
        times.append(time.perf_counter() - start)
    return {"median_s": float(np.median(times)), "p90_s": float(np.quantile(times, 0.9)), "updates": updates}


def main(argv=None) -> dict:
    """``python -m train.mppi --robot R [--seeds S ...] [--seconds T] [--out DIR]`` (module docstring)."""
    from . import global_policy

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robot", choices=("acrobot", "pendubot"), required=True)
    ap.add_argument("--seeds", type=int, nargs="+", default=None,
                    help="reset schedules (default: the leaderboard page's seed, then 0-4)")
    ap.add_argument("--seconds", type=float, default=global_policy.T_FINAL,
                    help="run length (the protocol's: 60 s; shorter runs are a quick check, not scores)")
    ap.add_argument("--resets", type=int, default=global_policy.RESETS)
    ap.add_argument("--out", type=Path, default=None, help="output directory (default: runs/mppi_<robot>)")
    args = ap.parse_args(argv)
    out = args.out or Path("runs") / f"mppi_{args.robot}"
    out.mkdir(parents=True, exist_ok=True)
    c = controller(args.robot)
    c.save(out / "controller.npz")
    timing = update_time(c.recovery)
    (out / "timing.json").write_text(json.dumps(timing, indent=1))
    print(f"one MPPI update: {1e3 * timing['median_s']:.1f} ms median, {1e3 * timing['p90_s']:.1f} ms p90")
    seeds = [str(s) for s in (args.seeds or [global_policy.SEEDS[args.robot], 0, 1, 2, 3, 4])]
    return global_policy.main([str(out), "--seeds", *seeds, "--seconds", str(args.seconds), "--resets",
                               str(args.resets), "--out", str(out)])


if __name__ == "__main__":
    main()
