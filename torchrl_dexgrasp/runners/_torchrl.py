"""The one place that touches torchrl internals: the collector's pending observation and its
policy copy. ``tests/runners/test_torchrl_adapter.py`` fails loudly if torchrl changes them."""

from __future__ import annotations

from tensordict import TensorDictBase
from torchrl.collectors import Collector


def pending_observation(collector: Collector) -> TensorDictBase:
    """The tensordict the collector's policy reads next (``Collector._carrier``), a copy."""
    return collector._carrier.clone()


def restore_pending_observation(collector: Collector, carrier: TensorDictBase) -> None:
    """Put back what :func:`pending_observation` returned (after the env state is restored)."""
    collector._carrier.update(carrier, inplace=True)


def holds_policy_copy(collector: Collector) -> bool:
    """Whether the collector acts with a copy of the policy (it would then collect with stale
    weights: torchrl copies a policy whose parameters' device differs from ``policy_device``)."""
    return getattr(collector, "get_weights_fn", None) is not None
