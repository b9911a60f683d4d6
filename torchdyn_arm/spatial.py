"""Spatial serial chains (:class:`SpatialChain`, DESIGN.md §2), also built from URDF."""

from __future__ import annotations

import warnings

import torch

from . import fused_core
from . import quaternion as quat
from .parameters import PositiveDefinite, check_inertia, param, unit_axes
from .serial import SerialChain

__all__ = ["SpatialChain"]


class SpatialChain(SerialChain):
    """A spatial serial chain of revolute and prismatic joints about / along arbitrary axes (DESIGN.md §2).

    Args:
        axes: ``(n, 3)`` joint axes s_i in link i's frame (normalized here; zero length is an error).
        a: ``(n, 3)`` joint i → COM of link i, in link i's frame (m).
        b: ``(n, 3)`` COM of link i → joint i+1 (the tip for the last link), in link i's frame (m).
        mass: ``(n,)`` link masses (kg), positive.
        inertia: ``(n, 3, 3)`` inertias about the COM in link i's frame (kg·m²), symmetric positive definite.
        gravity: ``(3,)`` world gravity (m/s²). base: ``(3,)`` world position of joint 1 (m).
        rotations: optional ``(n, 4)`` fixed joint-frame rotations F_i (wxyz, link i-1 → joint i), default identity:
            ``R_i = R_{i-1} F_i S_i(q_i)``.
        damping, friction, friction_velocity, armature, limits: the joint model (:class:`SerialChain`).
        joint_types: optional ``n`` of ``"revolute"`` (default) and ``"prismatic"``: a prismatic joint i keeps
            ``R_i = R_{i-1} F_i`` and moves link i's frame by ``q_i R_i s_i`` (m) along its axis.
    """

    kind = "spatial"
    dim = 3
    width = 6

    def __init__(self, axes, a, b, mass, inertia, gravity=(0.0, 0.0, -9.81), base=(0.0, 0.0, 0.0),
                 rotations=None, damping=None, friction=None, armature=None, friction_velocity=None, limits=None,
                 joint_types=None):
        super().__init__(a, b, mass, gravity, base, damping, friction, armature, friction_velocity, limits,
                         joint_types)
        n = self._n
        self._store("axes", unit_axes(param(axes, "axes", (n, 3)), (True,) * n))
        self._store("inertia", param(inertia, "inertia", (n, 3, 3)))
        check_inertia(self.inertia)
        if rotations is None:
            rotations = quat.identity(n, dtype=self.mass.dtype)
        rot_t = param(rotations, "rotations", (n, 4))
        rn = torch.linalg.vector_norm(rot_t.detach(), dim=-1)
        for i in ((rn - 1).abs() > 1e-6).nonzero().flatten().tolist():
            raise ValueError(f"rotations[{i}] must be a unit quaternion (wxyz), got norm {rn[i].item():.6g}")
        self._store("rotations", rot_t)

    _CONSTRAINTS = {**SerialChain._CONSTRAINTS, "inertia": PositiveDefinite}

    def _inertia_blocks(self, like):
        return self._like(like, self.inertia)

    def kinematics(self, q, qd=None, jacobian: bool = True, quats=None):
        """:meth:`SerialChain.kinematics <torchdyn_arm.serial.SerialChain.kinematics>`; ``quats`` (deprecated,
        unused: the recursion computes the orientations itself) warns."""
        if quats is not None:
            warnings.warn("SpatialChain.kinematics(quats=...) is deprecated and unused: the forward recursion "
                          "computes the link orientations itself", DeprecationWarning, stacklevel=2)
        return super().kinematics(q, qd, jacobian)

    def forward_kinematics(self, q):
        return self._run(fused_core.fk_kernel, (self._check_state(q, "q"),), extra=(fused_core.quaternion_factors,))

    def link_quaternions(self, q):
        """Link orientations as wxyz quaternions (link → world) by the quaternion recursion: ``(..., n, 4)`` (the
        orientations of :meth:`~torchdyn_arm.serial.SerialChain.forward_kinematics`)."""
        return self.forward_kinematics(q)[1]

    @classmethod
    def from_urdf(cls, urdf, end_link: str | None = None, root_link: str | None = None, **kwargs) -> SpatialChain:
        """Build a chain from a URDF (path or XML string) through pytorch-kinematics' parser.

        Revolute, continuous and prismatic joints become joints; fixed joints are merged into their parent link
        (mass, COM and inertia combined); other joint types raise ``ValueError``. The chain runs from
        ``root_link`` (default: the URDF root) to ``end_link`` (default: the only leaf; required if several).
        Extra keyword arguments (gravity, damping, friction, armature, limits, …) go to the constructor; URDF
        ``<dynamics damping friction>`` and ``<limit lower upper velocity effort>`` are used where they are not
        given (a continuous joint has no position limits; an effort or velocity of 0 means none).
        """
        from .urdf import chain_arguments_from_urdf, urdf_source

        args = chain_arguments_from_urdf(urdf, end_link=end_link, root_link=root_link)
        for name in ("damping", "friction", "limits", "joint_types"):
            kwargs.setdefault(name, args[name])
            args.pop(name)
        try:
            return cls(**args, **kwargs)
        except ValueError as exc:  # an inertial the chain refuses: say which file it came from
            raise ValueError(f"{urdf_source(urdf)}: {exc}") from None
