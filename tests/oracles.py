"""Independent oracles of the chains' dynamics: the Jacobian form, a different algorithm for the same quantities
as the library's recursions (the composite-rigid-body mass matrix, recursive Newton–Euler, the Lagrangian
gradient by subtree sums).

From the kinematic Jacobian ``K(q)`` and its rate ``K̇`` (the batched cumulative-sum formulation of
``oracle_kinematics.py``), with per-link rows ``V_i = K_i q̇``:

- ``M = Kᵀ M̄ K + diag(a)`` (the rotors' inertia ``a``);
- ``∂T/∂q = K̇ᵀ M̄ V - Kᵀ [0; ω × J ω]`` (the body-frame angular rows), ``∂L/∂q̇ = Kᵀ M̄ V + a q̇``;
- ``C + G = Kᵀ (M̄ K̇ q̇ + [0; ω × J ω] - [m g; 0])``; a wrench on link l contributes ``K_lᵀ Y`` with ``Y`` its
  row in K's frame (force in world axes; torque planar about z, spatial in the link frame).

:class:`JacobianForm` wraps a chain and exposes these under the chain's own method names, so that any code
written against a system (``discrete.del_residual``, ``newton.solve``) can run on the oracle.
"""

import torch
from oracle_kinematics import joint_quaternions, kinematics, turning

from torchdyn_arm import quaternion as quat
from torchdyn_arm._batch import as_tensor, spd_solve
from torchdyn_arm.chain import mass_from_blocks
from torchdyn_arm.kinematics import Kinematics


def spatial_wrench_row(rot, w, like):
    """``[f (world); R_lᵀ τ + point × R_lᵀ f (link frame)]``: the K-row form of a 3D wrench on a link with
    rotation ``rot`` (link → world), ``(..., 6)``."""
    f = as_tensor(w.force, like=like)
    rt = rot.transpose(-1, -2)
    tb = torch.zeros_like(f)
    if w.torque is not None:
        tb = tb + (rt @ as_tensor(w.torque, like=like).unsqueeze(-1)).squeeze(-1)
    if w.point is not None:
        fb = (rt @ f.unsqueeze(-1)).squeeze(-1)
        tb = tb + torch.linalg.cross(*torch.broadcast_tensors(as_tensor(w.point, like=like), fb))
    f, tb = torch.broadcast_tensors(f, tb)
    return torch.cat([f, tb], dim=-1)


def _project(K, W):
    """``Kᵀ W`` of per-link row vectors ``W (..., n, w)``: ``(..., n)``."""
    return (K * W.unsqueeze(-1)).sum((-3, -2))


class JacobianForm:
    """The Jacobian-form dynamics of ``chain`` (a :class:`~torchdyn_arm.PlanarChain` or
    :class:`~torchdyn_arm.SpatialChain`); every other attribute is the chain's."""

    def __init__(self, chain):
        self.chain = chain

    def __getattr__(self, name):
        return getattr(self.chain, name)

    def _c(self, like, t):
        return t.to(dtype=like.dtype, device=like.device)

    def _gyro(self, kin, like):
        """Per-link ``[0; ω × J ω]`` in K's row layout (zero for planar chains)."""
        if kin.omega is None:
            return torch.zeros_like(kin.V)
        w = kin.omega
        Jw = (self.chain._inertia_blocks(like) @ w.unsqueeze(-1)).squeeze(-1)
        return torch.cat([torch.zeros_like(w), torch.linalg.cross(w, Jw)], dim=-1)

    def _gravity_wrench(self, like):
        """Per-link gravity ``[m_i g; 0]``, ``(n, w)``."""
        ch = self.chain
        mg = self._c(like, ch.mass)[:, None] * self._c(like, ch.gravity)
        zeros = torch.zeros(ch.num_dof, ch.width - ch.dim, dtype=like.dtype, device=like.device)
        return torch.cat([mg, zeros], -1)

    def _wrench_row(self, kin, w, like):
        rot = kin.rot[..., w.link, :, :]
        if self.chain.dim == 3:
            return spatial_wrench_row(rot, w, like)
        f = as_tensor(w.force, like=like)
        tz = torch.zeros_like(f[..., 0]) if w.torque is None else as_tensor(w.torque, like=like)
        if w.point is not None:
            arm = (rot @ as_tensor(w.point, like=like).unsqueeze(-1)).squeeze(-1)
            tz = tz + arm[..., 0] * f[..., 1] - arm[..., 1] * f[..., 0]
        f, tz = torch.broadcast_tensors(f, tz.unsqueeze(-1))
        return torch.cat([f, tz[..., :1]], dim=-1)

    def _external(self, kin, wrenches, like):
        out = None
        for w in wrenches:
            g = (kin.K[..., w.link, :, :] * self._wrench_row(kin, w, like).unsqueeze(-1)).sum(-2)
            out = g if out is None else out + g
        return out

    def _bias(self, kin, qd, like):
        acc = self.chain.apply_mbar(kin.Kdot @ qd.unsqueeze(-2).unsqueeze(-1)).squeeze(-1)
        return _project(kin.K, acc + self._gyro(kin, like) - self._gravity_wrench(like))

    def _mass(self, K):
        return mass_from_blocks(K, self.chain.apply_mbar(K)) + torch.diag(self._c(K, self.chain.armature))

    # -- the chain's calls --------------------------------------------------------------------------------------

    def kinematics(self, q, qd=None, jacobian=True):
        return kinematics(self.chain, q, qd, jacobian)

    def mass_matrix(self, q):
        return self._mass(kinematics(self.chain, q).K)

    def kinematic_jacobian(self, q):
        K = kinematics(self.chain, q).K
        return K.reshape(*K.shape[:-3], -1, K.shape[-1])

    def joint_positions(self, q):
        return kinematics(self.chain, q, jacobian=False).joints

    def lagrangian_gradient(self, q, qd):
        kin = kinematics(self.chain, q, qd)
        mv = self.chain.apply_mbar(kin.V.unsqueeze(-1)).squeeze(-1)  # M̄ V
        dT = _project(kin.Kdot, mv) - _project(kin.K, self._gyro(kin, q))
        rotors = self._c(qd, self.chain.armature) * qd
        return dT + _project(kin.K, self._gravity_wrench(q)), _project(kin.K, mv) + rotors

    def kinetic_energy(self, q, qd):
        V = kinematics(self.chain, q, qd).V
        rotors = 0.5 * (self._c(qd, self.chain.armature) * qd * qd).sum(-1)
        return 0.5 * (V * self.chain.apply_mbar(V.unsqueeze(-1)).squeeze(-1)).sum((-1, -2)) + rotors

    def potential_energy(self, q):
        com = kinematics(self.chain, q, jacobian=False).com
        return -(self._c(q, self.chain.mass) * (com @ self._c(q, self.chain.gravity))).sum(-1)

    def energy(self, q, qd):
        return self.kinetic_energy(q, qd) + self.potential_energy(q)

    def gravity_forces(self, q):
        return -_project(kinematics(self.chain, q).K, self._gravity_wrench(q))

    def bias_forces(self, q, qd):
        return self._bias(kinematics(self.chain, q, qd), qd, q)

    def generalized_force(self, q, wrenches):
        out = self._external(kinematics(self.chain, q), wrenches, q)
        return torch.zeros_like(q) if out is None else out.expand(*torch.broadcast_shapes(out.shape, q.shape))

    def forward_dynamics(self, q, qd, tau=None, wrenches=()):
        kin = kinematics(self.chain, q, qd)
        rhs = (0.0 if tau is None else tau) - self._bias(kin, qd, q) + self.chain.joint_force(qd)
        ext = self._external(kin, wrenches, q)
        return spd_solve(self._mass(kin.K), rhs if ext is None else rhs + ext)

    def inverse_dynamics(self, q, qd, qdd, wrenches=()):
        kin = kinematics(self.chain, q, qd)
        tau = (self._mass(kin.K) @ qdd.unsqueeze(-1)).squeeze(-1) + self._bias(kin, qd, q) - self.chain.joint_force(qd)
        ext = self._external(kin, wrenches, q)
        return tau if ext is None else tau - ext

    def forward_kinematics(self, q):
        kin = kinematics(self.chain, q, jacobian=False)
        turns = turning(q, self.chain._slides(q))
        if self.chain.dim == 3:
            return kin.com, joint_quaternions(turns, self._c(q, self.chain.axes), self._c(q, self.chain.rotations))
        return kin.com, torch.cumsum(turns, dim=-1)


class FloatingJacobianForm:
    """The Jacobian-form dynamics of a :class:`~torchdyn_arm.FloatingBaseChain`: ``M = Kᵀ M̄ K + diag(0, a)``
    from its own ``kinematics`` (``K (..., n + 1, 6, 6 + n)``, the base first, composed in tensors from the arm's
    cumulative-sum kinematics), ``T = ½ Σ V_iᵀ M̄_i V_i +
    ½ Σ a_j θ̇_j²``, and the Lagrangian gradient and Hamel bias terms by autograd of that ``L`` along the
    tangent increments (``FloatingSystem``'s generic code); every other attribute is the system's."""

    def __init__(self, system):
        self.system = system

    def __getattr__(self, name):
        return getattr(self.system, name)

    def kinematics(self, q, qd=None):
        """Link poses, ``K`` and ``V = K ν`` composed in tensors from the arm's cumulative-sum kinematics (base
        frame): ``ṙ_i = v - R [c_i]× ω + R K_v,i θ̇``, ``ω_i = R_iᵀ ω + K_ω,i θ̇``."""
        n = self.system.num_joints
        kb = kinematics(self.system.arm, q[..., 7:])  # in the base frame
        R = quat.to_matrix(q[..., 3:7])
        r = q[..., :3]
        Rl = R.unsqueeze(-3)
        rot = torch.cat([R.unsqueeze(-3), Rl @ kb.rot], dim=-3)
        world = lambda x: r.unsqueeze(-2) + (Rl @ x.unsqueeze(-1)).squeeze(-1)
        com = torch.cat([r.unsqueeze(-2), world(kb.com)], dim=-2)
        batch = rot.shape[:-3]
        eye = torch.eye(3, dtype=q.dtype, device=q.device).expand(*batch, n, 3, 3)
        zeros = torch.zeros(*batch, n, 3, 3, dtype=q.dtype, device=q.device)
        Kv = torch.cat([eye, -Rl @ quat.hat(kb.com), Rl @ kb.K[..., :3, :]], dim=-1)
        Kw = torch.cat([zeros, kb.rot.transpose(-1, -2), kb.K[..., 3:, :]], dim=-1)
        Kb = torch.eye(6, 6 + n, dtype=q.dtype, device=q.device).expand(*batch, 1, 6, 6 + n)
        K = torch.cat([Kb, torch.cat([Kv, Kw], dim=-2)], dim=-3)
        V = None if qd is None else (K @ qd.unsqueeze(-2).unsqueeze(-1)).squeeze(-1)
        return Kinematics(rot, com, world(kb.joints), K, None, V, None if V is None else V[..., 3:])

    def _rotors(self, like):
        a = self.system.arm.armature.to(like)
        return torch.cat([torch.zeros(6, dtype=like.dtype, device=like.device), a])

    def mass_matrix(self, q):
        K = self.kinematics(q).K
        return mass_from_blocks(K, self.system.apply_mbar(K)) + torch.diag(self._rotors(q))

    def kinetic_energy(self, q, qd):
        V = self.kinematics(q, qd).V
        rotors = 0.5 * (self._rotors(qd) * qd * qd).sum(-1)
        return 0.5 * (V * self.system.apply_mbar(V.unsqueeze(-1)).squeeze(-1)).sum((-1, -2)) + rotors

    def lagrangian(self, q, qd):
        return self.kinetic_energy(q, qd) - self.system.potential_energy(q)

    def generalized_force(self, q, wrenches):
        """``Σ K_lᵀ [f; R_lᵀ τ + point × R_lᵀ f]`` from the oracle's ``K`` and each link's rotation."""
        kin = self.kinematics(q)
        out = torch.zeros(*q.shape[:-1], self.system.nv, dtype=q.dtype, device=q.device)
        for w in wrenches:
            row = spatial_wrench_row(kin.rot[..., w.link, :, :], w, q)
            out = out + (kin.K[..., w.link, :, :] * row.unsqueeze(-1)).sum(-2)
        return out

    def lagrangian_gradient(self, q, qd):
        from torchdyn_arm.floating import FloatingSystem

        return FloatingSystem._autograd_terms(self, q, qd, bias=False)

    def _bias_terms(self, q, qd):
        from torchdyn_arm.floating import FloatingSystem

        return FloatingSystem._autograd_terms(self, q, qd, bias=True)
