"""TorchRL transforms for DexGraspEnv: point clouds and geometry features."""

from torchrl_dexgrasp.transforms.geometry import EpisodeFeature, GeometryFeature
from torchrl_dexgrasp.transforms.pointcloud import ObjectPointCloud, ScenePointCloud

__all__ = ["EpisodeFeature", "GeometryFeature", "ObjectPointCloud", "ScenePointCloud"]
