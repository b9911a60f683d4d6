"""Random chains with physically valid parameters, for tests, benchmarks and users' own checks."""

from __future__ import annotations

import torch

from . import quaternion as quat
from .chain import PlanarChain, SpatialChain

__all__ = ["random_inertia", "random_planar_chain", "random_spatial_chain", "random_unit_quaternions"]


def random_unit_quaternions(gen: torch.Generator, n: int) -> torch.Tensor:
    """``(n, 4)`` uniformly distributed unit quaternions (wxyz), float64."""
    q = torch.randn(n, 4, generator=gen, dtype=torch.float64)
    return q / q.norm(dim=-1, keepdim=True)


def random_inertia(gen: torch.Generator, n: int) -> torch.Tensor:
    """``(n, 3, 3)`` full inertias ``R diag(p) Rᵀ`` whose principal moments satisfy the triangle inequality."""
    p = 0.05 + 0.05 * torch.rand(n, 3, generator=gen, dtype=torch.float64)  # any two of [0.05, 0.1] >= the third
    R = quat.to_matrix(random_unit_quaternions(gen, n))
    return R @ torch.diag_embed(p) @ R.transpose(-1, -2)


def random_spatial_chain(n: int, seed: int = 0, rotations: bool = True, damping: bool = False) -> SpatialChain:
    """A random n-link SpatialChain: random axes, offsets (~0.3 m), masses in [0.5, 1.5] kg, full inertias."""
    gen = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.randn(*s, generator=gen, dtype=torch.float64)
    u = lambda *s: torch.rand(*s, generator=gen, dtype=torch.float64)
    return SpatialChain(
        axes=r(n, 3), a=0.3 * r(n, 3), b=0.3 * r(n, 3), mass=0.5 + u(n), inertia=random_inertia(gen, n),
        base=0.1 * r(3), rotations=random_unit_quaternions(gen, n) if rotations else None,
        damping=0.1 * u(n) if damping else None,
    )


def random_planar_chain(n: int, seed: int = 0) -> PlanarChain:
    """A random n-link PlanarChain (offsets ~0.5 m, masses in [0.5, 1.5] kg, inertias in [0.05, 0.15])."""
    gen = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.randn(*s, generator=gen, dtype=torch.float64)
    u = lambda *s: torch.rand(*s, generator=gen, dtype=torch.float64)
    return PlanarChain(a=0.5 * r(n, 2), b=0.5 * r(n, 2), mass=0.5 + u(n), inertia=0.05 + 0.1 * u(n))
