"""Shared test setup: float64 everywhere; random chains come from torchdyn_arm.testing."""

import os

import pytest
import torch

from torchdyn_arm.testing import random_planar_chain, random_spatial_chain  # noqa: F401  (re-exported)

torch.set_default_dtype(torch.float64)

# The suite checks the general eager code (the oracle) by default; tests/test_fused.py runs the fused kernels,
# eagerly and compiled, against it. Compiling every chain of every test would cost minutes of CI.
os.environ.setdefault("TORCHDYN_ARM_COMPILE", "0")
# Where a test compiles, it checks the compiled package: built before the call returns, not by a background worker
# while eager code serves the call (tests/test_aot.py tests that).
os.environ.setdefault("TORCHDYN_ARM_BACKGROUND_COMPILE", "0")


@pytest.fixture
def float32_default():
    """SB3 policies are float32; the suite's default is float64."""
    torch.set_default_dtype(torch.float32)
    yield
    torch.set_default_dtype(torch.float64)
