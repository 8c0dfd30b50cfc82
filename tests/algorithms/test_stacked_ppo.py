"""The K specialists updated at once (StackedPPO) equal K separate PPO updates."""

import copy

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from torchrl_dexgrasp.algorithms.ppo import PPO, PPOLossConfig, PPOOptimConfig
from torchrl_dexgrasp.algorithms.stacked_ppo import StackedPPO
from torchrl_dexgrasp.curriculum import TaskBank, env_groups
from torchrl_dexgrasp.modules.mlp import clone_actor_critic, find_norm, make_actor_critic
from torchrl_dexgrasp.modules.specs import PolicySpec, mlp_policy_spec, stacked_spec

K, N, T, D, A = 3, 6, 8, 10, 4


def _batch(actor, seed=0) -> TensorDict:
    """A [N, T] batch as the collector writes it, acted by ``actor`` with members by env group."""
    g = torch.Generator().manual_seed(seed)
    member = torch.as_tensor(env_groups(N, K))[:, None].expand(N, T).contiguous()
    done = torch.zeros(N, T, 1, dtype=torch.bool)
    done[:, T // 2] = True
    td = TensorDict({"observation": torch.randn(N, T, D, generator=g) * 3 + 1, "member": member,
                     "next": {"observation": torch.randn(N, T, D, generator=g) * 3 + 1,
                              "reward": torch.randn(N, T, 1, generator=g), "done": done,
                              "terminated": torch.zeros(N, T, 1, dtype=torch.bool), "truncated": done.clone(),
                              "episode_reward": torch.zeros(N, T, 1), "step_count": torch.full((N, T, 1), T),
                              "info": {"success": member[..., None] == 1, "success_held": member[..., None] == 1}}},
                    [N, T])  # fmt: skip
    with torch.no_grad():
        actor(td)
    return td.refine_names(None, "time")


def _members(seed=0):
    torch.manual_seed(seed)
    pairs = [make_actor_critic(D, A, hidden=(16, 16)) for _ in range(K)]
    for k, (actor, _) in enumerate(pairs):  # distinct observation statistics per member
        find_norm(actor).update(torch.randn(32, D) * (k + 1))
    return pairs


@pytest.mark.parametrize("entropy", [0.0, 0.01])
def test_stacked_update_equals_separate_updates(entropy):
    pairs = _members()
    loss = PPOLossConfig(epochs=3, minibatches=4, entropy_coeff=entropy)
    optim = PPOOptimConfig(lr=3e-3, desired_kl=1e-4, max_grad_norm=0.05)  # the lr adapts and the clip bites
    stacked = StackedPPO([copy.deepcopy(a) for a, _ in pairs], [copy.deepcopy(c) for _, c in pairs], loss, optim,
                         generators=[torch.Generator().manual_seed(10 + k) for k in range(K)])  # fmt: skip
    data = _batch(stacked.actor)
    for _ in range(2):  # two batches: Adam's moments and the members' lrs carry over
        metrics = stacked.update(data.clone())
    assert [metrics[f"train/success_held_{k}"] for k in range(K)] == [0.0, 1.0, 0.0]  # per env group
    separate = []
    rows = torch.as_tensor(env_groups(N, K))
    for k, (actor, critic) in enumerate(pairs):
        ppo = PPO(*clone_actor_critic(actor, critic), loss, optim, generator=torch.Generator().manual_seed(10 + k))
        for _ in range(2):
            ppo.update(data[rows == k].clone())
        separate.append(ppo)
    actors, critics = zip(*[clone_actor_critic(a, c) for a, c in pairs], strict=True)
    stacked.members(actors, critics)
    lrs = [ppo.optim.param_groups[0]["lr"] for ppo in separate]
    assert len(set(lrs)) > 1 or lrs[0] != optim.lr, "the test should exercise the adaptive lr"
    for k, ppo in enumerate(separate):
        assert stacked.lrs[k].lr == pytest.approx(lrs[k]) and metrics[f"train/lr_{k}"] == pytest.approx(lrs[k])
        for mine, theirs in ((actors[k], ppo.actor), (critics[k], ppo.critic)):
            ref = theirs.state_dict()
            for name, value in mine.state_dict().items():
                torch.testing.assert_close(value, ref[name], atol=2e-6, rtol=1e-5, msg=f"member {k} {name}")
    moved = [not torch.equal(a.state_dict()[n], pa.state_dict()[n]) for (a, (pa, _)) in zip(actors, pairs)
             for n in pa.state_dict()]  # fmt: skip
    assert any(moved)


def test_stacked_state_round_trip_and_spec():
    pairs = _members()
    make = lambda: StackedPPO([copy.deepcopy(a) for a, _ in pairs], [copy.deepcopy(c) for _, c in pairs],  # noqa: E731
                              generators=[torch.Generator().manual_seed(k) for k in range(K)])  # fmt: skip
    a, b = make(), make()
    data = _batch(a.actor)
    a.update(data.clone())
    b.load_state_dict(copy.deepcopy(a.state_dict()))  # as through a file: Adam's loaded moments are not a's
    b.actor.load_state_dict(a.actor.state_dict())
    b.critic.load_state_dict(a.critic.state_dict())
    a.update(data.clone())
    b.update(data.clone())
    for name, value in a.actor.state_dict().items():
        torch.testing.assert_close(value, b.actor.state_dict()[name], atol=0, rtol=0)
    # the stacked spec rebuilds modules whose weights load into the stack's
    spec = stacked_spec(mlp_policy_spec(D, A, hidden=(16, 16)), K)
    built = PolicySpec.from_dict(spec.to_dict()).build()
    built["actor"].load_state_dict(a.actor.state_dict())
    built["critic"].load_state_dict(a.critic.state_dict())
    assert spec.in_keys[-1] == "member"


def test_stacked_refusals():
    pairs = _members()
    actors, critics = [a for a, _ in pairs], [c for _, c in pairs]
    with pytest.raises(ValueError, match="analytic"):
        StackedPPO(actors, critics, optim=PPOOptimConfig(kl="approx"))
    with pytest.raises(ValueError, match="own vmapped loss: use optim.fused_loss=false"):
        StackedPPO(actors, critics, optim=PPOOptimConfig(fused_loss=True))
    with pytest.raises(ValueError, match="one critic per actor"):
        StackedPPO(actors, critics[:2])
    algo = StackedPPO(actors, critics)
    with pytest.raises(ValueError, match=r"\[N, T\]"):
        algo.update(_batch(algo.actor).reshape(-1))


def test_grouped_sampler_gives_each_env_group_its_entries():
    bank = TaskBank(task=np.arange(12), pose=np.zeros(12, np.int64), yaw=np.linspace(0, 1, 12), z=np.zeros((12, 2)),
                    category=np.array(["c"] * 12, object), object_id=np.array([f"o{i}" for i in range(12)], object))
    groups = [np.array([0, 1]), np.array([5, 6, 7]), np.array([11])]
    sampler = bank.grouped_sampler(groups, num_envs=6)
    gens = [np.random.default_rng(i) for i in range(6)]
    seen = {i: set() for i in range(6)}
    for _ in range(30):
        draw = sampler(np.arange(6), gens)
        for i, t in enumerate(draw.task.tolist()):
            seen[i].add(t)
    for i in range(6):
        assert seen[i] <= set(groups[env_groups(6, 3)[i]].tolist())
    assert seen[0] | seen[1] == {0, 1} and seen[4] | seen[5] == {11}
    with pytest.raises(ValueError, match="equal groups"):
        bank.grouped_sampler(groups, num_envs=7)
