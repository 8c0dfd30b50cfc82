"""Stage: PPO through a curriculum of task subsets (GeoCurriculum, the object curriculum, or none),
one runner run whose :class:`~torchrl_dexgrasp.curriculum.Curriculum` hook switches the env's task
sampler from stage to stage (method.md 5.4; supplementary Algorithm 2)."""

from __future__ import annotations

import logging
from collections.abc import Sequence

from torch import nn

from torchrl_dexgrasp.configs.stages import CurriculumConfig
from torchrl_dexgrasp.curriculum import Curriculum, build_bank, geo_levels, level_stages, object_curriculum_levels
from torchrl_dexgrasp.objects.tasks import Task

logger = logging.getLogger(__name__)

#: The final stage runs until training ends.
_TO_THE_END = 1 << 62


def make_curriculum(cfg: CurriculumConfig, tasks: Sequence[Task], encoder: nn.Module | None,
                    append_scale: bool = True, progress: bool = True) -> Curriculum | None:  # fmt: skip
    """The curriculum hook ``cfg`` describes over ``tasks`` (None for ``kind="none"``): a task bank
    encoded with ``encoder``, its levels, one stage per level and the final all-task stage."""
    if cfg.kind == "none":
        return None
    if encoder is None:
        raise ValueError(f"curriculum.kind={cfg.kind} orders tasks by their latent: set env.latent (an encoder)")
    bank = build_bank(tasks, encoder, max(cfg.bank_samples, len(tasks)), cfg.bank_seed, append_scale=append_scale,
                      progress=progress)  # fmt: skip
    if cfg.kind == "geo":
        levels = geo_levels(bank.z, cfg.levels, seed=cfg.bank_seed)
        names = [f"geo{i}:{len(lv)}" for i, lv in enumerate(levels)] + ["all"]
    else:
        levels = object_curriculum_levels(bank.z, bank.category, bank.object_id, cfg.representative, cfg.bank_seed)
        names = ["object", "category", f"{cfg.representative}-categories", "all"]
    stages = level_stages(levels, [*cfg.stage_frames, _TO_THE_END], names)
    cur = Curriculum(bank, stages, saturation=cfg.saturation, window=cfg.window)
    logger.info("curriculum %s: %s", cfg.kind, ", ".join(f"{s['name']} ({s['tasks']} tasks, {s['frames']} frames)"
                                                       for s in cur.summary()["stages"]))  # fmt: skip
    return cur
