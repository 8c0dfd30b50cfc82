"""Stage: K specialists cloned from a generalist, each fine-tuned with PPO on the tasks of its cluster
(method.md 5.5; supplementary Algorithm A), one after another.

Each specialist is a copy of the generalist's actor and critic (observation statistics included)
trained through the runner in its own run directory, with a
:class:`~torchrl_dexgrasp.curriculum.Curriculum` of one stage that hands the env its cluster's bank
entries; a killed stage resumes with the specialist it stopped in (finished ones are read back).
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
from torch import nn
from torchrl.envs import EnvBase

from torchrl_dexgrasp.algorithms.ppo import PPOLossConfig, PPOOptimConfig
from torchrl_dexgrasp.curriculum import Curriculum, Stage, TaskBank
from torchrl_dexgrasp.modules.specs import CHECKPOINT_FILE, PolicySpec
from torchrl_dexgrasp.runners.runner import CheckpointConfig, CollectorConfig, RunResult
from torchrl_dexgrasp.stages.ppo import train_ppo


def train_specialists(env_factory: Callable[[], EnvBase], out_dir: str | Path, *, actor: nn.Module, critic: nn.Module,
                      spec: PolicySpec, bank: TaskBank, labels: np.ndarray, clusters: Sequence[int] | None = None,
                      collector: CollectorConfig | None = None, loss: PPOLossConfig | None = None,
                      optim: PPOOptimConfig | None = None, checkpoint: CheckpointConfig | None = None, seed: int = 0,
                      device: str = "cpu", resume: bool = False, **runner_kwargs) -> dict[int, RunResult]:  # fmt: skip
    """Fine-tune one specialist per cluster, one after another; ``out_dir/specialist_<k>`` each.

    Args:
        env_factory: builds the env (its tasks are the bank's task ids).
        out_dir: the stage's directory.
        actor, critic, spec: the generalist (copied, never changed).
        bank: the task bank; ``labels`` ``[M]`` the cluster of each bank entry
            (:meth:`~torchrl_dexgrasp.curriculum.Clustering.fit`).
        clusters: which clusters get a specialist (all, in order, by default).
        collector: each specialist's frames (``total_frames`` per specialist).
        loss, optim, checkpoint, seed, device: as :func:`~torchrl_dexgrasp.stages.ppo.train_ppo`.
        resume: continue a killed stage: a specialist with a checkpoint resumes (or, finished, is read back).

    Returns:
        ``{cluster: RunResult}``.
    """
    labels = np.asarray(labels)
    if len(labels) != len(bank):
        raise ValueError(f"labels has {len(labels)} entries, the bank {len(bank)}")
    clusters = sorted(set(labels.tolist())) if clusters is None else list(clusters)
    hooks = list(runner_kwargs.pop("hooks", []))
    out: dict[int, RunResult] = {}
    for k in clusters:
        entries = np.flatnonzero(labels == k)
        if not len(entries):
            raise ValueError(f"cluster {k} has no task in the bank")
        run_dir = Path(out_dir) / f"specialist_{k}"
        hook = Curriculum(bank, [Stage(f"cluster{k}", entries, 1 << 62)])
        out[k] = train_ppo(env_factory, run_dir, collector=collector, loss=loss, optim=optim, checkpoint=checkpoint,
                           seed=seed + k, device=device, actor=copy.deepcopy(actor), critic=copy.deepcopy(critic),
                           spec=spec, hooks=[hook, *hooks],
                           resume=resume and (run_dir / CHECKPOINT_FILE).exists(),
                           desc=f"specialist {k}", **runner_kwargs)  # fmt: skip
    return out
