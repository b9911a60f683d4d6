"""Shared test setup: float64 everywhere; random chains come from torchdyn_arm.testing."""

import torch

from torchdyn_arm.testing import random_planar_chain, random_spatial_chain  # noqa: F401  (re-exported)

torch.set_default_dtype(torch.float64)
