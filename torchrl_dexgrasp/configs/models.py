"""The networks' settings: the point-cloud autoencoder, the state policy's MLP and SAC's networks (recipe
group ``model``; :mod:`torchrl_dexgrasp.modules` builds them)."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from torchrl.envs import EnvBase

    from torchrl_dexgrasp.modules.specs import PolicySpec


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
        self.hidden = tuple(int(h) for h in self.hidden)
        if not self.hidden or min(self.hidden) < 1:
            raise ValueError(f"model.hidden must be a non-empty list of sizes >= 1, got {list(self.hidden)}")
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
        self.hidden = tuple(int(h) for h in self.hidden)
        if not self.hidden or min(self.hidden) < 1:
            raise ValueError(f"model.hidden must be a non-empty list of sizes >= 1, got {list(self.hidden)}")

