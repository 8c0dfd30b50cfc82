"""The interface every learning algorithm offers the runner (rsl_rl's split: the runner owns the loop,
the algorithm owns the update)."""

from __future__ import annotations

import abc

from tensordict import TensorDictBase
from torch import nn

from torchrl_dexgrasp.modules.specs import PolicySpec


class Algorithm(abc.ABC):
    """An algorithm that learns from collected batches.

    The runner collects a batch with :attr:`policy`, calls :meth:`update` on it and saves
    :meth:`state_dict` (its optimiser, schedules, counters; not the weights of :attr:`modules`,
    which the runner saves with :attr:`spec` so that a policy loads without the algorithm).

    Attributes:
        policy: the TensorDict module the collector acts with (e.g. a stochastic actor).
        modules: the modules it trains, by name (``{"actor": ..., "critic": ...}``); their weights
            (buffers included, e.g. observation statistics) go into every checkpoint.
        spec: how to rebuild :attr:`modules` (:class:`~torchrl_dexgrasp.modules.specs.PolicySpec`),
            or None where they cannot be rebuilt from a spec.
        init_random_frames: frames the collector acts uniformly at random before :attr:`policy` (an
            off-policy algorithm's warm-up; 0 for PPO).
        update_in_train_mode: the mode :attr:`modules` are in during :meth:`update` (``nn.Module.train``).
            The runner's collection and evaluations always act in eval mode (no dropout); a supervised
            update (distillation) trains in train mode, where dropout regularises; PPO's update sets False:
            its probability ratio must see the forward pass that drew the actions, not one with dropout.
    """

    policy: nn.Module
    modules: dict[str, nn.Module]
    spec: PolicySpec | None = None
    init_random_frames: int = 0
    update_in_train_mode: bool = True

    @property
    def eval_policy(self) -> nn.Module:
        """The policy the runner's periodic evaluation judges: the one being trained. It is :attr:`policy`
        unless another policy collects (behaviour cloning: the teachers act, the student learns)."""
        return self.policy

    @abc.abstractmethod
    def update(self, data: TensorDictBase) -> dict[str, float]:
        """Learn from one collected batch ``[*batch, T]`` (time last); returns ``train/*`` metrics."""

    def state_dict(self) -> dict:
        """The algorithm's own state (optimisers, schedules), without the modules' weights."""
        return {}

    def load_state_dict(self, state: dict) -> None:  # noqa: B027 (optional: stateless algorithms keep it)
        """Restore :meth:`state_dict`'s output."""
