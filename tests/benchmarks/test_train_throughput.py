"""benchmarks/train_throughput.py: the FLOP count of a PPO update and the learner's FLOP bound."""

import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torch import nn

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))
import train_throughput  # noqa: E402

from torchrl_dexgrasp.modules.mlp import make_actor_critic  # noqa: E402


def _batch(actor, n=4, t=8, obs_dim=218):
    gen = torch.Generator().manual_seed(0)
    data = TensorDict({"observation": torch.randn(n, t, obs_dim, generator=gen)}, [n, t])
    with torch.no_grad():
        actor(data)
    done = torch.zeros(n, t, 1, dtype=torch.bool)
    data["next"] = TensorDict({"observation": torch.randn(n, t, obs_dim, generator=gen),
                               "reward": torch.randn(n, t, 1, generator=gen), "done": done, "terminated": done,
                               "truncated": done}, [n, t])  # fmt: skip
    return data.refine_names(..., "time")


def _linear_macs(module):
    return [(m.in_features * m.out_features) for m in module.modules() if isinstance(m, nn.Linear)]


def test_the_lean_update_flops_are_the_matmuls_of_gae_and_of_every_minibatch_forward_and_backward():
    actor, critic = make_actor_critic(218, 24, (16, 16))
    data = _batch(actor)
    samples, epochs = data.numel(), 5
    a, c = _linear_macs(actor), _linear_macs(critic)
    fwd_a, fwd_c = 2 * sum(a), 2 * sum(c)
    # backward: every weight's gradient, every input's but the first layer's (the observation needs none)
    bwd_a, bwd_c = 2 * sum(a) + 2 * sum(a[1:]), 2 * sum(c) + 2 * sum(c[1:])
    gae = 2 * samples * fwd_c  # the critic on the observations and on the next ones
    lean = gae + epochs * samples * (fwd_a + fwd_c + bwd_a + bwd_c)
    assert train_throughput.update_flops(actor, critic, data) == lean


def test_the_flop_bound_is_env_time_over_env_time_plus_the_update_at_peak():
    # 2048 frames at 10,000 env-steps/s: 0.2048 s; 20.48 GFLOP at 100 GFLOP/s: 0.2048 s -> 0.5
    got = train_throughput.flop_bound(2048, 20.48e9, 10_000.0, {"matmul": 100.0, "layer": 50.0})
    assert got["flop_bound_ratio_matmul"] == pytest.approx(0.5)
    assert got["flop_bound_ratio_layer"] == pytest.approx(1 / 3)
