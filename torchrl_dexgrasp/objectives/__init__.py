"""Loss modules of the paper's distillation (torchrl ``LossModule``s)."""

from torchrl_dexgrasp.objectives.dagger import DAggerValueLoss

__all__ = ["DAggerValueLoss"]
