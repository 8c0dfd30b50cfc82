"""Iterative generalist-specialist learning (iGSL), state policies: from a generalist (the
curriculum's SG_1), K specialists per GeoCluster fine-tuned with PPO, distilled with DAgger + value
into the next generalist, repeated until the gain is under igsl.min_gain.

    # from the GeoCurriculum run on the compare benchmark, 4 clusters, the specialists one after another
    python recipes/curriculum.py hydra.run.dir=outputs/curr_geo4           # SG_1
    python recipes/igsl.py start=outputs/curr_geo4 hydra.run.dir=outputs/igsl
    python recipes/igsl.py ... igsl.mode=stacked env.num_envs=1024       # all 4 at once, 256 envs each
    python recipes/igsl.py ... resume=true                                # continue in the run it stopped in

igsl.json records, per iteration, every specialist's success on its own cluster, the next
generalist's on each cluster and per split, the gain and the frames; policy.pt is the last generalist.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import hydra  # noqa: E402
from omegaconf import DictConfig  # noqa: E402

from torchrl_dexgrasp.stages import configs  # noqa: E402
from torchrl_dexgrasp.utils.config import check_overrides  # noqa: E402

configs.register()


@hydra.main(config_path="config/igsl", config_name="igsl", version_base=None)
def main(raw: DictConfig) -> None:
    cfg: configs.IGSLRecipeConfig = configs.to_object(raw, "igsl")
    # the heavy imports after the config is checked: a bad setting is refused in under a second, not ~10 s
    import torch

    from torchrl_dexgrasp.stages.train import run_igsl_recipe

    torch.set_num_threads(cfg.threads or os.cpu_count())
    run_igsl_recipe(cfg, raw, Path(hydra.core.hydra_config.HydraConfig.get().runtime.output_dir))


if __name__ == "__main__":
    check_overrides(configs.IGSLRecipeConfig, sys.argv[1:], "igsl")
    main()
