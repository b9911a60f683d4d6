"""The physics of a serial chain, each algorithm once, on the tuple algebra of :mod:`torchdyn_arm.algebra`:
the kernel parameters (:mod:`.model`), the forward kinematic recursion (:mod:`.kinematics`), the Lagrangian
gradient by subtree sums (:mod:`.lagrangian`), the composite-rigid-body mass matrix (:mod:`.crba`), recursive
Newton–Euler and forward dynamics (:mod:`.rnea`).

The kernels (:mod:`torchdyn_arm.fused`, :mod:`torchdyn_arm.fused_core`, :mod:`torchdyn_arm.fused_floating`) are
built on these functions, and they run compiled or eagerly on tensors: there is no second formulation in the
library (the tests hold the Jacobian form ``M = Kᵀ M̄ K`` as the independent oracle).
"""

__all__: list[str] = []
