"""Loss modules of the paper's distillation (torchrl ``LossModule``s) and PPO's loss on tensors."""

from torchrl_dexgrasp.objectives.dagger import DAggerValueLoss
from torchrl_dexgrasp.objectives.gaussian_ppo import GaussianPPOLoss

__all__ = ["DAggerValueLoss", "GaussianPPOLoss"]
