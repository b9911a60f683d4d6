"""Floating-base systems, one import away: :class:`~torchdyn_arm.rigid_body.RigidBody` (a free rigid body,
:mod:`torchdyn_arm.rigid_body`), :class:`~torchdyn_arm.floating_base.FloatingBaseChain` (a free base body
carrying a spatial chain, :mod:`torchdyn_arm.floating_base`) and what they share,
:class:`~torchdyn_arm.floating_system.FloatingSystem` (:mod:`torchdyn_arm.floating_system`).
Their coordinates and dynamics are described in :mod:`torchdyn_arm.floating_system`.
"""

from .floating_base import FloatingBaseChain
from .floating_system import FloatingSystem
from .rigid_body import RigidBody

__all__ = ["FloatingSystem", "RigidBody", "FloatingBaseChain"]
