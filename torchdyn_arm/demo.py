"""The Quickstart demo: the double pendulum over a long horizon at a coarse step, with the variational
integrator and with RK4; prints what was computed and writes the energy picture (``out/demo.png``) and a
rendered frame of the environment (``out/frame.png``).

At dt = 0.2 s for 1000 s the variational integrator's energy error oscillates within a few percent and does
not grow, while RK4's drifts down without bound (it has lost about half of the energy by the end).

Run: ``python -m torchdyn_arm.demo [--steps N] [--dt DT] [--out DIR]``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

import torchdyn_arm as tda


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=5000, help="integration steps")
    ap.add_argument("--dt", type=float, default=0.2, help="time step, s")
    ap.add_argument("--out", type=Path, default=Path("out"))
    args = ap.parse_args(argv)
    torch.set_num_threads(2)
    dtype = torch.float64
    chain = tda.double_pendulum(com=(0.5, 0.5), inertia=(1.0, 1.0), gravity=9.8)  # Acrobot-v1's pendulum
    q0 = torch.tensor([1.0, 0.5], dtype=dtype)
    qd0 = torch.zeros(2, dtype=dtype)
    dt = args.dt
    print(f"double pendulum (Acrobot-v1 parameters), q0 = {q0.tolist()} rad at rest, dt = {dt} s, "
          f"{args.steps} steps ({args.steps * dt:.0f} s)")
    print(f"  M(q0) = {chain.mass_matrix(q0).tolist()}")
    print(f"  C + G at rest = {chain.bias_forces(q0, qd0).tolist()} N·m")
    print(f"  q̈(q0) = {chain.forward_dynamics(q0, qd0).tolist()} rad/s²")
    results = {}
    # one pendulum: the general eager code finishes in seconds, where the fused kernels would first spend longer
    # compiling (they pay off for batches and long runs; benchmarks/bench_integrators.py)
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
        ax1.plot(traj.t, rel, label=name, lw=0.6)
        ax2.semilogy(traj.t[1:], rel[1:].abs().clamp(min=1e-12), label=name, lw=0.4)
    ax1.set_xlabel("time (s)")
    ax1.set_ylabel("relative energy error")
    ax1.legend()
    ax1.set_title(f"energy at dt = {dt} s: bounded (DEL) vs drifting (RK4)")
    ax2.set_xlabel("time (s)")
    ax2.set_ylabel("|relative energy error|")
    ax2.set_ylim(1e-5, 1)
    ax2.set_title("the same, log scale")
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
