"""TorchRL environments."""

from torchrl_dexgrasp.envs.grasp import (
    DexGraspEnv,
    FixedTaskSampler,
    PoseTaskSampler,
    TaskDraw,
    UniformTaskSampler,
    default_tasks,
    initial_quat,
)
from torchrl_dexgrasp.envs.observations import STATE_DIM, STATE_KEYS, state_observation

__all__ = [
    "DexGraspEnv",
    "FixedTaskSampler",
    "PoseTaskSampler",
    "TaskDraw",
    "initial_quat",
    "UniformTaskSampler",
    "default_tasks",
    "STATE_DIM",
    "STATE_KEYS",
    "state_observation",
]
