"""Learning algorithms: each owns its update and its state; a runner owns the loop."""

from torchrl_dexgrasp.algorithms.base import Algorithm
from torchrl_dexgrasp.algorithms.distillation import Distillation, DistillConfig
from torchrl_dexgrasp.algorithms.ppo import PPO, PPOLossConfig, PPOOptimConfig

__all__ = ["Algorithm", "DistillConfig", "Distillation", "PPO", "PPOLossConfig", "PPOOptimConfig"]
