"""K networks of one architecture as one stacked module: one vmapped forward for all of them, each
sample answered by the member its cluster id names (the teachers of multi-teacher distillation, the
specialists updated in one step).

The members' parameters and buffers are stacked with tensordict (``TensorDict.from_modules``, as
torchrl's ``MultiAgentMLP`` does) and the shared architecture is called under ``torch.vmap``; no
Python loop over members.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn


class StackedModules(nn.Module):
    """``modules`` (same architecture, tensor in, tensor or tuple of tensors out) stacked.

    ``forward(x)`` gives every member's output, stacked on a new first dim ``[K, *batch, ...]``;
    ``routed(x, member)`` each sample's own member's output (``member``: ``[*batch]`` ints in ``[0, K)``).

    Args:
        modules: the members; deep copies are not made, the stacked parameters are new tensors
            (a snapshot: later changes to the members are not seen).

    Examples:
        >>> nets = [nn.Linear(4, 2) for _ in range(3)]
        >>> stacked = StackedModules(nets)
        >>> x = torch.randn(5, 4)
        >>> torch.allclose(stacked(x)[1], nets[1](x))
        True
        >>> stacked.routed(x, torch.tensor([0, 1, 2, 0, 1])).shape
        torch.Size([5, 2])
    """

    def __init__(self, modules: Sequence[nn.Module]):
        super().__init__()
        modules = list(modules)
        if not modules:
            raise ValueError("StackedModules needs at least one module")
        kinds = {type(m) for m in modules}
        if len(kinds) > 1:
            raise ValueError(f"the modules must share one architecture, got {sorted(k.__name__ for k in kinds)}")
        self.num = len(modules)
        self.params = TensorDict.from_modules(*modules, as_module=True)
        # the architecture alone (no storage), called with the stacked parameters; not a submodule
        self._base = [copy.deepcopy(modules[0]).to("meta")]

    def forward(self, x: torch.Tensor | tuple[torch.Tensor, ...]):
        base = self._base[0]
        xs = x if isinstance(x, tuple) else (x,)

        def call(params, *inp):
            with params.to_module(base):
                return base(*inp)

        return torch.vmap(call, (0, *[None] * len(xs)), randomness="same")(self.params, *xs)

    def routed(self, x: torch.Tensor | tuple[torch.Tensor, ...], member: torch.Tensor):
        """Each sample's output from its own member: ``out[i] = module[member[i]](x[i])``.

        ``x`` is a tensor or a tuple of tensors (the members' positional inputs, e.g. a vision
        net's points, mask and state), each with ``member``'s shape as its leading dims. Samples
        are grouped by member and padded to the largest group, ``[K, G, ...]``, so one vmapped call
        computes about one forward per sample (``K x G``; ``G = N / K`` when the groups are even),
        not every member on every sample."""
        xs = x if isinstance(x, tuple) else (x,)
        lead = member.shape if isinstance(x, tuple) else x.shape[:-1]
        member = member.reshape(-1).long()
        xs = [t.reshape(len(member), *t.shape[len(lead):]) for t in xs]
        if member.numel() and (member.min() < 0 or member.max() >= self.num):
            raise ValueError(f"member ids must lie in [0, {self.num}), got {member.unique().tolist()[:8]}")
        order = torch.argsort(member, stable=True)
        counts = torch.bincount(member, minlength=self.num)
        width = int(counts.max()) if member.numel() else 0
        starts = torch.cumsum(counts, 0) - counts
        rank = torch.arange(len(member)) - starts[member[order]]  # position of each sorted sample in its group
        grouped = []
        for t in xs:
            g = t.new_zeros(self.num, max(width, 1), *t.shape[1:])
            g[member[order], rank] = t[order]
            grouped.append(g)
        out = self._grouped(*grouped)

        def back(y):
            flat = y[member[order], rank]
            res = torch.empty_like(flat)
            res[order] = flat
            return res.reshape(*lead, *y.shape[2:])

        return tuple(back(y) for y in out) if isinstance(out, tuple) else back(out)

    def apply_member(self, k: int, fn) -> None:
        """``fn(module)`` with member ``k``'s parameters and buffers in place of the architecture's:
        what ``fn`` changes in place (e.g. running statistics) is changed in the stack."""
        base = self._base[0]
        with self.params[k].to_module(base):
            fn(base)

    def write_member(self, k: int, module: nn.Module) -> None:
        """Copy member ``k``'s parameters and buffers into ``module`` (of the members' architecture)."""
        state = self.params[k].detach().flatten_keys(".").to_dict()
        module.load_state_dict(state, strict=True)

    def _grouped(self, *xs: torch.Tensor):
        """``xs`` each ``[K, G, ...]``: member ``k`` on ``x[k]``, one vmapped call."""
        base = self._base[0]

        def call(params, *inp):
            with params.to_module(base):
                return base(*inp)

        return torch.vmap(call, (0, *[0] * len(xs)), randomness="same")(self.params, *xs)


class RoutedModule(TensorDictModuleBase):
    """A TensorDict module over :class:`StackedModules`: reads ``in_key`` (a key, or a list of keys
    for members with several inputs) and the member id under ``member_key``, and writes each
    sample's own member's outputs to ``out_keys`` (the K specialists' actor head or critic,
    updated in one step).

    Examples:
        >>> from tensordict import TensorDict
        >>> routed = RoutedModule(StackedModules([nn.Linear(4, 1) for _ in range(2)]), "obs", ["value"])
        >>> td = routed(TensorDict({"obs": torch.randn(3, 4), "member": torch.tensor([0, 1, 1])}, [3]))
        >>> td["value"].shape
        torch.Size([3, 1])
    """

    def __init__(self, stacked: StackedModules, in_key, out_keys: Sequence, member_key: str = "member"):
        super().__init__()
        self.stacked, self.member_key = stacked, member_key
        self.inputs = list(in_key) if isinstance(in_key, list) else [in_key]  # a list: several inputs
        self.in_keys, self.out_keys = [*self.inputs, member_key], list(out_keys)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        xs = tuple(tensordict.get(k) for k in self.inputs)
        out = self.stacked.routed(xs if len(xs) > 1 else xs[0], tensordict.get(self.member_key))
        for key, value in zip(self.out_keys, out if isinstance(out, tuple) else (out,), strict=True):
            tensordict.set(key, value)
        return tensordict


class MemberByPosition(TensorDictModuleBase):
    """Writes ``member_key``: sample ``i`` of a ``[N]`` batch belongs to member ``i * K // N``, the
    env groups of :func:`~torchrl_dexgrasp.curriculum.env_groups` (what the K specialists' collector
    acts with: each env group has its cluster's tasks and its specialist)."""

    def __init__(self, num: int, member_key: str = "member"):
        super().__init__()
        self.num, self.member_key = int(num), member_key
        self.in_keys, self.out_keys = [], [member_key]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if tensordict.batch_dims != 1:
            raise ValueError(f"members by position need a flat [N] env batch, got {tuple(tensordict.batch_size)}")
        n = tensordict.batch_size[0]
        tensordict.set(self.member_key, torch.arange(n, device=tensordict.device) * self.num // n)
        return tensordict


def stacked_actor_critic(actors: Sequence[nn.Module], critics: Sequence[nn.Module],
                         member_key: str = "member") -> tuple[nn.Module, RoutedModule]:  # fmt: skip
    """K Gaussian actors and critics (as :func:`~torchrl_dexgrasp.modules.mlp.make_actor_critic`
    builds them) as one stacked actor and one stacked critic: each sample is answered by the
    member named by its ``member_key`` (``[*batch]`` ints).

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl_dexgrasp.modules.mlp import make_actor_critic
        >>> pairs = [make_actor_critic(6, 2, hidden=(8,)) for _ in range(2)]
        >>> actor, critic = stacked_actor_critic([a for a, _ in pairs], [c for _, c in pairs])
        >>> td = actor(TensorDict({"observation": torch.zeros(3, 6), "member": torch.tensor([0, 1, 1])}, [3]))
        >>> td["action"].shape, critic(td)["state_value"].shape
        (torch.Size([3, 2]), torch.Size([3, 1]))
    """
    from torchrl.envs.utils import ExplorationType
    from torchrl.modules import IndependentNormal, ProbabilisticActor

    if len(actors) != len(critics) or not actors:
        raise ValueError(f"one critic per actor: got {len(actors)} actors and {len(critics)} critics")
    obs_key = actors[0].module[0].in_keys[0]
    head = RoutedModule(StackedModules([a.module[0].module for a in actors]), obs_key, ["loc", "scale"], member_key)
    actor = ProbabilisticActor(head, in_keys=["loc", "scale"], distribution_class=IndependentNormal,
                               return_log_prob=True, default_interaction_type=ExplorationType.RANDOM)  # fmt: skip
    critic = RoutedModule(StackedModules([c.module for c in critics]), obs_key, ["state_value"], member_key)
    return actor, critic
