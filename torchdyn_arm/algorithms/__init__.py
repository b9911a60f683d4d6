"""The physics of a chain, each algorithm once, on the tuple algebra of :mod:`torchdyn_arm.algebra`:
the kernel parameters (:mod:`.model`), the forward kinematic recursion (:mod:`.kinematics`), the Lagrangian
gradient by subtree sums (:mod:`.lagrangian`), the composite-rigid-body mass matrix (:mod:`.crba`), recursive
Newton–Euler and forward dynamics (:mod:`.rnea`).

The recursions run over the structure's parent array (:meth:`~torchdyn_arm.structure.Structure.parent`), as
Pinocchio's ``model.parents`` and MJX's ``body_tree``: a serial chain is the case ``parent[i] = i - 1``, and a
kinematic tree (:func:`~torchdyn_arm.structure.tree_structure`) needs no second copy. The models are serial
chains; a tree's links attach at their parent's distal point ``a_k + b_k``.

The kernels (:mod:`torchdyn_arm.fused`, :mod:`torchdyn_arm.fused_core`, :mod:`torchdyn_arm.fused_floating`) are
built on these functions, and they run compiled or eagerly on tensors: there is no second formulation in the
library (the tests hold the Jacobian form ``M = Kᵀ M̄ K`` as the independent oracle).
"""

__all__: list[str] = []
