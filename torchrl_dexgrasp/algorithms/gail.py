"""GAIL (Ho & Ermon, 2016) as a distiller for the paper's Table D: a discriminator D(s, a) learns to
tell the teachers' demonstrations from the student's transitions (torchrl's ``GAILLoss``), and PPO
trains the student on the reward ``-log(1 - D(s, a))`` (optionally plus a share of the env's).

The demonstrations are the teachers' own rollouts (:func:`~torchrl_dexgrasp.algorithms.dapg.collect_demos`).
The discriminator reads the observation through the student's running statistics (not trained by
it) and the action; its weights and optimiser are the algorithm's state, saved with every
checkpoint, so a killed run resumes exactly.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.objectives import GAILLoss

from torchrl_dexgrasp.algorithms.ppo import PPO, PPOLossConfig, PPOOptimConfig
from torchrl_dexgrasp.configs.algorithms import GAILConfig
from torchrl_dexgrasp.modules.mlp import find_norm, mlp
from torchrl_dexgrasp.modules.specs import PolicySpec


class _Discriminator(nn.Module):
    """``sigmoid(MLP([norm(obs), action]))``: the probability that ``(obs, action)`` is a demonstration."""

    def __init__(self, obs_dim: int, action_dim: int, hidden: Sequence[int], norm: nn.Module | None):
        super().__init__()
        self.norm = [norm]  # the student's statistics: read, not a parameter of D, not in its state
        self.net = mlp(obs_dim + action_dim, 1, hidden, activation=nn.ReLU)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        if self.norm[0] is not None:
            obs = self.norm[0](obs)
        return torch.sigmoid(self.net(torch.cat([obs, action], -1)))


class GAIL(PPO):
    """PPO on the discriminator's reward, the discriminator trained on ``demos`` against the batch.

    Args:
        actor, critic, loss, optim, device, spec: as :class:`~torchrl_dexgrasp.algorithms.PPO`.
        demos: the demonstrations (``obs_key`` and ``"action"``).
        config: the discriminator's settings.
    """

    def __init__(self, actor: nn.Module, critic: nn.Module, demos: TensorDictBase, loss: PPOLossConfig | None = None,
                 optim: PPOOptimConfig | None = None, config: GAILConfig | None = None,
                 device: torch.device | str = "cpu", spec: PolicySpec | None = None):  # fmt: skip
        super().__init__(actor, critic, loss, optim, device=device, spec=spec)
        self.cfg_gail = c = config or GAILConfig()
        self.obs_key = actor.module[0].in_keys[0]
        self.demos = demos.to(self.device)
        obs_dim, action_dim = self.demos[self.obs_key].shape[-1], self.demos["action"].shape[-1]
        self.discriminator = TensorDictModule(_Discriminator(obs_dim, action_dim, c.hidden, find_norm(actor)),
                                              in_keys=[self.obs_key, "action"], out_keys=["d_logits"]).to(self.device)
        self.gail_loss = GAILLoss(self.discriminator, use_grad_penalty=c.grad_penalty > 0,
                                  gp_lambda=c.grad_penalty or 10.0)  # fmt: skip
        self.gail_loss.set_keys(expert_observation=self.obs_key)
        self.d_optim = torch.optim.Adam(self.gail_loss.parameters(), lr=c.lr)

    @torch.no_grad()
    def reward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``-log(1 - D(s, a))``: high where the student's transition looks like a demonstration."""
        d = self.discriminator.module(obs, action)
        return -torch.log((1.0 - d).clamp_min(1e-6))

    def update(self, data: TensorDictBase) -> dict[str, float]:
        c = self.cfg_gail
        flat = data.reshape(-1)
        d_losses = []
        for _ in range(c.steps):
            n = min(c.minibatch, len(flat))
            mine = flat[torch.randint(len(flat), (n,)).to(self.device)]
            expert = self.demos[torch.randint(len(self.demos), (n,)).to(self.device)]
            td = TensorDict({self.obs_key: expert[self.obs_key], "action": expert["action"],
                             "collector_observation": mine[self.obs_key], "collector_action": mine["action"]},
                            [n], device=self.device)  # fmt: skip
            out = self.gail_loss(td)
            loss = out["loss"] + out.get("gp_loss", 0.0)
            self.d_optim.zero_grad()
            loss.backward()
            self.d_optim.step()
            d_losses.append(loss.item())
        env_reward = data["next", "reward"]
        imitation = self.reward(data[self.obs_key], data["action"])
        data["next", "reward"] = imitation + c.env_reward_coeff * env_reward
        metrics = super().update(data)
        metrics.update({"train/d_loss": sum(d_losses) / len(d_losses), "train/gail_reward": imitation.mean().item(),
                        "train/env_reward": env_reward.mean().item(), "train/demos": len(self.demos)})  # fmt: skip
        return metrics

    def state_dict(self) -> dict:
        return {**super().state_dict(), "discriminator": self.discriminator.module.net.state_dict(),
                "d_optim": self.d_optim.state_dict()}  # fmt: skip

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self.discriminator.module.net.load_state_dict(state["discriminator"])
        self.d_optim.load_state_dict(state["d_optim"])
