"""A URDF arm's dynamics: load ``examples/arm3.urdf`` (3 revolute joints, a fixed hand merged into the
forearm), evaluate its mass matrix, gravity torques and forward dynamics, and let it fall for a few seconds on
the variational integrator with its URDF damping, checking the energy balance.

Run: ``python examples/urdf_arm.py [--seconds S] [--out DIR]`` (writes ``DIR/urdf_arm.png``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

import torchdyn_arm as tda

URDF = Path(__file__).resolve().parent / "arm3.urdf"


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--out", type=Path, default=Path("out"))
    args = ap.parse_args(argv)
    arm = tda.SpatialChain.from_urdf(str(URDF), end_link="hand").double()
    q0 = torch.tensor([0.3, 0.8, -0.5], dtype=torch.float64)      # rad
    qd0 = torch.zeros(3, dtype=torch.float64)
    print(f"{arm.num_dof} joints, damping {arm.damping.tolist()} N·m·s/rad (from the URDF)")
    print(f"M(q0) =\n{arm.mass_matrix(q0)}")
    print(f"gravity torques G(q0) = {arm.gravity_forces(q0).tolist()} N·m")
    print(f"q̈(q0, 0) = {arm.forward_dynamics(q0, qd0).tolist()} rad/s²")
    dt = 0.005
    traj = tda.VariationalIntegrator(arm, dt=dt).rollout(q0, qd0, steps=round(args.seconds / dt))
    E = arm.energy(traj.q, traj.qd)
    # the energy lost equals the work of the damping: dE/dt = -q̇ᵀ D q̇
    dissipated = torch.cumulative_trapezoid((arm.damping * traj.qd**2).sum(-1), traj.t)
    balance = float((E[1:] - E[0] + dissipated).abs().max() / (E.max() - E.min()))
    print(f"{args.seconds} s: energy balance closes to {balance:.1e} of the energy swing")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 3.6))
    for k in range(arm.num_dof):
        ax1.plot(traj.t, traj.q[:, k], label=f"joint {k + 1}")
    ax1.set_xlabel("time (s)")
    ax1.set_ylabel("angle (rad)")
    ax1.set_title("the arm falls under gravity")
    ax1.legend()
    ax2.plot(traj.t, E - E[0], label="E - E(0)")
    ax2.plot(traj.t[1:], -dissipated, "--", label="-∫ q̇ᵀ D q̇ dt")
    ax2.set_xlabel("time (s)")
    ax2.set_ylabel("J")
    ax2.set_title("energy lost = damping work")
    ax2.legend()
    fig.tight_layout()
    args.out.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out / "urdf_arm.png", dpi=100)
    plt.close(fig)
    print(f"wrote {args.out / 'urdf_arm.png'}")
    return {"energy_balance": balance}


if __name__ == "__main__":
    main()
