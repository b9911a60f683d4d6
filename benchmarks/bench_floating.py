"""Floating-base benchmark: steps per second of a batch of tumbling rigid bodies, the quaternion DEL step
(torchdyn_arm.VariationalIntegrator on RigidBody) against MuJoCo's threaded rollout of the same free bodies.

float64, 2 threads, both measured in the same run; MuJoCo uses RK4 at the same dt (its explicit integrator,
no contacts). Run: ``python benchmarks/bench_floating.py [--quick]``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import median_time, setup_threads, table  # noqa: E402

import torchdyn_arm as tda  # noqa: E402
from torchdyn_arm import quaternion as quat  # noqa: E402
from torchdyn_arm.export import to_mjcf  # noqa: E402


def main(quick: bool) -> None:
    import mujoco
    from mujoco import rollout

    body = tda.RigidBody(2.0, [[2.0, 0.1, 0.0], [0.1, 2.5, 0.2], [0.0, 0.2, 3.0]])
    dt, steps = 0.01, 10 if quick else 20
    vi = tda.VariationalIntegrator(body, dt)
    # the fixed-iteration step compiled with torch.compile (adaptive fallback; compile time excluded, ~30 s/shape)
    fast = tda.VariationalIntegrator(body, dt, fast_iters=3, compile=True)
    m = mujoco.MjModel.from_xml_string(to_mjcf(body, timestep=dt, integrator="RK4"))
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    ns = mujoco.mj_stateSize(m, spec)
    datas = [mujoco.MjData(m) for _ in range(2)]
    rows = []
    for B in [1, 64, 4096] if not quick else [64, 4096]:
        g = torch.Generator().manual_seed(B)
        r = lambda *s: torch.randn(*s, generator=g, dtype=torch.float64)
        q0 = torch.cat([r(B, 3), quat.normalize(r(B, 4))], -1)
        v0 = torch.cat([r(B, 3), 3 * r(B, 3)], -1)
        p0 = vi.momentum(q0, v0)

        def run(integ):
            q, p = q0, p0
            with torch.no_grad():
                for _ in range(steps):
                    q, p = integ.step(q, p)

        t_vi = median_time(lambda: run(vi), repeats=3, min_time=0.0) / steps
        t_fast = median_time(lambda: run(fast), repeats=3, min_time=0.0) / steps
        x0 = np.zeros((B, ns))
        d = mujoco.MjData(m)
        for i in range(B):
            d.qpos[:], d.qvel[:] = q0[i].numpy(), v0[i].numpy()
            mujoco.mj_getState(m, d, x0[i], spec)
        ctrl = np.zeros((B, steps, m.nu))
        with rollout.Rollout(nthread=2) as r:
            t_mj = median_time(lambda: r.rollout(m, datas, x0, ctrl), repeats=3, min_time=0.0) / steps
        rows.append([B, f"{B / t_vi:,.0f}", f"{B / t_fast:,.0f}", f"{B / t_mj:,.0f}", f"{t_mj / t_vi:.2f}x",
                     f"{t_mj / t_fast:.2f}x"])
    print(f"tumbling rigid bodies (free joint, gravity), dt = {dt} s: steps per second (batch x steps / wall time);"
          " ratio = ours / MuJoCo")
    print(table(rows, ["batch", "DEL eager", "DEL compiled", "mujoco.rollout RK4 (2 thr)", "ratio eager",
                       "ratio compiled"]))


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    setup_threads(2)
    main(ap.parse_args().quick)
