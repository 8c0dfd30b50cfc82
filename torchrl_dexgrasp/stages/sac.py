"""Stage: SAC (torchrl's SACLoss) on any batched env, through the :class:`~torchrl_dexgrasp.runners.Runner`."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import torch
from torchrl.envs import EnvBase

from torchrl_dexgrasp.algorithms.sac import SAC, SACConfig
from torchrl_dexgrasp.configs.models import SACModelConfig
from torchrl_dexgrasp.modules.specs import sac_policy_spec
from torchrl_dexgrasp.runners.runner import CheckpointConfig, CollectorConfig, Runner, RunResult


def train_sac(env_factory: Callable[[], EnvBase], out_dir: str | Path, *, collector: CollectorConfig | None = None,
              sac: SACConfig | None = None, model: SACModelConfig | None = None,
              checkpoint: CheckpointConfig | None = None, seed: int = 0, device: str = "cpu",
              observation: Sequence[dict] | None = None, resume: bool = False,
              **runner_kwargs) -> RunResult:  # fmt: skip
    """Train a policy with SAC (arguments as :func:`~torchrl_dexgrasp.stages.ppo.train_ppo`'s)."""
    model, sac = model or SACModelConfig(), sac or SACConfig()

    def make_sac(env: EnvBase, dev: torch.device) -> SAC:
        obs_dim = env.observation_spec[model.obs_key].shape[-1]
        spec = sac_policy_spec(obs_dim, env.action_spec_unbatched.shape[-1], model.hidden, obs_key=model.obs_key,
                               observation=observation)  # fmt: skip
        modules = spec.build()
        return SAC(modules["actor"].to(dev), modules["qvalue"].to(dev), sac, device=dev, spec=spec)

    runner_kwargs.setdefault("desc", "sac")
    runner = Runner(env_factory, make_sac, out_dir, collector=collector or CollectorConfig(rollout_steps=1),
                    checkpoint=checkpoint, seed=seed, device=device, **runner_kwargs)  # fmt: skip
    return runner.run(resume=resume)
