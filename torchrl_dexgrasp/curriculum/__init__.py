"""Task bank, GeoCurriculum, object curriculum and GeoClustering (method.md 5.4-5.5)."""

from torchrl_dexgrasp.curriculum.bank import (
    GroupedPoseSampler,
    TaskBank,
    build_bank,
    draw_entries,
    encode_entries,
    env_groups,
    initial_cloud,
)
from torchrl_dexgrasp.curriculum.clustering import Clustering, latent_router, task_router
from torchrl_dexgrasp.curriculum.geo import geo_levels, kmeans, nearest
from torchrl_dexgrasp.curriculum.ocl import object_curriculum_levels
from torchrl_dexgrasp.curriculum.schedule import Curriculum, Stage, level_stages

__all__ = ["Clustering", "Curriculum", "GroupedPoseSampler", "Stage", "TaskBank", "build_bank", "draw_entries",
           "encode_entries", "env_groups", "geo_levels", "initial_cloud", "kmeans", "latent_router", "level_stages",
           "nearest", "object_curriculum_levels", "task_router"]
