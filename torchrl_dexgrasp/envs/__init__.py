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
from torchrl_dexgrasp.envs.observations import (
    ROBOT_STATE_DIM,
    ROBOT_STATE_KEYS,
    STATE_DIM,
    STATE_KEYS,
    robot_observation,
    state_observation,
)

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
    "ROBOT_STATE_DIM",
    "ROBOT_STATE_KEYS",
    "robot_observation",
    "state_observation",
]
