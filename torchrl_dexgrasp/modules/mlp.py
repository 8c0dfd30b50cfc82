"""Actor and critic MLPs of the state policy (UniDexGrasp++ Table B: (1024, 1024, 512, 512), ELU)."""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence

import torch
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


class RunningNorm(nn.Module):
    """Observation normaliser with running mean and variance (Chan et al.'s parallel update).

    ``forward`` maps ``x`` to ``clamp((x - mean) / sqrt(var + eps), -clip, clip)`` and never
    changes the statistics; :meth:`update` folds in a batch. Training calls ``update`` once per
    collected batch, after the PPO epochs, so the policy that collected a batch is the one the
    loss sees. The statistics are buffers: they travel in ``state_dict`` with the weights.

    Examples:
        >>> norm = RunningNorm(2)
        >>> norm.update(torch.tensor([[0.0, 10.0], [2.0, 30.0]]))
        >>> norm.mean.tolist(), norm(torch.tensor([[1.0, 20.0]])).abs().max().item() < 1e-3
        ([1.0, 20.0], True)
    """

    def __init__(self, dim: int, clip: float = 5.0, eps: float = 1e-5):
        super().__init__()
        self.clip, self.eps = clip, eps
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("var", torch.ones(dim))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return ((x - self.mean) / torch.sqrt(self.var + self.eps)).clamp(-self.clip, self.clip)

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        x = x.reshape(-1, x.shape[-1]).double()
        n, mean, var = x.shape[0], x.mean(0), x.var(0, unbiased=False)
        if self.count == 0:
            new_mean, new_var = mean, var
        else:
            total = self.count + n
            delta = mean - self.mean.double()
            new_mean = self.mean.double() + delta * n / total
            new_var = (self.var.double() * self.count + var * n + delta.square() * self.count * n / total) / total
        self.mean.copy_(new_mean)
        self.var.copy_(new_var)
        self.count += n


def find_norm(module: nn.Module) -> RunningNorm | None:
    """The (first) :class:`RunningNorm` inside ``module``, or None."""
    return next((m for m in module.modules() if isinstance(m, RunningNorm)), None)


def find_state_independent_scale(module: nn.Module) -> AddStateIndependentNormalScale | None:
    """The (first) ``AddStateIndependentNormalScale`` inside ``module`` (the std of the state and
    vision actors built here), or None."""
    return next((m for m in module.modules() if isinstance(m, AddStateIndependentNormalScale)), None)


def norm_key(actor: nn.Module):
    """The tensordict key whose values the actor's :class:`RunningNorm` normalises: the norm's
    ``key`` where its builder set one (a vision actor's robot state), else the actor's first in-key."""
    norm = find_norm(actor)
    return getattr(norm, "key", None) or actor.module[0].in_keys[0]


def clone_actor_critic(actor: nn.Module, critic: nn.Module) -> tuple[nn.Module, nn.Module]:
    """Deep copies of an actor and its critic that keep what they share shared (the
    :class:`RunningNorm` of :func:`make_actor_critic`); two separate ``deepcopy`` calls would give
    the critic a copy of the statistics that the actor's updates never reach."""
    return copy.deepcopy((actor, critic))


def make_actor_critic(
    obs_dim: int, action_dim: int, hidden: Sequence[int] = (1024, 1024, 512, 512), init_std: float = 0.8,
    obs_key: str = "observation", obs_norm: bool = True,
) -> tuple[ProbabilisticActor, ValueOperator]:
    """A Gaussian actor with a state-independent std (initially ``init_std``) and a critic.

    The actor samples ``IndependentNormal(loc, scale)`` actions (the env clips them to [-1, 1]),
    writes ``"action"`` and ``"action_log_prob"``, and is deterministic (its mean) under
    ``set_exploration_type(ExplorationType.DETERMINISTIC)``. The reference's std is
    ``exp(log_std)^2`` by a quirk (method.md 5.1); here ``scale`` is the std.

    With ``obs_norm`` both networks start with one shared :class:`RunningNorm` (the reference
    feeds raw observations; see docs/ppo.md for why we normalise).

    Examples:
        >>> import torch
        >>> actor, critic = make_actor_critic(218, 24, hidden=(64, 64))
        >>> from tensordict import TensorDict
        >>> td = actor(TensorDict({"observation": torch.zeros(3, 218)}, [3]))
        >>> td["action"].shape, critic(td)["state_value"].shape
        (torch.Size([3, 24]), torch.Size([3, 1]))
    """
    norm = [RunningNorm(obs_dim)] if obs_norm else []
    body = mlp(obs_dim, action_dim, hidden, out_gain=0.01)
    scale = AddStateIndependentNormalScale(action_dim, scale_mapping="exp", init_value=math.log(init_std))
    module = TensorDictModule(nn.Sequential(*norm, body, scale), in_keys=[obs_key], out_keys=["loc", "scale"])
    actor = ProbabilisticActor(module, in_keys=["loc", "scale"], distribution_class=IndependentNormal,
                               return_log_prob=True, default_interaction_type=ExplorationType.RANDOM)  # fmt: skip
    critic = ValueOperator(nn.Sequential(*norm, mlp(obs_dim, 1, hidden, out_gain=1.0)), in_keys=[obs_key])
    return actor, critic


def make_sac_actor_qvalue(obs_dim: int, action_dim: int, hidden: Sequence[int] = (256, 256),
                          obs_key: str = "observation") -> tuple[ProbabilisticActor, ValueOperator]:  # fmt: skip
    """SAC's networks: a TanhNormal actor (state-dependent scale, actions in [-1, 1]) whose ``spec`` is
    the unbatched ``Bounded(-1, 1, (action_dim,))``, and a Q network on ``[observation, action]``.

    Examples:
        >>> actor, q = make_sac_actor_qvalue(218, 24, hidden=(32,))
        >>> from tensordict import TensorDict
        >>> td = actor(TensorDict({"observation": torch.zeros(3, 218)}, [3]))
        >>> td["action"].shape, q(td)["state_action_value"].shape, actor.spec["action"].shape
        (torch.Size([3, 24]), torch.Size([3, 1]), torch.Size([24]))
    """
    from tensordict.nn import NormalParamExtractor
    from torchrl.data import Bounded
    from torchrl.modules import TanhNormal

    body = nn.Sequential(mlp(obs_dim, 2 * action_dim, hidden, activation=nn.ReLU), NormalParamExtractor())
    module = TensorDictModule(body, in_keys=[obs_key], out_keys=["loc", "scale"])
    actor = ProbabilisticActor(module, in_keys=["loc", "scale"], distribution_class=TanhNormal,
                               spec=Bounded(-1.0, 1.0, (action_dim,)), return_log_prob=False,
                               default_interaction_type=ExplorationType.RANDOM)  # fmt: skip
    qnet = mlp(obs_dim + action_dim, 1, hidden, activation=nn.ReLU)
    qvalue = ValueOperator(_CatInputs(qnet), in_keys=[obs_key, "action"], out_keys=["state_action_value"])
    return actor, qvalue


class _CatInputs(nn.Module):
    """Applies ``net`` to its inputs concatenated along the last dimension."""

    def __init__(self, net: nn.Module):
        super().__init__()
        self.net = net

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat(inputs, dim=-1))
