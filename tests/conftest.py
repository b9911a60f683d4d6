"""Shared test setup: float64 everywhere; random chains come from torchdyn_arm.testing."""

import os
import time

import pytest
import torch

from torchdyn_arm import aot, calls
from torchdyn_arm.testing import random_planar_chain, random_spatial_chain  # noqa: F401  (re-exported)

torch.set_default_dtype(torch.float64)

# The suite checks the general eager code (the oracle) by default; tests/test_fused.py runs the fused kernels,
# eagerly and compiled, against it. Compiling every chain of every test would cost minutes of CI.
os.environ.setdefault("TORCHDYN_ARM_COMPILE", "0")
# Where a test compiles, it checks the compiled package: built before the call returns, not by a background worker
# while eager code serves the call (tests/test_aot.py tests that).
os.environ.setdefault("TORCHDYN_ARM_BACKGROUND_COMPILE", "0")
# A core call's signature moves to its compiled package after COMPILE_AFTER_S seconds of eager calls: in the suite
# only where a test sets the threshold, so that the machine's speed never decides what a run compiles (a slow or
# busy machine crossed it in fits' analysis loops and compiled three packages more, minutes each).
calls.COMPILE_AFTER_S = float("inf")


@pytest.fixture
def float32_default():
    """SB3 policies are float32; the suite's default is float64."""
    torch.set_default_dtype(torch.float32)
    yield
    torch.set_default_dtype(torch.float64)


# -- the compile report: which test built which package, and how long it took (CI's time is mostly compiling) --

_BUILDS: list = []  # (seconds, package file, test)


def _timed_build(build):
    def timed(fn, template, tensors, path, label, options):
        t0 = time.perf_counter()
        try:
            return build(fn, template, tensors, path, label, options)
        finally:
            test = os.environ.get("PYTEST_CURRENT_TEST", "?").split(" ")[0]
            _BUILDS.append((time.perf_counter() - t0, os.path.basename(path), test))

    return timed


aot.build = _timed_build(aot.build)


def pytest_terminal_summary(terminalreporter):
    if not _BUILDS:
        return
    total = sum(s for s, _, _ in _BUILDS)
    terminalreporter.section(f"compiled packages: {len(_BUILDS)}, {total:.0f} s in this process")
    for s, name, test in sorted(_BUILDS, reverse=True):
        terminalreporter.write_line(f"{s:7.1f} s  {name.split('-')[0]:24s} {test}")
