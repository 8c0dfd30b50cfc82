"""StackedModules: one vmapped forward equals each member's own, routing picks each sample's member."""

import pytest
import torch

from torchrl_dexgrasp.modules.ensemble import StackedModules
from torchrl_dexgrasp.modules.mlp import make_actor_critic


def _actors(k):
    out = []
    for i in range(k):
        torch.manual_seed(i)
        actor, _ = make_actor_critic(10, 4, hidden=(32, 32), obs_norm=True)
        norm = actor.module[0].module[0]
        norm.update(torch.randn(50, 10) * (i + 1) + i)  # each member its own observation statistics
        out.append(actor.module[0].module)  # obs -> (loc, scale)
    return out


def test_the_stacked_forward_is_each_members_own():
    members = _actors(4)
    stacked = StackedModules(members)
    x = torch.randn(7, 10)
    loc, scale = stacked(x)
    assert loc.shape == (4, 7, 4) and scale.shape == (4, 7, 4)
    for k, m in enumerate(members):
        ref_loc, ref_scale = m(x)
        assert torch.allclose(loc[k], ref_loc, atol=1e-6) and torch.allclose(scale[k], ref_scale, atol=1e-6)


def test_routing_gives_each_sample_its_clusters_member():
    members = _actors(3)
    stacked = StackedModules(members)
    x = torch.randn(9, 10)
    member = torch.tensor([2, 0, 1, 1, 2, 0, 0, 2, 1])
    loc, _ = stacked.routed(x, member)
    for i in range(9):
        assert torch.allclose(loc[i], members[int(member[i])](x[i:i + 1])[0][0], atol=1e-6)
    with pytest.raises(ValueError, match=r"member ids must lie in \[0, 3\)"):
        stacked.routed(x, torch.full((9,), 3))


def test_members_must_share_an_architecture():
    with pytest.raises(ValueError, match="one architecture"):
        StackedModules([torch.nn.Linear(2, 2), torch.nn.Tanh()])
