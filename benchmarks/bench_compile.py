"""Compile times of the fused kernels: cold (empty inductor cache) and warm (a second process with the cache
the first one wrote), for a double-pendulum DEL step, the environment step, a rigid body's DEL step and a
7-link chain's forward dynamics, each in a fresh process.

Run: ``python benchmarks/bench_compile.py``. Uses a temporary cache directory; your own cache is untouched.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time

CASES = {
    "DEL step, double pendulum, batch 64": (
        "import torch, torchdyn_arm as tda; torch.set_num_threads(2); c = tda.double_pendulum();"
        "vi = tda.VariationalIntegrator(c, 0.01); q = torch.rand(64, 2, dtype=torch.float64);"
        "vi.step(q, torch.zeros_like(q))"),
    "gym.make env step": (
        "import gymnasium as gym, numpy as np, torch, torchdyn_arm; torch.set_num_threads(2);"
        "e = gym.make('torchdyn_arm/ForcedDoublePendulum-v1'); e.reset(seed=0); e.step(np.zeros(2, np.float32))"),
    "DEL step, rigid body, batch 64": (
        "import torch, torchdyn_arm as tda; torch.set_num_threads(2); b = tda.RigidBody(2.0, [1.0, 2.0, 3.0]);"
        "vi = tda.VariationalIntegrator(b, 0.01); q = torch.zeros(64, 7, dtype=torch.float64); q[:, 3] = 1;"
        "vi.step(q, torch.ones(64, 6, dtype=torch.float64))"),
    "forward dynamics, 7-link spatial chain (3 packages)": (
        "import torch, torchdyn_arm as tda; from torchdyn_arm import calls; torch.set_num_threads(2);"
        "calls.COMPILE_AFTER_S = 0; c = tda.testing.random_spatial_chain(7); x = torch.rand(64, 7,"
        " dtype=torch.float64); c.forward_dynamics(x, x, x)"),
}


def first_call(code: str, cache: str) -> float:
    env = dict(os.environ, TORCHINDUCTOR_CACHE_DIR=cache, TORCHDYN_ARM_COMPILE="1")
    env.pop("TORCHDYN_ARM_CACHE_DIR", None)  # the packages go to the temporary inductor cache
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], env=env, check=True, capture_output=True)
    return time.perf_counter() - t0


def main():
    print("first call in a fresh process (s), import included; cold: empty cache, warm: the cache of the cold run")
    for name, code in CASES.items():
        with tempfile.TemporaryDirectory() as cache:
            cold, warm = first_call(code, cache), first_call(code, cache)
        base = first_call("import torch, torchdyn_arm, gymnasium", tempfile.gettempdir())
        print(f"{name:40s} cold {cold:6.1f}  warm {warm:6.1f}  (import alone {base:.1f})")


if __name__ == "__main__":
    main()
