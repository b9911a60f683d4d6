"""Integrator benchmark: DEL steps/s against MuJoCo's threaded rollout, one DEL step against Acrobot-v1's, energy
error against RK4 (incl. Acrobot-v1's dt = 0.2), and the memory of implicit against unrolled gradients.

float64, 2 threads, all libraries measured in the same run. Writes ``benchmarks/out/energy_error.png``.
Run: ``python benchmarks/bench_integrators.py [--quick]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import median_time, mujoco_step_time, peak_memory, setup_threads, table  # noqa: E402

import torchdyn_arm as tda  # noqa: E402
from torchdyn_arm.discrete import del_residual  # noqa: E402

OUT = Path(__file__).resolve().parent / "out"


def acrobot_chain():
    return tda.double_pendulum(com=(0.5, 0.5), inertia=(1.0, 1.0), gravity=9.8)


def step_times(integrators, q0, v0, steps: int, general_steps: int = 5) -> list[float]:
    """Seconds per step of chained ``step`` calls from ``(q0, M q̇0)`` for each integrator (the last one is the
    general code: ``general_steps`` steps per repeat)."""
    p0 = integrators[-1].momentum(q0, v0)

    def run(vi, k):
        q, p = q0, p0
        for _ in range(k):
            q, p = vi.step(q, p)

    out = []
    for i, vi in enumerate(integrators):
        k = general_steps if i == len(integrators) - 1 else steps
        run(vi, 1)  # compiles or loads the packages
        out.append(median_time(lambda vi=vi, k=k: run(vi, k), repeats=5 if k > 5 else 3, min_time=0.0) / k)
    return out


def throughput(quick):
    """Steps per second of the default (fused, compiled) DEL step, the general eager code (``compile=False``:
    the library before the fused kernels) and MuJoCo's 2-thread rollout; the first compile is excluded (it is
    measured by bench_compile.py)."""
    chain = tda.double_pendulum()
    dt, T = 0.01, 20
    fast, general = tda.VariationalIntegrator(chain, dt), tda.VariationalIntegrator(chain, dt, compile=False)
    rows = []
    for B in [1, 64, 4096] + ([] if quick else [65536]):
        g = torch.Generator().manual_seed(B)
        q0 = 0.5 * torch.randn(B, 2, generator=g)
        steps = 2000 if B == 1 else T  # batch 1: long enough to average out scheduling noise (µs per call)
        t_fast, t_gen = step_times([fast, general], q0, torch.zeros_like(q0), steps)
        t_mj = mujoco_step_time(chain, q0, torch.zeros_like(q0), dt, T)
        rows.append([B, f"{B / t_fast:,.0f}", f"{B / t_gen:,.0f}", f"{B / t_mj:,.0f}", f"{t_mj / t_fast:.1f}x",
                     f"{t_gen / t_fast:.0f}x", f"{1e6 * t_fast:.1f}"])
    print("double pendulum (dt 0.01 s), steps per second (batch x steps / wall time); ratios: MuJoCo / fused "
          "time and general / fused time")
    print(table(rows, ["batch", "DEL fused (default)", "DEL general (compile=False)", "mujoco.rollout RK4 (2 thr)",
                       "fused vs MuJoCo", "fused vs general", "µs per step call"]))


def spatial_throughput(quick):
    """The split DEL step of random spatial chains (3 links: the default path; 7 links: ``compile=True``, as
    the default keeps the general code for chains whose kernels compile for minutes) against the general code
    and MuJoCo; the first compile is excluded."""
    dt, T = 0.01, 10
    rows = []
    for n in (3, 7):
        chain = tda.testing.random_spatial_chain(n, seed=0)
        fast = tda.VariationalIntegrator(chain, dt, compile=None if n <= 4 else True)
        general = tda.VariationalIntegrator(chain, dt, compile=False)
        for B in [1, 64, 4096] if not quick else [64]:
            g = torch.Generator().manual_seed(B)
            q0, v0 = 0.5 * torch.randn(B, n, generator=g), torch.randn(B, n, generator=g)
            t_fast, t_gen = step_times([fast, general], q0, v0, 200 if B == 1 else T, 3)
            t_mj = mujoco_step_time(chain, q0, v0, dt, T)
            rows.append([n, B, f"{B / t_fast:,.0f}", f"{B / t_gen:,.0f}", f"{B / t_mj:,.0f}",
                         f"{t_mj / t_fast:.2f}x", f"{t_gen / t_fast:.0f}x"])
            print(f"  spatial {n} links, batch {B} done", file=sys.stderr, flush=True)
    print("\nrandom spatial chains (dt 0.01 s, |q̇| ~ 1 rad/s), split fused DEL step, steps per second")
    print(table(rows, ["links", "batch", "DEL fused", "DEL general", "mujoco.rollout RK4 (2 thr)", "fused vs MuJoCo",
                       "fused vs general"]))


def readme_rollout():
    """The README's example: 1024 pendulums, 500 steps with held torques (fused default vs general code)."""
    chain = tda.double_pendulum()
    q, qd = torch.randn(1024, 2), torch.randn(1024, 2)
    tau = torch.zeros(1024, 2)
    out = []
    for vi in (tda.VariationalIntegrator(chain, 0.01), tda.VariationalIntegrator(chain, 0.01, compile=False)):
        vi.rollout(q, qd, tau=tau, steps=2)  # warm-up (compile)
        t0 = time.perf_counter()
        vi.rollout(q, qd, tau=tau, steps=500)
        out.append(time.perf_counter() - t0)
    print(f"\nREADME rollout example (1024 x 500 steps): fused {out[0]:.2f} s, general code {out[1]:.1f} s "
          f"({out[1] / out[0]:.0f}x)")


def single_step():
    from gymnasium.envs.classic_control.acrobot import AcrobotEnv

    env = AcrobotEnv()
    env.reset(seed=0)
    t_acro = median_time(lambda: env.step(1), repeats=7)
    chain = acrobot_chain()
    q, p = torch.tensor([0.1, 0.1]), torch.zeros(2)
    times = []
    tau = torch.tensor([0.0, 1.0])
    for vi in (tda.VariationalIntegrator(chain, 0.2), tda.VariationalIntegrator(chain, 0.2, compile=False),
               tda.RK4(chain, 0.2), tda.RK4(chain, 0.2, compile=False)):
        vi.step(q, p, tau)  # compiles or loads the package
        times.append(median_time(lambda: vi.step(q, p, tau), repeats=7))
    print(f"\none step at batch 1, dt 0.2 s: DEL fused {1e6 * times[0]:.0f} µs, general {1e6 * times[1]:.0f} µs; "
          f"RK4 fused {1e6 * times[2]:.0f} µs, general {1e6 * times[3]:.0f} µs; "
          f"Acrobot-v1 env.step (its RK4) {1e6 * t_acro:.0f} µs")


def energy(quick):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    chain = acrobot_chain()
    horizon = 200.0 if quick else 1000.0
    # (dt, q0): the chaotic double pendulum at 0.05 s, and Acrobot-v1's dt = 0.2 s from a high-energy and a
    # moderate start (at 0.2 s and high energy h q̇ ~ 1: the midpoint DEL equations can lose their solution)
    cases = [(0.05, (2.0, 1.0)), (0.2, (2.0, 1.0)), (0.2, (1.0, 0.5))]
    fig, axes = plt.subplots(1, len(cases), figsize=(15, 3.8))
    rows = []
    for ax, (dt, start) in zip(axes, cases, strict=True):
        q0, qd0 = torch.tensor(start), torch.zeros(2)
        steps = round(horizon / dt)
        for name, integ in (("DEL (midpoint VI)", tda.VariationalIntegrator(chain, dt, on_failure="flag")),
                            ("RK4", tda.RK4(chain, dt))):
            tr = integ.rollout(q0, qd0, steps=steps)
            finite = (torch.isfinite(tr.q).all(-1) & torch.isfinite(tr.qd).all(-1)).numpy()
            bad = np.flatnonzero(~tr.converged.numpy() | ~finite[1:])  # steps that failed
            keep = bad[0] + 1 if len(bad) else len(finite)  # states up to the last good one
            E = chain.energy(tr.q[:keep], tr.qd[:keep])
            valid = ((E - E[0]) / (E[0] - chain.potential_energy(torch.zeros(2)))).numpy()
            ax.plot(tr.t.numpy()[: len(valid)], valid, label=name, lw=0.8)
            note = f"solver failed at t = {bad[0] * dt:.1f} s" if len(bad) else ""
            rows.append([dt, str(start), name, f"{np.abs(valid).max():.2e}", f"{valid[-1]:+.2e}",
                         f"{valid[-1] / (len(valid) * dt) * 100:+.2e}", note])
        ax.set_title(f"dt = {dt} s, q0 = {start}")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("relative energy error")
        ax.legend()
    fig.tight_layout()
    OUT.mkdir(exist_ok=True)
    fig.savefig(OUT / "energy_error.png", dpi=110)
    print(f"\nenergy error, Acrobot-v1 double pendulum from rest, {horizon:.0f} s (relative to the energy above "
          f"the rest state); plot: {OUT / 'energy_error.png'}")
    print(table(rows, ["dt", "q0", "integrator", "max |err|", "final err", "drift per 100 s", ""]))


def unrolled_step(chain, q, p, h, iters=4):
    """Newton iterations kept in the autograd graph: what a user without implicit gradients would do."""
    z = q + h * torch.linalg.solve(chain.mass_matrix(q), p.unsqueeze(-1)).squeeze(-1)
    for _ in range(iters):
        r = del_residual(chain, q, p, z, h)[0]
        J = torch.stack([torch.autograd.grad(r[..., i].sum(), z, create_graph=True)[0] for i in range(2)], -2)
        z = z - torch.linalg.solve(J, r.unsqueeze(-1)).squeeze(-1)
    return z, del_residual(chain, q, p, z, h)[1]


def gradient_case(name: str, T: int) -> tuple[float, float]:
    """(seconds, peak MiB) of one gradient case, measured in this (fresh) process: a process's heap stays
    grown after a case, so measuring two cases in one process under-counts whichever runs second."""
    B, h = 1024, 0.01
    chain = tda.double_pendulum()

    def implicit(compile, steps, masses=False):
        def run():  # the gradient w.r.t. the start angles, or (masses) w.r.t. the chain's link masses
            q0 = (0.5 * torch.ones(B, 2)).requires_grad_(not masses)
            chain.mass.requires_grad_(masses)
            tr = tda.VariationalIntegrator(chain, h, compile=compile).rollout(q0, torch.zeros(B, 2), steps=steps)
            tr.q[:, -1].sum().backward()
        return run

    def unrolled():
        q = (0.5 * torch.ones(B, 2)).requires_grad_(True)
        q0 = q
        p = torch.zeros(B, 2)
        for _ in range(T):
            q, p = unrolled_step(chain, q, p, h)
        q.sum().backward()
        return q0.grad

    fn = {"fused": implicit(None, T), "general": implicit(False, T), "unrolled": unrolled,
          "fused-masses": implicit(None, T, True), "general-masses": implicit(False, T, True)}[name]
    if name.startswith("fused"):
        implicit(None, 2, name == "fused-masses")()  # compile (or load) the fused kernels outside the timing
    t0 = time.perf_counter()
    m = peak_memory(fn)
    return time.perf_counter() - t0, m / 2**20


def gradient_memory(quick):
    import subprocess

    T = 200 if quick else 1000
    res = {}
    for name in ("fused", "general", "unrolled", "fused-masses", "general-masses"):
        out = subprocess.run([sys.executable, __file__, "--gradient-case", name, "--steps", str(T)], check=True,
                             capture_output=True, text=True).stdout.split()
        res[name] = (float(out[-2]), float(out[-1]))
    (tf, mf), (tg, mg), (tu, mu) = res["fused"], res["general"], res["unrolled"]
    print(f"\n{T}-step rollout at batch 1024 with backward (implicit gradients), each in a fresh process: fused "
          f"solve + exact dual-number Jacobian {tf:.1f} s, {mf:.0f} MiB; general code {tg:.1f} s, {mg:.0f} MiB "
          f"({tg / tf:.1f}x the time); unrolled Newton autograd {tu:.1f} s, {mu:.0f} MiB")
    (tfm, mfm), (tgm, mgm) = res["fused-masses"], res["general-masses"]
    print(f"the same w.r.t. the link masses: fused adjoint {tfm:.1f} s, {mfm:.0f} MiB; general code {tgm:.1f} s, "
          f"{mgm:.0f} MiB ({tgm / tfm:.1f}x the time)")


def main(quick=False):
    setup_threads(2)
    torch.set_default_dtype(torch.float64)
    throughput(quick)
    spatial_throughput(quick)
    readme_rollout()
    single_step()
    energy(quick)
    gradient_memory(quick)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--gradient-case", choices=["fused", "general", "unrolled", "fused-masses", "general-masses"],
                    help=argparse.SUPPRESS)
    ap.add_argument("--steps", type=int, default=1000, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.gradient_case:
        setup_threads(2)
        torch.set_default_dtype(torch.float64)
        print(*gradient_case(args.gradient_case, args.steps))
    else:
        main(args.quick)
