"""Core benchmark: a 7-link spatial chain, float64, 2 threads, against pytorch-kinematics and Pinocchio.

Prints per-sample times (µs) of the default path (the compiled fused kernels once a call is hot; see the
README's Performance notes) and of the general eager code (``chain.fused = False``), and the ratio other/ours
(> 1: torchdyn_arm is faster), plus the peak memory per sample that one call adds at batch 65536.
Run: ``python benchmarks/bench_core.py [--quick]``. The first run on a machine compiles the kernels (minutes,
announced on stderr); later runs load them.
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
from torchdyn_arm import aot  # noqa: E402
from torchdyn_arm import calls as dispatch  # noqa: E402
from torchdyn_arm.export import to_pinocchio  # noqa: E402
from torchdyn_arm.testing import random_spatial_chain  # noqa: E402

N = 7


def calls(chain, q, qd, tau):
    return {"forward kinematics": lambda: chain.forward_kinematics(q),
            "kinematic Jacobian (all links)": lambda: chain.kinematic_jacobian(q),
            "mass matrix": lambda: chain.mass_matrix(q),
            "bias forces C + G": lambda: chain.bias_forces(q, qd),
            "inverse dynamics": lambda: chain.inverse_dynamics(q, qd, tau),
            "forward dynamics": lambda: chain.forward_dynamics(q, qd, tau)}


def warm(chain, dtype=torch.float64):
    """Compile (or load) every call's packages at batch 1 and at batch > 1: the benchmark times the compiled
    path, which a user's loop reaches after ``torchdyn_arm.calls.COMPILE_AFTER_S`` of eager time."""
    dispatch.COMPILE_AFTER_S = 0.0
    for B in (1, 2):
        x = torch.zeros(B, N, dtype=dtype)
        for fn in calls(chain, x, x, x).values():
            fn()


def main(quick: bool = False) -> None:
    setup_threads(2)
    torch.set_default_dtype(torch.float64)
    import pinocchio as pin
    import pytorch_kinematics as pk

    chain = random_spatial_chain(N, seed=0)
    pkc = pk.build_serial_chain_from_urdf(tda.to_urdf(chain), f"link{N}").to(dtype=torch.float64)
    model = to_pinocchio(chain)
    data = model.createData()
    pool = pin.ModelPool(model, 2)
    warm(chain)
    assert aot.compile_enabled(), "compiling is off (TORCHDYN_ARM_COMPILE=0 or a failed compile): nothing to time"
    batches = [1, 1024] if quick else [1, 1024, 65536]
    rows = []
    for B in batches:
        g = torch.Generator().manual_seed(B)
        q, qd, tau = (torch.randn(B, N, generator=g) for _ in range(3))
        qn, vn, tn = (np.ascontiguousarray(x.numpy().T) for x in (q, qd, tau))  # (nq, B), Pinocchio's layout
        zero = np.zeros(N)
        per = lambda t: 1e6 * t / B
        loop_cap = min(B, 2048)  # Python loops over Pinocchio are timed on a slice and scaled per sample

        def pin_loop(fn, k=loop_cap):
            def run():
                for i in range(k):
                    fn(i)
            return lambda: median_time(run) / k * B

        others = {
            "forward kinematics": [("pytorch-kinematics", lambda: median_time(
                lambda: pkc.forward_kinematics(q, end_only=False)))],
            "kinematic Jacobian (all links)": [("pk jacobian (tip)", lambda: median_time(lambda: pkc.jacobian(q)))],
            "mass matrix": [("pin.crba loop", pin_loop(lambda i: pin.crba(model, data, qn[:, i])))],
            "bias forces C + G": [("pin.rnea loop", pin_loop(lambda i: pin.rnea(model, data, qn[:, i], vn[:, i],
                                                                                 zero)))],
            "inverse dynamics": [("pin.rnea loop", pin_loop(lambda i: pin.rnea(model, data, qn[:, i], vn[:, i],
                                                                                tn[:, i])))],
            "forward dynamics": [("pin.aba loop", pin_loop(lambda i: pin.aba(model, data, qn[:, i], vn[:, i],
                                                                              tn[:, i]))),
                                 ("pin.abaInParallel(2)", lambda: median_time(
                                     lambda: pin.abaInParallel(2, pool, qn, vn, tn)))],
        }
        for name, fn in calls(chain, q, qd, tau).items():
            ours = median_time(fn)
            chain.fused = False
            general = median_time(fn, repeats=3)
            chain.fused = True
            for other_name, timer in others[name]:
                t = timer()
                rows.append([B, name, other_name, f"{per(ours):.3f}", f"{per(general):.3f}", f"{per(t):.3f}",
                             f"{t / ours:.2f}x"])
        print(f"  batch {B} done", file=sys.stderr, flush=True)
    print(f"7-link spatial chain, float64, torch {torch.__version__}, {torch.get_num_threads()} threads")
    print("per-sample time in µs; ours = default (fused, compiled), general = chain.fused = False;")
    print("ratio = other / ours (> 1: torchdyn_arm faster)\n")
    print(table(rows, ["batch", "call", "other library", "ours µs", "general µs", "other µs", "ratio"]))

    B = batches[-1]
    print(f"\npeak memory added by one call at batch {B} (bytes per sample; returned tensor in brackets),")
    print("each call measured in a fresh process so that no freed memory is reused")
    returned = {"forward kinematics": N * 7 * 8, "kinematic Jacobian (all links)": 6 * N * N * 8,
                "mass matrix": N * N * 8, "bias forces C + G": N * 8, "inverse dynamics": N * 8,
                "forward dynamics": N * 8}
    rows = []
    for name, ret in returned.items():
        for general in (False, True):
            out = subprocess.run([sys.executable, __file__, "--memory-of", name, "--batch", str(B)]
                                 + (["--general"] if general else []), check=True, capture_output=True,
                                 text=True).stdout
            peak = int(out.split()[-1])
            rows.append([name, "general" if general else "ours", f"{peak / B:.0f}", f"[{ret}]",
                         f"{peak / B / ret:.1f}x"])
    print(table(rows, ["call", "path", "peak B/sample", "returned B/sample", "multiple"]))


def memory_of(name: str, B: int, general: bool) -> None:
    """Print the peak resident memory (bytes) one call adds, in this (fresh) process."""
    setup_threads(2)
    torch.set_default_dtype(torch.float64)
    chain = random_spatial_chain(N, seed=0)
    warm(chain)  # loads the packages; lazy initialisation happens on tiny batches
    chain.fused = not general
    q, qd, tau = (torch.randn(B, N) for _ in range(3))
    print(peak_memory(calls(chain, q, qd, tau)[name]))


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="batches 1 and 1024 only")
    ap.add_argument("--memory-of", help=argparse.SUPPRESS)
    ap.add_argument("--general", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--batch", type=int, default=65536, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.memory_of:
        memory_of(a.memory_of, a.batch, a.general)
    else:
        main(a.quick)
