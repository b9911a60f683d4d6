"""The Quickstart demo: simulate the double pendulum with the variational integrator and RK4, print what was
computed, and write a plot (``out/demo.png``) and a rendered frame of the environment (``out/frame.png``).

Run: ``python -m torchdyn_arm.demo [--steps N] [--out DIR]``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

import torchdyn_arm as tda


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=2000, help="integration steps (dt = 0.05 s)")
    ap.add_argument("--out", type=Path, default=Path("out"))
    args = ap.parse_args(argv)
    torch.set_num_threads(2)
    dtype = torch.float64
    chain = tda.double_pendulum(com=(0.5, 0.5), inertia=(1.0, 1.0), gravity=9.8)  # Acrobot-v1's pendulum
    q0 = torch.tensor([2.0, 1.0], dtype=dtype)
    qd0 = torch.zeros(2, dtype=dtype)
    dt = 0.05
    print(f"double pendulum (Acrobot-v1 parameters), q0 = {q0.tolist()} rad at rest, dt = {dt} s, "
          f"{args.steps} steps ({args.steps * dt:.0f} s)")
    print(f"  M(q0) = {chain.mass_matrix(q0).tolist()}")
    print(f"  C + G at rest = {chain.bias_forces(q0, qd0).tolist()} N·m")
    print(f"  q̈(q0) = {chain.forward_dynamics(q0, qd0).tolist()} rad/s²")
    results = {}
    # one pendulum for 2000 steps: the general eager code finishes in seconds, where the fused kernels would first
    # spend ~40 s compiling (they pay off for batches and long runs; benchmarks/bench_integrators.py)
    for name, integ in (("variational (DEL)", tda.VariationalIntegrator(chain, dt, compile=False)),
                        ("RK4", tda.RK4(chain, dt, compile=False))):
        t0 = time.perf_counter()
        traj = integ.rollout(q0, qd0, steps=args.steps)
        wall = time.perf_counter() - t0
        E = chain.energy(traj.q, traj.qd)
        rel = (E - E[0]) / (E[0] - chain.potential_energy(torch.zeros(2, dtype=dtype)))
        results[name] = (traj, rel)
        print(f"  {name:18s}: max |relative energy error| {rel.abs().max():.2e}, final {rel[-1]:+.2e} "
              f"({wall:.1f} s wall)")
    args.out.mkdir(parents=True, exist_ok=True)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 3.8))
    for name, (traj, rel) in results.items():
        ax1.plot(traj.t, rel, label=name, lw=0.8)
    ax1.set_xlabel("time (s)")
    ax1.set_ylabel("relative energy error")
    ax1.legend()
    ax1.set_title("energy: bounded (DEL) vs drifting (RK4)")
    traj = results["variational (DEL)"][0]
    tip = chain.joint_positions(traj.q)[:, -1]
    ax2.plot(tip[:, 0], tip[:, 1], lw=0.3)
    ax2.set_aspect("equal")
    ax2.set_title("tip path (chaotic)")
    fig.tight_layout()
    fig.savefig(args.out / "demo.png", dpi=110)
    print(f"wrote {args.out / 'demo.png'}")
    try:
        import gymnasium as gym
        from PIL import Image

        env = gym.make("torchdyn_arm/ForcedDoublePendulum-v1", render_mode="rgb_array", push_rate=2.0,
                       compile=False)  # 30 steps: not worth a compile
        env.reset(seed=0)
        for _ in range(30):
            env.step(env.action_space.sample())
        Image.fromarray(env.render()).save(args.out / "frame.png")
        print(f"wrote {args.out / 'frame.png'} (ForcedDoublePendulum-v1 after 30 random steps)")
    except ImportError:
        pass
    return {k: float(v[1].abs().max()) for k, v in results.items()}


if __name__ == "__main__":
    main()
