"""Fused kernels: the chain's dynamics and the DEL step as straight-line elementwise code, generated from the
chain's structure at trace time, for inductor to fuse into a few loops over the batch (compiled ahead of time
by :mod:`torchdyn_arm.aot`).

Why a second formulation of the same physics: the general code (``chain.py``, ``kinematics.py``) works on
``(..., n, w, n)`` blocks, batched matmuls, cumsum and ``linalg`` solves; each is a separate ATen call that
inductor cannot fuse, so a step costs dozens of passes over memory (and the finite-difference Newton Jacobian
multiplies the batch by 2n + 1). Here every quantity is a tuple of ``(B,)`` tensors (one per scalar entry),
the loops over links, joints and matrix entries are Python loops unrolled while tracing, and the tiny linear
solves are unrolled eliminations, so the traced graph is purely elementwise. The general code stays the
oracle: ``tests/test_fused.py`` holds fused = eager to ~1e-12 on random planar and spatial chains.

The formulation is O(n) recursive (screw theory, world frame). With ``ξ_j`` the screw of joint j (axis ``z_j``
through ``p_j``) and ``h_i`` the spatial momentum of link i (linear ``m_i ṙ_i``, angular ``R_i J_i ω_i`` about
its COM), summed over the subtree ``i ≥ j`` into the linear momentum ``P_j`` and the angular momentum ``Λ_j``
about ``p_j``:

- ``∂L/∂q̇_j = z_j · Λ_j`` (= (M q̇)_j);
- ``∂T/∂q_j = ż_j · Λ_j + (ṗ_j × z_j) · P_j`` (from ``∂T/∂q_j = Σ_{i≥j} h_iᵀ [V_j, ξ_j]``; planar: ``-ṗ_j × P_j``);
- generalized forces (gravity, external forces at points, pure torques): ``z_j · N_j`` with ``N_j`` the moment
  about ``p_j`` of all forces on the subtree.

The exact Newton Jacobian of the DEL residual comes from forward-mode differentiation of that code by
:class:`Dual` numbers carrying the ``n`` directional derivatives along ``q_{k+1}`` (no finite differences,
no second copy of the formulas): one pass gives the residual and its Jacobian.

Public entry points are internal to the library (``VariationalIntegrator``, the environments); nothing here is
part of the documented API, and every input is validated before it reaches this module.
"""

from __future__ import annotations

import sys
import weakref
from typing import NamedTuple

import torch

from . import quaternion as quat
from .aot import call, compile_enabled

__all__ = ["Dual", "Structure", "structure_of", "kernel_params", "wrench_values", "dynamics_terms", "mass_matrix",
           "inverse_dynamics", "forward_dynamics", "solve", "del_step", "del_jacobian", "del_adjoint",
           "energy_and_tip", "velocity", "rk4_step",
           "step_kernel", "jacobian_kernel", "adjoint_kernel", "rk4_kernel", "velocity_kernel", "call",
           "compile_enabled", "trace_size", "DEFAULT_TRACE_BUDGET", "worth_compiling", "flat_wrench", "split",
           "step_size", "warm_kernel", "newton_kernel", "chord_kernel", "dense_jacobian_kernel",
           "del_step_call", "split_step", "CHORD_FACTOR", "NEWTON", "warm_start", "del_jacobian_call"]


# --------------------------------------------------------------------------------------------------------------
# forward-mode dual numbers over batched tensors


class Dual:
    """``v + Σ_j ε_j t_j``: a value ``v`` (a tensor of the batch shape, or 0-d for a parameter) and ``k``
    directional derivatives ``t`` (a tuple; an entry is a tensor, a Python number, or None for zero; ``t`` None:
    no tangents), with ``ε_i ε_j = 0``.

    Every scalar in the kernels is a Dual (plain values have ``t = None``), so the same code computes values
    alone or values with exact derivatives. Tangents are separate tensors of the batch shape, not a stacked
    ``(k, B)`` tensor, so that every op of the traced graph has the same iteration space and inductor fuses them
    into one loop (measured 3.8x faster than one stacked (1 + k, B) tensor on the double pendulum at batch
    65536); zero entries (a joint's angle does not depend on the joints after it) are skipped at trace time.
    (Inside these methods a tensor is never the left operand of an operator with a Dual: dynamo cannot trace
    that reflected dispatch.)
    """

    __slots__ = ("v", "t")

    def __init__(self, v, t=None):
        self.v, self.t = v, t

    def __add__(self, o):
        if not isinstance(o, Dual):
            return Dual(self.v + o, self.t)
        return Dual(self.v + o.v, _tadd(self.t, o.t))

    __radd__ = __add__

    def __sub__(self, o):
        if not isinstance(o, Dual):
            return Dual(self.v - o, self.t)
        return Dual(self.v - o.v, _tadd(self.t, _tscale(o.t, -1.0)))

    def __rsub__(self, o):
        return Dual(o - self.v, _tscale(self.t, -1.0))

    def __neg__(self):
        return Dual(-self.v, _tscale(self.t, -1.0))

    def __mul__(self, o):
        if not isinstance(o, Dual):
            return Dual(self.v * o, _tscale(self.t, o))
        return Dual(self.v * o.v, _tadd(_tscale(self.t, o.v), _tscale(o.t, self.v)))

    __rmul__ = __mul__

    def __truediv__(self, o):
        if isinstance(o, Dual):
            raise TypeError("division by a Dual is not used by the kernels")
        return Dual(self.v / o, _tscale(self.t, 1.0 / o))

    def tangent(self, j: int):
        """The j-th directional derivative as a tensor of the value's shape."""
        x = None if self.t is None else self.t[j]
        if x is None:
            return torch.zeros_like(self.v)
        return x if isinstance(x, torch.Tensor) else torch.full_like(self.v, x)


def _tadd(a, b):
    if a is None:
        return b
    if b is None:
        return a
    return tuple(y if x is None else x if y is None else x + y for x, y in zip(a, b, strict=True))


def _tscale(a, s):
    if a is None:
        return None
    return tuple(None if x is None else x * s for x in a)


def _sin(x):
    return Dual(torch.sin(x.v), _tscale(x.t, torch.cos(x.v)))


def _cos(x):
    return Dual(torch.cos(x.v), _tscale(x.t, -torch.sin(x.v)))


# small vector algebra on tuples of scalars (tensors or Duals)


def _add(a, b):
    return tuple(x + y for x, y in zip(a, b, strict=True))


def _sub(a, b):
    return tuple(x - y for x, y in zip(a, b, strict=True))


def _scale(s, a):
    return tuple(s * x for x in a)


def _dot(a, b):
    out = a[0] * b[0]
    for x, y in zip(a[1:], b[1:], strict=True):
        out = out + x * y
    return out


def _cross(a, b):
    """3D cross product; planar (2D) vectors give the scalar z component."""
    if len(a) == 2:
        return a[0] * b[1] - a[1] * b[0]
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _perp(a):
    """``e_z × a`` for planar vectors."""
    return (-a[1], a[0])


def _matvec(R, x):
    """``R x`` for ``R`` a 3×3 tuple of rows."""
    return tuple(_dot(row, x) for row in R)


def _tmatvec(R, x):
    """``Rᵀ x``."""
    return tuple(R[0][c] * x[0] + R[1][c] * x[1] + R[2][c] * x[2] for c in range(3))


def _matmul(A, B):
    return tuple(tuple(A[r][0] * B[0][c] + A[r][1] * B[1][c] + A[r][2] * B[2][c] for c in range(3)) for r in range(3))


def _qmul(a, b):
    """Hamilton product of wxyz quaternions given as 4-tuples of scalars."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def solve(A, b):
    """``A⁻¹ b`` for a small ``A`` (list of rows of ``(B,)`` tensors) by Gaussian elimination unrolled for the
    static size, without pivoting: the systems here are mass matrices (SPD) and DEL Jacobians ``≈ -M/h``
    (definite for the step sizes the integrator converges at). A zero pivot gives a non-finite sample, which
    the caller flags and re-solves with the pivoting solver."""
    n = len(b)
    A = [list(r) for r in A]
    x = list(b)
    for k in range(n):
        inv = 1.0 / A[k][k]
        for i in range(k + 1, n):
            f = A[i][k] * inv
            for j in range(k + 1, n):
                A[i][j] = A[i][j] - f * A[k][j]
            x[i] = x[i] - f * x[k]
    out = [None] * n
    for i in reversed(range(n)):
        s = x[i]
        for j in range(i + 1, n):
            s = s - A[i][j] * out[j]
        out[i] = s / A[i][i]
    return out


# --------------------------------------------------------------------------------------------------------------
# structure and parameters


class Structure(NamedTuple):
    """Static description of a chain and its forcing: everything the trace unrolls over (hashable)."""

    kind: str  # "planar" | "spatial"
    n: int
    wrenches: tuple  # per wrench: (link, has_torque, has_point)
    has_tau: bool


def structure_of(chain, wrenches=(), tau=None) -> Structure:
    """The static structure of a fixed-base chain (kind "planar" / "spatial", n joints) or of a free rigid body
    (kind "rigid", n = 6 velocity coordinates; :mod:`torchdyn_arm.fused_rigid`) with its forcing."""
    if hasattr(chain, "arm"):  # a floating base carrying a chain: n counts the chain's joints
        return Structure("floating", chain.num_joints, tuple((w.link, w.torque is not None, w.point is not None)
                                                             for w in wrenches), tau is not None)
    kind = "rigid" if not hasattr(chain, "a") else "planar" if chain.dim == 2 else "spatial"
    return Structure(kind, chain.num_dof, tuple((w.link, w.torque is not None, w.point is not None)
                                                  for w in wrenches), tau is not None)


def trace_size(st: Structure) -> int:
    """A rough count of the scalar ops one traced one-kernel DEL step holds (six passes over the chain, each
    carrying up to n tangents): compile time grows with it. Measured on 2 cores, cold cache: the double
    pendulum step (~1.4k) compiles in 20-50 s; one Newton iteration of a 3-link spatial chain (~9k) in 177 s."""
    if st.kind == "rigid":  # three attitude unknowns: a few hundred ops per iteration
        return 1000 + 200 * len(st.wrenches)
    per_link = 40 if st.kind == "planar" else 250
    n = st.n + 6 if st.kind == "floating" else st.n
    return 6 * n * (n + 1) * per_link + 200 * len(st.wrenches)


def split(st: Structure) -> bool:
    """Whether the DEL step of ``st`` runs as several kernels (:func:`del_step_call`): chains whose one-kernel
    step, without wrenches, exceeds :data:`DEFAULT_TRACE_BUDGET` (spatial chains from 2 links, planar from 4;
    a property of the chain, so that adding a wrench does not change the path)."""
    return st.kind != "rigid" and trace_size(st._replace(wrenches=())) > DEFAULT_TRACE_BUDGET


def step_size(st: Structure) -> int:
    """:func:`trace_size` of the largest kernel of the DEL step as it runs: the one kernel, or for a split
    structure the Newton iteration (one residual pass with one tangent, ~3 value passes). Measured cold: 3-link
    spatial (~2.3k) 44 s, 7-link (~5.3k) 132 s."""
    if not split(st):
        return trace_size(st)
    base = 400 if st.kind == "floating" else 0  # the base's attitude, momenta and pullback
    return 3 * (st.n * (40 if st.kind == "planar" else 250) + base) + 200 * len(st.wrenches)


# above this, ``compile=None`` keeps the general code (a compile would take minutes); ``compile=True`` forces it
DEFAULT_TRACE_BUDGET = 3200


_PARAMS_CACHE: dict = {}
# the tensors a chain's kernel parameters derive from (a parametrized one is read through its property)
_RIGID_NAMES = ("mass", "inertia", "gravity")
_CHAIN_NAMES = {2: ("a", "b", "mass", "inertia", "gravity", "base", "damping"),
                3: ("a", "b", "mass", "inertia", "gravity", "base", "damping", "axes", "rotations")}


def kernel_params(chain, like: torch.Tensor, build=None) -> tuple:
    """``build(chain, like)`` (default :func:`_kernel_params`), cached per chain, builder, dtype and device while
    the chain's tensors are unchanged (same storage, same in-place version): at batch 1 rebuilding them was a
    fifth of a step's time."""
    if build is None:
        from .fused_floating import floating_params
        from .fused_rigid import rigid_params

        build = _kernel_params if hasattr(chain, "a") else floating_params if hasattr(chain, "arm") else rigid_params
    tensors = _source_tensors(chain)
    key = (like.dtype, like.device, [(t.data_ptr(), t._version) for t in tensors])
    hit = _PARAMS_CACHE.get((id(chain), build))
    if hit is None or hit[0]() is not chain or hit[1] != key:  # the weakref: ids are reused after a chain dies
        hit = (weakref.ref(chain), key, build(chain, like))
        _PARAMS_CACHE[(id(chain), build)] = hit
    return hit[2]


def _source_tensors(chain) -> list:
    """The tensors a system's kernel parameters derive from (a floating base: its base's, then its arm's)."""
    if hasattr(chain, "arm"):
        return _source_tensors(chain.base) + _source_tensors(chain.arm)
    names = (_RIGID_NAMES if not hasattr(chain, "a") else _CHAIN_NAMES[chain.dim])
    own = chain._parameters, chain._buffers  # direct: nn.Module.__getattr__ was ~5 µs of a batch-1 step
    return [own[0][k] if k in own[0] else own[1][k] if k in own[1] else getattr(chain, k) for k in names]


def _kernel_params(chain, like: torch.Tensor, detach: bool = True) -> tuple:
    """The chain's parameters as tensors in ``like``'s dtype/device, in the layout the kernels index.

    Planar: ``(a, b, mass, inertia, gravity, base, damping)``. Spatial: the joint factor
    ``F_i S_i(q) = E0_i + sin q E1_i + cos q E2_i`` (``E0 = F (I + S²)``, ``E1 = F S``, ``E2 = -F S²`` with
    ``S = [s_i]×``), then ``(axes, a, b, mass, inertia, gravity, base, damping)``.
    """
    c = lambda t: (t.detach() if detach else t).to(dtype=like.dtype, device=like.device)
    if chain.dim == 2:
        return tuple(c(t) for t in (chain.a, chain.b, chain.mass, chain.inertia, chain.gravity, chain.base,
                                    chain.damping))
    s = c(chain.axes)
    S = torch.zeros(*s.shape[:-1], 3, 3, dtype=s.dtype, device=s.device)
    S[..., 0, 1], S[..., 0, 2], S[..., 1, 2] = -s[..., 2], s[..., 1], -s[..., 0]
    S = S - S.transpose(-1, -2)
    F = quat.to_matrix(c(chain.rotations))
    S2 = S @ S
    E0 = F @ (torch.eye(3, dtype=s.dtype, device=s.device) + S2)
    return (E0, F @ S, -(F @ S2), s) + tuple(c(t) for t in (chain.a, chain.b, chain.mass, chain.inertia,
                                                            chain.gravity, chain.base, chain.damping))


def flat_wrench(w, batch: tuple):
    """``w`` with each batched field broadcast to ``batch`` and flattened to ``(B, ...)`` (a planar torque is a
    scalar per sample, ``(B,)``); unbatched fields stay as given. Shared by the kernels' column layout and the
    integrator's per-sample fallback."""
    planar = w.force.shape[-1] == 2
    out = []
    for t, scalar in ((w.force, False), (w.torque, planar), (w.point, False)):
        if t is not None and t.dim() > (0 if scalar else 1):
            tail = () if scalar else t.shape[-1:]
            t = t.expand(*batch, *tail).reshape(-1, *tail)
        out.append(t)
    return type(w)(w.link, *out)


def wrench_values(wrenches, batch: tuple, like: torch.Tensor) -> tuple:
    """The tensors of validated wrenches in :class:`Structure` order (force, [torque], [point]), in column
    layout for a step over ``batch`` flattened to B: ``(d, B)`` (planar torque ``(B,)``) for a batched tensor,
    ``(d,)`` (planar torque 0-d) for an unbatched one, which broadcasts in the kernel."""
    out = []
    for w in wrenches:
        f = flat_wrench(w, batch)
        for given, flat in zip((w.force, w.torque, w.point), (f.force, f.torque, f.point), strict=True):
            if flat is None:
                continue
            t = torch.as_tensor(flat, dtype=like.dtype, device=like.device)
            out.append(t if flat is given else t.movedim(0, -1).contiguous())  # batched: (B, d) -> (d, B)
    return tuple(out)


# --------------------------------------------------------------------------------------------------------------
# the physics


def _entries(x, d: int):
    """A column-layout ``(d, *batch)`` tensor as a tuple of its ``d`` rows, each a tangent-free :class:`Dual`
    (a tuple of Duals passes through: values already computed in the kernel, e.g. rotated wrench forces)."""
    if isinstance(x, tuple):
        return x
    return tuple(Dual(x[i]) for i in range(d))


def _tree(t: torch.Tensor, dims: int, slots=None):
    """The leading ``dims`` dims of a parameter tensor as nested tuples of (0-d) Duals; with ``slots = (counter,
    k)`` each gets the next unit tangent of ``k`` (the adjoint's parameter directions)."""
    if dims == 0:
        if slots is None:
            return Dual(t)
        i = next(slots[0])
        return Dual(t, tuple(1.0 if j == i else None for j in range(slots[1])))
    return tuple(_tree(t[i], dims - 1, slots) for i in range(t.shape[0]))


class _Params(NamedTuple):
    a: tuple  # (n, d)
    b: tuple  # (n, d)
    mass: tuple  # (n,)
    inertia: tuple  # planar (n,), spatial (n, 3, 3)
    gravity: tuple  # (d,)
    base: tuple  # (d,)
    damping: tuple  # (n,)
    E: tuple  # spatial joint factors (E0, E1, E2), each (n, 3, 3); planar ()
    axes: tuple  # spatial (n, 3); planar ()


def _unpack(st: Structure, P: tuple, slots=None) -> _Params:
    """``P`` (:func:`kernel_params`) as Duals; ``slots``: seed every scalar with a unit tangent, in the order of
    ``P``'s tensors and their entries (see :func:`_tree`). An already unpacked ``_Params`` passes through."""
    if isinstance(P, _Params):
        return P
    T = lambda t, d: _tree(t, d, slots)
    if st.kind == "planar":
        a, b, m, J, g, base, dmp = P
        return _Params(T(a, 2), T(b, 2), T(m, 1), T(J, 1), T(g, 1), T(base, 1), T(dmp, 1), (), ())
    E0, E1, E2, axes, a, b, m, J, g, base, dmp = P
    E = (T(E0, 3), T(E1, 3), T(E2, 3))
    axes = T(axes, 2)
    a, b, m, J, g, base, dmp = T(a, 2), T(b, 2), T(m, 1), T(J, 3), T(g, 1), T(base, 1), T(dmp, 1)
    return _Params(a, b, m, J, g, base, dmp, E, axes)


class _Kin(NamedTuple):
    """Per-link results of the forward recursion (world frame): joint points p_i and their velocities ṗ_i
    (None for the fixed base joint), COMs r_i and ṙ_i, angular velocities (planar θ̇_i, spatial Ω_i),
    rotations (planar (cos θ, sin θ), spatial 3×3 rows), world joint axes z_i and ż_i (spatial; ż_1 None),
    and the tip point. Without velocities, pd, rd, w (spatial), zd are None entries."""

    p: list
    pd: list
    r: list
    rd: list
    w: list
    rot: list
    z: list
    zd: list
    tip: tuple


def _kinematics(st: Structure, K: _Params, q, v=None) -> _Kin:
    """The forward recursion at ``q`` (n Duals); without ``v`` the velocity entries are None."""
    n = st.n
    out = _Kin([], [], [], [], [], [], [], [], None)
    p, pd = K.base, None
    if st.kind == "planar":
        th = w = None
        for i in range(n):
            th = q[i] if th is None else th + q[i]
            c, s = _cos(th), _sin(th)
            ab = _add(K.a[i], K.b[i])
            ra = (c * K.a[i][0] - s * K.a[i][1], s * K.a[i][0] + c * K.a[i][1])
            rab = (c * ab[0] - s * ab[1], s * ab[0] + c * ab[1])
            rd = wrab = None
            if v is not None:
                w = v[i] if w is None else w + v[i]
                wra, wrab = _scale(w, _perp(ra)), _scale(w, _perp(rab))
                rd = wra if pd is None else _add(pd, wra)
            for lst, x in zip(out[:6], (p, pd, _add(p, ra), rd, w, (c, s)), strict=True):
                lst.append(x)
            p = _add(p, rab)
            if v is not None:
                pd = wrab if pd is None else _add(pd, wrab)
        return out._replace(tip=p)
    E0, E1, E2 = K.E
    R = Om = None
    for i in range(n):
        c, s = _cos(q[i]), _sin(q[i])
        E = tuple(tuple(E0[i][r][k] + s * E1[i][r][k] + c * E2[i][r][k] for k in range(3)) for r in range(3))
        R = E if R is None else _matmul(R, E)  # R_i = R_{i-1} F_i S_i(q_i)
        z = _matvec(R, K.axes[i])
        ra, rab = _matvec(R, K.a[i]), _matvec(R, _add(K.a[i], K.b[i]))
        zd = rd = None
        if v is not None:
            zd = None if Om is None else _cross(Om, z)  # z_i turns with link i-1
            Om = _scale(v[i], z) if Om is None else _add(Om, _scale(v[i], z))
            rd = _cross(Om, ra) if pd is None else _add(pd, _cross(Om, ra))
        for lst, x in zip(out[:8], (p, pd, _add(p, ra), rd, Om, R, z, zd), strict=True):
            lst.append(x)
        p = _add(p, rab)
        if v is not None:
            pd = _cross(Om, rab) if pd is None else _add(pd, _cross(Om, rab))
    return out._replace(tip=p)


def _link_point(st: Structure, kin: _Kin, link: int, point):
    """World position of ``point`` (link frame, offset from the COM; None: the COM) on ``link``."""
    r, R = kin.r[link], kin.rot[link]
    if point is None:
        return r
    if st.kind == "planar":
        c, s = R
        return (r[0] + c * point[0] - s * point[1], r[1] + s * point[0] + c * point[1])
    return _add(r, _matvec(R, point))


def _loads(st: Structure, K: _Params, kin: _Kin, wv, gravity: bool = True) -> list:
    """Per link, the forces acting on it: ``(world point, world force, world torque or None)``: gravity at the
    COM (unless ``gravity=False``), then the wrenches (``wv``: tensors in :class:`Structure` order)."""
    d = 2 if st.kind == "planar" else 3
    loads = [[(kin.r[i], _scale(K.mass[i], K.gravity), None)] if gravity else [] for i in range(st.n)]
    k = 0
    for link, has_torque, has_point in st.wrenches:
        f = _entries(wv[k], d)
        k += 1
        t = pt = None
        if has_torque:
            t = Dual(wv[k]) if d == 2 else _entries(wv[k], 3)
            k += 1
        if has_point:
            pt = _entries(wv[k], d)
            k += 1
        loads[link].append((_link_point(st, kin, link, pt), f, t))
    return loads


def dynamics_terms(st: Structure, P, q, v, tau=None, wv=(), momentum_only: bool = False, gravity: bool = True,
                   damping: bool = True, kin=None, totals: bool = False):
    """``(A, B)`` with ``A = ∂L/∂q + F`` (``F = τ + Σ Yᵀ F_ext - D q̇``) and ``B = ∂L/∂q̇ = M q̇``, lists of n
    :class:`Dual`. ``P``: :func:`kernel_params`; ``q``, ``v``: sequences of n Duals; ``tau``: ``(..., n)``
    tensor or None; ``wv``: :func:`wrench_values`. ``momentum_only`` computes B alone (A is None);
    ``gravity=False`` / ``damping=False`` leave those terms out of A; ``v`` None: a body at rest, A is the
    generalized force alone (no velocity terms; B is None). ``kin``: the kinematics to use instead of
    :func:`_kinematics` (a moving base's, :mod:`torchdyn_arm.fused_floating`); ``totals``: also return the
    chain's whole linear momentum and its angular momentum about the first joint, ``(A, B, P, Λ)``."""
    n, planar = st.n, st.kind == "planar"
    K = _unpack(st, P)
    if kin is None:
        kin = _kinematics(st, K, q, v)
    still = v is None  # no velocity: A holds the generalized forces alone, B is None
    if still:
        mom = ang = None
    else:
        mom = [_scale(K.mass[i], kin.rd[i]) for i in range(n)]  # linear momenta m_i ṙ_i
    if still or planar:
        ang = None if still else [K.inertia[i] * kin.w[i] for i in range(n)]  # J_i θ̇_i
    else:  # R_i J_i R_iᵀ Ω_i
        ang = []
        for i in range(n):
            R, wb = kin.rot[i], _tmatvec(kin.rot[i], kin.w[i])
            ang.append(_matvec(R, tuple(_dot(K.inertia[i][r], wb) for r in range(3))))
    loads = None if momentum_only else _loads(st, K, kin, wv, gravity)
    A, B = [None] * n, [None] * n
    Psum = Lam = Fsum = N = None  # subtree sums: momentum, angular momentum about p_j, force, moment about p_j
    for j in reversed(range(n)):
        pj = kin.p[j]
        if j < n - 1:  # move the moments of the subtree beyond joint j+1 from p_{j+1} to p_j
            arm = _sub(kin.p[j + 1], pj)
            if not still:
                Lam = _add_any(Lam, _cross(arm, Psum))
            if not momentum_only and Fsum is not None:
                N = _add_any(N, _cross(arm, Fsum))
        if not still:
            Lam = _add_any(Lam, _add_any(_cross(_sub(kin.r[j], pj), mom[j]), ang[j]))
            Psum = mom[j] if Psum is None else _add(Psum, mom[j])
            B[j] = Lam if planar else _dot(kin.z[j], Lam)
        if momentum_only:
            continue
        for x, f, t in loads[j]:
            N = _add_any(N, _add_any(_cross(_sub(x, pj), f), t))
            Fsum = f if Fsum is None else _add(Fsum, f)
        pd = kin.pd[j]
        if planar:  # ∂T/∂q_j = -ṗ_j × P_j
            a = N if pd is None else _add_any(N, -_cross(pd, Psum))
        else:  # ∂T/∂q_j = ż_j · Λ_j + (ṗ_j × z_j) · P_j
            z = kin.z[j]
            a = None if N is None else _dot(z, N)
            if pd is not None:
                a = _add_any(a, _dot(_cross(pd, z), Psum))
            if kin.zd[j] is not None:
                a = _add_any(a, _dot(kin.zd[j], Lam))
        if damping and not still:
            a = _add_any(a, -(K.damping[j] * v[j]))
        if tau is not None:
            a = _add_any(a, Dual(tau[j]))
        A[j] = Dual(torch.zeros_like(kin.r[j][0].v)) if a is None else a
    out = (None if momentum_only else A), (None if still else B)
    return (*out, Psum, Lam) if totals else out


def _add_any(x, y):
    """``x + y`` where either may be None (nothing yet); scalars or tuples."""
    if x is None:
        return y
    if y is None:
        return x
    return _add(x, y) if isinstance(x, tuple) else x + y


def _seed(x, k: int):
    """Duals of ``x`` (n tensors) with unit tangents ``e_i`` in ``k = n`` slots."""
    return [Dual(xi, tuple(1.0 if j == i else None for j in range(k))) for i, xi in enumerate(x)]


def mass_matrix(st: Structure, P, q):
    """``M(q)`` as a list of rows of tensors by the composite-rigid-body algorithm in the world frame, about
    the base point ``o`` (``q``: n tangent-free Duals).

    With the subtree of link i lumped into one body (mass ``m``, first moment ``h = Σ m_k (r_k - o)``,
    rotational inertia ``I = Σ R_k J_k R_kᵀ + m_k [r_k - o]×ᵀ[r_k - o]×`` about ``o``), the momentum it gets
    from joint i's unit twist (angular ``z_i``, velocity of the point ``o`` ``u_i = (p_i - o) × z_i``) is
    ``P = m u_i + z_i × h`` and ``L = I z_i + h × u_i``; ``M_ij = z_j · L + u_j · P`` for ``j ≤ i``.
    O(n²) dot products: measured 1.9x faster than the n forward-mode tangents of ``B = M q̇`` it replaced (7-link
    spatial chain, batch 65536), with a third of the trace."""
    n, planar = st.n, st.kind == "planar"
    K = _unpack(st, P)
    kin = _kinematics(st, K, q)
    rel = lambda x: _sub(x, K.base)
    z, u = [], []
    for j in range(n):
        pj = rel(kin.p[j])
        if planar:  # z = e_z (scalar 1), u = e_z × (o - p) = (p_y, -p_x)
            z.append(None)
            u.append((pj[1], -pj[0]))
        else:
            z.append(kin.z[j])
            u.append(_cross(pj, kin.z[j]))
    M = [[None] * n for _ in range(n)]
    m = h = inertia = None
    for i in reversed(range(n)):
        r, mi = rel(kin.r[i]), K.mass[i]
        if planar:
            Ii = K.inertia[i] + mi * _dot(r, r)
        else:
            R = kin.rot[i]
            RJ = _matmul(R, K.inertia[i])
            Iw = [[_dot(RJ[a], R[b]) for b in range(3)] for a in range(3)]  # R J Rᵀ
            rr = _dot(r, r)
            Ii = [[Iw[a][b] + mi * ((rr if a == b else 0.0) - r[a] * r[b]) for b in range(3)]
                  for a in range(3)]
        hi = _scale(mi, r)
        m = mi if m is None else m + mi
        h = hi if h is None else _add(h, hi)
        if planar:
            inertia = Ii if inertia is None else inertia + Ii
            Pm = _add(_scale(m, u[i]), _perp(h))
            L = inertia + _cross(h, u[i])
        else:
            inertia = Ii if inertia is None else [[inertia[a][b] + Ii[a][b] for b in range(3)] for a in range(3)]
            Pm = _add(_scale(m, u[i]), _cross(z[i], h))
            L = _add(tuple(_dot(inertia[a], z[i]) for a in range(3)), _cross(h, u[i]))
        for j in range(i + 1):
            Mij = (L if planar else _dot(z[j], L)) + _dot(u[j], Pm)
            M[i][j] = M[j][i] = Mij.v
    return M


def inverse_dynamics(st: Structure, P, q, v, a=None, wv=(), damping: bool = True):
    """``τ = M q̈ + C q̇ + G + D q̇ - Σ Yᵀ F`` (n tensors) by the recursive Newton–Euler algorithm in the world
    frame: ``q``, ``v``, ``a`` (None: zero) n tangent-free Duals / tensors; ``damping=False`` leaves ``D q̇`` out.

    Forward: angular velocities ``ω_i`` (from :func:`_kinematics`), accelerations ``α_i = α_{i-1} + z_i q̈_i +
    ż_i q̇_i`` and point accelerations ``a(x) = a(p_i) + α_i × (x - p_i) + ω_i × (ẋ - ṗ_i)`` from the base's
    ``a(p_1) = -g`` (gravity as a fictitious base acceleration); per link ``f_i = m_i a(r_i)`` and the moment
    about its COM ``n_i = I_i α_i + ω_i × I_i ω_i`` (``I_i = R_i J_i R_iᵀ``). Backward: the subtree's force and
    moment about ``p_j`` (the external wrenches subtracted), ``τ_j = z_j · N_j``. About half the trace of the
    dual pass ``d/dt (M q̇) - ∂L/∂q`` of :func:`dynamics_terms` it replaced: g++ compiled the 7-link kernel in
    a fraction of the 206 s it took."""
    n, planar = st.n, st.kind == "planar"
    K = _unpack(st, P)
    q = [x if isinstance(x, Dual) else Dual(x) for x in q]
    v = [x if isinstance(x, Dual) else Dual(x) for x in v]
    a = None if a is None else [x if isinstance(x, Dual) else Dual(x) for x in a]
    kin = _kinematics(st, K, q, v)
    acc_p = _scale(-1.0, K.gravity)
    f, nm = [], []
    alpha = None
    for i in range(n):
        if planar:
            w = kin.w[i]
            if a is not None:
                alpha = a[i] if alpha is None else alpha + a[i]
            arm = _sub(kin.r[i], kin.p[i])
            acc_r = _add(acc_p, _scale(-(w * w), arm))
            if alpha is not None:
                acc_r = _add(acc_r, _scale(alpha, _perp(arm)))
            nm.append(None if alpha is None else K.inertia[i] * alpha)
        else:
            w, z, R = kin.w[i], kin.z[i], kin.rot[i]
            da = None if a is None else _scale(a[i], z)
            if kin.zd[i] is not None:
                da = _add_any(da, _scale(v[i], kin.zd[i]))
            alpha = _add_any(alpha, da)
            rel_v = kin.rd[i] if kin.pd[i] is None else _sub(kin.rd[i], kin.pd[i])
            acc_r = _add(acc_p, _cross(w, rel_v))
            if alpha is not None:
                acc_r = _add(acc_r, _cross(alpha, _sub(kin.r[i], kin.p[i])))
            inertia = lambda x, R=R, J=K.inertia[i]: _matvec(R, tuple(_dot(J[r], _tmatvec(R, x)) for r in range(3)))
            mom = _cross(w, inertia(w))
            nm.append(mom if alpha is None else _add(inertia(alpha), mom))
        f.append(_scale(K.mass[i], acc_r))
        if i < n - 1:  # a(p_{i+1})
            nxt = kin.p[i + 1]
            arm = _sub(nxt, kin.p[i])
            if planar:
                acc_p = _add(acc_p, _scale(-(w * w), arm))
                if alpha is not None:
                    acc_p = _add(acc_p, _scale(alpha, _perp(arm)))
            else:
                rel_v = kin.pd[i + 1] if kin.pd[i] is None else _sub(kin.pd[i + 1], kin.pd[i])
                acc_p = _add(acc_p, _cross(w, rel_v))
                if alpha is not None:
                    acc_p = _add(acc_p, _cross(alpha, arm))
    loads = _loads(st, K, kin, wv, gravity=False)
    tau = [None] * n
    F = N = None
    for j in reversed(range(n)):
        pj = kin.p[j]
        if j < n - 1:
            N = _add_any(N, _cross(_sub(kin.p[j + 1], pj), F))
        N = _add_any(N, _add_any(_cross(_sub(kin.r[j], pj), f[j]), nm[j]))
        F = f[j] if F is None else _add(F, f[j])
        for x, fe, te in loads[j]:  # external wrenches act against the inertial forces
            ext = _add_any(_cross(_sub(x, pj), fe), te)
            N = _add_any(N, -ext if planar else _scale(-1.0, ext))
            F = _sub(F, fe)
        t = N if planar else _dot(kin.z[j], N)
        if damping:
            t = t + K.damping[j] * v[j]
        tau[j] = t.v
    return tau


def forward_dynamics(st: Structure, P, q, v, tau=None, wv=(), M=None):
    """``q̈ = M⁻¹ (A - (∂B/∂q) q̇)`` (Euler–Lagrange: ``d/dt ∂L/∂q̇ - ∂L/∂q = F``) as n tensors. ``q``: n Duals,
    ``v``: n tensors."""
    n = st.n
    if M is None:
        M = mass_matrix(st, P, q)
    qd = [Dual(q[i].v, (v[i],)) for i in range(n)]  # one tangent: the direction q̇
    A, B = dynamics_terms(st, P, qd, [Dual(x) for x in v], tau, wv)
    return solve(M, [A[i].v - B[i].tangent(0) for i in range(n)])


def _residual(st, P, Q0, Pk, z, tau, wv, h):
    """DEL residual ``r = p0 + (h/2) A(q̄, v) - B(q̄, v)`` and ``p1 = (h/2) A + B`` (lists of Duals) at ``q1 = z``
    (Duals: tangents give ∂r/∂q1); the one home of the DEL equations is ``discrete.del_residual``, which this
    equals (tested)."""
    qm = [0.5 * (Q0[i] + z[i]) for i in range(st.n)]
    v = [(z[i] - Q0[i]) / h for i in range(st.n)]
    A, B = dynamics_terms(st, P, qm, v, tau, wv)
    return [Pk[i] + (0.5 * h) * A[i] - B[i] for i in range(st.n)], [(0.5 * h) * A[i] + B[i] for i in range(st.n)]


def del_step(st: Structure, P, q0, p0, tau, wv, h: float, iters: int, stack: bool = True):
    """One forced midpoint DEL step in column layout: ``q0, p0, tau (n, B)`` → ``(q1, p1 (n, B), scaled
    residual (B,))``. The state may also be lists of n ``(B,)`` rows, and ``stack=False`` returns lists (a
    caller chaining steps in one graph then materializes nothing between them).

    Warm start ``q0 + h q̇ + h²/2 q̈`` (``q̇ = M⁻¹ p0``), then ``iters`` Newton iterations with the exact
    Jacobian ``∂r/∂q1`` from one dual pass each; no data-dependent control flow.
    """
    n = st.n
    Q0, Pk = _entries(q0, n), _entries(p0, n)
    M = mass_matrix(st, P, Q0)
    v0 = solve(M, [x.v for x in Pk])
    acc = forward_dynamics(st, P, Q0, v0, tau, wv, M)
    z = [Q0[i].v + h * v0[i] + (0.5 * h * h) * acc[i] for i in range(n)]
    for _ in range(iters):
        r, _ = _residual(st, P, Q0, Pk, _seed(z, n), tau, wv, h)
        dz = solve([[r[i].tangent(j) for j in range(n)] for i in range(n)], [x.v for x in r])
        z = [z[i] - dz[i] for i in range(n)]
    return _finish(st, P, Q0, Pk, z, tau, wv, h, stack)


def _finish(st, P, Q0, Pk, z, tau, wv, h, stack: bool = True):
    """``(q1, p1, scaled residual)`` of the step at ``q1 = z`` (n tensors): the last pass of a DEL step."""
    r, p1 = _residual(st, P, Q0, Pk, [Dual(x) for x in z], tau, wv, h)
    err = _amax([x.v.abs() for x in r]) / (1.0 + _amax([x.v.abs() for x in Pk]))
    p1 = [x.v for x in p1]
    return (torch.stack(z), torch.stack(p1), err) if stack else (z, p1, err)


def _amax(xs):
    """Elementwise maximum of a list of tensors (an unrolled reduction: no reduction kernel)."""
    out = xs[0]
    for x in xs[1:]:
        out = torch.maximum(out, x)
    return out


def del_jacobian(st: Structure, P, q0, p0, q1, tau, wv, h: float) -> torch.Tensor:
    """Exact ``∂r/∂q1`` of the DEL residual at ``q1`` (column layout ``(n, B)`` inputs): ``(B, n, n)``."""
    n = st.n
    r, _ = _residual(st, P, _entries(q0, n), _entries(p0, n), _seed(list(q1.unbind(0)), n), tau, wv, h)
    return torch.stack([torch.stack([x.tangent(j) for j in range(n)], -1) for x in r], -2)


# --------------------------------------------------------------------------------------------------------------
# the split DEL step: where one kernel would not compile (spatial chains, planar ones beyond 3 links, a floating
# base with an arm: fused_floating.py), the step runs as a few small kernels called in turn: the warm start, a
# Newton iteration with the exact Jacobian, chord iterations with it. The same root to the tolerance.


def _dense_residual(st, P, q0, p0, z, tau, wv, h):
    """The DEL residual at ``q1 = z`` and its exact Jacobian ``∂r/∂q1``: ``(r (n tensors (B,)), J (rows))``.

    One dual pass with a single tangent whose seed is a runtime one-hot ``(n, 1)`` per joint, so that a tangent
    is ``(n, B)`` and its row j the derivative along joint j: the trace is one residual with one tangent, n times
    smaller than the ``n`` separate tangents of :func:`del_jacobian` (a 7-link spatial Newton iteration compiles
    in ~2 min; the one-kernel step of 3 links did not compile in 9). Values stay ``(B,)`` (computed once), only
    tangents carry the joint dimension."""
    n = st.n
    eye = torch.eye(n, dtype=z.dtype, device=z.device)
    Z = [Dual(z[i], (eye[i].unsqueeze(-1),)) for i in range(n)]
    r, _ = _residual(st, P, _entries(q0, n), _entries(p0, n), Z, tau, wv, h)
    return [x.v for x in r], [[r[i].tangent(0)[j] for j in range(n)] for i in range(n)]


def warm_kernel(st: Structure, h: float, P, q0, p0, M, tau, wv):
    """The warm start ``q0 + h q̇ + h²/2 q̈`` ``(n, B)`` of :func:`del_step` from the mass matrix ``M (B, n, n)``
    (:func:`torchdyn_arm.fused_core.mass_kernel`): ``q̇ = M⁻¹ p0``, ``q̈ = M⁻¹ (τ - b)`` with ``b`` the recursive
    Newton–Euler bias (damping and wrenches included)."""
    n = st.n
    Mr = [[M[:, i, j] for j in range(n)] for i in range(n)]
    v0 = solve(Mr, list(p0.unbind(0)))
    b = inverse_dynamics(st, P, _entries(q0, n), v0, None, wv)
    acc = solve(Mr, [-b[i] if tau is None else tau[i] - b[i] for i in range(n)])
    return torch.stack([q0[i] + h * v0[i] + (0.5 * h * h) * acc[i] for i in range(n)])


def newton_kernel(st: Structure, h: float, P, q0, p0, z, tau, wv):
    """One Newton iteration of the DEL step with the exact Jacobian (:func:`_dense_residual`) at ``z``:
    ``(z - J⁻¹ r(z) (n, B), J (n, n, B))``."""
    r, J = _dense_residual(st, P, q0, p0, z, tau, wv, h)
    dz = solve(J, r)
    return torch.stack([z[i] - dz[i] for i in range(st.n)]), torch.stack([torch.stack(row) for row in J])


def chord_kernel(st: Structure, h: float, P, q0, p0, z, J, tau, wv):
    """A simplified-Newton (chord) iteration with the Jacobian ``J (n, n, B)`` of the first iteration, and the
    step's outputs at ``z``: ``(z - J⁻¹ r(z), p1(z), scaled residual at z)``. One value pass, no tangent (a
    tenth of a Newton iteration's work for 7 links)."""
    n = st.n
    Q0, Pk = _entries(q0, n), _entries(p0, n)
    r, p1 = _residual(st, P, Q0, Pk, _entries(z, n), tau, wv, h)
    dz = solve([[J[i, j] for j in range(n)] for i in range(n)], [x.v for x in r])
    err = _amax([x.v.abs() for x in r]) / (1.0 + _amax([x.v.abs() for x in Pk]))
    return torch.stack([z[i] - dz[i] for i in range(n)]), torch.stack([x.v for x in p1]), err


def dense_jacobian_kernel(st: Structure, h: float, P, q0, p0, q1, tau, wv):
    """:func:`del_jacobian` of a split structure: ``(B, n, n)``."""
    _, J = _dense_residual(st, P, q0, p0, q1, tau, wv, h)
    return torch.stack([torch.stack(row, -1) for row in J], -2)


#: the most chord iterations of a split step, per Newton iteration asked for (``iters``)
CHORD_FACTOR = 3


def del_step_call(st: Structure, h: float, iters: int, P, q0, p0, tau, wv, tol: float, compile: bool = True,
                  batch: int = 2):
    """One DEL step ``(q1, p1, err, iterations)`` in column layout (:func:`del_step`'s outputs and the number of
    iterations) on compiled (``compile``) or eager kernels: one kernel (:func:`step_kernel`, ``iters`` Newton
    iterations), or for a :func:`split` structure :func:`split_step`."""
    if not split(st):
        out = call(step_kernel, ("step_kernel", st, q0.dtype), st, h, iters, P, q0, p0, tau, wv, compile=compile,
                   batch=batch)
        return (*out, iters)
    return split_step(st, h, iters, P, q0, p0, tau, wv, tol, compile, batch)


def split_step(st: Structure, h: float, iters: int, P, q0, p0, tau, wv, tol: float, compile: bool = True,
               batch: int = 2):
    """The DEL step of a split structure as small kernels called in turn (those of :func:`_physics`: this module
    for chains, :mod:`torchdyn_arm.fused_floating` for a floating base): the warm start (:func:`warm_start`: the
    mass matrix, the package ``mass_matrix`` uses, then :func:`warm_kernel`), ``NEWTON`` Newton iterations with
    the exact Jacobian (:func:`newton_kernel`; 1 for chains, 2 after the floating base's first-order warm start),
    then chord iterations with the last Jacobian (:func:`chord_kernel`) until every sample is within ``tol`` —
    checked (one host sync each) from the ``iters``-th iteration on, at most ``CHORD_FACTOR · iters`` in all.
    Returns ``(q1, p1, err, iterations)``; samples still above ``tol`` are the caller's to re-solve.

    Why chord iterations: a Newton iteration costs n dual passes' worth of tangent work (the Jacobian), a chord
    iteration one value pass; from the O(h³) warm start the first Newton iteration leaves an error whose chord
    contraction per iteration is of the same order. Measured (7-link spatial chain, 2000 random states, |q̇| ~
    3 rad/s, h = 0.01): 3 Newton iterations 0 % above tol, Newton + 2 chord 2.4 %, Newton + 4 chord 0 %."""
    phys = _physics(st)
    run = lambda fn, *a: call(fn, (fn.__name__, a[0], q0.dtype), *a, compile=compile, batch=batch)  # a[0]: its st
    z = phys.warm_start(run, st, h, P, q0, p0, tau, wv)
    for _ in range(phys.NEWTON):
        z, J = run(phys.newton_kernel, st, h, P, q0, p0, z, tau, wv)
    last = max(CHORD_FACTOR * iters, phys.NEWTON + 1)
    for k in range(phys.NEWTON, last + 1):  # z is the k-th iterate
        nxt, p1, err = run(phys.chord_kernel, st, h, P, q0, p0, z, J, tau, wv)
        if k == last or (k >= iters and bool((err <= tol).all())):
            return z, p1, err, k
        z = nxt


#: Newton iterations of a chain's split step before its chord iterations (its warm start is O(h³) off)
NEWTON = 1


def warm_start(run, st, h, P, q0, p0, tau, wv):
    """A chain's split-step warm start: the mass matrix (the package ``mass_matrix`` uses), then
    :func:`warm_kernel` (``run(kernel, *args)`` calls a kernel)."""
    from .fused_core import mass_kernel

    M = run(mass_kernel, st._replace(wrenches=(), has_tau=False), P, (q0,), ())
    return run(warm_kernel, st, h, P, q0, p0, M, tau, wv)


def del_jacobian_call(st: Structure, h: float, P, q0, p0, q1, tau, wv, compile: bool = True, batch: int = 2):
    """Exact ``∂r/∂q1`` ``(B, n, n)`` at ``q1`` (column layout) on the kernel that serves ``st``."""
    fn = _physics(st).dense_jacobian_kernel if split(st) else jacobian_kernel
    return call(fn, (fn.__name__, st, q0.dtype), st, h, P, q0, p0, q1, tau, wv, compile=compile, batch=batch)


def del_adjoint(st: Structure, P, q0, p0, q1, tau, wv, h: float, gq1, gp1, params: bool = False):
    """Reverse mode of one DEL step at its root (the implicit function theorem), column layout ``(n, B)``:
    cotangents ``gq1, gp1`` of ``(q1, p1)`` → ``(gq0, gp0, gtau)`` (each ``(n, B)``), and with ``params`` the
    cotangent of every scalar of ``P`` summed over the batch, ``(m,)`` in ``P``'s order.

    With ``r(q1; q0, p0, τ) = 0`` and ``p1 = p1(q0, q1, τ)``: ``λ = -J⁻ᵀ (gq1 + (∂p1/∂q1)ᵀ gp1)``, ``J = ∂r/∂q1``;
    then ``gθ = (∂r/∂θ)ᵀ λ + (∂p1/∂θ)ᵀ gp1``: ``gp0 = λ`` (``r = p0 + …``), ``gτ = (h/2)(λ + gp1)`` (the midpoint
    forcing adds ``(h/2) τ`` to both ``r`` and ``p1``), and ``gq0`` (``gP``) from the partials along ``q0``
    (``P``). One dual pass of :func:`_residual` carries the ``2n`` tangents along ``q1`` and ``q0`` (plus one per
    parameter scalar); the wrenches get no cotangent here (the integrator takes the general path when they need
    one).
    """
    n = st.n
    m = sum(t.numel() for t in P) if params else 0
    k = 2 * n + m
    unit = lambda i: tuple(1.0 if j == i else None for j in range(k))
    Z = [Dual(q1[i], unit(i)) for i in range(n)]
    Q0 = [Dual(q0[i], unit(n + i)) for i in range(n)]
    K = _unpack(st, P, (iter(range(2 * n, k)), k)) if params else P
    r, p1 = _residual(st, K, Q0, _entries(p0, n), Z, tau, wv, h)
    gp = [gp1[i] for i in range(n)]
    dot = lambda col, xs: _sum([xs[i].tangent(col) * gp[i] for i in range(n)])
    a = [gq1[j] + dot(j, p1) for j in range(n)]
    lam = solve([[r[j].tangent(i) for j in range(n)] for i in range(n)], a)  # Jᵀ λ' = a, λ = -λ'
    lam = [-x for x in lam]
    gq0 = [_sum([r[i].tangent(n + j) * lam[i] for i in range(n)]) + dot(n + j, p1) for j in range(n)]
    gtau = [(0.5 * h) * (lam[i] + gp[i]) for i in range(n)]
    out = (torch.stack(gq0), torch.stack(lam), torch.stack(gtau))
    if params:
        gP = [_sum([r[i].tangent(s) * lam[i] for i in range(n)]) + dot(s, p1) for s in range(2 * n, k)]
        out = out + (torch.stack(gP).sum(-1),)
    return out


def _sum(xs):
    """Sum of a list of tensors (unrolled)."""
    out = xs[0]
    for x in xs[1:]:
        out = out + x
    return out


def energy_and_tip(st: Structure, P, q, v):
    """Mechanical energy ``T + U`` ``(B,)`` and the tip point (world, ``d`` tensors) at column-layout ``q, v``."""
    n = st.n
    K = _unpack(st, P)
    Q, V = _entries(q, n), _entries(v, n)
    _, B = dynamics_terms(st, P, Q, V, momentum_only=True)
    kin = _kinematics(st, K, Q, V)
    E = 0.5 * _dot(V, B)
    for i in range(n):
        E = E - K.mass[i] * _dot(K.gravity, kin.r[i])
    return E.v, tuple(x.v for x in kin.tip)


def velocity(st: Structure, P, q, p, stack: bool = True):
    """``q̇ = M(q)⁻¹ p`` in column layout: ``(n, B)`` (``q``, ``p`` may be lists of rows; ``stack=False``
    returns a list)."""
    v = solve(mass_matrix(st, P, _entries(q, st.n)), [p[i] for i in range(st.n)])
    return torch.stack(v) if stack else v


def rk4_step(st: Structure, P, q, v, tau, wv, h: float):
    """One classic RK4 step of ``forward_dynamics`` in column layout: ``(q, v) (n, B)`` → ``(q', v')``."""
    n = st.n

    def f(x, y):
        return torch.stack(forward_dynamics(st, P, _entries(x, n), list(y.unbind(0)), tau, wv))

    a1 = f(q, v)
    v2 = v + 0.5 * h * a1
    a2 = f(q + 0.5 * h * v, v2)
    v3 = v + 0.5 * h * a2
    a3 = f(q + 0.5 * h * v2, v3)
    v4 = v + h * a3
    a4 = f(q + h * v3, v4)
    return q + h / 6 * (v + 2 * v2 + 2 * v3 + v4), v + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)


# entry points that get compiled (:func:`torchdyn_arm.aot.call`: non-tensor, non-float arguments are baked in)


def _physics(st: Structure):
    """The module whose ``del_step``, ``del_jacobian`` and ``velocity`` serve ``st``: this one for chains,
    :mod:`torchdyn_arm.fused_rigid` for a free rigid body."""
    if st.kind == "rigid":
        from . import fused_rigid

        return fused_rigid
    if st.kind == "floating":
        from . import fused_floating

        return fused_floating
    return sys.modules[__name__]


def step_kernel(st: Structure, h: float, iters: int, P, q0, p0, tau, wv):
    """:func:`del_step`: ``(q1, p1, err)``."""
    return _physics(st).del_step(st, P, q0, p0, tau, wv, h, iters)


def jacobian_kernel(st: Structure, h: float, P, q0, p0, q1, tau, wv):
    """:func:`del_jacobian`: ``(B, n, n)``."""
    return _physics(st).del_jacobian(st, P, q0, p0, q1, tau, wv, h)


def adjoint_kernel(st: Structure, h: float, params: bool, P, q0, p0, q1, tau, wv, gq1, gp1):
    """:func:`del_adjoint`: ``(gq0, gp0, gtau[, gP])``."""
    return del_adjoint(st, P, q0, p0, q1, tau, wv, h, gq1, gp1, params)


def rk4_kernel(st: Structure, h: float, P, q, v, tau, wv):
    """:func:`rk4_step`: ``(q', v')``."""
    return rk4_step(st, P, q, v, tau, wv, h)


def velocity_kernel(st: Structure, P, q, p):
    """:func:`velocity`: ``(n, B)``."""
    return _physics(st).velocity(st, P, q, p)


# --------------------------------------------------------------------------------------------------------------
# compilation: ahead of time, once per signature (torchdyn_arm/aot.py)


def worth_compiling(st: Structure, compile, size=trace_size) -> bool:
    """Whether the fused compiled path serves a call: ``compile=True`` always (when enabled), ``None`` (the
    default) for structures whose kernel (``size``: :func:`trace_size` of one-kernel steps, :func:`step_size`
    of the DEL step as it runs) is within :data:`DEFAULT_TRACE_BUDGET`, ``False`` never."""
    if compile is False or not compile_enabled():
        return False
    return compile is True or size(st) <= DEFAULT_TRACE_BUDGET
