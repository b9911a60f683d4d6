"""g++'s optimization level of a batched package: cold compile time and step time at -O2 and -O3, for the
vector env's step and the double pendulum's DEL step, same kernels, each level in its own fresh cache.

Run: ``python benchmarks/bench_opt_level.py [--rounds R]``. Each level's packages are built in a fresh process
(the build's wall time, background compiling off), then ``R`` rounds of timing processes alternate between the
levels (median µs per call at each batch size). Uses temporary cache directories; your own cache is untouched.
The level is forced by wrapping :func:`torchdyn_arm.aot._options` (the library compiles batched packages at -O3
and batch-1 packages at :data:`torchdyn_arm.aot.BATCH1_OPT_LEVEL`).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile

BATCHES = (8, 64, 256, 1024)
LEVELS = ("O2", "O3")

SETUP = """
import json, sys, time, numpy as np, torch
torch.set_num_threads(2)
from torchdyn_arm import aot
_options = aot._options
aot._options = lambda batch: {{**_options(batch), "opt_level": "{level}"}}
import torchdyn_arm as tda
from torchdyn_arm.envs import ForcedDoublePendulumVectorEnv
vi = tda.VariationalIntegrator(tda.double_pendulum(), 0.01)

def env_step(n):
    env = ForcedDoublePendulumVectorEnv(n)
    env.reset(seed=0)
    a = np.zeros((n, 2), np.float32)
    return lambda: env.step(a)

def del_step(n):
    q = torch.rand(n, 2, dtype=torch.float64)
    p = torch.zeros_like(q)
    return lambda: vi.step(q, p)
"""

BUILD = SETUP + """
out = {{}}
for name, make in (("env step", env_step), ("DEL step", del_step)):
    t0 = time.perf_counter()
    make(8)()
    out[name] = time.perf_counter() - t0
print(json.dumps(out))
"""

TIME = SETUP + """
sys.path.insert(0, "benchmarks")
from _common import median_time
out = {{}}
for name, make in (("env step", env_step), ("DEL step", del_step)):
    for n in {batches}:
        out[f"{{name}} {{n}}"] = 1e6 * median_time(make(n), repeats=5, min_time=0.1, warmup=3)
print(json.dumps(out))
"""


def run(code: str, cache: str) -> dict:
    env = dict(os.environ, TORCHINDUCTOR_CACHE_DIR=cache, TORCHDYN_ARM_COMPILE="1",
               TORCHDYN_ARM_BACKGROUND_COMPILE="0", PYTHONPATH=os.getcwd())
    env.pop("TORCHDYN_ARM_CACHE_DIR", None)
    done = subprocess.run([sys.executable, "-c", code], env=env, check=True, capture_output=True, text=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as root:
        caches = {level: os.path.join(root, level) for level in LEVELS}
        for level in LEVELS:
            built = run(BUILD.format(level=level), caches[level])
            print(f"-{level} cold first call (s, compile included): "
                  + ", ".join(f"{k} {v:.1f}" for k, v in built.items()), flush=True)
        times: dict = {level: {} for level in LEVELS}
        for _ in range(args.rounds):
            for level in LEVELS:
                for k, v in run(TIME.format(level=level, batches=BATCHES), caches[level]).items():
                    times[level].setdefault(k, []).append(v)
    print(f"µs per call, median of {args.rounds} alternating processes")
    print(f"{'call':20s} {'-O2':>10s} {'-O3':>10s} {'O2 / O3':>8s}")
    for k in times["O2"]:
        o2, o3 = statistics.median(times["O2"][k]), statistics.median(times["O3"][k])
        print(f"{k:20s} {o2:10.1f} {o3:10.1f} {o2 / o3:8.2f}")


if __name__ == "__main__":
    main()
