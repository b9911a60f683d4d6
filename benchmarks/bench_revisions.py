"""Before/after benchmark of two revisions of the library on the same machine, in alternating runs.

Each revision is checked out (``git worktree``) into a temporary folder and measured in its own process with that
folder first on ``PYTHONPATH``: DEL steps of the double pendulum (batch 1 and 4096), the ``gym.make`` env step,
the vector env at 1024 envs, and (``--arm``) the DEL steps of a 3-link spatial chain, a rigid body and a
floating base with a 2-link arm at batch 4096; or (``--eager``) the chains' eager calls (compiling off): the
mass matrix, forward dynamics, the Lagrangian gradient with its backward and the kinematics with ``K̇`` of a
2-link planar and a 7-link spatial chain, and the 7-link chain's inertial-parameter regressor (alone, and with
a backward pass to ``q`` as in ``design_excitation``), at batch 1 and 1024. Every case is warmed up (its kernels
compiled or loaded) before it is timed; rounds alternate the revisions so that drift of the machine hits both
alike; or (``--rollout``) a batch-1 DEL rollout of the chaotic double pendulum (6000 steps from (2, 1) rad at
rest, dt = 0.05 s). Prints per case the median over rounds of each revision and the ratio ``after / before`` (below 1:
faster).

Run: ``python benchmarks/bench_revisions.py BEFORE [AFTER] [--rounds 3]`` (AFTER defaults to the working
tree). Each revision compiles its own kernels on first use (minutes, once per machine).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# one measurement run: prints a JSON dict case -> seconds per step (per env step for the vector env)
_MEASURE = r"""
import importlib.util, json, sys, time, statistics
import numpy as np, torch
torch.set_num_threads(2)
import gymnasium as gym
import torchdyn_arm as tda
src = sys.argv[1]
assert tda.__file__.startswith(src), (tda.__file__, src)
# the package maps torchdyn_arm.envs to the tree's envs/ (pyproject's package-dir): load this tree's
spec = importlib.util.spec_from_file_location("torchdyn_arm.envs", f"{src}/envs/__init__.py",
                                              submodule_search_locations=[f"{src}/envs"])
envs = importlib.util.module_from_spec(spec)
sys.modules["torchdyn_arm.envs"] = envs
spec.loader.exec_module(envs)
ENV_ID = envs.ENV_ID

def median(fn, k, repeats=5):
    fn()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(k):
            fn()
        out.append((time.perf_counter() - t0) / k)
    return statistics.median(out)

res = {}
if sys.argv[2] == "eager":
    systems = (("2-link planar", tda.double_pendulum()), ("7-link spatial", tda.testing.random_spatial_chain(7)))
    for name, chain in systems:
        for B in (1, 1024):
            g = torch.Generator().manual_seed(B)
            q, v = (torch.randn(B, chain.num_dof, generator=g, dtype=torch.float64) for _ in range(2))
            qg = q.clone().requires_grad_()
            def backward():
                a, b = chain.lagrangian_gradient(qg, v)
                (a.sum() + b.sum()).backward()
            k = 200 if B == 1 else 20
            res[f"{name} mass_matrix, batch {B}"] = median(lambda: chain.mass_matrix(q), k)
            res[f"{name} forward_dynamics, batch {B}"] = median(lambda: chain.forward_dynamics(q, v), k)
            res[f"{name} lagrangian_gradient + backward, batch {B}"] = median(backward, k)
            res[f"{name} kinematics(q, qd), batch {B}"] = median(lambda: chain.kinematics(q, v), k)
            if name.startswith("7"):
                from torchdyn_arm.regressor import regressor
                res[f"{name} regressor, batch {B}"] = median(lambda: regressor(chain, q, v, v), k)
                def through():  # what design_excitation's objective does: the regressor along a differentiated path
                    regressor(chain, qg, v, v).square().sum().backward()
                res[f"{name} regressor + backward, batch {B}"] = median(through, k)
    print("RESULT " + json.dumps(res))
    sys.exit(0)
if sys.argv[2] == "rollout":
    # a batch-1 rollout of the chaotic double pendulum: a few of its fast steps miss the kernel's tolerance
    acro = tda.double_pendulum(com=(0.5, 0.5), inertia=(1.0, 1.0), gravity=9.8)
    va = tda.VariationalIntegrator(acro, 0.05)
    q0, qd0 = torch.tensor([2.0, 1.0], dtype=torch.float64), torch.zeros(2, dtype=torch.float64)
    res["chaotic pendulum DEL rollout, batch 1, per step"] = median(lambda: va.rollout(q0, qd0, steps=6000), 1,
                                                                     repeats=3) / 6000
    print("RESULT " + json.dumps(res))
    sys.exit(0)
chain = tda.double_pendulum()
vi = tda.VariationalIntegrator(chain, 0.01)
for B, k in ((1, 2000), (4096, 50)):
    g = torch.Generator().manual_seed(B)
    q = 0.5 * torch.randn(B, 2, generator=g, dtype=torch.float64)
    p = vi.momentum(q, torch.zeros_like(q))
    res[f"pendulum DEL step, batch {B}"] = median(lambda: vi.step(q, p), k)
if sys.argv[2] == "arm":
    arm = tda.testing.random_spatial_chain(3, seed=0)
    va = tda.VariationalIntegrator(arm, 0.01)
    q = 0.3 * torch.randn(4096, 3, dtype=torch.float64)
    p = va.momentum(q, torch.zeros_like(q))
    res["3-link spatial DEL step, batch 4096"] = median(lambda: va.step(q, p), 20)
    from torchdyn_arm import quaternion as quat
    sys.path.insert(0, f"{src}/benchmarks")
    from bench_floating import systems  # the revision's own
    for name, system in systems().items():
        g = torch.Generator().manual_seed(0)
        r = lambda *s: torch.randn(*s, generator=g, dtype=torch.float64)
        n = system.num_joints
        vs = tda.VariationalIntegrator(system, 0.01)
        q = torch.cat([r(4096, 3), quat.normalize(r(4096, 4)), r(4096, n)], -1)
        p = vs.momentum(q, torch.cat([r(4096, 3), 3 * r(4096, 3), r(4096, n)], -1))
        res[f"{name} DEL step, batch 4096"] = median(lambda: vs.step(q, p), 20)
env = gym.make(ENV_ID)
env.reset(seed=0)
a = np.zeros(2, dtype=np.float32)
def step():
    if env.step(a)[3]:
        env.reset()
res["gym.make env step"] = median(step, 500)
venv = gym.make_vec(ENV_ID, num_envs=1024, vectorization_mode="vector_entry_point")
venv.reset(seed=0)
acts = np.zeros((1024, 2), dtype=np.float32)
res["vector env 1024, per env step"] = median(lambda: venv.step(acts), 30) / 1024
print("RESULT " + json.dumps(res))
"""


def checkout(rev: str, where: Path) -> Path:
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(where), rev], check=True,
                   capture_output=True)
    return where


def measure(src: Path, mode: str) -> dict:
    # compile in the call (the warm-up builds every package), not in a worker while eager code serves the calls
    env = {**os.environ, "PYTHONPATH": str(src), "TORCHDYN_ARM_BACKGROUND_COMPILE": "0"}
    if mode == "eager":
        env["TORCHDYN_ARM_COMPILE"] = "0"
    out = subprocess.run([sys.executable, "-c", _MEASURE, str(src), mode], env=env, cwd=src,
                         capture_output=True, text=True)
    line = [x for x in out.stdout.splitlines() if x.startswith("RESULT ")]
    if out.returncode != 0 or not line:
        raise RuntimeError(f"measuring {src} failed:\n{out.stderr[-2000:]}")
    return json.loads(line[0][len("RESULT "):])


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("before", help="git revision measured first (e.g. a commit of main)")
    ap.add_argument("after", nargs="?", default=None, help="git revision (default: the working tree)")
    ap.add_argument("--rounds", type=int, default=3, help="alternating rounds (default 3)")
    ap.add_argument("--arm", action="store_true",
                    help="also the DEL steps of a 3-link spatial chain, a rigid body and a floating base with a "
                    "2-link arm at batch 4096")
    ap.add_argument("--eager", action="store_true", help="the chains' eager calls instead (compiling off)")
    ap.add_argument("--rollout", action="store_true",
                    help="a batch-1 DEL rollout of the chaotic double pendulum instead (6000 steps)")
    args = ap.parse_args(argv)
    mode = "eager" if args.eager else "rollout" if args.rollout else "arm" if args.arm else "-"
    with tempfile.TemporaryDirectory() as tmp:
        trees = {"before": checkout(args.before, Path(tmp) / "before"),
                 "after": ROOT if args.after is None else checkout(args.after, Path(tmp) / "after")}
        try:
            for name, src in trees.items():  # warm-up: compiles or loads each revision's kernels
                print(f"warming up {name} ({src})", file=sys.stderr, flush=True)
                measure(src, mode)
            runs = {k: [] for k in trees}
            for r in range(args.rounds):
                for name, src in trees.items():
                    print(f"round {r + 1}/{args.rounds}: {name}", file=sys.stderr, flush=True)
                    runs[name].append(measure(src, mode))
        finally:
            for src in trees.values():
                if src != ROOT:
                    subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(src)],
                                   capture_output=True)
    print(f"before = {args.before}, after = {args.after or 'working tree'}; median of {args.rounds} alternating "
          "rounds, 2 threads")
    print(f"{'case':52s} {'before µs':>11s} {'after µs':>11s} {'after/before':>13s}")
    for case in runs["before"][0]:
        b = statistics.median(x[case] for x in runs["before"])
        a = statistics.median(x[case] for x in runs["after"])
        print(f"{case:52s} {1e6 * b:11.2f} {1e6 * a:11.2f} {a / b:13.3f}")


if __name__ == "__main__":
    main()
