"""PPO on DexGraspEnv: one object or a set of procedural tasks (the PPO stage of the pipeline).

    python recipes/ppo.py                                   # CPU preset, box at s=0.06
    python recipes/ppo.py ppo_preset=paper                  # Table B sizes
    python recipes/ppo.py env.objects=procedural env.num_tasks=30 total_frames=20000000
    python recipes/ppo.py resume=true hydra.run.dir=outputs/ppo/<run>   # continue a killed run exactly

Writes checkpoint.pt, metrics.json and result.json (with commit, versions, seed, preset) to the run
directory; W&B logs offline unless logger.backend says otherwise.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.envs import TransformedEnv

from torchrl_dexgrasp.envs import DexGraspEnv, state_observation
from torchrl_dexgrasp.objects.builtin import builtin_task
from torchrl_dexgrasp.objects.tasks import procedural_benchmark
from torchrl_dexgrasp.stages.ppo import PPOConfig, train_ppo
from torchrl_dexgrasp.utils.logging import make_logger, run_metadata


@hydra.main(config_path="config", config_name="ppo", version_base=None)
def main(cfg: DictConfig) -> None:
    torch.set_num_threads(cfg.threads or os.cpu_count())
    out = Path(hydra.core.hydra_config.HydraConfig.get().runtime.output_dir)
    if cfg.resume and not (out / "checkpoint.pt").exists():
        raise SystemExit(f"resume=true needs the run directory of the run to continue: pass "
                         f"hydra.run.dir=<that directory> (no checkpoint.pt in {out})")  # fmt: skip
    if cfg.env.objects == "builtin":
        tasks = [builtin_task(cfg.env.category, cfg.env.scale)]
    else:
        split = procedural_benchmark(cfg.env.benchmark_preset, seed=cfg.seed).split(cfg.env.split)
        tasks = split.subset(range(min(cfg.env.num_tasks, len(split))))

    def make_env():
        return TransformedEnv(DexGraspEnv(tasks, num_envs=cfg.num_envs, reward=cfg.env.reward, seed=cfg.seed),
                              state_observation())  # fmt: skip

    ppo = PPOConfig(
        total_frames=int(cfg.total_frames), rollout_steps=cfg.collector.rollout_steps, epochs=cfg.collector.epochs,
        minibatches=cfg.collector.minibatches, gamma=cfg.loss.gamma, gae_lambda=cfg.loss.gae_lambda,
        clip_epsilon=cfg.loss.clip_epsilon, entropy_coeff=cfg.loss.entropy_coeff, value_coeff=cfg.loss.value_coeff,
        lr=cfg.optim.lr, desired_kl=cfg.optim.desired_kl, max_grad_norm=cfg.optim.max_grad_norm,
        init_std=cfg.model.init_std, hidden=tuple(cfg.model.hidden), obs_norm=cfg.model.obs_norm, seed=cfg.seed,
        checkpoint_every=cfg.checkpoint.every,
    )  # fmt: skip
    log = make_logger(cfg.logger.backend, out, cfg.logger.exp_name, cfg.logger.project,
                      OmegaConf.to_container(cfg, resolve=True))  # fmt: skip
    result = train_ppo(make_env, ppo, out, log=log, resume=cfg.resume)
    record = {"recipe": "ppo", **run_metadata(cfg.seed, cfg.preset_name), "final": result.metrics,
              "config": OmegaConf.to_container(cfg, resolve=True)}  # fmt: skip
    (out / "result.json").write_text(json.dumps(record, indent=2))
    print(json.dumps(result.metrics, indent=2))
    print(f"run directory: {out}")
    if log is not None and hasattr(log, "experiment") and hasattr(log.experiment, "finish"):
        log.experiment.finish()


if __name__ == "__main__":
    main()
