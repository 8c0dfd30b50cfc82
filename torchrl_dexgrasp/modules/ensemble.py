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
from tensordict import TensorDict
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

    def forward(self, x: torch.Tensor):
        base = self._base[0]

        def call(params, inp):
            with params.to_module(base):
                return base(inp)

        return torch.vmap(call, (0, None), randomness="same")(self.params, x)

    def routed(self, x: torch.Tensor, member: torch.Tensor):
        """Each sample's output from its own member: ``out[i] = module[member[i]](x[i])``.

        Samples are grouped by member and padded to the largest group, ``[K, G, ...]``, so one
        vmapped call computes about one forward per sample (``K x G``; ``G = N / K`` when the
        groups are even), not every member on every sample."""
        lead = x.shape[:-1]
        x, member = x.reshape(-1, x.shape[-1]), member.reshape(-1).long()
        if member.numel() and (member.min() < 0 or member.max() >= self.num):
            raise ValueError(f"member ids must lie in [0, {self.num}), got {member.unique().tolist()[:8]}")
        order = torch.argsort(member, stable=True)
        counts = torch.bincount(member, minlength=self.num)
        width = int(counts.max()) if member.numel() else 0
        starts = torch.cumsum(counts, 0) - counts
        rank = torch.arange(len(member)) - starts[member[order]]  # position of each sorted sample in its group
        grouped = x.new_zeros(self.num, max(width, 1), x.shape[-1])
        grouped[member[order], rank] = x[order]
        out = self._grouped(grouped)

        def back(y):
            flat = y[member[order], rank]
            res = torch.empty_like(flat)
            res[order] = flat
            return res.reshape(*lead, *y.shape[2:])

        return tuple(back(y) for y in out) if isinstance(out, tuple) else back(out)

    def _grouped(self, x: torch.Tensor):
        """``x`` ``[K, G, D]``: member ``k`` on ``x[k]``, one vmapped call."""
        base = self._base[0]

        def call(params, inp):
            with params.to_module(base):
                return base(inp)

        return torch.vmap(call, (0, 0), randomness="same")(self.params, x)
