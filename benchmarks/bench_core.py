"""Core benchmark: a 7-link spatial chain, float64, 2 threads, against pytorch-kinematics and Pinocchio.

Prints per-sample times (µs) and the ratio other/ours (> 1: torchdyn_arm is faster), plus the peak memory per
sample that one call adds at batch 65536. Run: ``python benchmarks/bench_core.py [--quick]``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import median_time, peak_memory, setup_threads, table  # noqa: E402

import torchdyn_arm as tda  # noqa: E402
from torchdyn_arm.export import to_pinocchio  # noqa: E402
from torchdyn_arm.testing import random_spatial_chain  # noqa: E402


def main(quick: bool = False) -> None:
    setup_threads(2)
    torch.set_default_dtype(torch.float64)
    import pinocchio as pin
    import pytorch_kinematics as pk

    n = 7
    chain = random_spatial_chain(n, seed=0)
    pkc = pk.build_serial_chain_from_urdf(tda.to_urdf(chain), f"link{n}").to(dtype=torch.float64)
    model = to_pinocchio(chain)
    data = model.createData()
    pool = pin.ModelPool(model, 2)
    batches = [1, 1024] if quick else [1, 1024, 65536]
    rows = []
    for B in batches:
        g = torch.Generator().manual_seed(B)
        q, qd, tau = (torch.randn(B, n, generator=g) for _ in range(3))
        qn, vn, tn = (np.ascontiguousarray(x.numpy().T) for x in (q, qd, tau))  # (nq, B), Pinocchio's layout
        per = lambda t: 1e6 * t / B
        loop_cap = min(B, 2048)  # Python loops over Pinocchio are timed on a slice and scaled per sample

        def pin_loop(fn, k=loop_cap):
            def run():
                for i in range(k):
                    fn(i)
            return run

        t_fk = median_time(lambda: chain.forward_kinematics(q))
        t_pkfk = median_time(lambda: pkc.forward_kinematics(q, end_only=False))
        rows.append([B, "forward kinematics", "pytorch-kinematics", f"{per(t_fk):.3f}", f"{per(t_pkfk):.3f}",
                     f"{t_pkfk / t_fk:.1f}x"])
        t_K = median_time(lambda: chain.kinematic_jacobian(q))
        t_pkJ = median_time(lambda: pkc.jacobian(q))
        rows.append([B, "kinematic Jacobian (all links)", "pk jacobian (tip)", f"{per(t_K):.3f}",
                     f"{per(t_pkJ):.3f}", f"{t_pkJ / t_K:.1f}x"])
        t_M = median_time(lambda: chain.mass_matrix(q))
        t_crba = median_time(pin_loop(lambda i: pin.crba(model, data, qn[:, i]))) / loop_cap * B
        rows.append([B, "mass matrix", "pin.crba loop", f"{per(t_M):.3f}", f"{per(t_crba):.3f}",
                     f"{t_crba / t_M:.1f}x"])
        t_fd = median_time(lambda: chain.forward_dynamics(q, qd, tau))
        t_aba = median_time(pin_loop(lambda i: pin.aba(model, data, qn[:, i], vn[:, i], tn[:, i]))) / loop_cap * B
        t_par = median_time(lambda: pin.abaInParallel(2, pool, qn, vn, tn))
        rows.append([B, "forward dynamics", "pin.aba loop", f"{per(t_fd):.3f}", f"{per(t_aba):.3f}",
                     f"{t_aba / t_fd:.1f}x"])
        rows.append([B, "forward dynamics", "pin.abaInParallel(2)", f"{per(t_fd):.3f}", f"{per(t_par):.3f}",
                     f"{t_par / t_fd:.2f}x"])
        print(f"  batch {B} done", file=sys.stderr, flush=True)
    print(f"7-link spatial chain, float64, torch {torch.__version__}, {torch.get_num_threads()} threads")
    print("per-sample time in µs; ratio = other / torchdyn_arm (> 1: torchdyn_arm faster)\n")
    print(table(rows, ["batch", "call", "other library", "ours µs", "other µs", "ratio"]))

    B = batches[-1]
    print(f"\npeak memory added by one call at batch {B} (bytes per sample; returned tensor in brackets),")
    print("each call measured in a fresh process so that no freed memory is reused")
    returned = {"forward_kinematics": n * 7 * 8, "kinematic_jacobian": 6 * n * n * 8, "mass_matrix": n * n * 8,
                "forward_dynamics": n * 8}
    rows = []
    for name, ret in returned.items():
        out = subprocess.run([sys.executable, __file__, "--memory-of", name, "--batch", str(B)], check=True,
                             capture_output=True, text=True).stdout
        peak = int(out.split()[-1])
        rows.append([name, f"{peak / B:.0f}", f"[{ret}]", f"{peak / B / ret:.1f}x"])
    print(table(rows, ["call", "peak B/sample", "returned B/sample", "multiple"]))


def memory_of(name: str, B: int) -> None:
    """Print the peak resident memory (bytes) one call adds, in this (fresh) process."""
    setup_threads(2)
    torch.set_default_dtype(torch.float64)
    chain = random_spatial_chain(7, seed=0)
    q, qd, tau = (torch.randn(B, 7) for _ in range(3))
    chain.forward_dynamics(q[:2], qd[:2], tau[:2])  # warm up lazy initialisation on a tiny batch
    calls = {"forward_kinematics": lambda: chain.forward_kinematics(q),
             "kinematic_jacobian": lambda: chain.kinematic_jacobian(q),
             "mass_matrix": lambda: chain.mass_matrix(q),
             "forward_dynamics": lambda: chain.forward_dynamics(q, qd, tau)}
    print(peak_memory(calls[name]))


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="batches 1 and 1024 only")
    ap.add_argument("--memory-of", help=argparse.SUPPRESS)
    ap.add_argument("--batch", type=int, default=65536, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.memory_of:
        memory_of(a.memory_of, a.batch)
    else:
        main(a.quick)
