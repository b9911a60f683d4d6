"""Serial chains as ``nn.Module`` subclasses: parameters, validation, and the calls of their dynamics.

The model (constant parameters) is the module; the state ``(q, q̇)`` is passed to every call, Pinocchio-style.
Every call validates its inputs here and then runs the chain's kernels (:mod:`torchdyn_arm.fused_core`, on the
recursions of :mod:`torchdyn_arm.algorithms`: the composite-rigid-body mass matrix, recursive Newton–Euler, the
Lagrangian gradient by subtree sums), eagerly or compiled, the same code either way (:mod:`torchdyn_arm.calls`).
``M(q) = Kᵀ M̄ K`` with ``M̄ = blockdiag(m_1 I, J_1, …)`` is the identity that ties them to the kinematic
Jacobian (:meth:`SerialChain.kinematic_jacobian`, :meth:`SerialChain.mbar`).

Units: SI (m, kg, kg·m², rad, N, N·m, s). Frames and shapes: DESIGN.md §2.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import torch
from torch import nn
from torch.nn.utils import parametrize

from . import calls, fused_core, joints
from . import quaternion as quat
from ._batch import as_tensor, check_last_dim, check_number
from .boundary import Boundary
from .kinematics import Kinematics, _perp, joint_quaternions, planar_kinematics, spatial_kinematics, turning
from .parameters import (
    JointLimits,
    NonNegative,
    Positive,
    PositiveDefinite,
    check_inertia,
    check_joint_types,
    check_positive,
    param,
    unit_axes,
)
from .residual import on_tensors, vector
from .wrench import Wrench, check_wrenches

__all__ = ["SerialChain", "PlanarChain", "SpatialChain", "double_pendulum", "mass_from_blocks"]


def mass_from_blocks(K: torch.Tensor, MK: torch.Tensor) -> torch.Tensor:
    """The one home of ``M = Kᵀ M̄ K``: ``K``, ``MK = M̄ K`` as per-link blocks ``(..., links, w, dofs)``."""
    *batch, links, w, dofs = K.shape
    return K.reshape(*batch, links * w, dofs).transpose(-1, -2) @ MK.reshape(*MK.shape[:-3], links * w, dofs)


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


class SerialChain(Boundary, nn.Module):
    """Common dynamics of :class:`PlanarChain` and :class:`SpatialChain` (not instantiated directly); the calls
    validate their inputs by :class:`~torchdyn_arm.boundary.Boundary`.

    Subclasses set ``dim`` (2 or 3), ``width`` (velocity rows per link: 3 or 6) and implement
    ``kinematics(q, qd=None) -> Kinematics`` and ``_inertia_blocks(like)``.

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

    def _store(self, name: str, t: torch.Tensor) -> None:
        # nn.Parameters stay parameters; other tensors (with their autograd graph) become buffers so that
        # chain.to(...) moves them.
        if isinstance(t, nn.Parameter):
            self.register_parameter(name, t)
        else:
            self.register_buffer(name, t)

    # -- parameters -------------------------------------------------------------------------------------------

    @property
    def num_dof(self) -> int:
        """Number of joints (= links) n."""
        return self._n

    _CONSTRAINTS = {"mass": Positive, "damping": NonNegative, "friction": NonNegative, "armature": NonNegative}

    def make_learnable(self, *names: str) -> SerialChain:
        """Turn physical parameters into ``nn.Parameter`` objects, constrained by a parametrization (not clamping).

        ``mass`` stays positive (exp), ``inertia`` positive definite (Cholesky factor; planar: exp),
        ``damping``, ``friction`` and ``armature`` non-negative (softplus); ``a``, ``b``, ``base`` are free. The
        current values are kept.
        The unconstrained tensors are at ``chain.parametrizations.<name>.original``; ``chain.parameters()``
        yields them, so ``torch.optim.Adam(chain.parameters())`` trains the physical model. Returns ``self``.
        """
        allowed = {"mass", "inertia", "damping", "friction", "armature", "a", "b", "base"}
        for name in names:
            if name not in allowed:
                raise ValueError(f"names must be among {sorted(allowed)}, got {name!r}")
            value = getattr(self, name).detach().clone()
            if parametrize.is_parametrized(self, name):
                continue
            delattr(self, name)
            self.register_parameter(name, nn.Parameter(value))
            constraint = self._constraint(name)
            if constraint is not None:
                parametrize.register_parametrization(self, name, constraint())
        return self

    def _constraint(self, name):
        return self._CONSTRAINTS.get(name)

    def _like(self, x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        return t.to(dtype=x.dtype, device=x.device)

    # -- configuration space (a vector space here; floating systems override these hooks) ----------------------

    @property
    def nq(self) -> int:
        """Configuration size (= n for a fixed-base chain)."""
        return self._n

    @property
    def nv(self) -> int:
        """Velocity (tangent) size (= n for a fixed-base chain)."""
        return self._n

    @staticmethod
    def retract(q: torch.Tensor, dq: torch.Tensor) -> torch.Tensor:
        """Move a configuration by a tangent increment: ``q + dq`` (the group version lives in floating.py)."""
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
        last link is ``point=chain.b[-1]``. From the link's rows of ``K(q)`` and its orientation ``R``:
        ``J_x = K_r + ω × (R p)``.
        """
        q = self._check_state(q, "q")
        n, d = self._n, self.dim
        if isinstance(link, bool) or not isinstance(link, int) or not 0 <= link < n:
            raise ValueError(f"link must be an int in [0, {n - 1}], got {link!r}")
        K = self.kinematic_jacobian(q)
        K = K.reshape(*K.shape[:-2], n, self.width, n)[..., link, :, :]  # (..., w, n)
        Kr, Kw = K[..., :d, :], K[..., d:, :]
        p = torch.zeros(d, dtype=q.dtype, device=q.device) if point is None else as_tensor(point, like=q)
        check_last_dim(p, d, "point")
        orientation = self.forward_kinematics(q)[1]
        if d == 2:  # θ̇ e_z × (R p) = θ̇ (-y, x) with R p the world offset
            th = orientation[..., link]
            c, s = torch.cos(th), torch.sin(th)
            arm = torch.stack([c * p[..., 0] - s * p[..., 1], s * p[..., 0] + c * p[..., 1]], -1)
            Jr = Kr + _perp(arm).unsqueeze(-1) * Kw
            return torch.cat([Jr, Kw.expand(*Jr.shape[:-2], 1, n)], dim=-2)
        R = quat.to_matrix(orientation[..., link, :])
        arm = (R @ p.unsqueeze(-1)).squeeze(-1)  # world offset R p, (..., 3)
        Ww = R @ Kw  # ω in world axes, (..., 3, n)
        Kr, Ww = torch.broadcast_tensors(Kr, Ww)
        cross = torch.linalg.cross(Ww, arm.unsqueeze(-1).expand_as(Ww), dim=-2)
        return torch.cat([Kr + cross, Ww], dim=-2)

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


class PlanarChain(SerialChain):
    """A planar serial chain of revolute joints about +z and prismatic joints in the plane (DESIGN.md §2).

    Args:
        a: ``(n, 2)`` joint i → COM of link i, in link i's frame (m).
        b: ``(n, 2)`` COM of link i → joint i+1 (the tip for the last link), in link i's frame (m).
        mass: ``(n,)`` link masses (kg), positive.
        inertia: ``(n,)`` link inertias about their COM (kg·m²), positive.
        gravity: ``(2,)`` world gravity (m/s²). base: ``(2,)`` world position of joint 1 (m).
        damping, friction, friction_velocity, armature, limits: the joint model (:class:`SerialChain`).
        joint_types: optional ``n`` of ``"revolute"`` (default) and ``"prismatic"``.
        axes: optional ``(n, 2)`` directions a prismatic joint slides along, in link i's frame (normalized;
            default +x; unused by revolute joints).

    ``θ_i = Σ_{j≤i, revolute} q_j`` and ``R(θ)`` is counter-clockwise; a prismatic joint i moves link i's frame
    by ``q_i R_i s_i`` (m) from where link i−1 holds it. Tensors keep their autograd graph.
    """

    kind = "planar"
    dim = 2
    width = 3

    def __init__(self, a, b, mass, inertia, gravity=(0.0, -9.81), base=(0.0, 0.0), damping=None, friction=None,
                 armature=None, friction_velocity=None, limits=None, joint_types=None, axes=None):
        super().__init__(a, b, mass, gravity, base, damping, friction, armature, friction_velocity, limits,
                         joint_types)
        self._store("inertia", param(inertia, "inertia", (self._n,)))
        check_positive(self.inertia, "inertia")
        n = self._n
        if axes is None:
            axes = torch.tensor([[1.0, 0.0]] * n, dtype=torch.float64)
        self._store("axes", unit_axes(param(axes, "axes", (n, 2)), self.prismatic))

    def _constraint(self, name):
        return Positive if name == "inertia" else super()._constraint(name)

    def _inertia_blocks(self, like):
        return self._like(like, self.inertia)[:, None, None]

    def kinematics(self, q, qd=None, jacobian: bool = True) -> Kinematics:
        """All kinematic quantities at ``(q, qd)``; see :class:`~torchdyn_arm.kinematics.Kinematics`."""
        return planar_kinematics(q, qd, self._like(q, self.a), self._like(q, self.b), self._like(q, self.base),
                                 jacobian, self._slides(q), self._like(q, self.axes))

    def forward_kinematics(self, q):
        return self._run(fused_core.fk_kernel, (self._check_state(q, "q"),))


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

    def _constraint(self, name):
        return PositiveDefinite if name == "inertia" else super()._constraint(name)

    def _inertia_blocks(self, like):
        return self._like(like, self.inertia)

    def kinematics(self, q, qd=None, jacobian: bool = True, quats=None) -> Kinematics:
        """All kinematic quantities at ``(q, qd)``; see :class:`~torchdyn_arm.kinematics.Kinematics`."""
        c = lambda t: self._like(q, t)
        return spatial_kinematics(q, qd, c(self.axes), c(self.rotations), c(self.a), c(self.b), c(self.base),
                                  jacobian, quats, self._slides(q))

    def forward_kinematics(self, q):
        return self._run(fused_core.fk_kernel, (self._check_state(q, "q"),), extra=(fused_core.quaternion_factors,))

    def link_quaternions(self, q):
        """Link orientations as wxyz quaternions (link → world) by the quaternion recursion: ``(..., n, 4)``."""
        q = self._check_state(q, "q")
        return joint_quaternions(turning(q, self._slides(q)), self._like(q, self.axes), self._like(q, self.rotations))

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


def double_pendulum(masses=(1.0, 1.0), lengths=(1.0, 1.0), com=None, inertia=None, gravity=9.81,
                    damping=None, limits=None) -> PlanarChain:
    """The planar double pendulum preset: hangs straight down at ``q = 0``.

    Args:
        masses: (m1, m2), kg. lengths: (l1, l2), m.
        com: distances joint i → COM i along the link (m); default mid-link ``l_i / 2``.
        inertia: inertias about the COM (kg·m²); default the uniform rod ``m_i l_i² / 12``.
        gravity: magnitude g (m/s²), pointing along -y. damping: optional ``(2,)`` viscous joint damping.
        limits: optional joint limits (:class:`JointLimits` or a mapping of some of its fields): model data.

    Gymnasium's Acrobot-v1 is ``double_pendulum(com=(0.5, 0.5), inertia=(1.0, 1.0), gravity=9.8)``.

    Example:
        >>> chain = double_pendulum()
        >>> M = chain.mass_matrix(torch.zeros(2, dtype=torch.float64))  # kg·m², hanging straight down
        >>> [[round(a, 4) for a in row] for row in M.tolist()]
        [[2.6667, 0.8333], [0.8333, 0.3333]]
    """
    m = param(masses, "masses", (2,))
    ln = param(lengths, "lengths", (2,), dtype=m.dtype).to(m.dtype)
    check_positive(ln, "lengths")
    c = ln / 2 if com is None else param(com, "com", (2,)).to(m.dtype)
    J = m * ln**2 / 12 if inertia is None else param(inertia, "inertia", (2,)).to(m.dtype)
    check_number(gravity, "gravity")
    zero = torch.zeros_like(ln)
    a = torch.stack([zero, -c], dim=-1)
    b = torch.stack([zero, -(ln - c)], dim=-1)
    g = as_tensor(gravity, like=m)
    return PlanarChain(a, b, m, J, gravity=torch.stack([torch.zeros_like(g), -g]), damping=damping, limits=limits)
