"""TorchRL environments."""

from torchrl_dexgrasp.envs.grasp import DexGraspEnv, FixedTaskSampler, UniformTaskSampler, default_tasks
from torchrl_dexgrasp.envs.observations import STATE_DIM, STATE_KEYS, state_observation

__all__ = [
    "DexGraspEnv",
    "FixedTaskSampler",
    "UniformTaskSampler",
    "default_tasks",
    "STATE_DIM",
    "STATE_KEYS",
    "state_observation",
]
