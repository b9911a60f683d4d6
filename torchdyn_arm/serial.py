"""The serial chains' common model: parameters, validation, and the calls of their dynamics
(:class:`SerialChain`, the base of :class:`PlanarChain` and :class:`SpatialChain`).

The model (constant parameters) is the module; the state ``(q, q̇)`` is passed to every call, Pinocchio-style.
Every call validates its inputs (:mod:`torchdyn_arm.boundary`) and then runs the chain's kernels
(:mod:`torchdyn_arm.fused_core`, on the recursions of :mod:`torchdyn_arm.algorithms`: the composite-rigid-body
mass matrix, recursive Newton–Euler, the Lagrangian gradient by subtree sums), eagerly or compiled, the same code
either way (:mod:`torchdyn_arm.calls`). ``M(q) = Kᵀ M̄ K`` with ``M̄ = blockdiag(m_1 I, J_1, …)`` is the identity
that ties them to the kinematic Jacobian (:meth:`SerialChain.kinematic_jacobian`, :meth:`SerialChain.mbar`).

Units: SI (m, kg, kg·m², rad, N, N·m, s). Frames and shapes: DESIGN.md §2.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from . import calls, fused_core, joints
from ._batch import as_tensor, check_last_dim
from .boundary import Boundary
from .kinematics import Kinematics, point_jacobian
from .parameters import JointLimits, Learnable, NonNegative, Positive, check_joint_types, check_positive, param
from .residual import on_tensors, vector
from .wrench import Wrench, check_wrenches

__all__ = ["SerialChain", "VectorConfigurations", "mass_from_blocks"]


def mass_from_blocks(K: torch.Tensor, MK: torch.Tensor) -> torch.Tensor:
    """The one home of ``M = Kᵀ M̄ K``: ``K``, ``MK = M̄ K`` as per-link blocks ``(..., links, w, dofs)``."""
    *batch, links, w, dofs = K.shape
    return K.reshape(*batch, links * w, dofs).transpose(-1, -2) @ MK.reshape(*MK.shape[:-3], links * w, dofs)


class VectorConfigurations:
    """The configuration-space hooks of a fixed-base chain, whose configurations form a vector space
    (:class:`~torchdyn_arm.floating_system.FloatingSystem` has the group's): sizes, retraction, midpoint rule."""

    @property
    def nq(self) -> int:
        """Configuration size (= n for a fixed-base chain)."""
        return self.num_dof

    @property
    def nv(self) -> int:
        """Velocity (tangent) size (= n for a fixed-base chain)."""
        return self.num_dof

    @staticmethod
    def retract(q: torch.Tensor, dq: torch.Tensor) -> torch.Tensor:
        """Move a configuration by a tangent increment: ``q + dq`` (the group version lives in floating_system.py)."""
        return q + dq

    @staticmethod
    def tangent_magnitude(q: torch.Tensor) -> torch.Tensor:
        """Sizes of the tangent coordinates at ``q`` (they scale finite-difference steps): ``|q|``."""
        return q.abs()

    @staticmethod
    def midpoint(q0: torch.Tensor, q1: torch.Tensor, h: float):
        """Midpoint ``q̄ = (q0 + q1)/2``, discrete velocity ``v = (q1 - q0)/h`` (each ``(..., n)``) and the
        pullback ``(A, B) -> ((h/2) A - B, (h/2) A + B)`` of the step ``q0 → q1``: the vector midpoint rule
        :func:`torchdyn_arm.residual.vector` on tensors; :func:`torchdyn_arm.discrete.del_residual` is written
        against this hook."""
        return on_tensors(vector, q0, q1, h)


class SerialChain(VectorConfigurations, Boundary, Learnable, nn.Module):
    """Common dynamics of :class:`PlanarChain` and :class:`SpatialChain` (not instantiated directly); the calls
    validate their inputs by :class:`~torchdyn_arm.boundary.Boundary`.

    Subclasses set ``dim`` (2 or 3), ``width`` (velocity rows per link: 3 or 6) and implement
    ``forward_kinematics(q)`` and ``_inertia_blocks(like)``.

    The joint model, keywords of both chains:

    Args:
        damping: optional ``(n,)`` viscous joint damping (N·m·s/rad), non-negative.
        friction: optional ``(n,)`` Coulomb friction (N·m), non-negative, smoothed over ``friction_velocity``
            (``(n,)`` rad/s, or one number for every joint; positive; default
            :data:`torchdyn_arm.joints.FRICTION_VELOCITY`): the force
            ``-f tanh(q̇ / v_s)`` (:mod:`torchdyn_arm.joints`).
        armature: optional ``(n,)`` rotor inertia (kg·m²), non-negative, added to ``M``'s diagonal.
        limits: optional :class:`JointLimits` (or a mapping of some of its fields): model data, not enforced.
    """

    dim: int
    width: int

    def __init__(self, a, b, mass, gravity, base, damping, friction=None, armature=None, friction_velocity=None,
                 limits=None, joint_types=None):
        super().__init__()
        mass_t = as_tensor(mass, dtype=mass.dtype if isinstance(mass, torch.Tensor) else torch.float64)
        if mass_t.dim() != 1 or mass_t.numel() == 0:
            raise ValueError(f"mass must have shape (n,) with n >= 1, got {tuple(mass_t.shape)}")
        n = mass_t.shape[0]
        d = self.dim
        self._n = n
        self._store("mass", param(mass, "mass", (n,)))
        check_positive(self.mass, "mass")
        self._store("a", param(a, "a", (n, d)))
        self._store("b", param(b, "b", (n, d)))
        self._store("gravity", param(gravity, "gravity", (d,)))
        self._store("base", param(base, "base", (d,)))
        for name, value in (("damping", damping), ("friction", friction), ("armature", armature)):
            self._store(name, param(torch.zeros(n, dtype=torch.float64) if value is None else value, name, (n,)))
            if bool((getattr(self, name).detach() < 0).any()):
                raise ValueError(f"{name} must be non-negative, got {getattr(self, name).detach().tolist()}")
        if friction_velocity is None:
            friction_velocity = joints.FRICTION_VELOCITY
        if isinstance(friction_velocity, (int, float)) and not isinstance(friction_velocity, bool):
            friction_velocity = torch.full((n,), float(friction_velocity), dtype=torch.float64)  # every joint's
        self._store("friction_velocity", param(friction_velocity, "friction_velocity", (n,)))
        check_positive(self.friction_velocity, "friction_velocity")
        self._store_limits(JointLimits.of(limits, n))
        self.joint_types = check_joint_types(joint_types, n)
        # per joint, whether it slides: a structural constant, the kernels are specialized on it
        self.prismatic = tuple(t == "prismatic" for t in self.joint_types)

    def _slides(self, like: torch.Tensor):
        """The prismatic joints as a ``(n,)`` bool tensor on ``like``'s device, or None where every joint turns."""
        return torch.tensor(self.prismatic, device=like.device) if any(self.prismatic) else None

    def _store_limits(self, limits: JointLimits) -> None:
        for name, t in zip(JointLimits._fields, limits, strict=True):
            self.register_buffer(f"{name}_limit", t)

    @property
    def limits(self) -> JointLimits:
        """The joints' :class:`JointLimits` (position, velocity, effort; ±inf where there is none)."""
        return JointLimits(*(getattr(self, f"{name}_limit") for name in JointLimits._fields))

    def joint_force(self, qd: torch.Tensor) -> torch.Tensor:
        """The joints' own dissipative force ``-b q̇ - f tanh(q̇ / v_s)`` (damping and smoothed Coulomb
        friction, :func:`torchdyn_arm.joints.friction_force`): ``(..., n)``, N·m."""
        c = lambda t: self._like(qd, t)
        return joints.friction_force(c(self.damping), c(self.friction), c(self.friction_velocity), qd)

    # -- parameters -------------------------------------------------------------------------------------------

    @property
    def num_dof(self) -> int:
        """Number of joints (= links) n."""
        return self._n

    _LEARNABLE = ("mass", "inertia", "damping", "friction", "armature", "a", "b", "base")
    _CONSTRAINTS = {"mass": Positive, "damping": NonNegative, "friction": NonNegative, "armature": NonNegative}

    def _like(self, x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        return t.to(dtype=x.dtype, device=x.device)

    def mbar(self, like: torch.Tensor) -> torch.Tensor:
        """Per-link blocks of ``M̄ = blockdiag(m_i I_d, J_i)``: ``(n, w, w)``, in ``like``'s dtype/device."""
        d = self.dim
        m = self._like(like, self.mass)
        eye = torch.eye(d, dtype=like.dtype, device=like.device)
        J = self._inertia_blocks(like)  # (n, r, r)
        top = torch.cat([m[:, None, None] * eye, torch.zeros(self._n, d, J.shape[-1], dtype=like.dtype,
                                                             device=like.device)], dim=-1)
        bottom = torch.cat([torch.zeros(self._n, J.shape[-1], d, dtype=like.dtype, device=like.device), J], -1)
        return torch.cat([top, bottom], dim=-2)

    def apply_mbar(self, X: torch.Tensor) -> torch.Tensor:
        """``M̄ X`` per link for ``X (..., n, w, c)`` (``c`` columns), exploiting M̄'s structure: the mass
        block is diagonal, so only the rotational block is a (planar: scalar, spatial: 3×3) product.
        ``mbar(X) @ X`` is the plain version it is tested against."""
        d = self.dim
        m = self._like(X, self.mass)[:, None, None]
        J = self._inertia_blocks(X)
        return torch.cat([m * X[..., :d, :], J @ X[..., d:, :]], dim=-2)

    # -- kinematics -------------------------------------------------------------------------------------------

    def forward_kinematics(self, q: torch.Tensor):
        """COM positions and link orientations.

        Args: q ``(..., n)`` joint angles, rad.
        Returns: ``(positions (..., n, d), orientations)`` with positions of the link COMs in the world frame (m)
        and orientations ``(..., n)`` absolute angles θ_i (planar, rad) or ``(..., n, 4)`` wxyz quaternions
        link → world (spatial).
        """
        raise NotImplementedError

    def kinematics(self, q: torch.Tensor, qd: torch.Tensor | None = None, jacobian: bool = True) -> Kinematics:
        """All kinematic quantities at ``(q, qd)`` (:class:`~torchdyn_arm.kinematics.Kinematics`): the poses, ``K``
        (``jacobian=False``: the poses alone) and, with ``qd``, ``K̇``, ``V = K q̇`` and the body-frame angular
        velocities. From the forward recursion (:func:`torchdyn_arm.fused_core.kinematics_kernel`).

        Args: q, qd ``(..., n)`` rad (m for a prismatic joint), rad/s (qd may be None; batch dims broadcast).
        """
        (q, qd), _ = self._validate([("q", q, "state"), ("qd", qd, "state")])
        rates = jacobian and qd is not None
        out = self._run(fused_core.kinematics_kernel, (q, qd if rates else None), static=(jacobian, rates))
        if not jacobian:
            return Kinematics(*out, None, None, None, None)
        n, w = self._n, self.width
        K, *rate = (x.reshape(*x.shape[:-2], n, w, n) for x in out[3:])  # blocks (..., n, w, n)
        if not rates:
            return Kinematics(*out[:3], K, None, None, None)
        V = (K @ qd.unsqueeze(-2).unsqueeze(-1)).squeeze(-1)
        return Kinematics(*out[:3], K, rate[0], V, V[..., 3:] if self.dim == 3 else None)

    def joint_positions(self, q: torch.Tensor) -> torch.Tensor:
        """World positions of joints 1..n and of the tip ``r_n + R_n b_n``: ``(..., n + 1, d)``, m."""
        return self._run(fused_core.joints_kernel, (self._check_state(q, "q"),))

    def kinematic_jacobian(self, q: torch.Tensor) -> torch.Tensor:
        """Analytic kinematic Jacobian ``K(q)``: ``(..., w n, n)``, rows per link ``[ṙ_i (world); ω_i]``."""
        return self._run(fused_core.jacobian_kernel, (self._check_state(q, "q"),))

    def frame_jacobian(self, q: torch.Tensor, link: int, point=None) -> torch.Tensor:
        """The Jacobian of one point on one link, ``[ẋ; ω] = J q̇`` in world axes: ``(..., d + r, n)`` — planar
        ``(3, n)`` rows ``[ẋ, ẏ, θ̇]``, spatial ``(6, n)`` rows ``[ẋ (world); ω (world)]`` (Pinocchio's
        ``getFrameJacobian`` in ``LOCAL_WORLD_ALIGNED``, pytorch-kinematics' ``jacobian(q, locations=...)``
        stacked the other way round).

        Args: q ``(..., n)`` rad; link: ``0 <= link < n``; point: ``(..., d)`` offset from the link's COM in
        the link frame (m, like :class:`~torchdyn_arm.Wrench`'s), None for the COM. The end effector of the
        last link is ``point=chain.b[-1]``. From the link's rows of ``K(q)`` and its orientation
        (:func:`torchdyn_arm.kinematics.point_jacobian`).
        """
        q = self._check_state(q, "q")
        n, d = self._n, self.dim
        if isinstance(link, bool) or not isinstance(link, int) or not 0 <= link < n:
            raise ValueError(f"link must be an int in [0, {n - 1}], got {link!r}")
        K = self.kinematic_jacobian(q)
        K = K.reshape(*K.shape[:-2], n, self.width, n)[..., link, :, :]  # (..., w, n)
        p = torch.zeros(d, dtype=q.dtype, device=q.device) if point is None else as_tensor(point, like=q)
        check_last_dim(p, d, "point")
        orientation = self.forward_kinematics(q)[1]  # (..., n) angles or (..., n, 4) quaternions
        return point_jacobian(K, orientation.select(-1 if d == 2 else -2, link), p)

    # -- energies ---------------------------------------------------------------------------------------------

    def mass_matrix(self, q: torch.Tensor) -> torch.Tensor:
        """Joint-space mass matrix ``M(q) = Kᵀ M̄ K + diag(armature)`` (composite rigid bodies): ``(..., n, n)``."""
        return self._run(fused_core.mass_kernel, (self._check_state(q, "q"),))

    def potential_energy(self, q: torch.Tensor) -> torch.Tensor:
        """Gravitational potential ``U(q) = -Σ m_i gᵀ r_i``: ``(...)``, J."""
        com = self.forward_kinematics(q)[0]
        return -(self._like(com, self.mass) * (com @ self._like(com, self.gravity))).sum(-1)

    def kinetic_energy(self, q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
        """``T = ½ q̇ᵀ M(q) q̇ = ½ q̇ᵀ ∂L/∂q̇`` (links and rotors): ``(...)``, J."""
        (q, qd), _ = self._validate([("q", q, "state"), ("qd", qd, "state")])
        p = self._run(fused_core.lagrangian_kernel, (q, qd), static=(True,))
        return 0.5 * (p * qd).sum(-1)

    def lagrangian(self, q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
        """``L = T - U``: ``(...)``, J."""
        return self.kinetic_energy(q, qd) - self.potential_energy(q)

    def energy(self, q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
        """Total mechanical energy ``T + U``: ``(...)``, J."""
        return self.kinetic_energy(q, qd) + self.potential_energy(q)

    # -- forces -----------------------------------------------------------------------------------------------

    def _check_wrenches(self, wrenches: Sequence[Wrench], like=None, finite: bool = True) -> list[Wrench]:
        return check_wrenches(wrenches, self._n, self.dim, like=like, finite=finite)

    def generalized_force(self, q: torch.Tensor, wrenches: Sequence[Wrench]) -> torch.Tensor:
        """Generalized force ``Σ Yᵀ F`` of external wrenches (Lagrange–d'Alembert): ``(..., n)``, N·m."""
        (q,), wrenches = self._validate([("q", q, "state")], wrenches)
        if not wrenches:
            return torch.zeros_like(q)
        return self._run(fused_core.force_kernel, (q,), wrenches, static=(False,))

    def gravity_forces(self, q: torch.Tensor) -> torch.Tensor:
        """``G(q) = ∂U/∂q``: ``(..., n)``."""
        return -self._run(fused_core.force_kernel, (self._check_state(q, "q"),), static=(True,))

    def bias_forces(self, q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
        """``C(q, q̇) + G(q)`` with ``C = Ṁ q̇ - ∂T/∂q`` (recursive Newton–Euler): ``(..., n)``, N·m."""
        (q, qd), _ = self._validate([("q", q, "state"), ("qd", qd, "state")])
        return self._run(fused_core.inverse_dynamics_kernel, (q, qd, None), static=(False,))

    def lagrangian_gradient(self, q: torch.Tensor, qd: torch.Tensor):
        """``(∂L/∂q, ∂L/∂q̇) = (∂T/∂q - G(q), M(q) q̇)``, each ``(..., n)`` (no joint forces); by the recursion over
        the links, used by the DEL residual (inputs are not validated: the solvers' own iterates)."""
        out = self._run(fused_core.lagrangian_kernel, (q, qd), static=(False,))
        return out[..., 0, :], out[..., 1, :]

    def forward_dynamics(self, q, qd, tau=None, wrenches: Sequence[Wrench] = ()):
        """Joint accelerations ``q̈ = M⁻¹ (τ + Σ Yᵀ F - C - G + F_joint)``: ``(..., n)``, rad/s² (``M`` with the
        rotor inertia, ``F_joint`` :meth:`joint_force`).

        Args: q, qd ``(..., n)``; tau ``(..., n)`` joint torques (N·m) or None; wrenches: a sequence of
        :class:`Wrench`. Batch dims of all arguments broadcast.
        """
        (q, qd, tau), wrenches = self._validate([("q", q, "state"), ("qd", qd, "state"), ("tau", tau, "force")],
                                                wrenches)
        return self._run(fused_core.forward_dynamics_plan, (q, qd, tau), wrenches, tau=tau)

    def inverse_dynamics(self, q, qd, qdd, wrenches: Sequence[Wrench] = ()):
        """Joint torques ``τ = M q̈ + C + G - F_joint - Σ Yᵀ F`` that produce ``qdd``: ``(..., n)``, N·m."""
        (q, qd, qdd), wrenches = self._validate([("q", q, "state"), ("qd", qd, "state"), ("qdd", qdd, "state")],
                                                wrenches)
        return self._run(fused_core.inverse_dynamics_kernel, (q, qd, qdd), wrenches, static=(True,))

    #: whether the public core calls may run from compiled packages (:func:`torchdyn_arm.calls.may_compile`);
    #: False: always the same kernels eagerly
    fused = True

    def _run(self, kernel, states, wrenches=(), extra=(), tau=None, static=()):
        """One validated call on the chain's kernels (:mod:`torchdyn_arm.fused_core`), compiled or eagerly: the
        same code either way (:func:`torchdyn_arm.calls.run`)."""
        return calls.run(self, kernel, states, wrenches, extra, tau, static)

    def extra_repr(self) -> str:
        slides = [i for i, p in enumerate(self.prismatic) if p]
        return f"num_dof={self._n}" + (f", prismatic={slides}" if slides else "")
