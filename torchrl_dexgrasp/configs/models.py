"""The networks' settings: the point-cloud autoencoder, the state policy's MLP, SAC's networks and the vision
backbones (recipe group ``model``; :mod:`torchrl_dexgrasp.modules` builds them)."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from torchrl.envs import EnvBase

    from torchrl_dexgrasp.modules.specs import PolicySpec


def _widths(values, name: str) -> tuple[int, ...]:
    widths = tuple(int(w) for w in values)
    if not widths or min(widths) < 1:
        raise ValueError(f"{name} must be a non-empty list of sizes >= 1, got {list(widths)}")
    return widths


@dataclasses.dataclass
class AutoencoderConfig:
    """Everything needed to rebuild the networks (saved in every checkpoint)."""

    latent_dim: int = 64
    point_widths: tuple[int, ...] = (64, 128, 1024)
    head_widths: tuple[int, ...] = (512,)
    decoder_widths: tuple[int, ...] = (256, 256)
    num_points: int = 1024
    normalize: str = "unit_sphere"


@dataclasses.dataclass
class MLPConfig:
    """The state policy's Gaussian MLP actor and critic (recipe group ``model``); defaults are Table B."""

    hidden: tuple[int, ...] = (1024, 1024, 512, 512)
    init_std: float = 0.8
    obs_norm: bool = True  # running observation normalisation (the reference has none)
    obs_key: str = "observation"

    def __post_init__(self):
        self.hidden = _widths(self.hidden, "model.hidden")
        if not self.init_std > 0:
            raise ValueError(f"model.init_std must be > 0, got {self.init_std}")

    def spec(self, env: EnvBase, observation: Sequence[dict] | None = None) -> PolicySpec:
        """The policy spec of this MLP on ``env`` (dimensions read from its specs)."""
        from torchrl_dexgrasp.modules.specs import mlp_policy_spec

        obs_dim = env.observation_spec[self.obs_key].shape[-1]
        act_dim = env.action_spec.shape[-1]
        return mlp_policy_spec(obs_dim, act_dim, self.hidden, self.init_std, obs_key=self.obs_key,
                               obs_norm=self.obs_norm, observation=observation)  # fmt: skip


@dataclasses.dataclass
class SACModelConfig:
    """SAC's actor and Q networks (recipe group ``model`` of ``recipes/sac.py``)."""

    hidden: tuple[int, ...] = (256, 256)
    obs_key: str = "observation"

    def __post_init__(self):
        self.hidden = _widths(self.hidden, "model.hidden")


@dataclasses.dataclass
class PNConfig:
    """The ``"pn"`` backbone's widths (``model.pn``; ``modules.vision.PointNetBackbone``): the paper's by default."""

    point_widths: tuple[int, ...] = (128, 256)
    head_widths: tuple[int, ...] = (256,)
    out_dim: int = 128

    def __post_init__(self):
        self.point_widths = _widths(self.point_widths, "model.pn.point_widths")
        self.head_widths = tuple(int(w) for w in self.head_widths)
        if self.out_dim < 1:
            raise ValueError(f"model.pn.out_dim must be >= 1, got {self.out_dim}")


@dataclasses.dataclass
class TransPNConfig:
    """The ``"transpn"`` backbone's widths (``model.transpn``; ``modules.vision.TransPNBackbone``): the paper's
    (method.md 5.6) by default."""

    embed: int = 128
    heads: int = 4
    blocks: int = 2
    dropout: float = 0.1
    point_widths: tuple[int, ...] = (128, 128)
    out_dim: int = 128

    def __post_init__(self):
        self.point_widths = _widths(self.point_widths, "model.transpn.point_widths")
        if self.embed < 1 or self.heads < 1 or self.blocks < 1 or self.out_dim < 1 or self.embed % self.heads:
            raise ValueError(f"model.transpn: embed, heads, blocks and out_dim must be >= 1 and embed a multiple of "
                             f"heads, got embed={self.embed}, heads={self.heads}, blocks={self.blocks}, "
                             f"out_dim={self.out_dim}")  # fmt: skip
        if not 0 <= self.dropout < 1:
            raise ValueError(f"model.transpn.dropout must lie in [0, 1), got {self.dropout}")


#: the vision backbones' settings by name (``model.backbone``)
BACKBONE_CONFIGS = {"pn": PNConfig, "transpn": TransPNConfig}
