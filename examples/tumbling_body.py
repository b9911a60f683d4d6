"""A free rigid body spun about its middle principal axis tumbles (the Dzhanibekov effect); the variational
integrator keeps its energy bounded and its angular momentum conserved to the solver's tolerance.

Run: ``python examples/tumbling_body.py [--steps N] [--out DIR]`` (writes ``DIR/tumbling_body.png``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

import torchdyn_arm as tda
from torchdyn_arm import quaternion as quat


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=3000, help="steps of dt = 0.01 s")
    ap.add_argument("--out", type=Path, default=Path("out"))
    args = ap.parse_args(argv)
    f64 = dict(dtype=torch.float64)
    body = tda.RigidBody(mass=2.0, inertia=[1.0, 2.0, 3.0], gravity=(0.0, 0.0, 0.0))  # principal moments, kg·m²
    q0 = torch.cat([torch.zeros(3, **f64), quat.identity(dtype=torch.float64)])       # [r, Q (wxyz)]
    nu0 = torch.tensor([0.0, 0.0, 0.0, 0.01, 4.0, 0.01], **f64)                        # [v (world), ω (body)]
    vi = tda.VariationalIntegrator(body, dt=0.01)
    traj = vi.rollout(q0, nu0, steps=args.steps)
    _, L = body.momentum_map(traj.q, traj.p)                   # world angular momentum, (steps + 1, 3)
    omega = traj.qd[:, 3:]                                     # body angular velocity, rad/s
    E = body.energy(traj.q, traj.qd)
    drift = float((L - L[0]).norm(dim=-1).max() / L[0].norm())
    energy = float(((E - E[0]) / E[0]).abs().max())
    print(f"{args.steps} steps: angular momentum kept to {drift:.1e} (relative), energy to {energy:.1e}; "
          f"ω_y flips sign {int((omega[1:, 1] * omega[:-1, 1] < 0).sum())} times")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 3.6))
    for k, name in enumerate("xyz"):
        ax1.plot(traj.t, omega[:, k], label=f"ω_{name}", lw=0.8)
    ax1.set_xlabel("time (s)")
    ax1.set_ylabel("body angular velocity (rad/s)")
    ax1.set_title("spin about the middle axis tumbles")
    ax1.legend()
    ax2.semilogy(traj.t[1:], (L - L[0]).norm(dim=-1)[1:].clamp(min=1e-17) / L[0].norm(), label="|ΔL| / |L|")
    ax2.semilogy(traj.t[1:], ((E - E[0]) / E[0]).abs()[1:].clamp(min=1e-17), label="|ΔE| / E")
    ax2.set_xlabel("time (s)")
    ax2.set_title("conserved quantities")
    ax2.legend()
    fig.tight_layout()
    args.out.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out / "tumbling_body.png", dpi=100)
    plt.close(fig)
    print(f"wrote {args.out / 'tumbling_body.png'}")
    return {"momentum_drift": drift, "energy_error": energy}


if __name__ == "__main__":
    main()
