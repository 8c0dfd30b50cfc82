"""SAC on DexGraspEnv (torchrl's SACLoss), through the same runner, checkpoints and evaluation as PPO.

    python recipes/sac.py                                   # box s=0.10, 64 envs, 2M frames
    python recipes/sac.py env.objects=procedural env.benchmark_preset=compare env.num_tasks=64
    python recipes/sac.py resume=true hydra.run.dir=outputs/sac/<run>

Writes checkpoint.pt (with the replay buffer unless sac.save_buffer=false), policy.pt, metrics.json
and result.json to the run directory; ``recipes/evaluate.py policy=<run>`` evaluates it again.
"""

from __future__ import annotations

import os
import sys
from functools import partial
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import hydra  # noqa: E402
from omegaconf import DictConfig  # noqa: E402

from torchrl_dexgrasp.stages import configs  # noqa: E402
from torchrl_dexgrasp.utils.config import check_overrides  # noqa: E402

configs.register()


@hydra.main(config_path="config/sac", config_name="sac", version_base=None)
def main(raw: DictConfig) -> None:
    cfg: configs.SACRecipeConfig = configs.to_object(raw, "sac")
    # the heavy imports after the config is checked: a bad setting is refused in under a second, not ~10 s
    import torch

    from torchrl_dexgrasp.stages.sac import train_sac
    from torchrl_dexgrasp.stages.train import run_training_recipe

    torch.set_num_threads(cfg.threads or os.cpu_count())
    out = Path(hydra.core.hydra_config.HydraConfig.get().runtime.output_dir)
    train = partial(train_sac, out_dir=out, collector=cfg.collector, sac=cfg.sac, model=cfg.model,
                    checkpoint=cfg.checkpoint, seed=cfg.seed, device=cfg.device, resume=cfg.resume)  # fmt: skip
    run_training_recipe(cfg, raw, out, "sac", train)


if __name__ == "__main__":
    check_overrides(configs.SACRecipeConfig, sys.argv[1:], "sac")
    main()
