"""The geometry autoencoder: a PointNet encoder to a 64-d latent, a decoder to 1024 points,
trained with the Chamfer distance (UniDexGrasp++ supplementary B.2, method.md 5.3).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import torch
from torch import nn

from torchrl_dexgrasp.configs.models import AutoencoderConfig
from torchrl_dexgrasp.utils.checkpoint import CheckpointError, atomic_save, safe_load

#: With ``normalize="fixed"`` clouds are divided by this, so that every object of the reference
#: scales (bounding radius <= 0.15 m) fits the unit sphere while its size shows in the latent.
INPUT_SCALE = 0.15


def normalize_cloud(points: torch.Tensor, mode: str) -> torch.Tensor:
    """``"unit_sphere"``: centre each cloud on its centroid and scale it into the unit sphere (the
    reference autoencoder's input; the latent then describes shape and pose, not size).
    ``"fixed"``: divide by 0.15 m (size kept)."""
    if mode == "unit_sphere":
        centred = points - points.mean(dim=-2, keepdim=True)
        return centred / centred.norm(dim=-1).amax(dim=-1)[..., None, None].clamp_min(1e-9)
    if mode == "fixed":
        return points / INPUT_SCALE
    raise ValueError(f"normalize must be 'unit_sphere' or 'fixed', got {mode!r}")


def chamfer_distance(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Exact symmetric Chamfer distance between batches of clouds, ``[B, N, 3]`` and ``[B, M, 3]`` -> ``[B]``.

    The mean over the points of ``a`` of the squared distance to the nearest point of ``b``,
    plus the same from ``b`` to ``a``.

    Examples:
        >>> a = torch.zeros(1, 2, 3); b = torch.ones(1, 1, 3)
        >>> chamfer_distance(a, b)
        tensor([6.])
    """
    if a.ndim != 3 or b.ndim != 3 or a.shape[-1] != 3 or b.shape[-1] != 3 or a.shape[0] != b.shape[0]:
        raise ValueError(f"expected [B, N, 3] and [B, M, 3] clouds, got {tuple(a.shape)} and {tuple(b.shape)}")
    d = torch.cdist(a, b).square()  # [B, N, M]
    return d.min(dim=2).values.mean(dim=1) + d.min(dim=1).values.mean(dim=1)


def _mlp(sizes, last_act=False) -> list[nn.Module]:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2 or last_act:
            layers.append(nn.ReLU())
    return layers


class PointNetEncoder(nn.Module):
    """PointNet: a shared per-point MLP (3 -> 64 -> 128 -> 1024), max-pool, then 1024 -> 512 -> 64.

    Takes ``[..., N, 3]`` clouds in metres, normalises them (:func:`normalize_cloud`) and
    returns ``[..., latent_dim]``.

    Examples:
        >>> enc = PointNetEncoder(AutoencoderConfig())
        >>> enc(torch.zeros(2, 1024, 3)).shape
        torch.Size([2, 64])
    """

    def __init__(self, config: AutoencoderConfig | None = None):
        super().__init__()
        self.config = config = config or AutoencoderConfig()
        self.point_mlp = nn.Sequential(*_mlp((3, *config.point_widths), last_act=True))
        self.head = nn.Sequential(*_mlp((config.point_widths[-1], *config.head_widths, config.latent_dim)))

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        batch = points.shape[:-2]
        x = self.point_mlp(normalize_cloud(points.reshape(-1, *points.shape[-2:]), self.config.normalize))
        return self.head(x.max(dim=-2).values).reshape(*batch, -1)


class PointDecoder(nn.Module):
    """An MLP from the latent to ``num_points`` points, in the encoder's normalised frame."""

    def __init__(self, config: AutoencoderConfig | None = None):
        super().__init__()
        self.config = config = config or AutoencoderConfig()
        self.mlp = nn.Sequential(*_mlp((config.latent_dim, *config.decoder_widths, 3 * config.num_points)))

    def forward(self, latent: torch.Tensor) -> torch.Tensor:
        return self.mlp(latent).reshape(*latent.shape[:-1], self.config.num_points, 3)


class PointCloudAutoencoder(nn.Module):
    """Encoder + decoder; ``forward`` returns ``(reconstruction, latent)``, the reconstruction in
    the normalised frame: compare it with :meth:`target` of the input."""

    def __init__(self, config: AutoencoderConfig | None = None):
        super().__init__()
        self.config = config or AutoencoderConfig()
        self.encoder = PointNetEncoder(self.config)
        self.decoder = PointDecoder(self.config)

    def forward(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        latent = self.encoder(points)
        return self.decoder(latent), latent

    def target(self, points: torch.Tensor) -> torch.Tensor:
        """``points`` in the frame the reconstruction lives in."""
        return normalize_cloud(points, self.config.normalize)


def save_encoder(encoder: PointNetEncoder, path: str | Path, **extra) -> None:
    """Write the encoder's config and weights (plus ``extra`` metadata), atomically."""
    atomic_save({"config": dataclasses.asdict(encoder.config), "state_dict": encoder.state_dict(), **extra}, path)


def load_encoder(path: str | Path, frozen: bool = True) -> PointNetEncoder:
    """Rebuild an encoder saved by :func:`save_encoder` (or a full autoencoder checkpoint)."""
    data = safe_load(path)  # weights only: a shared encoder file cannot run code
    if not isinstance(data, dict) or "config" not in data:
        raise CheckpointError(f"{path} holds no encoder (no config in it)")
    cfg = data["config"]
    config = AutoencoderConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in cfg.items()})
    encoder = PointNetEncoder(config)
    state = data.get("encoder_state_dict", data.get("state_dict"))
    encoder.load_state_dict(state)
    if frozen:
        encoder.eval().requires_grad_(False)
    return encoder
