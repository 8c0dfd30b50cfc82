"""PPO through a curriculum of task subsets: GeoCurriculum, UniDexGrasp's object curriculum, or none.

    # GeoCurriculum with 4 stages (1 -> 16 -> 64 tasks -> all) on the compare benchmark, 20M frames
    python recipes/curriculum.py env.objects=procedural env.benchmark_preset=compare env.num_tasks=64 \\
        env.latent=benchmarks/results/ae_compare_encoder.pt collector.total_frames=20000000
    python recipes/curriculum.py ... curriculum.levels=[1,32] curriculum.stage_frames=[2000000,6000000]  # Geo(3)
    python recipes/curriculum.py ... curriculum.kind=ocl      # object -> category -> 3 categories -> all
    python recipes/curriculum.py ... curriculum.kind=none     # PPO on all tasks from the start
    python recipes/curriculum.py ... resume=true hydra.run.dir=<run>   # continue at the stage and frame it stopped

The tasks are drawn at the paper's level (object, scale, resting pose, yaw) into a bank whose P_0 are
encoded by env.latent's encoder (cached); each stage fine-tunes the previous stage's policy and
critic in one runner run, and the final stage trains on every task until collector.total_frames.
result.json records the stages and when each ended (``hooks``), beside the PPO recipe's evaluation.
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


@hydra.main(config_path="config/curriculum", config_name="curriculum", version_base=None)
def main(raw: DictConfig) -> None:
    cfg: configs.CurriculumRecipeConfig = configs.to_object(raw, "curriculum")
    # the heavy imports after the config is checked: a bad setting is refused in under a second, not ~10 s
    import torch

    from torchrl_dexgrasp.modules.pointnet import load_encoder
    from torchrl_dexgrasp.stages.curriculum import make_curriculum
    from torchrl_dexgrasp.stages.ppo import recipe_trainer
    from torchrl_dexgrasp.stages.train import run_training_recipe

    torch.set_num_threads(cfg.threads or os.cpu_count())
    out = Path(hydra.core.hydra_config.HydraConfig.get().runtime.output_dir)
    train = recipe_trainer(cfg, out)

    def hooks(tasks):
        encoder = load_encoder(cfg.env.latent) if cfg.env.latent else None
        return [make_curriculum(cfg.curriculum, tasks, encoder, append_scale=cfg.env.latent_size)]

    run_training_recipe(cfg, raw, out, "curriculum", train, hooks=hooks)


if __name__ == "__main__":
    check_overrides(configs.CurriculumRecipeConfig, sys.argv[1:], "curriculum", groups={"optim": configs.OPTIM_PRESETS})
    main()
