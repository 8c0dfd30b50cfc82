"""State teachers into the vision student: DAgger + value from the state specialists (or a
generalist) into a policy that sees only the robot state and the fused scene point cloud.

    # from the last specialists of an iGSL run (the paper's best path, P2 Table 2), PointNet backbone
    python recipes/vision.py teachers=outputs/igsl hydra.run.dir=outputs/vision_pn
    python recipes/vision.py teachers=outputs/curr_geo4 model.backbone=transpn     # from a generalist
    python recipes/vision.py ... model.leak_object_pose=true     # the reference's leak, as an ablation
    python recipes/vision.py ... resume=true hydra.run.dir=<run>
    # the vision loop from a saved VG_1 (its distillation skipped), e.g. the committed one
    python recipes/vision.py teachers=benchmarks/results/policies/igsl_kl4_specialists_it0.pt \
        start=benchmarks/results/policies/vision_pn_ss_2M.pt loop=true

result.json has the student's and the routed teachers' success per split (held and reached, per
scale) and their ratio; policy.pt is the student with its observation stack (the cloud included).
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


@hydra.main(config_path="config/vision", config_name="vision", version_base=None)
def main(raw: DictConfig) -> None:
    cfg: configs.VisionRecipeConfig = configs.to_object(raw, "vision")
    # the heavy imports after the config is checked: a bad setting is refused in under a second, not ~10 s
    import torch

    from torchrl_dexgrasp.stages.train import run_vision_recipe

    torch.set_num_threads(cfg.threads or os.cpu_count())
    run_vision_recipe(cfg, raw, Path(hydra.core.hydra_config.HydraConfig.get().runtime.output_dir))


if __name__ == "__main__":
    check_overrides(configs.VisionRecipeConfig, sys.argv[1:], "vision")
    main()
