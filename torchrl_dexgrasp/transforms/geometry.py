"""``GeometryFeature``: a frozen point-cloud encoder applied to P_0, appended to the state."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform


class GeometryFeature(Transform):
    """Encode P_0 with a frozen encoder on every reset; every step carries the episode's latent.

    Reads ``in_key`` (default ``("pointcloud", "object_initial")``, from
    :class:`~torchrl_dexgrasp.transforms.ObjectPointCloud`, which must come first) and writes
    ``out_key`` (``"geometry_feature"``, ``[N, latent_dim]``), multiplied by ``scale``. Only the
    envs being reset are encoded.

    Args:
        encoder: a module mapping ``[B, 1024, 3]`` to ``[B, latent_dim]``; it is frozen here.
        scale: factor on the latent (the reference multiplies its feature by 0.1).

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
                 scale: float = 1.0):  # fmt: skip
        super().__init__(in_keys=[in_key], out_keys=[out_key])
        self.encoder = encoder.eval().requires_grad_(False)
        self.scale = float(scale)
        self._current: torch.Tensor | None = None
        with torch.no_grad():
            self.latent_dim = int(self.encoder(torch.zeros(1, 1024, 3)).shape[-1])

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        clouds = tensordict_reset.get(self.in_keys[0])
        n = clouds.shape[0]
        if self._current is None or self._current.shape[0] != n:
            self._current = torch.zeros(n, self.latent_dim)
            ids = torch.arange(n)
        else:
            mask = tensordict.get("_reset", None) if tensordict is not None else None
            ids = torch.arange(n) if mask is None else mask.reshape(n).nonzero().squeeze(-1).cpu()
        if len(ids):
            with torch.no_grad():
                self._current[ids] = self.encoder(clouds[ids].cpu().float()) * self.scale
        tensordict_reset.set(self.out_keys[0], self._current.clone().to(tensordict_reset.device))
        return tensordict_reset

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        if self._current is None:
            raise RuntimeError("GeometryFeature: reset the env before stepping it")
        next_tensordict.set(self.out_keys[0], self._current.clone().to(next_tensordict.device))
        return next_tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec[self.out_keys[0]] = Unbounded((*observation_spec.shape, self.latent_dim),
                                                       dtype=torch.float32, device=observation_spec.device)  # fmt: skip
        return observation_spec
