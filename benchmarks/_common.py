"""Timing and memory helpers shared by the benchmark scripts (medians over repeats, same process)."""

from __future__ import annotations

import os
import statistics
import time

import torch

__all__ = ["setup_threads", "median_time", "peak_memory", "table"]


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
