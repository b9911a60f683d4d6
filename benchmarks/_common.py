"""Timing and memory helpers shared by the benchmark scripts (medians over repeats, same process)."""

from __future__ import annotations

import os
import statistics
import time

import torch

__all__ = ["setup_threads", "median_time", "peak_memory", "table", "mujoco_step_time"]


def setup_threads(n: int = 2) -> None:
    torch.set_num_threads(n)
    os.environ.setdefault("OMP_NUM_THREADS", str(n))


def median_time(fn, repeats: int = 7, min_time: float = 0.05, warmup: int = 1) -> float:
    """Median wall time (s) of one call of ``fn``; each repeat loops until ``min_time`` has passed."""
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeats):
        k, t0 = 0, time.perf_counter()
        while True:
            fn()
            k += 1
            dt = time.perf_counter() - t0
            if dt >= min_time:
                break
        samples.append(dt / k)
    return statistics.median(samples)


def _rss_kib(field: str) -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(field):
                return int(line.split()[1])
    return -1


def peak_memory(fn) -> int:
    """Peak resident memory (bytes) that one call of ``fn`` adds (Linux: VmHWM after resetting it).

    Measured in this process; tensors this large are mmap-ed, so they are returned to the OS when freed
    and the earlier calls do not hide the peak.
    """
    with open("/proc/self/clear_refs", "w") as fh:  # resets VmHWM (peak RSS) to the current RSS
        fh.write("5")
    before = _rss_kib("VmRSS:")
    fn()
    return (_rss_kib("VmHWM:") - before) * 1024


def table(rows: list[list], header: list[str]) -> str:
    cols = [header] + [[str(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cols) for i in range(len(header))]
    fmt = lambda r: "  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True))
    return "\n".join([fmt(header), fmt(["-" * w for w in widths])] + [fmt(r) for r in cols[1:]])


def mujoco_step_time(chain, q0, v0, dt: float, T: int) -> float:
    """Seconds per step of ``mujoco.rollout`` (RK4, 2 threads) of the chain exported to MJCF, from the batch of
    states ``q0``, ``v0`` over ``T`` steps (median of 3)."""
    import mujoco
    import numpy as np
    from mujoco import rollout

    from torchdyn_arm.export import to_mjcf

    m = mujoco.MjModel.from_xml_string(to_mjcf(chain, timestep=dt, integrator="RK4"))
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    B = q0.shape[0]
    x0 = np.zeros((B, mujoco.mj_stateSize(m, spec)))
    d = mujoco.MjData(m)
    for i in range(B):
        d.qpos[:], d.qvel[:] = q0[i].numpy(), v0[i].numpy()
        mujoco.mj_getState(m, d, x0[i], spec)
    ctrl = np.zeros((B, T, m.nu))
    datas = [mujoco.MjData(m) for _ in range(2)]
    with rollout.Rollout(nthread=2) as r:
        return median_time(lambda: r.rollout(m, datas, x0, ctrl), repeats=3, min_time=0.0) / T
