"""Learning algorithms: each owns its update and its state; a runner owns the loop."""

from torchrl_dexgrasp.algorithms.base import Algorithm
from torchrl_dexgrasp.algorithms.dapg import DAPG, DAPGConfig
from torchrl_dexgrasp.algorithms.distillation import Distillation, DistillConfig
from torchrl_dexgrasp.algorithms.gail import GAIL, GAILConfig
from torchrl_dexgrasp.algorithms.ppo import PPO, PPOLossConfig, PPOOptimConfig
from torchrl_dexgrasp.algorithms.stacked_ppo import StackedPPO

__all__ = ["DAPG", "GAIL", "PPO", "Algorithm", "DAPGConfig", "DistillConfig", "Distillation", "GAILConfig",
           "PPOLossConfig", "PPOOptimConfig", "StackedPPO"]
