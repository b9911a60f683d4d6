"""Floating-base systems: a free rigid body, and a free base body carrying a spatial chain.

Coordinates (DESIGN.md §2, MuJoCo's free-joint layout):

- configuration ``q = [r (3), Q (4), θ (n)]``: base position (world, m), base attitude (unit quaternion, wxyz,
  base → world), joint angles (rad);
- velocity ``ν = [v (3), ω (3), θ̇ (n)]``: base linear velocity (world, m/s), base angular velocity (**base
  frame**, rad/s), joint rates;
- tangent increments ``δ = [δr, δφ, δθ]`` act by ``retract(q, δ) = [r + δr, Q ⊗ exp(δφ), θ + δθ]``
  (``δφ`` a body-frame rotation vector, so ``δQ = ½ G(Q) δφ`` to first order), and covectors — momenta,
  generalized forces ``τ`` — are ``[force (world, N), torque (base frame, N·m), joint torques (N·m)]``.

Both systems plug into the library's one DEL residual (``torchdyn_arm.discrete``) through three hooks:
``retract`` (Newton's 3-parameter attitude update keeps ``|Q| = 1`` by construction), ``midpoint`` (the
geodesic midpoint attitude and ``ω_k = (2/h) Hᵀ L(Q_k)ᵀ Q_{k+1}``, with the exact pullback of covectors to
perturbations of ``Q_k`` and ``Q_{k+1}``) and ``lagrangian_gradient`` in tangent coordinates.
So :class:`~torchdyn_arm.VariationalIntegrator` steps them unchanged.

Continuous dynamics are the Hamel (Euler–Poincaré) equations in these quasi-velocities:
``M(q) ν̇ = τ + Σ Yᵀ F + ∂̃L/∂q - Ṁ ν + [0; p_ω × ω; 0]`` with ``p = ∂L/∂ν = M ν`` and ``∂̃`` the derivative
along tangent increments; for a rigid body this is Newton–Euler, ``m v̇ = f + m g``, ``J ω̇ + ω × J ω = τ``.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from . import calls, fused_floating
from . import quaternion as quat
from ._batch import as_tensor, check_finite, check_float_dtype, check_last_dim, spd_solve
from .boundary import Boundary
from .chain import SpatialChain
from .discrete import forcing
from .kinematics import Kinematics
from .parameters import check_inertia, check_positive, param
from .residual import floating_step, on_tensors
from .wrench import Wrench, check_wrenches, spatial_wrench_row

__all__ = ["FloatingSystem", "RigidBody", "FloatingBaseChain"]


def _cross(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return torch.linalg.cross(*torch.broadcast_tensors(a, b))


def _cat(*xs: torch.Tensor) -> torch.Tensor:
    """Concatenate along the last dim after broadcasting the batch dims."""
    batch = torch.broadcast_shapes(*(x.shape[:-1] for x in xs))
    return torch.cat([x.expand(*batch, x.shape[-1]) for x in xs], dim=-1)


class FloatingSystem(Boundary, nn.Module):
    """Shared configuration space, validation and dynamics of floating-base systems (not instantiated directly).

    Subclasses set ``num_joints`` and implement ``kinetic_energy``, ``potential_energy``, ``mass_matrix``,
    ``generalized_force`` and ``forward_kinematics``.
    """

    num_joints: int = 0

    # -- sizes and validation ---------------------------------------------------------------------------------

    @property
    def nq(self) -> int:
        """Configuration size ``7 + n``."""
        return 7 + self.num_joints

    @property
    def nv(self) -> int:
        """Velocity (tangent) size ``6 + n``."""
        return 6 + self.num_joints

    @property
    def num_dof(self) -> int:
        """Degrees of freedom ``6 + n`` (= ``nv``)."""
        return self.nv

    def _check_config(self, q: torch.Tensor, name: str, finite: bool = True) -> torch.Tensor:
        check_last_dim(q, self.nq, name)
        check_float_dtype(q, name)
        if torch.compiler.is_compiling():  # inside a compiled step the entry point has validated q (no host sync)
            return q
        if finite:
            check_finite(q, name)
        norm = torch.linalg.vector_norm(q[..., 3:7].detach(), dim=-1)
        tol = max(1e-6, 1e4 * torch.finfo(q.dtype).eps)  # 1e-6 in float64; float32 steps drift by ~eps each
        if not bool(((norm - 1).abs() <= tol).all()):  # written so that a NaN norm fails too
            raise ValueError(f"{name}[..., 3:7] must be a unit quaternion (wxyz), got norms from "
                             f"{float(norm.min()):.6g} to {float(norm.max()):.6g}")
        return q

    def _check_force(self, tau: torch.Tensor, name: str, finite: bool = True) -> torch.Tensor:
        """Generalized force ``(..., 6 + n)``; joint torques alone ``(..., n)`` are padded with a zero base wrench."""
        n = self.num_joints
        if n > 0 and isinstance(tau, torch.Tensor) and tau.dim() > 0 and tau.shape[-1] == n:
            tau = torch.cat([torch.zeros(*tau.shape[:-1], 6, dtype=tau.dtype, device=tau.device), tau], dim=-1)
        if isinstance(tau, torch.Tensor) and tau.dim() > 0 and tau.shape[-1] != self.nv:
            sizes = f"{self.nv} or {n}" if n > 0 else f"{self.nv}"
            raise ValueError(f"{name} must have shape (..., {sizes}), got {tuple(tau.shape)}")
        return self._check_state(tau, name, finite)

    dim = 3  # wrench fields are 3D

    def _check_wrenches(self, wrenches: Sequence[Wrench], like=None, finite: bool = True) -> list[Wrench]:
        return check_wrenches(wrenches, self.num_joints + 1, 3, base_note=" (0 is the base)", like=like,
                              finite=finite)

    # -- the configuration group (hooks of the DEL residual and of Newton) --------------------------------------

    def retract(self, q: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
        """``[r + δr, Q ⊗ exp(δφ), θ + δθ]``: ``(..., 7 + n), (..., 6 + n) -> (..., 7 + n)`` (broadcasting)."""
        r = q[..., :3] + d[..., :3]
        Q = quat.multiply(q[..., 3:7], quat.exp(d[..., 3:6]))
        return _cat(r, Q, q[..., 7:] + d[..., 6:])

    @staticmethod
    def tangent_magnitude(q: torch.Tensor) -> torch.Tensor:
        """Sizes of the tangent coordinates (finite-difference step scales): ``[|r|, 0, 0, 0, |θ|]``."""
        return torch.cat([q[..., :3].abs(), torch.zeros_like(q[..., :3]), q[..., 7:].abs()], dim=-1)

    def midpoint(self, q0: torch.Tensor, q1: torch.Tensor, h: float):
        """``(q̄, ν, pullback)`` of the step ``q0 → q1``: midpoints of r and θ, the geodesic midpoint attitude,
        ``v = (r1 - r0)/h``, ``ω = (2/h) Hᵀ L(Q0)ᵀ Q1``, ``θ̇ = (θ1 - θ0)/h``; ``pullback(A, B)`` maps the
        continuous covectors ``A`` (of q̄) and ``B`` (of ν) to the discrete ones of tangent perturbations of q0 and
        q1 (:func:`torchdyn_arm.residual.floating`, the kernels' midpoint rule, on tensors)."""
        return on_tensors(floating_step, q0, q1, h)

    # -- energies ---------------------------------------------------------------------------------------------

    def lagrangian(self, q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
        """``L = T - U``: ``(...)``, J."""
        return self.kinetic_energy(q, qd) - self.potential_energy(q)

    def energy(self, q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
        """Total mechanical energy ``T + U``: ``(...)``, J."""
        return self.kinetic_energy(q, qd) + self.potential_energy(q)

    @property
    def damping(self) -> torch.Tensor:
        """Viscous damping per velocity coordinate ``(6 + n,)``: zero on the base."""
        return self._damping

    def joint_force(self, qd: torch.Tensor) -> torch.Tensor:
        """The joints' dissipative force (the arm's :meth:`~torchdyn_arm.serial.SerialChain.joint_force`), zero on the
        base: ``(..., 6 + n)``, N and N·m."""
        return torch.zeros_like(qd)

    # -- momenta ----------------------------------------------------------------------------------------------

    def momentum_map(self, q: torch.Tensor, p: torch.Tensor):
        """Total linear and angular momentum (world frame, about the world origin) of the momentum ``p``:
        ``(P (..., 3), L (..., 3))`` with ``P = p_r`` and ``L = r × p_r + R(Q) p_ω``.

        With the integrator's discrete momentum this is the discrete Noether quantity that a step conserves
        exactly when no external force acts; with ``p = M(q) ν`` it is the continuous momentum.
        """
        (q, p), _ = self._validate([("q", q, "config"), ("p", p, "state")])
        P = p[..., :3]
        return P, _cross(q[..., :3], P) + quat.rotate(q[..., 3:7], p[..., 3:6])

    # -- dynamics ---------------------------------------------------------------------------------------------

    def _autograd_terms(self, q, v, bias: bool):
        """``(∂̃L/∂q, ∂L/∂ν)`` by autograd along tangent increments, and (bias) ``Ṁ ν`` by a double-vjp."""
        # keep the graph only when something upstream needs gradients (otherwise return plain tensors)
        outer = torch.is_grad_enabled() and (
            q.requires_grad or v.requires_grad
            or any(t.requires_grad for t in (*self.parameters(), *self.buffers())))
        batch = torch.broadcast_shapes(q.shape[:-1], v.shape[:-1])
        q, v = q.expand(*batch, self.nq), v.expand(*batch, self.nv)
        with torch.enable_grad():
            d = torch.zeros(*batch, self.nv, dtype=q.dtype, device=q.device, requires_grad=True)
            vv = v if v.requires_grad else v.detach().requires_grad_(True)
            L = self.lagrangian(self.retract(q if outer else q.detach(), d), vv).sum()
            gq, p = torch.autograd.grad(L, (d, vv), create_graph=outer or bias)
            if not bias:
                return (gq, p) if outer else (gq.detach(), p.detach())
            Mdv = torch.zeros_like(p)
            if p.requires_grad:
                u = torch.zeros_like(p, requires_grad=True)
                g = torch.autograd.grad(p, d, grad_outputs=u, create_graph=True, allow_unused=True)[0]
                if g is not None and g.requires_grad:
                    # the direction is ν itself: with outer gradients it must stay in the graph (Ṁν is quadratic
                    # in ν; a detached direction dropped half of ∂(Ṁν)/∂ν, caught against finite differences)
                    Mdv = torch.autograd.grad(g, u, grad_outputs=vv if outer else v.detach(), create_graph=outer)[0]
        out = gq, p, Mdv
        return out if outer else tuple(t.detach() for t in out)

    def lagrangian_gradient(self, q: torch.Tensor, qd: torch.Tensor):
        """``(∂̃L/∂q, ∂L/∂ν)``, each ``(..., 6 + n)``: the derivative along tangent increments and the momentum
        (autograd; differentiable when grad mode is on). Used by the DEL residual."""
        return self._autograd_terms(q, qd, bias=False)

    def _bias_terms(self, q, qd):
        """``(∂̃L/∂q, ∂L/∂ν, Ṁ ν)`` of the Hamel equations (generic: autograd of L and a double vjp)."""
        return self._autograd_terms(q, qd, bias=True)

    def _hamel_bias(self, q, qd):
        """``∂̃L/∂q - Ṁ ν + [0; p_ω × ω; 0]``: the velocity- and gravity-dependent side of the Hamel equations."""
        gq, p, Mdv = self._bias_terms(q, qd)
        gyro = _cross(p[..., 3:6], qd[..., 3:6].expand_as(p[..., 3:6]))
        return gq - Mdv + torch.cat([torch.zeros_like(gyro), gyro, torch.zeros_like(p[..., 6:])], dim=-1)

    def forward_dynamics(self, q, qd, tau=None, wrenches: Sequence[Wrench] = ()):
        """Accelerations ``ν̇ = [v̇ (world), ω̇ (base frame), θ̈]``: ``(..., 6 + n)``.

        Args: q ``(..., 7 + n)``; qd ``(..., 6 + n)``; tau ``(..., 6 + n)`` generalized forces (or ``(..., n)``
        joint torques) or None; wrenches: :class:`Wrench` es on link 0 (the base) … n.
        """
        (q, qd, tau), wrenches = self._validate([("q", q, "config"), ("qd", qd, "state"), ("tau", tau, "force")],
                                                wrenches)
        return spd_solve(self.mass_matrix(q), forcing(self, q, qd, tau, wrenches) + self._hamel_bias(q, qd))


class RigidBody(FloatingSystem):
    """One free rigid body (a satellite, a thrown object): ``q = [r, Q]`` (7), ``ν = [v (world), ω (body)]`` (6).

    Args:
        mass: kg, positive.
        inertia: ``(3, 3)`` about the COM in the body frame (kg·m²), symmetric positive definite, or ``(3,)``
            principal moments.
        gravity: ``(3,)`` world gravity (m/s²).

    ``r`` is the COM. Forward dynamics are Newton–Euler; tensors keep their autograd graph.

    Example:
        >>> body = RigidBody(2.0, [1.0, 2.0, 3.0], gravity=(0.0, 0.0, 0.0))
        >>> q = torch.tensor([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], dtype=torch.float64)  # [r, Q (wxyz)]
        >>> nu = torch.tensor([0.0, 0.0, 0.0, 1.0, 1.0, 1.0], dtype=torch.float64)     # [v, ω (body)]
        >>> [round(a, 4) for a in body.forward_dynamics(q, nu)[3:].tolist()]  # ω̇ = J⁻¹ (Jω × ω), rad/s²
        [-1.0, 1.0, -0.3333]
    """

    kind = "rigid"
    num_joints = 0

    def __init__(self, mass, inertia, gravity=(0.0, 0.0, -9.81)):
        super().__init__()
        m = param(mass, "mass", ())
        check_positive(m.reshape(1), "mass")
        J = as_tensor(inertia, dtype=m.dtype)
        if J.shape == (3,):
            J = torch.diag_embed(J)
        J = param(J, "inertia", (3, 3))
        check_inertia(J.unsqueeze(0))
        for name, t in (("mass", m), ("inertia", J), ("gravity", param(gravity, "gravity", (3,))),
                        ("_damping", torch.zeros(6, dtype=m.dtype))):
            self.register_buffer(name, t)

    def _mass_blocks(self, like):
        return self.mass.to(like).reshape(1), self.inertia.to(like).unsqueeze(0)

    def mass_matrix(self, q: torch.Tensor) -> torch.Tensor:
        """``blockdiag(m I₃, J)``: ``(..., 6, 6)`` (constant in these coordinates)."""
        q = self._check_config(q, "q")
        M = torch.block_diag(self.mass.to(q) * torch.eye(3, dtype=q.dtype, device=q.device), self.inertia.to(q))
        return M.expand(*q.shape[:-1], 6, 6)

    def kinetic_energy(self, q, qd):
        """``½ m |v|² + ½ ωᵀ J ω``: ``(...)``, J."""
        v, w = qd[..., :3], qd[..., 3:]
        Jw = w @ self.inertia.to(qd).transpose(-1, -2)
        return 0.5 * self.mass.to(qd) * (v * v).sum(-1) + 0.5 * (w * Jw).sum(-1)

    def potential_energy(self, q):
        """``-m gᵀ r``: ``(...)``, J."""
        return -self.mass.to(q) * (q[..., :3] @ self.gravity.to(q))

    def lagrangian_gradient(self, q, qd):
        """Analytic ``(∂̃L/∂q, ∂L/∂ν) = ([m g; 0], [m v; J ω])``."""
        m, g = self.mass.to(qd), self.gravity.to(qd)
        mg = (m * g).expand(*torch.broadcast_shapes(q.shape[:-1], qd.shape[:-1]), 3)
        p = torch.cat([m * qd[..., :3], qd[..., 3:] @ self.inertia.to(qd).transpose(-1, -2)], dim=-1)
        return torch.cat([mg, torch.zeros_like(mg)], dim=-1), p

    def _hamel_bias(self, q, qd):
        # Newton–Euler: [m g; -ω × J ω] (the generic autograd version is tested against this)
        gq, p = self.lagrangian_gradient(q, qd)
        return gq + torch.cat([torch.zeros_like(p[..., :3]), _cross(p[..., 3:], qd[..., 3:])], dim=-1)

    def generalized_force(self, q, wrenches: Sequence[Wrench]) -> torch.Tensor:
        """``Σ [f; Rᵀ τ + point × Rᵀ f]`` of the wrenches (all on link 0): ``(..., 6)``."""
        (q,), wrenches = self._validate([("q", q, "config")], wrenches)
        R = quat.to_matrix(q[..., 3:7])
        out = torch.zeros(*q.shape[:-1], 6, dtype=q.dtype, device=q.device)
        for w in wrenches:
            out = out + spatial_wrench_row(R, w, q)
        return out

    def forward_kinematics(self, q):
        """``(r (..., 1, 3), Q (..., 1, 4))``: COM position (world) and attitude, as a one-link chain."""
        q = self._check_config(q, "q")
        return q[..., None, :3], q[..., None, 3:7]

    def extra_repr(self) -> str:
        return f"mass={float(self.mass):.4g}"


class FloatingBaseChain(FloatingSystem):
    """A free base body carrying a :class:`~torchdyn_arm.SpatialChain` (a satellite with an arm, a legged or
    flying robot's trunk and one limb): ``q = [r, Q, θ]`` (7 + n), ``ν = [v (world), ω (base), θ̇]`` (6 + n).

    Args:
        base: the base :class:`RigidBody` (its frame is at its COM; its ``gravity`` is used for every link).
        arm: a :class:`~torchdyn_arm.SpatialChain` whose geometry is in the base frame: ``arm.base`` is the
            position of joint 1 relative to the base COM, ``arm.rotations[0]`` the mount rotation; its
            ``gravity`` is ignored.

    Links are numbered 0 (the base) … n (the arm's links), for :class:`Wrench` and the kinematics.
    Kinematics: per link ``[ṙ_i (world); ω_i (link frame)] = K(q) ν`` with ``ṙ_i = v - R [c_i]× ω + R K_v,i θ̇``
    and ``ω_i = R_iᵀ ω + K_ω,i θ̇`` (``c_i``, ``R_i``, ``K_i`` the arm's, in the base frame), i.e. the lecture
    notes' ``Ḡᵀ(q) K(q) q̇``; ``M(q) = Kᵀ M̄ K``. ``∂̃L/∂q`` (which the DEL step needs) is analytic
    (:meth:`lagrangian_gradient`); ``Ṁ ν`` of the continuous forward dynamics comes from autograd.
    """

    kind = "floating"

    def __init__(self, base: RigidBody, arm: SpatialChain):
        super().__init__()
        if not isinstance(base, RigidBody):
            raise ValueError(f"base must be a RigidBody, got {type(base).__name__}")
        if not isinstance(arm, SpatialChain):
            raise ValueError(f"arm must be a SpatialChain, got {type(arm).__name__}")
        self.base, self.arm = base, arm
        self.num_joints = arm.num_dof

    def joint_force(self, qd):
        base = torch.zeros_like(qd[..., :6])
        return torch.cat([base, self.arm.joint_force(qd[..., 6:])], dim=-1)

    @property
    def _damping(self):
        return torch.cat([torch.zeros(6, dtype=self.arm.damping.dtype, device=self.arm.damping.device),
                          self.arm.damping])

    @property
    def gravity(self) -> torch.Tensor:
        """``(3,)`` world gravity (m/s²): the base's, used for every link."""
        return self.base.gravity

    def kinematics(self, q: torch.Tensor, qd: torch.Tensor | None = None) -> Kinematics:
        """Link poses and ``K (..., n + 1, 6, 6 + n)`` (link 0 = base), ``V = K ν`` if ``qd`` is given."""
        n = self.num_joints
        kb = self.arm.kinematics(q[..., 7:])  # in the base frame
        R = quat.to_matrix(q[..., 3:7])
        r = q[..., :3]
        Rl = R.unsqueeze(-3)
        rot = torch.cat([R.unsqueeze(-3), Rl @ kb.rot], dim=-3)
        world = lambda x: r.unsqueeze(-2) + (Rl @ x.unsqueeze(-1)).squeeze(-1)
        com = torch.cat([r.unsqueeze(-2), world(kb.com)], dim=-2)
        joints = world(kb.joints)
        batch = rot.shape[:-3]
        eye = torch.eye(3, dtype=q.dtype, device=q.device).expand(*batch, n, 3, 3)
        zeros = torch.zeros(*batch, n, 3, 3, dtype=q.dtype, device=q.device)
        Kv = torch.cat([eye, -Rl @ quat.hat(kb.com), Rl @ kb.K[..., :3, :]], dim=-1)
        Kw = torch.cat([zeros, kb.rot.transpose(-1, -2), kb.K[..., 3:, :]], dim=-1)
        Kb = torch.eye(6, 6 + n, dtype=q.dtype, device=q.device).expand(*batch, 1, 6, 6 + n)
        K = torch.cat([Kb, torch.cat([Kv, Kw], dim=-2)], dim=-3)
        if qd is None:
            return Kinematics(rot, com, joints, K, None, None, None)
        V = (K @ qd.unsqueeze(-2).unsqueeze(-1)).squeeze(-1)
        return Kinematics(rot, com, joints, K, None, V, V[..., 3:])

    #: the core calls run their kernels eagerly (:mod:`torchdyn_arm.calls`); the DEL step has compiled ones
    fused = False

    def lagrangian_gradient(self, q, qd):
        """``(∂̃L/∂q, ∂L/∂ν)``, each ``(..., 6 + n)`` (no joint forces), by the chain kernels' recursion with the
        base's motion added to every link (:func:`torchdyn_arm.fused_floating.lagrangian_kernel`; the generic
        autograd version is the oracle in the tests). With ``P`` the total linear momentum (world), ``R`` the
        base attitude, ``h = Σ m_i c_i`` (``c_i`` the arm's COMs in the base frame) and ``g_b = Rᵀ g``:
        ``∂̃L/∂δr = Σ m_i g``, ``∂̃L/∂δφ = Rᵀ (P × v) + h × g_b``, ``∂L/∂θ`` the screw identity of the chain's
        recursion (:func:`torchdyn_arm.algorithms.lagrangian.dynamics_terms`) in base coordinates."""
        out = calls.run(self, fused_floating.lagrangian_kernel, (q, qd), static=(False,))
        return out[..., 0, :], out[..., 1, :]

    def _bias_terms(self, q, qd):
        """``(∂̃L/∂q, ∂L/∂ν, Ṁ ν)`` from :meth:`lagrangian_gradient`; ``Ṁ ν`` (the momentum's rate
        along ``δ = ν``, ν held) by a double vjp of the analytic momentum instead of the generic third derivative
        pass over L (faster, and equal to rounding; forward mode would be one pass, but torch's forward-mode AD
        was slower than both here)."""
        batch = torch.broadcast_shapes(q.shape[:-1], qd.shape[:-1])
        q, qd = q.expand(*batch, self.nq), qd.expand(*batch, self.nv)
        gq, p = self.lagrangian_gradient(q, qd)
        keep = torch.is_grad_enabled() and (q.requires_grad or qd.requires_grad or any(
            t.requires_grad for t in (*self.parameters(), *self.buffers())))
        with torch.enable_grad():
            d = torch.zeros_like(qd, requires_grad=True)
            pd = self.lagrangian_gradient(self.retract(q if keep else q.detach(), d), qd if keep else qd.detach())[1]
            u = torch.zeros_like(pd, requires_grad=True)
            g = torch.autograd.grad(pd, d, grad_outputs=u, create_graph=True)[0]
            Mdv = torch.autograd.grad(g, u, grad_outputs=qd if keep else qd.detach(), create_graph=keep)[0]
        return gq, p, Mdv

    def _mass_blocks(self, like):
        m = torch.cat([self.base.mass.to(like).reshape(1), self.arm.mass.to(like)])
        J = torch.cat([self.base.inertia.to(like).unsqueeze(0), self.arm.inertia.to(like)])
        return m, J

    def apply_mbar(self, X: torch.Tensor) -> torch.Tensor:
        """``M̄ X`` per link (base first) for ``X (..., n + 1, 6, c)``."""
        m, J = self._mass_blocks(X)
        return torch.cat([m[:, None, None] * X[..., :3, :], J @ X[..., 3:, :]], dim=-2)

    def mass_matrix(self, q: torch.Tensor) -> torch.Tensor:
        """``M(q)`` (``= Kᵀ M̄ K`` plus the arm's rotor inertia on its joints' diagonal), as the derivative of
        the momentum along ν (:func:`torchdyn_arm.fused_floating.mass_kernel`): ``(..., 6 + n, 6 + n)``."""
        return calls.run(self, fused_floating.mass_kernel, (self._check_config(q, "q"),))

    def kinetic_energy(self, q, qd):
        """``T = ½ νᵀ M ν = ½ νᵀ ∂L/∂ν`` (links and the arm's rotors): ``(...)``, J."""
        p = calls.run(self, fused_floating.lagrangian_kernel, (q, qd), static=(True,))
        return 0.5 * (p * qd).sum(-1)

    def potential_energy(self, q):
        """``-Σ m_i gᵀ r_i`` over the base and the links: ``(...)``, J."""
        com = self.kinematics(q).com
        m, _ = self._mass_blocks(q)
        return -(m * (com @ self.gravity.to(q))).sum(-1)

    def generalized_force(self, q, wrenches: Sequence[Wrench]) -> torch.Tensor:
        """``Σ K_lᵀ [f; R_lᵀ τ + point × R_lᵀ f]`` (Lagrange–d'Alembert): ``(..., 6 + n)``."""
        (q,), wrenches = self._validate([("q", q, "config")], wrenches)
        kin = self.kinematics(q)
        out = torch.zeros(*q.shape[:-1], self.nv, dtype=q.dtype, device=q.device)
        for w in wrenches:
            row = spatial_wrench_row(kin.rot[..., w.link, :, :], w, q)
            out = out + (kin.K[..., w.link, :, :] * row.unsqueeze(-1)).sum(-2)
        return out

    def forward_kinematics(self, q):
        """``(COM positions (..., n + 1, 3), link quaternions (..., n + 1, 4))`` in the world frame, base first."""
        q = self._check_config(q, "q")
        Q = q[..., 3:7]
        quats = torch.cat([Q.unsqueeze(-2), quat.multiply(Q.unsqueeze(-2), self.arm.link_quaternions(q[..., 7:]))],
                          dim=-2)
        return self.kinematics(q).com, quats

    def extra_repr(self) -> str:
        return f"num_joints={self.num_joints}"
