"""The one dispatcher of the fused physics: per system kind the module of its kernels and its kernel
parameters (cached per model), the entry points that get compiled (:func:`torchdyn_arm.aot.call`: non-tensor,
non-float arguments are baked in), and the DEL step as it runs: one kernel, or for a
:func:`~torchdyn_arm.structure.split` structure a few small kernels called in turn by the solver
(:func:`torchdyn_arm.solver.newton_chord`: the warm start, Newton iterations with the exact Jacobian, chord
iterations with it; the same root to the tolerance).

Everything that steps a system on the fused path (the integrators, the environments, the fitting) calls these
functions, not a kernel module's internals.
"""

from __future__ import annotations

import weakref

import torch

from . import fused, fused_floating, fused_rigid
from .algorithms.model import chain_params
from .aot import call
from .solver import chord_iterations, newton_chord
from .structure import Structure, split, system_kind

__all__ = ["SYSTEMS", "JOINT_MODELS", "kernel_params", "parameter_batch", "batched_entries", "physics", "step_kernel",
           "jacobian_kernel", "adjoint_kernel", "rk4_kernel", "velocity_kernel", "energy_kernel", "del_step_call",
           "split_step", "shared_split_step", "del_jacobian_call"]


#: a chain's joint-model tensors, the last entries of its kernel parameters
#: (:func:`torchdyn_arm.algorithms.model.chain_params`)
JOINT_MODELS = ("damping", "friction", "friction_velocity", "armature")

#: per system kind (the model class's ``kind``): the module of its DEL kernels, the builder of its kernel
#: parameters in that module, and the names of the tensors they derive from (a floating base: its base's, then
#: its arm's; a parametrized tensor is read through its property)
SYSTEMS = {
    "planar": (fused, chain_params, ("axes", "a", "b", "mass", "inertia", "gravity", "base", *JOINT_MODELS)),
    "spatial": (fused, chain_params, ("axes", "a", "b", "mass", "inertia", "gravity", "base", *JOINT_MODELS,
                                            "rotations")),
    "rigid": (fused_rigid, fused_rigid.rigid_params, ("mass", "inertia", "gravity")),
    "floating": (fused_floating, fused_floating.floating_params, None),
}


_PARAMS_CACHE: dict = {}


def kernel_params(chain, like: torch.Tensor, build=None) -> tuple:
    """``build(chain, like)`` (default: the builder :data:`SYSTEMS` names), cached per chain, builder, dtype and
    device while the chain's tensors are unchanged (same storage, same in-place version): rebuilding them would be
    a good part of a batch-1 step."""
    if build is None:
        build = SYSTEMS[system_kind(chain)][1]
    tensors = _source_tensors(chain)
    key = (like.dtype, like.device, [(t.data_ptr(), t._version) for t in tensors])
    hit = _PARAMS_CACHE.get((id(chain), build))
    if hit is None or hit[0]() is not chain or hit[1] != key:  # the weakref: ids are reused after a chain dies
        hit = (weakref.ref(chain), key, build(chain, like))
        _PARAMS_CACHE[(id(chain), build)] = hit
    return hit[2]


def _source_tensors(chain) -> list:
    """The tensors a system's kernel parameters derive from (a floating base: its base's, then its arm's)."""
    names = SYSTEMS[system_kind(chain)][2]
    if names is None:
        return _source_tensors(chain.base) + _source_tensors(chain.arm)
    own = chain._parameters, chain._buffers  # direct: nn.Module.__getattr__ is slow on the batch-1 hot path
    return [own[0][k] if k in own[0] else own[1][k] if k in own[1] else getattr(chain, k) for k in names]


#: the entries of a chain's kernel parameters that :func:`parameter_batch` gives one value per model: the
#: inertial ones and the joint models (the last entries of every chain's layout are ``axes, a, b, mass,
#: inertia, gravity, base`` and the joint models: :func:`torchdyn_arm.algorithms.model.chain_params`)
_PER_MODEL = tuple(k in ("a", "b", "mass", "inertia", *JOINT_MODELS) for k in SYSTEMS["planar"][2])


def batched_entries(P) -> tuple:
    """Which entries of a chain's kernel parameters ``P`` :func:`parameter_batch` batches (bools)."""
    return (False,) * (len(P) - len(_PER_MODEL)) + _PER_MODEL


def parameter_batch(chains, like: torch.Tensor, repeat: int) -> tuple:
    """The kernel parameters of ``K`` chains that share their kinematics, for a batch of ``K · repeat`` samples
    in which sample ``k · repeat + w`` belongs to chain ``k``: the inertial parameters and dampings get a
    trailing batch dim ``(..., K · repeat)`` (also for one chain: one package signature serves every call), the
    kinematic ones stay shared. The kernels are elementwise in every parameter entry, so an entry ``(B,)``
    broadcasts like the state's rows: one step or rollout simulates K models (``tests/test_fitting.py`` checks
    it against each chain's own rollout)."""
    Ps = [chain_params(c, like) for c in chains]
    return tuple(torch.stack([P[k] for P in Ps], -1).repeat_interleave(repeat, -1).contiguous() if b else Ps[0][k]
                 for k, b in enumerate(batched_entries(Ps[0])))


# entry points that get compiled (:func:`torchdyn_arm.aot.call`: non-tensor, non-float arguments are baked in)


def physics(st: Structure):
    """The module whose ``del_step``, ``del_jacobian`` and ``velocity`` (and, for split structures, the split
    step's kernels) serve ``st``."""
    return SYSTEMS[st.kind][0]


def step_kernel(st: Structure, h: float, iters: int, P, q0, p0, tau, wv, stack: bool = True):
    """The system's ``del_step``: ``(q1, p1, err)`` (``stack=False``: ``q1``, ``p1`` as lists of rows)."""
    return physics(st).del_step(st, P, q0, p0, tau, wv, h, iters, stack)


def jacobian_kernel(st: Structure, h: float, P, q0, p0, q1, tau, wv):
    """The system's ``del_jacobian``: ``(B, n, n)``."""
    return physics(st).del_jacobian(st, P, q0, p0, q1, tau, wv, h)


def adjoint_kernel(st: Structure, h: float, params: bool, P, q0, p0, q1, tau, wv, gq1, gp1):
    """:func:`torchdyn_arm.fused.del_adjoint`: ``(gq0, gp0, gtau[, gP])``."""
    return fused.del_adjoint(st, P, q0, p0, q1, tau, wv, h, gq1, gp1, params)


def rk4_kernel(st: Structure, h: float, P, q, v, tau, wv):
    """:func:`torchdyn_arm.fused.rk4_step`: ``(q', v')``."""
    return fused.rk4_step(st, P, q, v, tau, wv, h)


def velocity_kernel(st: Structure, P, q, p, stack: bool = True):
    """The system's ``velocity``: ``(n, B)`` (``stack=False``: a list of rows)."""
    return physics(st).velocity(st, P, q, p, stack)


def energy_kernel(st: Structure, P, q, v):
    """A chain's mechanical energy ``(B,)`` and its tip point (world, ``d`` rows) at column-layout ``q, v``
    (:func:`torchdyn_arm.fused.energy_and_tip`)."""
    return fused.energy_and_tip(st, P, q, v)


def del_step_call(st: Structure, h: float, iters: int, P, q0, p0, tau, wv, tol: float, compile: bool = True,
                  batch: int = 2):
    """One DEL step ``(q1, p1, err, iterations)`` in column layout (the ``del_step`` outputs and the number of
    iterations) on compiled (``compile``) or eager kernels: one kernel (:func:`step_kernel`, ``iters`` Newton
    iterations), or for a :func:`~torchdyn_arm.structure.split` structure :func:`split_step`."""
    if not split(st):
        out = call(step_kernel, ("step_kernel", st, q0.dtype), st, h, iters, P, q0, p0, tau, wv, compile=compile,
                   batch=batch)
        return (*out, iters)
    return split_step(st, h, iters, P, q0, p0, tau, wv, tol, compile, batch)


def split_step(st: Structure, h: float, iters: int, P, q0, p0, tau, wv, tol: float, compile: bool = True,
               batch: int = 2):
    """The DEL step of a split structure: :func:`torchdyn_arm.solver.newton_chord` on the kernels of
    :func:`physics` (:mod:`torchdyn_arm.fused` for chains, :mod:`torchdyn_arm.fused_floating` for a floating
    base), compiled (``compile``) or eager. Returns ``(q1, p1, err, iterations)``."""
    run = lambda fn, *a: call(fn, (fn.__name__, a[0], q0.dtype), *a, compile=compile, batch=batch)  # a[0]: its st
    return newton_chord(run, physics(st), st, h, iters, P, q0, p0, tau, wv, tol)


def shared_split_step(st: Structure, h: float, iters: int, P, P0, q0, p0, tau, tol: float, models: int,
                      compile: bool = True):
    """A split DEL step of ``models`` models that differ by small perturbations (:func:`parameter_batch` with
    ``P0`` the first model's parameters: the Jacobian columns of a fit), column layout ``(n, K W)``: the warm
    start for all, the exact Jacobian from one Newton kernel call on the first model's ``W`` samples, then chord
    iterations of every sample with it until the batch meets ``tol``. At the perturbations' size their own
    Jacobians differ by as much, which only adds that factor to each chord contraction, and the Newton kernel
    (n tangents: most of a long chain's step) runs on ``1/K`` of the batch. Models too far apart to share a
    Jacobian fall back to the batch's own :func:`split_step`. Returns ``(q1, p1)``."""
    phys, B = physics(st), q0.shape[-1]
    W = B // models
    run = lambda fn, b, *a: call(fn, (fn.__name__, a[0], q0.dtype), *a, compile=compile, batch=b)  # a[0]: its st
    z = phys.warm_start(lambda fn, *a: run(fn, B, *a), st, h, P, q0, p0, tau, ())
    _, J = run(phys.newton_kernel, W, st, h, P0, q0[:, :W], p0[:, :W], z[:, :W].contiguous(),
               tau[:, :W].contiguous(), ())
    z, p1, _, _, converged = chord_iterations(lambda fn, *a: run(fn, B, *a), phys, st, h, P, q0, p0, z,
                                              J.repeat(1, 1, models), tau, (), tol, iters, 0)
    return (z, p1) if converged else split_step(st, h, iters, P, q0, p0, tau, (), tol, compile, B)[:2]


def del_jacobian_call(st: Structure, h: float, P, q0, p0, q1, tau, wv, compile: bool = True, batch: int = 2):
    """Exact ``∂r/∂q1`` ``(B, n, n)`` at ``q1`` (column layout) on the kernel that serves ``st``."""
    fn = physics(st).dense_jacobian_kernel if split(st) else jacobian_kernel
    return call(fn, (fn.__name__, st, q0.dtype), st, h, P, q0, p0, q1, tau, wv, compile=compile, batch=batch)
