"""Floating-base benchmark: steps per second of batches of tumbling rigid bodies and of a free base carrying a
2-link arm, the quaternion DEL step (torchdyn_arm.VariationalIntegrator) against MuJoCo's threaded rollout of
the same systems.

float64, 2 threads, both measured in the same run; MuJoCo uses RK4 at the same dt (its explicit integrator, no
contacts). "default" is what a user gets: the rigid body on its fused compiled kernel, the floating base +
arm on its compiled split step (fused_floating.py; both compiled once per machine, excluded from the timing);
"general" is the eager code (``compile=False``). Run: ``python benchmarks/bench_floating.py [--quick]``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import median_time, mujoco_step_time, setup_threads, table  # noqa: E402

import torchdyn_arm as tda  # noqa: E402
from torchdyn_arm import quaternion as quat  # noqa: E402


def systems():
    body = tda.RigidBody(2.0, [[2.0, 0.1, 0.0], [0.1, 2.5, 0.2], [0.0, 0.2, 3.0]])
    arm = tda.SpatialChain(axes=[[0.0, 0.0, 1.0], [0.0, 1.0, 0.0]], a=[[0.2, 0.0, 0.0], [0.25, 0.0, 0.05]],
                           b=[[0.2, 0.0, 0.0], [0.25, 0.0, 0.0]], mass=[0.5, 0.4],
                           inertia=[[[0.01, 0.001, 0.0], [0.001, 0.02, 0.0], [0.0, 0.0, 0.02]],
                                    [[0.01, 0.0, 0.0], [0.0, 0.03, 0.002], [0.0, 0.002, 0.03]]],
                           base=[0.3, 0.0, 0.1])
    base = tda.RigidBody(3.0, [[0.2, 0.01, 0.0], [0.01, 0.3, 0.0], [0.0, 0.0, 0.4]])
    return {"rigid body": body, "floating base + 2-link arm": tda.FloatingBaseChain(base, arm)}


def measure(system, B: int, dt: float, steps: int, general_too: bool):
    default = tda.VariationalIntegrator(system, dt)
    general = tda.VariationalIntegrator(system, dt, compile=False)
    g = torch.Generator().manual_seed(B)
    r = lambda *s: torch.randn(*s, generator=g, dtype=torch.float64)
    n = system.num_joints
    q0 = torch.cat([r(B, 3), quat.normalize(r(B, 4)), r(B, n)], -1)
    v0 = torch.cat([r(B, 3), 3 * r(B, 3), r(B, n)], -1)
    p0 = general.momentum(q0, v0)

    def run(integ):
        q, p = q0, p0
        with torch.no_grad():
            for _ in range(steps):
                q, p = integ.step(q, p)

    run(default)  # compiles or loads the package
    t_def = median_time(lambda: run(default), repeats=3, min_time=0.0) / steps
    t_gen = median_time(lambda: run(general), repeats=3, min_time=0.0) / steps if general_too else float("nan")
    t_mj = mujoco_step_time(system, q0, v0, dt, steps)
    return t_def, t_gen, t_mj


def main(quick: bool) -> None:
    dt, steps = 0.01, 10 if quick else 20
    rows = []
    for name, system in systems().items():
        for B in ([64, 4096] if quick else [1, 64, 4096, 65536]):
            if name != "rigid body" and B > 4096:
                continue  # the general solver at 65536 takes minutes and says nothing new
            t_def, t_gen, t_mj = measure(system, B, dt, steps, general_too=B <= 4096)
            sps = lambda t: "-" if t != t else f"{B / t:,.0f}"
            rows.append([name, B, sps(t_def), sps(t_gen), sps(t_mj), f"{t_mj / t_def:.2f}x"])
            print(f"  {name} batch {B} done", file=sys.stderr, flush=True)
    print(f"free-floating systems (free joint, gravity), dt = {dt} s: steps per second (batch x steps / wall time);"
          " ratio = default / MuJoCo")
    print(table(rows, ["system", "batch", "DEL default", "DEL general", "mujoco.rollout RK4 (2 thr)", "ratio"]))


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    setup_threads(2)
    main(ap.parse_args().quick)
