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


def _chain(q, a, b, base, axes, rotations=None, slides=None):
    """A chain with these geometric parameters (unit masses and inertias), for the deprecated functions."""
    n, d = a.shape
    ones = torch.ones(n, dtype=q.dtype, device=q.device)
    types = None if slides is None else ["prismatic" if s else "revolute" for s in slides.tolist()]
    if d == 2:
        return PlanarChain(a, b, ones, ones, base=base, joint_types=types, axes=axes)
    eye = torch.eye(3, dtype=q.dtype, device=q.device).expand(n, 3, 3)
    return SpatialChain(axes, a, b, ones, eye, base=base, rotations=rotations, joint_types=types)


def _planar_kinematics(q, qd, a, b, base, jacobian: bool = True, slides=None, axes=None):
    """The former ``kinematics.planar_kinematics``: a chain's :meth:`~SerialChain.kinematics`."""
    if axes is None:
        axes = torch.tensor([[1.0, 0.0]] * a.shape[0], dtype=q.dtype, device=q.device)
    return _chain(q, a, b, base, axes, slides=slides).kinematics(q, qd, jacobian)


def _spatial_kinematics(q, qd, axes, rotations, a, b, base, jacobian: bool = True, quats=None,
                        slides=None):
    """The former ``kinematics.spatial_kinematics`` (``quats`` unused)."""
    return _chain(q, a, b, base, axes, rotations, slides).kinematics(q, qd, jacobian)


def _joint_quaternions(q, axes, rotations) -> torch.Tensor:
    """The former ``kinematics.joint_quaternions``: a revolute chain's link quaternions."""
    zero = torch.zeros_like(axes)
    return _chain(q, zero, zero, zero[0], axes, rotations).link_quaternions(q)


def _turning(x, slides):
    """The former ``kinematics.turning``: ``x`` with the prismatic joints' entries zeroed."""
    return x if slides is None else x * (~slides).to(x.dtype)


#: the former functions of :mod:`torchdyn_arm.kinematics` (deprecated): name -> (function, what replaces it)
KINEMATICS_MOVED = {"planar_kinematics": (_planar_kinematics, "PlanarChain.kinematics"),
                    "spatial_kinematics": (_spatial_kinematics, "SpatialChain.kinematics"),
                    "joint_quaternions": (_joint_quaternions, "SpatialChain.link_quaternions"),
                    "turning": (_turning, "a mask of the revolute joints")}
