"""The chain's public core calls on the fused path: kinematics, the kinematic Jacobian, the mass matrix and the
dynamics as straight-line kernels built from :mod:`torchdyn_arm.fused` (the same recursion, dual numbers and
unrolled solves as the DEL step), compiled ahead of time by :mod:`torchdyn_arm.aot`.

:class:`~torchdyn_arm.SerialChain` validates every input at its boundary and then calls :func:`run` when
:func:`use_fused` says so: no gradient is needed (the packages take none; a call that needs one runs the
general code, which autograd differentiates), compiling is enabled, and the batch is not empty; :func:`run`
then serves the call from the compiled package once the call's signature is hot (:data:`COMPILE_AFTER_S`).
The general eager code stays the oracle (``tests/test_fused_core.py`` holds these kernels to it to ~1e-12).

Layout: the kernels take the state in column layout, ``(n, B)`` per argument (one ``(B,)`` row per joint,
which is what the unrolled code indexes), and return the public shapes with the batch flattened to ``B``.
"""

from __future__ import annotations

import contextlib
import contextvars
import math
import time

import torch

from . import fused, kernels, structure
from ._batch import differentiated, fwAD, module_requires_grad
from .algebra import Dual, cos, cross, entries, qmul, sin, solve, sub, tmatvec, tree
from .aot import call, compile_enabled, is_built
from .fused import _kinematics, _unpack, dynamics_terms
from .joints import friction_force

__all__ = ["use_fused", "needs_grad", "run", "general_code", "COMPILE_AFTER_S", "Dispatch", "joints_kernel",
           "fk_kernel", "jacobian_kernel", "mass_kernel", "solve_kernel", "forward_dynamics", "inverse_dynamics_kernel",
           "force_kernel", "quaternion_factors"]


# --------------------------------------------------------------------------------------------------------------
# kernels: ``kernel(st, P, X, wv, *flags)`` with ``X`` the column-layout tensor arguments (``(n, B)``, or None),
# ``wv`` the wrench values and ``flags`` static bools; every static setting is baked into the package


def _stack(rows):
    """Nested lists of ``(B,)`` tensors or Duals → one tensor ``(B, *shape)``, by one stack of all the
    entries: inductor then writes each entry straight into the output from the fused loop (nested stacks
    stored each inner stack and copied it, in a loop of its own: 16 loops instead of 1 for the 7-link FK)."""
    leaves, shape = [], []

    def walk(x, depth):
        if isinstance(x, (list, tuple)):
            if len(shape) == depth:
                shape.append(len(x))
            for y in x:
                walk(y, depth + 1)
        else:
            leaves.append(x.v if isinstance(x, Dual) else x)

    walk(rows, 0)
    if len({x.dim() for x in leaves}) > 1:  # entries only parameters fix (behind sliding joints) are 0-d
        leaves = torch.broadcast_tensors(*leaves)
    out = torch.stack(leaves, -1)
    return out.reshape(*out.shape[:-1], *shape)


def joints_kernel(st, P, X, wv):
    """Joint positions and the tip, ``(B, n + 1, d)``; ``X = (q,)``."""
    (q,) = X
    kin = _kinematics(st, _unpack(st, P), entries(q, st.n))
    zero = torch.zeros_like(q[0])
    base = [zero + x.v for x in kin.p[0]]  # the base joint, broadcast to the batch
    return _stack([base, *kin.p[1:], kin.tip])


def _partial_sums(xs):
    out = [xs[0]]
    for x in xs[1:]:
        out.append(out[-1] + x)
    return out


def fk_kernel(st, P, X, wv):
    """COM positions ``(B, n, d)`` and orientations: planar absolute angles ``(B, n)``, spatial link quaternions
    ``(B, n, 4)`` by the recursion ``Q_i = Q_{i-1} (cos(q_i/2) F_i + sin(q_i/2) F_i [0; s_i])`` as in the
    general code. ``X = (q,)`` planar, ``(q, QF)`` spatial (``QF``: :func:`quaternion_factors`)."""
    n, q = st.n, X[0]
    Q = entries(q, n)
    kin = _kinematics(st, _unpack(st, P), Q)
    com = _stack(kin.r)
    if st.kind == "planar":  # θ_i: the revolute joints' partial sums
        zero = torch.zeros_like(q[0])
        turns = [Dual(zero) if st.slides(i) else Q[i] for i in range(n)]
        return com, _stack([zero + x.v for x in _partial_sums(turns)])
    Fq = tree(X[1], 3)
    Qi, out = None, []
    for i in range(n):
        if st.slides(i):  # no turn: the joint frame's fixed rotation F_i
            local = tuple(Fq[i][0][k] for k in range(4))
        else:
            c, s = cos(0.5 * Q[i]), sin(0.5 * Q[i])
            local = tuple(c * Fq[i][0][k] + s * Fq[i][1][k] for k in range(4))
        Qi = local if Qi is None else qmul(Qi, local)
        out.append(Qi)
    return com, _stack(out)


def jacobian_kernel(st, P, X, wv):
    """All-link kinematic Jacobian ``(B, w n, n)``, rows per link ``[ṙ_i (world); θ̇_i]`` (planar) or
    ``[ṙ_i (world); ω_i (body)]`` (spatial): column j of link i is joint j's screw at the COM (zero for
    j > i). ``X = (q,)``."""
    n, (q,) = st.n, X
    kin = _kinematics(st, _unpack(st, P), entries(q, n))
    zero = torch.zeros_like(q[0])
    w = 3 if st.kind == "planar" else 6
    rows = []
    for i in range(n):
        cols = []
        for j in range(n):
            if j > i:
                cols.append([zero] * w)
                continue
            arm = sub(kin.r[i], kin.p[j])
            if st.slides(j):  # z_j, no turn
                cols.append([zero + x.v for x in kin.z[j]] + [zero] * (w - len(kin.z[j])))
            elif st.kind == "planar":  # e_z × (r_i - p_j), 1
                cols.append([(-arm[1]).v, arm[0].v, zero + 1.0])
            else:  # z_j × (r_i - p_j), R_iᵀ z_j
                z = kin.z[j]
                cols.append([x.v for x in (*cross(z, arm), *tmatvec(kin.rot[i], z))])
        rows.extend([c[k] for c in cols] for k in range(w))
    return _stack(rows)


def mass_kernel(st, P, X, wv):
    """``M(q)`` ``(B, n, n)``; ``X = (q,)``."""
    return _stack(fused.mass_matrix(st, P, entries(X[0], st.n)))


def solve_kernel(st, P, X, wv):
    """``q̈ = M⁻¹ (τ + F_joint(q̇) - b)`` ``(B, n)`` by the unrolled elimination; ``X = (M (B, n, n), b, q̇, τ or
    None)`` with ``b`` the bias forces (and wrenches) from :func:`inverse_dynamics_kernel` and ``F_joint`` the
    joints' damping and friction (:func:`torchdyn_arm.joints.friction_force`)."""
    M, b, v, tau = X
    K = _unpack(st, P)
    n = st.n
    F = [friction_force(K.damping[i].v, K.friction[i].v, K.friction_velocity[i].v, v[i]) for i in range(n)]
    rhs = [F[i] - b[i] + (0.0 if tau is None else tau[i]) for i in range(n)]
    return _stack(solve([[M[:, i, j] for j in range(n)] for i in range(n)], rhs))


def inverse_dynamics_kernel(st, P, X, wv, damping: bool = True):
    """``M q̈ + C q̇ + G + D q̇ - Σ Yᵀ F`` ``(B, n)`` (:func:`torchdyn_arm.fused.inverse_dynamics`, recursive
    Newton–Euler). ``X = (q, q̇, q̈ or None)``; ``q̈`` None: zero (the bias forces ``C + G``, with
    ``damping=False`` and no wrenches)."""
    q, v, a = X
    n = st.n
    return _stack(fused.inverse_dynamics(st, P, entries(q, n), list(v.unbind(0)),
                                         None if a is None else list(a.unbind(0)), wv, damping))


def force_kernel(st, P, X, wv, gravity: bool = False):
    """Generalized forces of a chain at rest ``(B, n)``: of the wrenches (``gravity=False``), or ``-G(q)``
    (``gravity=True``, no wrenches). ``X = (q,)``."""
    A, _ = dynamics_terms(st, P, entries(X[0], st.n), None, None, wv, gravity=gravity, damping=False)
    return _stack(A)


def quaternion_factors(chain, like: torch.Tensor) -> torch.Tensor:
    """``(n, 2, 4)``: per joint ``F_i`` and ``F_i [0; s_i]`` (wxyz), the two factors of the local rotation."""
    from . import quaternion as quat

    F = chain.rotations.detach().to(dtype=like.dtype, device=like.device)
    s = chain.axes.detach().to(dtype=like.dtype, device=like.device)
    return torch.stack([F, quat.multiply(F, torch.cat([torch.zeros_like(s[:, :1]), s], -1))], -2)


# --------------------------------------------------------------------------------------------------------------
# dispatch

#: a signature (kernel, chain structure, dtype, device, batch 1 or more) moves to its compiled package once its
#: calls have spent this many seconds in the general code, or at once when the package is already built (by this
#: or an earlier process): compiling one takes seconds to minutes, so one-off calls never wait for a compiler
#: and a loop pays it once per machine. 0: compile at the first call.
COMPILE_AFTER_S = 10.0
_SPENT: dict = {}  # signature -> seconds spent in the general code so far (inf: hot)
_GENERAL = contextvars.ContextVar("torchdyn_arm_general_code", default=False)


class Dispatch:
    """What :func:`run` decided for one call: ``out`` (the fused result) or None; as a context manager around
    the caller's general code it adds that code's wall time to the signature's account."""

    __slots__ = ("out", "key", "t0")

    def __init__(self, out, key):
        self.out, self.key, self.t0 = out, key, None

    def __enter__(self):
        if self.out is None and self.key is not None:
            self.t0 = time.perf_counter()
        return self

    def __exit__(self, *exc):
        if self.t0 is not None:
            _SPENT[self.key] = _SPENT.get(self.key, 0.0) + time.perf_counter() - self.t0
        return False


@contextlib.contextmanager
def general_code():
    """Run the core calls on the general eager code inside this block: for the library's own one-off uses (a
    solver already on its general path must not compile kernels for its building blocks)."""
    token = _GENERAL.set(True)
    try:
        yield
    finally:
        _GENERAL.reset(token)


def needs_grad(chain, tensors, wrenches) -> bool:
    """Whether autograd needs the graph of a call on ``chain`` with these tensors and wrenches."""
    if not torch.is_grad_enabled():
        return False
    if fwAD._current_level >= 0:  # forward-mode tangents count too (dual tensors take the general code)
        return (any(differentiated(t) for t in tensors) or module_requires_grad(chain)
                or any(differentiated(getattr(w, f)) for w in wrenches for f in ("force", "torque", "point")))
    return (any(t is not None and t.requires_grad for t in tensors) or module_requires_grad(chain)
            or any(getattr(w, f) is not None and getattr(w, f).requires_grad
                   for w in wrenches for f in ("force", "torque", "point")))


def use_fused(chain, tensors, wrenches=()) -> bool:
    """Whether a validated call may run on the compiled fused kernels: compiling enabled, no gradient needed,
    not inside :func:`general_code` or someone else's ``torch.compile`` trace, a non-empty batch."""
    return (compile_enabled() and not _GENERAL.get() and not torch.compiler.is_compiling()
            and not needs_grad(chain, tensors, wrenches)
            and all(t is None or t.numel() > 0 for t in tensors))


def _batch_shape(states, wrenches, dim: int) -> tuple:
    shapes = [x.shape[:-1] for x in states if x is not None]
    for w in wrenches:
        shapes.append(w.force.shape[:-1])
        if w.point is not None:
            shapes.append(w.point.shape[:-1])
        if w.torque is not None:
            shapes.append(w.torque.shape if dim == 2 else w.torque.shape[:-1])
    return tuple(torch.broadcast_shapes(*shapes))


def forward_dynamics(invoke, st, P, X, wv):
    """``q̈`` ``(B, n)`` as three kernels: :func:`mass_kernel`, the bias forces with the wrenches
    (:func:`inverse_dynamics_kernel`), :func:`solve_kernel`. Fused into one, the loop body is so large that the
    C++ compiler takes many times longer for long chains; apart they compile fast, and the mass and
    bias packages are those of ``mass_matrix`` and ``bias_forces``. ``invoke(kernel, out_shape, *args)``
    runs one kernel (:func:`run`)."""
    q, v, tau = X
    n = st.n
    plain = st._replace(wrenches=(), has_tau=False)
    M = invoke(mass_kernel, (n, n), plain, P, (q,), ())
    b = invoke(inverse_dynamics_kernel, (n,), st._replace(has_tau=False), P, (q, v, None), wv, False)
    return invoke(solve_kernel, (n,), plain._replace(has_tau=tau is not None), P, (M, b.t(), v, tau), ())


forward_dynamics.plan = True


def run(chain, kernel, states, wrenches=(), extra=(), tau=None, static=()):
    """``kernel`` on validated ``(..., n)`` ``states`` (None passes through; batch dims broadcast with each
    other and the wrenches'), from its compiled package (:func:`torchdyn_arm.aot.call`), outputs ``(B, ...)``
    reshaped to the batch, as a :class:`Dispatch` whose ``out`` is None while the signature is not hot yet
    (:data:`COMPILE_AFTER_S`): the caller then runs the general code inside it. ``kernel`` may be a plan of
    several kernels (:func:`forward_dynamics`). ``extra``: further (unbatched) tensors appended to ``X``;
    ``tau``: the joint torques when the kernel's structure has them; ``static``: the kernel's trailing
    settings (bools), baked into the package."""
    like = next(x for x in states if x is not None)
    n = chain.num_dof
    batch = _batch_shape(states, wrenches, chain.dim)
    B = math.prod(batch)
    st = structure.structure_of(chain, wrenches, tau)
    key = (kernel, st, static, like.dtype, like.device, B == 1)
    spent = _SPENT.get(key)
    X = tuple(None if x is None else x.expand(*batch, n).reshape(B, n).t() for x in states) + tuple(extra)
    args = (st, kernels.kernel_params(chain, like), X, structure.wrench_values(wrenches, batch, like), *static)
    plan = getattr(kernel, "plan", False)
    if spent is None or spent < COMPILE_AFTER_S:  # not hot yet: fused only if its packages exist (checked once)
        if spent is not None:
            return Dispatch(None, key)
        built = []

        def check(fn, shape, *a):  # records whether the package exists; a placeholder stands for the output
            built.append(is_built(fn, *a, batch=B))
            return like.new_zeros(()).expand(B, *shape)

        _ = kernel(check, *args) if plan else check(kernel, (), *args)
        if not all(built) and COMPILE_AFTER_S > 0:
            _SPENT[key] = 0.0
            return Dispatch(None, key)
    _SPENT[key] = math.inf

    def invoke(fn, shape, *a):
        label = f"{fn.__name__.removesuffix('_kernel')} of a {n}-link {st.kind} chain ({like.dtype})"
        return call(fn, label, *a, batch=B)

    out = kernel(invoke, *args) if plan else invoke(kernel, None, *args)
    shape = lambda t: t.reshape(*batch, *t.shape[1:])
    return Dispatch(tuple(shape(t) for t in out) if isinstance(out, tuple) else shape(out), key)
