"""``GeometryFeature``: a frozen point-cloud encoder applied to P_0, appended to the state; and
``EpisodeFeature``: a frozen vision backbone's feature of each episode's first frame."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.data import Composite, Unbounded

from torchrl_dexgrasp.transforms._episode import EpisodeConstant

#: The appended size is in units of the largest object scale of the benchmark (metres).
SIZE_UNIT = 0.15


def size_feature(clouds: torch.Tensor) -> torch.Tensor:
    """``[..., 1]`` the object's size: the bounding radius of ``clouds`` ``[..., P, 3]`` about their
    bounding-box centre, divided by :data:`SIZE_UNIT`."""
    centre = (clouds.amax(dim=-2, keepdim=True) + clouds.amin(dim=-2, keepdim=True)) / 2
    return (clouds - centre).norm(dim=-1).amax(dim=-1, keepdim=True) / SIZE_UNIT


class GeometryFeature(EpisodeConstant):
    """Encode P_0 with a frozen encoder on every reset; every step carries the episode's latent.

    Reads ``in_key`` (default ``("pointcloud", "object_initial")``, from
    :class:`~torchrl_dexgrasp.transforms.ObjectPointCloud`, which must come first) and writes
    ``out_key`` (``"geometry_feature"``, ``[N, latent_dim]``), multiplied by ``scale``. Only the
    envs being reset are encoded.

    Args:
        encoder: a module mapping ``[B, 1024, 3]`` to ``[B, latent_dim]``; it is frozen here.
        scale: factor on the latent (the reference multiplies its feature by 0.1).
        append_scale: append the object's size, the bounding radius of P_0 about its bounding-box
            centre divided by 0.15 m (the largest scale): ``[N, latent_dim + 1]``. A unit-sphere
            encoder (the reference's) normalises size away, and size is what most decides whether
            a grasp succeeds (docs/results.md), so the state policy gets it explicitly.

    Examples:
        >>> from torchrl.envs import Compose, TransformedEnv
        >>> from torchrl_dexgrasp.envs import DexGraspEnv
        >>> from torchrl_dexgrasp.modules.pointnet import PointNetEncoder
        >>> from torchrl_dexgrasp.transforms import ObjectPointCloud
        >>> env = TransformedEnv(DexGraspEnv(num_envs=2, seed=0),
        ...                      Compose(ObjectPointCloud(), GeometryFeature(PointNetEncoder())))
        >>> env.reset()["geometry_feature"].shape
        torch.Size([2, 64])
    """

    def __init__(self, encoder: nn.Module, in_key=("pointcloud", "object_initial"), out_key="geometry_feature",
                 scale: float = 1.0, append_scale: bool = False):  # fmt: skip
        super().__init__(in_keys=[in_key], out_key=out_key)
        self.encoder = encoder.eval().requires_grad_(False)
        self.scale = float(scale)
        self.append_scale = bool(append_scale)
        with torch.no_grad():
            self.value_shape = (int(self.encoder(torch.zeros(1, 1024, 3)).shape[-1]) + self.append_scale,)

    def _compute(self, ids: torch.Tensor, tensordict_reset: TensorDictBase) -> torch.Tensor:
        clouds = tensordict_reset.get(self.in_keys[0])[ids.to(tensordict_reset.device)].cpu().float()
        with torch.no_grad():
            latent = self.encoder(clouds) * self.scale
        if not self.append_scale:
            return latent
        return torch.cat([latent, size_feature(clouds)], dim=-1)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec[self.out_keys[0]] = Unbounded((*observation_spec.shape, *self.value_shape),
                                                       dtype=torch.float32, device=observation_spec.device)  # fmt: skip
        return observation_spec


class EpisodeFeature(EpisodeConstant):
    """The vision stage's f = B(P_0): a frozen vision net's backbone feature of each episode's first
    frame (its scene cloud and robot state), written on every reset and carried by every step, so
    that a distillation sample can be routed to the GeoCluster of its episode (method.md 5.5,
    vision stage).

    Args:
        net: a :class:`~torchrl_dexgrasp.modules.vision.VisionPolicyNet` (a snapshot; frozen here).
        in_keys: its inputs, written by the transforms before this one.
        out_key: ``"vision_feature"``, ``[N, feature_dim]``.
    """

    def __init__(self, net: nn.Module, in_keys=(("pointcloud", "points"), ("pointcloud", "mask"), "robot_state"),
                 out_key="vision_feature"):  # fmt: skip
        super().__init__(in_keys=list(in_keys), out_key=out_key)
        self.net = net.eval().requires_grad_(False)
        self.value_shape = (int(net.backbone.out_dim),)

    def _compute(self, ids: torch.Tensor, tensordict_reset: TensorDictBase) -> torch.Tensor:
        idx = ids.to(tensordict_reset.device)
        inputs = [tensordict_reset.get(k)[idx].float() for k in self.in_keys]
        with torch.no_grad():
            return self.net.feature(*inputs).cpu()

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec[self.out_keys[0]] = Unbounded((*observation_spec.shape, *self.value_shape),
                                                       dtype=torch.float32, device=observation_spec.device)  # fmt: skip
        return observation_spec
