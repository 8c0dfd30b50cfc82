"""The runner's settings: what to collect and how (``collector``) and when to checkpoint (``checkpoint``;
:class:`~torchrl_dexgrasp.runners.Runner`)."""

from __future__ import annotations

import dataclasses

BACKENDS = ("process", "ray")


@dataclasses.dataclass
class CollectorConfig:
    """How much to collect (recipe group ``collector``)."""

    total_frames: int = 10_000_000
    rollout_steps: int = 8  # steps per env per batch (per update)
    workers: int = 1  # collection workers, each with its own env of env.num_envs envs (runners/collectors.py)
    backend: str = "process"  # where workers run: process (torchrl MultiSync/MultiAsyncCollector) | ray
    sync: bool = True  # every worker's rollout in every batch; false: one worker's batch at a time (process only)
    # torch's threads while the collector runs (the policy's forward between physics steps), the learner's
    # (`threads`) during the update; 0: the learner's throughout. One: a small policy gains little from two,
    # and torch's idle threads would spin against MuJoCo's pool (docs/results.md, issue 15). One process only
    policy_threads: int = 1

    def __post_init__(self):
        if int(self.policy_threads) != self.policy_threads or self.policy_threads < 0:
            raise ValueError(f"collector.policy_threads must be an integer >= 0, got {self.policy_threads}")
        for name in ("total_frames", "rollout_steps", "workers"):
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 1:
                raise ValueError(f"collector.{name} must be an integer >= 1, got {getattr(self, name)}")
        if self.backend not in BACKENDS:
            raise ValueError(f"collector.backend must be one of {', '.join(BACKENDS)}, got {self.backend!r}")
        if self.backend == "ray" and not self.sync:
            raise ValueError("collector.backend=ray supports sync=true only")


@dataclasses.dataclass
class CheckpointConfig:
    """When to write ``checkpoint.pt`` and ``policy.pt`` (recipe group ``checkpoint``); always at the end."""

    every: int = 50  # batches (updates)
    # and at least this many seconds after the last one (0: no floor): a distiller's checkpoint holds
    # its label buffer (about 150 MB, ~1 s to write), and its updates come every fraction of a second
    min_seconds: float = 0.0
    allow_pickle: bool = False  # resume from a checkpoint written before the safe format (only one you wrote)

    def __post_init__(self):
        if int(self.every) != self.every or self.every < 1:
            raise ValueError(f"checkpoint.every must be an integer >= 1, got {self.every}")
        if not self.min_seconds >= 0:
            raise ValueError(f"checkpoint.min_seconds must be >= 0, got {self.min_seconds}")
