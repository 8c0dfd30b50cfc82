"""Actor and critic MLPs of the state policy (UniDexGrasp++ Table B: (1024, 1024, 512, 512), ELU)."""

from __future__ import annotations

import math
from collections.abc import Sequence

from tensordict.nn import AddStateIndependentNormalScale, TensorDictModule
from torch import nn
from torchrl.envs.utils import ExplorationType
from torchrl.modules import IndependentNormal, ProbabilisticActor, ValueOperator


def mlp(in_dim: int, out_dim: int, hidden: Sequence[int], activation=nn.ELU, out_gain: float = 1.0) -> nn.Sequential:
    """An MLP with orthogonal init as the reference: gain sqrt(2) on hidden layers, ``out_gain`` on the output."""
    sizes = [in_dim, *hidden, out_dim]
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        linear = nn.Linear(sizes[i], sizes[i + 1])
        last = i == len(sizes) - 2
        nn.init.orthogonal_(linear.weight, gain=out_gain if last else math.sqrt(2))
        nn.init.zeros_(linear.bias)
        layers.append(linear)
        if not last:
            layers.append(activation())
    return nn.Sequential(*layers)


def make_actor_critic(
    obs_dim: int, action_dim: int, hidden: Sequence[int] = (1024, 1024, 512, 512), init_std: float = 0.8,
    obs_key: str = "observation",
) -> tuple[ProbabilisticActor, ValueOperator]:
    """A Gaussian actor with a state-independent std (initially ``init_std``) and a critic.

    The actor samples ``IndependentNormal(loc, scale)`` actions (the env clips them to [-1, 1]),
    writes ``"action"`` and ``"action_log_prob"``, and is deterministic (its mean) under
    ``set_exploration_type(ExplorationType.DETERMINISTIC)``. The reference's std is
    ``exp(log_std)^2`` by a quirk (method.md 5.1); here ``scale`` is the std.

    Examples:
        >>> import torch
        >>> actor, critic = make_actor_critic(218, 24, hidden=(64, 64))
        >>> from tensordict import TensorDict
        >>> td = actor(TensorDict({"observation": torch.zeros(3, 218)}, [3]))
        >>> td["action"].shape, critic(td)["state_value"].shape
        (torch.Size([3, 24]), torch.Size([3, 1]))
    """
    body = mlp(obs_dim, action_dim, hidden, out_gain=0.01)
    scale = AddStateIndependentNormalScale(action_dim, scale_mapping="exp", init_value=math.log(init_std))
    module = TensorDictModule(nn.Sequential(body, scale), in_keys=[obs_key], out_keys=["loc", "scale"])
    actor = ProbabilisticActor(module, in_keys=["loc", "scale"], distribution_class=IndependentNormal,
                               return_log_prob=True, default_interaction_type=ExplorationType.RANDOM)  # fmt: skip
    critic = ValueOperator(mlp(obs_dim, 1, hidden, out_gain=1.0), in_keys=[obs_key])
    return actor, critic
