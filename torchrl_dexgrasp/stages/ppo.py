"""Stage: PPO on any batched env, through the :class:`~torchrl_dexgrasp.runners.Runner`.

A callable building block: curriculum and specialist stages call :func:`train_ppo` in a loop,
passing the policy and critic of the previous stage.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path

import torch
from torchrl.envs import EnvBase

from torchrl_dexgrasp.algorithms.ppo import PPO, PPOLossConfig, PPOOptimConfig, check_minibatches
from torchrl_dexgrasp.configs.models import MLPConfig
from torchrl_dexgrasp.modules.specs import PolicySpec
from torchrl_dexgrasp.runners.runner import CheckpointConfig, CollectorConfig, Runner, RunResult


def train_ppo(env_factory: Callable[[], EnvBase], out_dir: str | Path, *, collector: CollectorConfig | None = None,
              loss: PPOLossConfig | None = None, optim: PPOOptimConfig | None = None, model: MLPConfig | None = None,
              checkpoint: CheckpointConfig | None = None, seed: int = 0, device: str = "cpu", actor=None, critic=None,
              spec: PolicySpec | None = None, observation: Sequence[dict] | None = None, resume: bool = False,
              **runner_kwargs) -> RunResult:  # fmt: skip
    """Train a policy with PPO.

    Args:
        env_factory: builds the (transformed) env; it must emit ``model.obs_key``.
        out_dir: the run directory (``checkpoint.pt``, ``policy.pt``, ``metrics.json``).
        collector, loss, optim, model, checkpoint: the settings of each part (defaults: Table B).
        seed: torch seed and env seed.
        device: the learner's device (``"cpu"``, ``"cuda"``); physics stays where the env runs it.
        actor, critic: modules to start from (e.g. the previous curriculum stage's), with their
            ``spec``; new MLPs of ``model`` otherwise.
        observation: the observation transform stack recorded in the policy spec (default: the
            state vector, :func:`~torchrl_dexgrasp.envs.state_observation`).
        resume: continue from ``out_dir/checkpoint.pt`` exactly (see :class:`~torchrl_dexgrasp.runners.Runner`).
        runner_kwargs: ``log``, ``log_every``, ``evaluator``, ``eval_every``, ``hooks``, ``config``,
            ``progress`` of the runner.

    Returns:
        The :class:`~torchrl_dexgrasp.runners.RunResult`: ``.algorithm.actor``, ``.algorithm.critic``,
        ``.metrics`` (the last batch's) and ``.evals``.
    """
    model = model or MLPConfig()
    loss, optim = loss or PPOLossConfig(), optim or PPOOptimConfig()

    def make_ppo(env: EnvBase, dev: torch.device) -> PPO:
        check_minibatches(env.batch_size.numel() * (collector or CollectorConfig()).rollout_steps, loss.minibatches)
        if actor is not None and critic is not None:
            a, c, s = actor, critic, spec
        else:
            s = model.spec(env, observation)
            modules = s.build()
            a, c = modules["actor"], modules["critic"]
        return PPO(a.to(dev), c.to(dev), loss, optim, device=dev, spec=s)

    runner_kwargs.setdefault("desc", "ppo")
    runner = Runner(env_factory, make_ppo, out_dir, collector=collector, checkpoint=checkpoint, seed=seed,
                    device=device, **runner_kwargs)  # fmt: skip
    return runner.run(resume=resume)


def recipe_trainer(cfg, out_dir: str | Path) -> Callable[..., RunResult]:
    """:func:`train_ppo` with a recipe config's groups bound (``collector``, ``loss``, ``optim``,
    ``model``, ``checkpoint``, ``seed``, ``device``, ``resume``): what the PPO and curriculum recipes
    hand :func:`~torchrl_dexgrasp.stages.train.run_training_recipe`."""
    return partial(train_ppo, out_dir=out_dir, collector=cfg.collector, loss=cfg.loss, optim=cfg.optim,
                   model=cfg.model, checkpoint=cfg.checkpoint, seed=cfg.seed, device=cfg.device,
                   resume=cfg.resume)  # fmt: skip
