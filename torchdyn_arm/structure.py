"""What a compiled kernel is specialized on: a system's static :class:`Structure` (its kind, size and forcing),
the sizes that decide how its DEL step runs, and the wrenches' column layout (encoded here for the kernels,
decoded inside them by :func:`wrench_entries`).

The model classes declare their ``kind`` (:data:`KINDS`); :mod:`torchdyn_arm.kernels` maps it to the module
of its kernels, so nothing tests what a model looks like.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import torch

from .algebra import Dual, entries
from .aot import compile_enabled

__all__ = ["Structure", "KINDS", "system_kind", "structure_of", "tree_structure", "flat_wrench", "wrench_values",
           "wrench_entries", "trace_size", "split", "step_size", "DEFAULT_TRACE_BUDGET", "worth_compiling"]


class Structure(NamedTuple):
    """Static description of a system and its forcing: everything the trace unrolls over (hashable)."""

    kind: str  # one of KINDS
    n: int
    wrenches: tuple  # per wrench: (link, has_torque, has_point)
    has_tau: bool
    prismatic: tuple = ()  # per joint of a chain: whether it slides (empty: every joint revolute)
    parents: tuple = ()  # per link of a chain: its parent link, -1 on the base (empty: a serial chain, i - 1)

    def slides(self, j: int) -> bool:
        """Whether joint ``j`` of the chain is prismatic."""
        return bool(self.prismatic) and self.prismatic[j]

    def parent(self, i: int) -> int:
        """The parent of link ``i`` (-1: the base): ``i - 1`` in a serial chain, any earlier link in a tree."""
        return self.parents[i] if self.parents else i - 1

    def children(self, j: int) -> tuple:
        """The links whose parent is ``j`` (-1: the roots, on the base), in order."""
        if not self.parents:
            return (j + 1,) if j + 1 < self.n else ()
        return _tree(self.parents)[0][j + 1]

    def supports(self, i: int) -> tuple:
        """The joints that move link ``i``: its ancestors and itself, in order (``0 … i`` in a serial chain)."""
        if not self.parents:
            return tuple(range(i + 1))
        return _tree(self.parents)[1][i]


@functools.cache
def _tree(parents: tuple) -> tuple:
    """A parent array's children (index ``j + 1`` for parent ``j``, -1 first) and supports, per link: computed
    once per tree, as the recursions ask for them at every node."""
    n = len(parents)
    children = tuple(tuple(i for i, k in enumerate(parents) if k == j) for j in range(-1, n))
    supports = []
    for i in range(n):
        k = parents[i]
        supports.append((*(supports[k] if k >= 0 else ()), i))
    return children, tuple(supports)


#: the kinds of system the kernels serve (a model class declares its ``kind``)
KINDS = ("planar", "spatial", "rigid", "floating")


def system_kind(system) -> str:
    """The kind of a model (one of :data:`KINDS`): its class's ``kind`` attribute."""
    kind = getattr(type(system), "kind", None)
    if kind not in KINDS:
        raise TypeError(f"no fused kernels for {type(system).__name__} (kinds: {', '.join(KINDS)})")
    return kind


def structure_of(chain, wrenches=(), tau=None) -> Structure:
    """The static structure of a system with its forcing: a fixed-base chain (kind "planar" / "spatial", n
    joints), a free rigid body (kind "rigid", n = 6 velocity coordinates) or a floating base carrying a chain
    (kind "floating", n the chain's joints)."""
    kind = system_kind(chain)
    n = chain.num_joints if kind == "floating" else chain.num_dof
    prismatic = chain.arm.prismatic if kind == "floating" else chain.prismatic if kind != "rigid" else ()
    return Structure(kind, n, tuple((w.link, w.torque is not None, w.point is not None) for w in wrenches),
                     tau is not None, prismatic if any(prismatic) else ())


def tree_structure(kind: str, parents, wrenches=(), has_tau: bool = False, prismatic=()) -> Structure:
    """The :class:`Structure` of a kinematic tree of ``len(parents)`` links (kind "planar" or "spatial"):
    ``parents[i]`` is link i's parent, an earlier link or -1 (the base). Link i's joint sits at its parent's
    distal point ``p_k + R_k (a_k + b_k)`` (a root's at the base point). ``ValueError`` unless each parent is
    -1 or an earlier link."""
    parents = tuple(parents)
    if kind not in ("planar", "spatial"):
        raise ValueError(f"kind must be 'planar' or 'spatial', got {kind!r}")
    bad = [i for i, k in enumerate(parents) if not (isinstance(k, int) and -1 <= k < i)]
    if not parents or bad:
        raise ValueError(f"parents must list, per link i, -1 or an earlier link (< i), got {list(parents)}")
    serial = parents == tuple(range(-1, len(parents) - 1))
    return Structure(kind, len(parents), tuple(wrenches), has_tau, tuple(prismatic), () if serial else parents)


def trace_size(st: Structure) -> int:
    """A rough count of the scalar ops one traced one-kernel DEL step holds (six passes over the chain, each
    carrying up to n tangents): compile time grows with it (``benchmarks/bench_compile.py`` measures it)."""
    if st.kind == "rigid":  # three attitude unknowns: a few hundred ops per iteration
        return 1000 + 200 * len(st.wrenches)
    per_link = 40 if st.kind == "planar" else 250
    n = st.n + 6 if st.kind == "floating" else st.n
    return 6 * n * (n + 1) * per_link + 200 * len(st.wrenches)


def split(st: Structure) -> bool:
    """Whether the DEL step of ``st`` runs as several kernels (:func:`torchdyn_arm.kernels.del_step_call`):
    chains whose one-kernel step, without wrenches, exceeds ``DEFAULT_TRACE_BUDGET`` (spatial chains from 2
    links, planar from 4; a property of the chain, so that adding a wrench does not change the path)."""
    return st.kind != "rigid" and trace_size(st._replace(wrenches=())) > DEFAULT_TRACE_BUDGET


def step_size(st: Structure) -> int:
    """:func:`trace_size` of the largest kernel of the DEL step as it runs: the one kernel, or for a split
    structure the Newton iteration (one residual pass with one tangent, ~3 value passes)."""
    if not split(st):
        return trace_size(st)
    base = 400 if st.kind == "floating" else 0  # the base's attitude, momenta and pullback
    return 3 * (st.n * (40 if st.kind == "planar" else 250) + base) + 200 * len(st.wrenches)


# above this, ``compile=None`` keeps the general code (the compile would be long); ``compile=True`` forces it
DEFAULT_TRACE_BUDGET = 3200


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


def wrench_entries(st: Structure, wv) -> list:
    """The wrench values ``wv`` (:func:`wrench_values`) decoded inside a kernel: per wrench ``(link, force,
    torque or None, point or None)``, each a tuple of tangent-free Duals (a planar torque: one Dual), in the
    frames the :class:`~torchdyn_arm.Wrench` gives them (force and torque world, point in the link frame)."""
    d = 2 if st.kind == "planar" else 3
    out, k = [], 0
    for link, has_torque, has_point in st.wrenches:
        f = entries(wv[k], d)
        k += 1
        t = pt = None
        if has_torque:
            t = Dual(wv[k]) if d == 2 else entries(wv[k], 3)
            k += 1
        if has_point:
            pt = entries(wv[k], d)
            k += 1
        out.append((link, f, t, pt))
    return out


def worth_compiling(st: Structure, compile, size=trace_size) -> bool:
    """Whether the fused compiled path serves a call: ``compile=True`` always (when enabled), ``None`` (the
    default) for structures whose kernel (``size``: :func:`trace_size` of one-kernel steps, :func:`step_size`
    of the DEL step as it runs) is within ``DEFAULT_TRACE_BUDGET``, ``False`` never."""
    if compile is False or not compile_enabled():
        return False
    return compile is True or size(st) <= DEFAULT_TRACE_BUDGET
