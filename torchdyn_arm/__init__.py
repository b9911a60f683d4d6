"""torchdyn_arm: batched, differentiable robot dynamics in PyTorch.

Serial-chain kinematics and Lagrangian dynamics (M = Kᵀ M̄ K), quaternion calculus, and discrete mechanics
(variational integrators). Conventions: the docs' Concepts and conventions page.
"""

from . import (
    control,
    discrete,
    excitation,
    fitting,  # noqa: E402  (after the classes it uses)
    identification,
    quaternion,
    recordings,
    shooting,
    testing,
)
from .chain import PlanarChain, SerialChain, SpatialChain, double_pendulum
from .chain_files import load_chain
from .floating import FloatingBaseChain, RigidBody
from .integrators import VariationalIntegrator
from .kinematics import Kinematics
from .parameters import JointLimits
from .rk4 import RK4
from .stepping import ConvergenceError, StepInfo, Trajectory
from .urdf import to_urdf
from .wrench import Wrench

__version__ = "0.1.0"


def _register_envs() -> None:
    """Register ``torchdyn_arm/ForcedDoublePendulum-v1`` (and v0, its reward without the hold bonus) with
    Gymnasium, if it is installed (optional)."""
    try:
        import gymnasium
    except ImportError:
        return
    for version, kwargs in (("v1", {}), ("v0", {"hold_bonus": 0.0})):
        env_id = f"torchdyn_arm/ForcedDoublePendulum-{version}"
        if env_id not in gymnasium.registry:
            gymnasium.register(
                id=env_id,
                entry_point="torchdyn_arm.envs:ForcedDoublePendulumEnv",
                vector_entry_point="torchdyn_arm.envs:ForcedDoublePendulumVectorEnv",
                max_episode_steps=200,
                kwargs=kwargs,
            )


_register_envs()

__all__ = [
    "control",
    "quaternion",
    "discrete",
    "testing",
    "Kinematics",
    "SerialChain",
    "PlanarChain",
    "SpatialChain",
    "JointLimits",
    "double_pendulum",
    "RigidBody",
    "FloatingBaseChain",
    "Wrench",
    "VariationalIntegrator",
    "RK4",
    "Trajectory",
    "StepInfo",
    "ConvergenceError",
    "to_urdf",
    "fitting",
    "recordings",
    "shooting",
    "identification",
    "excitation",
    "load_chain",
    "__version__",
]
