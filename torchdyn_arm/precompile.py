"""Build compiled packages ahead of use, for machine images, CI and a first session without compile waits.

Run: ``python -m torchdyn_arm.precompile [TARGET ...]`` (default: ``pendulum env``; ``--list`` names them).
Each target makes the calls whose packages a typical first use needs, at batch 1 and batch > 1, so that later
processes load them from :func:`torchdyn_arm.aot.cache_dir` in milliseconds. Packages already on disk are
loaded, not rebuilt; what a target built is printed with its wall time.
"""

from __future__ import annotations

import argparse
import os
import time

import torch

__all__ = ["TARGETS", "precompile", "main"]


def _pendulum(dtype) -> None:
    """The double pendulum's DEL step and RK4 step (rollouts run on them) and the DEL step's adjoint."""
    import torchdyn_arm as tda

    chain = tda.double_pendulum().to(dtype)
    vi, rk = tda.VariationalIntegrator(chain, 0.01, compile=True), tda.RK4(chain, 0.01, compile=True)
    for batch in (1, 8):
        q = torch.full((batch, 2), 0.3, dtype=dtype)
        vi.step(q, vi.momentum(q, torch.zeros_like(q)))
        rk.step(q, torch.zeros_like(q))
        q0 = q.clone().requires_grad_(True)
        q1, p1 = vi.step(q0, torch.zeros_like(q0))
        (q1.sum() + p1.sum()).backward()


def _env(dtype) -> None:
    """The forced double pendulum env's compiled step (full actuation, swing-up, the default pushes), single and
    vector: every torque limit, cost and bonus shares it."""
    from torchdyn_arm.envs import ForcedDoublePendulumEnv, ForcedDoublePendulumVectorEnv

    for env in (ForcedDoublePendulumEnv(), ForcedDoublePendulumVectorEnv(8)):
        env.reset(seed=0)
        env.step(env.action_space.sample())
        env.close()


def _rigid_body(dtype) -> None:
    """A free rigid body's DEL step (no forcing)."""
    import torchdyn_arm as tda
    from torchdyn_arm import quaternion as quat

    body = tda.RigidBody(1.0, [1.0, 2.0, 3.0]).to(dtype)
    vi = tda.VariationalIntegrator(body, 0.01, compile=True)
    for batch in (1, 8):
        q = torch.cat([torch.zeros(batch, 3, dtype=dtype), quat.identity(dtype=dtype).expand(batch, 4)], -1)
        vi.step(q, torch.zeros(batch, 6, dtype=dtype))


#: name → (builder, what it builds)
TARGETS = {"pendulum": _pendulum, "env": _env, "rigid-body": _rigid_body}


def precompile(targets=("pendulum", "env"), dtype: torch.dtype = torch.float64, log=print) -> dict:
    """Build (or load) the packages of ``targets`` (names of :data:`TARGETS`); returns ``{name: (seconds, new
    packages)}``. ``ValueError`` for an unknown name or when compiling is off (``TORCHDYN_ARM_COMPILE=0``)."""
    from . import aot

    unknown = [t for t in targets if t not in TARGETS]
    if unknown:
        raise ValueError(f"targets must be among {sorted(TARGETS)}, got {unknown}")
    if not aot.compile_enabled():
        raise ValueError("compiling is off (TORCHDYN_ARM_COMPILE=0): nothing to build")
    os.makedirs(aot.cache_dir(), exist_ok=True)
    report = {}
    for name in targets:
        before = set(os.listdir(aot.cache_dir()))
        t0 = time.perf_counter()
        with aot.foreground():  # built here, not by background workers
            TARGETS[name](dtype)
        built = len(set(os.listdir(aot.cache_dir())) - before)
        report[name] = (time.perf_counter() - t0, built)
        if log:
            log(f"{name}: {report[name][0]:.1f} s, {built} package(s) built, the rest loaded from the cache")
    if aot._BROKEN:
        raise RuntimeError(f"compiling failed: {aot._BROKEN[0]!r}")
    return report


def main(argv=None) -> dict:
    """The command line: ``python -m torchdyn_arm.precompile [TARGET ...] [--list]``."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("targets", nargs="*", default=["pendulum", "env"], help=f"among {sorted(TARGETS)}")
    ap.add_argument("--list", action="store_true", help="name the targets and what each builds")
    args = ap.parse_args(argv)
    if args.list:
        for name, fn in TARGETS.items():
            print(f"{name}: {fn.__doc__}")
        return {}
    try:
        return precompile(args.targets)
    except ValueError as exc:
        ap.error(str(exc))


if __name__ == "__main__":
    main()
