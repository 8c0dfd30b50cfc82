"""TorchRL transforms for DexGraspEnv: point clouds and geometry features."""

from torchrl_dexgrasp.transforms.geometry import GeometryFeature
from torchrl_dexgrasp.transforms.pointcloud import ObjectPointCloud, ScenePointCloud

__all__ = ["GeometryFeature", "ObjectPointCloud", "ScenePointCloud"]
