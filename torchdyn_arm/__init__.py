"""torchdyn_arm: batched, differentiable robot dynamics in PyTorch.

Serial-chain kinematics and Lagrangian dynamics (M = Kᵀ M̄ K), quaternion calculus, and discrete mechanics
(variational integrators). Conventions: DESIGN.md §2 and the README's conventions box.
"""

from . import discrete, quaternion
from .chain import PlanarChain, SerialChain, SpatialChain, double_pendulum
from .integrators import RK4, ConvergenceError, StepInfo, Trajectory, VariationalIntegrator
from .kinematics import Kinematics
from .urdf import to_urdf
from .wrench import Wrench

__version__ = "0.1.0"

__all__ = [
    "quaternion",
    "discrete",
    "Kinematics",
    "SerialChain",
    "PlanarChain",
    "SpatialChain",
    "double_pendulum",
    "Wrench",
    "VariationalIntegrator",
    "RK4",
    "Trajectory",
    "StepInfo",
    "ConvergenceError",
    "to_urdf",
    "__version__",
]
