"""PPO on DexGraspEnv: one object or a set of procedural tasks (the PPO stage of the pipeline).

    python recipes/ppo.py                                   # CPU preset, box at s=0.10
    python recipes/ppo.py preset=paper                      # Table B sizes
    python recipes/ppo.py env.objects=procedural env.num_tasks=30 env.num_categories=10 collector.total_frames=20000000
    python recipes/ppo.py env.objects=procedural env.benchmark_preset=compare env.num_tasks=64   # the compare benchmark
    python recipes/ppo.py env.scene.root_force=833.3        # any SceneConfig field (here: the reference root)
    python recipes/ppo.py optim.kl=approx loss.epochs=3     # any field of PPORecipeConfig (stages/configs.py)
    python recipes/ppo.py eval.every=1000000                # eval/* every 1M frames
    python recipes/ppo.py env.latent=<autoencoder run>/encoder.pt   # the geometry latent z = E(P_0) in the state
    python recipes/ppo.py resume=true hydra.run.dir=outputs/ppo/<run>   # continue a killed run exactly
    python recipes/ppo.py preset=paper device=cuda          # learner on a GPU (a CUDA build of torch)

Writes checkpoint.pt, policy.pt (spec + weights, safe to load), metrics.json and result.json (with
commit, versions, seed, preset) to the run directory; W&B logs offline unless logger.backend says
otherwise.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # for the evaluation video, before mujoco is imported

import hydra  # noqa: E402
from omegaconf import DictConfig  # noqa: E402

from torchrl_dexgrasp.stages import configs  # noqa: E402
from torchrl_dexgrasp.utils.config import check_overrides  # noqa: E402

configs.register()


@hydra.main(config_path="config/ppo", config_name="ppo", version_base=None)
def main(raw: DictConfig) -> None:
    cfg: configs.PPORecipeConfig = configs.to_object(raw, "ppo")
    # the heavy imports after the config is checked: a bad setting is refused in under a second, not ~10 s
    import torch

    from torchrl_dexgrasp.stages.ppo import recipe_trainer
    from torchrl_dexgrasp.stages.train import run_training_recipe

    torch.set_num_threads(cfg.threads or os.cpu_count())
    out = Path(hydra.core.hydra_config.HydraConfig.get().runtime.output_dir)
    train = recipe_trainer(cfg, out)
    run_training_recipe(cfg, raw, out, "ppo", train)


if __name__ == "__main__":
    check_overrides(configs.PPORecipeConfig, sys.argv[1:], "ppo", groups={"optim": configs.OPTIM_PRESETS})
    main()
