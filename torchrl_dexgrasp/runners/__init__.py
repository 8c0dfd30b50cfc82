"""The training loop every stage runs: :class:`Runner`."""

from torchrl_dexgrasp.runners.runner import (
    CheckpointConfig,
    CollectorConfig,
    Runner,
    RunResult,
    learner_device,
    read_checkpoint,
)

__all__ = ["CheckpointConfig", "CollectorConfig", "Runner", "RunResult", "learner_device", "read_checkpoint"]
