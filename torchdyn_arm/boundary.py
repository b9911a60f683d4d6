"""The boundary checks of every system's calls (chains and floating systems): the one home of "validate at the
boundary".

A system's public call validates its inputs here, outside the kernels, so that the eager and the compiled paths
keep the same error promise (a ``ValueError`` naming the argument, the expected and the given) and the kernels
never check. The integrators, the RK4 stepper and the identification validate through the same methods.
"""

from __future__ import annotations

import torch

from ._batch import check_compatible, check_finite, check_float_dtype, check_last_dim
from .wrench import wrench_fields

__all__ = ["Boundary"]


class Boundary:
    """Input validation shared by :class:`~torchdyn_arm.serial.SerialChain` and
    :class:`~torchdyn_arm.floating_system.FloatingSystem` (a mixin: no state of its own).

    A system provides ``nv`` (velocity size), ``dim`` (2: planar, 3: spatial) and ``_check_wrenches``; a system
    whose configuration or generalized force is not a plain ``(..., nv)`` vector (a floating base's unit
    quaternion, its joint torques padded with a base wrench) overrides ``_check_config`` / ``_check_force``.
    """

    def _check_state(self, x: torch.Tensor, name: str, finite: bool = True) -> torch.Tensor:
        """A ``(..., nv)`` float32/float64 tensor, finite unless ``finite=False`` (the integrators check that
        lazily: only when a step fails, so the hot path pays no host sync)."""
        check_last_dim(x, self.nv, name)
        check_float_dtype(x, name)
        return check_finite(x, name) if finite else x

    def _check_config(self, q: torch.Tensor, name: str, finite: bool = True) -> torch.Tensor:
        """A configuration: a ``(..., nv)`` vector unless the system overrides this."""
        return self._check_state(q, name, finite)

    def _check_force(self, tau: torch.Tensor, name: str, finite: bool = True) -> torch.Tensor:
        """A generalized force: a ``(..., nv)`` vector unless the system overrides this."""
        return self._check_state(tau, name, finite)

    def _validate(self, states, wrenches=None, finite: bool = True):
        """The boundary check of a call with several inputs: ``states`` as ``(name, x, kind)`` with kind
        ``"config"``, ``"state"`` or ``"force"`` (x None passes through), then the wrenches (normalized to the
        first state's dtype and device), then one dtype and device for all and broadcasting batch dims.
        Returns ``(list of tensors, wrenches)``."""
        checks = {"config": self._check_config, "state": self._check_state, "force": self._check_force}
        out = [None if x is None else checks[kind](x, name, finite=finite) for name, x, kind in states]
        ws = None if wrenches is None else self._check_wrenches(wrenches, like=out[0], finite=finite)
        named = [(name, x, 1) for (name, _, _), x in zip(states, out, strict=True)]
        fields = wrench_fields(ws or (), self.dim)
        check_compatible(*named, *fields)
        if self.dim == 2 and ws:
            _check_planar_torques(named, fields)
        return out, ws


def _check_planar_torques(named, fields) -> None:
    """A planar torque is one number per sample: it may not add batch dims of its own (a ``(3,)`` torque beside
    unbatched states and force is a 3-vector given to a planar chain, not a batch of three)."""
    shapes = [t.shape[: t.dim() - k] for n, t, k in (*named, *fields)
              if isinstance(t, torch.Tensor) and not n.endswith(".torque")]
    batch = torch.broadcast_shapes(*shapes)
    for name, t, _ in fields:
        if name.endswith(".torque") and torch.broadcast_shapes(batch, t.shape) != batch:
            raise ValueError(f"{name} of a planar chain is one number per sample (about +z), of a shape within "
                             f"the batch shape {tuple(batch)} of the other inputs; got shape {tuple(t.shape)} "
                             "(a 3-vector torque needs a SpatialChain)")
