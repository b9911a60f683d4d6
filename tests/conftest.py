"""Shared fixtures: float64 everywhere, random chains with physically valid parameters."""

import numpy as np
import pytest
import torch

import torchdyn_arm as tda

torch.set_default_dtype(torch.float64)


def random_rotation_quaternions(gen, n):
    q = torch.randn(n, 4, generator=gen)
    return q / q.norm(dim=-1, keepdim=True)


def random_inertia(gen, n):
    """Full inertias R diag(p) Rᵀ whose principal moments satisfy the triangle inequality (MuJoCo checks it)."""
    p = 0.05 + 0.05 * torch.rand(n, 3, generator=gen)  # any two of [0.05, 0.1] sum to >= the third
    R = tda.quaternion.to_matrix(random_rotation_quaternions(gen, n))
    return R @ torch.diag_embed(p) @ R.transpose(-1, -2)


def random_spatial_chain(n, seed=0, rotations=True, damping=False):
    gen = torch.Generator().manual_seed(seed)
    return tda.SpatialChain(
        axes=torch.randn(n, 3, generator=gen),
        a=0.3 * torch.randn(n, 3, generator=gen),
        b=0.3 * torch.randn(n, 3, generator=gen),
        mass=0.5 + torch.rand(n, generator=gen),
        inertia=random_inertia(gen, n),
        base=0.1 * torch.randn(3, generator=gen),
        rotations=random_rotation_quaternions(gen, n) if rotations else None,
        damping=0.1 * torch.rand(n, generator=gen) if damping else None,
    )


def random_planar_chain(n, seed=0):
    gen = torch.Generator().manual_seed(seed)
    return tda.PlanarChain(
        a=0.5 * torch.randn(n, 2, generator=gen),
        b=0.5 * torch.randn(n, 2, generator=gen),
        mass=0.5 + torch.rand(n, generator=gen),
        inertia=0.05 + 0.1 * torch.rand(n, generator=gen),
    )


@pytest.fixture
def rng():
    return np.random.default_rng(0)
