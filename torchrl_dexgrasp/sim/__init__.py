"""MuJoCo scene and batched physics. Knows nothing of TorchRL."""

from torchrl_dexgrasp.sim.physics import BatchedPhysics
from torchrl_dexgrasp.sim.scene import GraspScene, ObjectAsset, SceneConfig

__all__ = ["BatchedPhysics", "GraspScene", "ObjectAsset", "SceneConfig"]
