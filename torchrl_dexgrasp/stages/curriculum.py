"""Stage: PPO through a curriculum of task subsets (GeoCurriculum, the object curriculum, or none),
one runner run whose :class:`~torchrl_dexgrasp.curriculum.Curriculum` hook switches the env's task
sampler from stage to stage (method.md 5.4; supplementary Algorithm 2)."""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Sequence

from torch import nn

from torchrl_dexgrasp.curriculum import Curriculum, build_bank, geo_levels, level_stages, object_curriculum_levels
from torchrl_dexgrasp.objects.tasks import Task

logger = logging.getLogger(__name__)

#: The final stage runs until training ends.
_TO_THE_END = 1 << 62



@dataclasses.dataclass
class CurriculumConfig:
    """Which curriculum, its levels and stage budgets (recipe group ``curriculum``).

    ``kind``: ``geo`` (GeoCurriculum: ``levels`` sizes, each level split from the last by k-means on
    z), ``ocl`` (UniDexGrasp's object curriculum: one object, its category, ``representative``
    categories) or ``none``. Each level is a stage of ``stage_frames`` frames (one entry per level);
    the stage after the last level trains on every task until ``collector.total_frames``.
    """

    kind: str = "none"  # geo | ocl | none (the recipe's presets choose geo)
    levels: list = dataclasses.field(default_factory=lambda: [1, 16, 64])  # geo (the paper: [1, 300, 900])
    stage_frames: list = dataclasses.field(default_factory=lambda: [2_000_000, 3_000_000, 5_000_000])
    representative: int = 3  # ocl: representative categories of the third stage
    bank_samples: int = 4096  # tasks at pose level drawn for the bank (the paper: ~270k over 3,200 objects)
    bank_seed: int = 0
    saturation: float | None = None  # a stage also ends when its mean train/success_held reaches this
    window: int = 20  # batches averaged for saturation

    def __post_init__(self):
        if self.kind not in ("geo", "ocl", "none"):
            raise ValueError(f"curriculum.kind must be 'geo', 'ocl' or 'none', got {self.kind!r}")
        levels = 3 if self.kind == "ocl" else len(self.levels) if self.kind == "geo" else 0
        if self.kind != "none" and len(self.stage_frames) != levels:
            raise ValueError(f"curriculum.stage_frames needs one budget per level ({levels} for kind={self.kind}"
                             f"{'' if self.kind == 'ocl' else f', levels={list(self.levels)}'}), got "
                             f"{list(self.stage_frames)}")  # fmt: skip
        if any(int(f) < 1 for f in self.stage_frames) or self.bank_samples < 1 or self.representative < 1:
            raise ValueError("curriculum.stage_frames, bank_samples and representative must be >= 1")

    def frames_before_the_last_stage(self) -> int:
        return 0 if self.kind == "none" else sum(int(f) for f in self.stage_frames)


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
