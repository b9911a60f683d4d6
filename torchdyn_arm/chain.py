"""The serial chains, one import away: :class:`~torchdyn_arm.serial.SerialChain` (the common model,
:mod:`torchdyn_arm.serial`), :class:`~torchdyn_arm.planar.PlanarChain` and the
:func:`~torchdyn_arm.planar.double_pendulum` preset (:mod:`torchdyn_arm.planar`),
:class:`~torchdyn_arm.spatial.SpatialChain` (:mod:`torchdyn_arm.spatial`).
"""

from __future__ import annotations

import warnings

import torch

from .planar import PlanarChain, double_pendulum
from .residual import on_tensors, vector
from .serial import SerialChain, mass_from_blocks
from .spatial import SpatialChain

__all__ = ["SerialChain", "PlanarChain", "SpatialChain", "double_pendulum", "mass_from_blocks"]


def __getattr__(name: str):
    if name == "euclidean_midpoint":  # its home is the residual module's vector midpoint rule
        warnings.warn("torchdyn_arm.chain.euclidean_midpoint is deprecated; use SerialChain.midpoint "
                      "(torchdyn_arm.residual.vector)", DeprecationWarning, stacklevel=2)
        return _scaled_midpoint
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _scaled_midpoint(q0: torch.Tensor, q1: torch.Tensor, h: float):
    """The former ``euclidean_midpoint``: its pullback took the covectors times ``h``."""
    qm, v, pull = on_tensors(vector, q0, q1, h)
    return qm, v, lambda a, b: pull(a / h, b / h)
