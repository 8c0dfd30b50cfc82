"""Learning algorithms: each owns its update and its state; a runner owns the loop."""

from torchrl_dexgrasp.algorithms.base import Algorithm
from torchrl_dexgrasp.algorithms.ppo import PPO, PPOLossConfig, PPOOptimConfig

__all__ = ["Algorithm", "PPO", "PPOLossConfig", "PPOOptimConfig"]
