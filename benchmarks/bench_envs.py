"""Environment benchmark: ForcedDoublePendulum-v1 against Gymnasium's Acrobot-v1, measured in the same run.

- a single env step through ``gym.make`` (both with their default settings);
- the native vector env's per-env step at N = 1024 and 16384 against ``SyncVectorEnv`` of Acrobot-v1.
Run: ``python benchmarks/bench_envs.py [--quick]``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import median_time, setup_threads, table  # noqa: E402
from torchdyn_arm.envs import ENV_ID  # noqa: E402

import torchdyn_arm  # noqa: E402,F401


def main(quick=False):
    setup_threads(2)
    ours = gym.make(ENV_ID)
    acro = gym.make("Acrobot-v1")
    ours.reset(seed=0)
    acro.reset(seed=0)
    a = np.zeros(2, dtype=np.float32)

    def step_ours():
        if ours.step(a)[3]:
            ours.reset()

    def step_acro():
        if acro.step(1)[3]:
            acro.reset()

    step_ours()  # the first step compiles the env step (once per configuration; cached on disk)
    t_o, t_a = median_time(step_ours), median_time(step_acro)
    rows = [[1, "gym.make single env (compiled, default)", f"{1e6 * t_o:.0f}", f"{1e6 * t_a:.0f}",
             f"{t_o / t_a:.1f}x Acrobot's time"]]
    for N, compile in [(64, False), (1024, None), (1024, False)] + ([] if quick else [(16384, None)]):
        venv = gym.make_vec(ENV_ID, num_envs=N, vectorization_mode="vector_entry_point", compile=compile)
        venv.reset(seed=0)
        acts = np.zeros((N, 2), dtype=np.float32)
        venv.step(acts)  # the compile, if any, happens here
        t_v = median_time(lambda: venv.step(acts), repeats=5, min_time=0.0) / N
        sync = gym.vector.SyncVectorEnv([lambda: gym.make("Acrobot-v1")] * N)
        sync.reset(seed=0)
        sacts = np.ones(N, dtype=np.int64)
        t_s = median_time(lambda: sync.step(sacts), repeats=3, min_time=0.0) / N
        what = "vector env, per env step, " + ("compiled (default)" if compile is None else "general code")
        rows.append([N, what, f"{1e6 * t_v:.2f}", f"{1e6 * t_s:.1f}",
                     f"{t_s / t_v:.1f}x faster" if t_s > t_v else f"{t_v / t_s:.1f}x slower"])
    print("ForcedDoublePendulum-v1 (dt 0.05 s, 4 DEL substeps, pushes on) against Acrobot-v1 (dt 0.2 s, 1 RK4 "
          "step); per-env times for the vector rows (SyncVectorEnv of Acrobot-v1)")
    print(table(rows, ["N", "what", "ours µs", "Acrobot-v1 µs", "ratio"]))


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true")
    main(ap.parse_args().quick)
