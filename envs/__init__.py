"""Gymnasium environments on torchdyn_arm's physics (installed as ``torchdyn_arm.envs``).

``torchdyn_arm/ForcedDoublePendulum-v1`` (and v0, the earlier reward) is registered when ``torchdyn_arm`` is
imported (if gymnasium is installed): ``gym.make`` gives :class:`ForcedDoublePendulumEnv`, ``gym.make_vec(...,
vectorization_mode="vector_entry_point")`` gives :class:`ForcedDoublePendulumVectorEnv`. :class:`SB3VecEnv`
(imported on demand: it needs stable-baselines3) adapts the latter to stable-baselines3.
"""

from .double_pendulum import ForcedDoublePendulumEnv
from .vector import ForcedDoublePendulumVectorEnv

__all__ = ["ForcedDoublePendulumEnv", "ForcedDoublePendulumVectorEnv", "SB3VecEnv", "ENV_ID"]

ENV_ID = "torchdyn_arm/ForcedDoublePendulum-v1"


def __getattr__(name):
    if name == "SB3VecEnv":
        from .sb3 import SB3VecEnv

        return SB3VecEnv
    raise AttributeError(name)
