"""objectives.GaussianPPOLoss (optim.fused_loss): ClipPPOLoss's terms and gradients on tensors, the same
PPO update to float rounding, and a clear error on an actor it cannot read."""

import copy

import pytest
import torch
from tensordict import TensorDict
from torchrl.objectives import ClipPPOLoss

from torchrl_dexgrasp.algorithms import PPO, PPOLossConfig, PPOOptimConfig
from torchrl_dexgrasp.modules.mlp import make_actor_critic, make_sac_actor_qvalue
from torchrl_dexgrasp.objectives import GaussianPPOLoss


def _minibatch(actor, critic, n=64, d=12):
    """A minibatch the actor acted on, its actions then moved away from the policy (ratios off 1, some
    clipped) and trained statistics in the shared RunningNorm."""
    torch.manual_seed(0)
    td = TensorDict({"observation": torch.randn(n, d) * 3}, [n])
    actor.module[0].module[0].update(torch.randn(200, d) * 2 + 1)
    with torch.no_grad():
        actor(td)
        for p in [*actor.parameters(), *critic.parameters()]:  # the policy the loss sees is not the collecting one
            p.add_(torch.randn_like(p) * 0.05)
    td["advantage"] = torch.randn(n, 1)
    td["value_target"] = torch.randn(n, 1)
    return td


@pytest.mark.parametrize("entropy_coeff", [0.0, 0.01])
def test_terms_and_gradients_equal_clip_ppo_loss(entropy_coeff):
    actor, critic = make_actor_critic(12, 3, hidden=(16, 16))
    td = _minibatch(actor, critic)
    ref = ClipPPOLoss(actor, critic, clip_epsilon=0.2, entropy_coeff=entropy_coeff, entropy_bonus=entropy_coeff > 0,
                      critic_coeff=1.5, loss_critic_type="l2", normalize_advantage=False)  # fmt: skip
    fused = GaussianPPOLoss(actor, critic, clip_epsilon=0.2, entropy_coeff=entropy_coeff, critic_coeff=1.5)
    params = list(ref.parameters())
    assert {id(p) for p in params} == {id(p) for p in fused.parameters()}  # the same tensors, one optimiser
    grads = []
    for loss_fn in (ref, fused):
        out = loss_fn(td.clone())
        total = out["loss_objective"] + out["loss_critic"] + out.get("loss_entropy", 0.0)
        grads.append(torch.autograd.grad(total, params))
        if loss_fn is ref:
            expected = out
    keys = ["loss_objective", "loss_critic", "kl_approx"] + (["loss_entropy"] if entropy_coeff else [])
    assert sorted(out.keys()) == sorted(keys)
    for key in keys:
        assert out[key].shape == () and torch.allclose(out[key], expected[key], rtol=1e-5, atol=1e-7), key
    assert expected["clip_fraction"] > 0  # the clipped branch is exercised
    for g_ref, g in zip(*grads, strict=True):
        assert torch.allclose(g, g_ref, rtol=1e-4, atol=1e-7)
    loc, scale = fused.take()
    assert not loc.requires_grad and torch.equal(scale, actor.module[0](td.clone())["scale"].detach())
    with pytest.raises(RuntimeError, match="no forward pass"):
        fused.take()


@pytest.mark.parametrize("kl_timing", ["after_step", "before_step"])
def test_a_fused_loss_updates_as_torchrl_loss(kl_timing):
    """The same two PPO updates (5 epochs x 2 minibatches) with optim.fused_loss as without it."""
    from tests.algorithms.test_ppo import _random_batch

    actor, critic, data = _random_batch()
    algos = [PPO(*copy.deepcopy((actor, critic)), PPOLossConfig(epochs=5, minibatches=2),
                 optim=PPOOptimConfig(fused_loss=fused, kl_timing=kl_timing)) for fused in (False, True)]  # fmt: skip
    assert isinstance(algos[1].step_loss, GaussianPPOLoss)
    for _ in range(2):
        out = []
        for algo in algos:
            torch.manual_seed(1)
            out.append(algo.update(data.clone()))
        a, b = out
        assert a.keys() == b.keys() and all(a[k] == pytest.approx(b[k], rel=1e-4, abs=1e-6) for k in a)
    states = [[*algo.actor.state_dict().values(), *algo.critic.state_dict().values()] for algo in algos]
    for x, y in zip(*states, strict=True):
        assert torch.allclose(x, y, atol=1e-5)
    moved = [not torch.equal(x, y) for x, y in zip(actor.state_dict().values(), algos[1].actor.state_dict().values())]
    assert any(moved)


def test_refuses_an_actor_it_cannot_read():
    actor, _ = make_sac_actor_qvalue(12, 3, hidden=(16,))  # TanhNormal
    _, critic = make_actor_critic(12, 3, hidden=(16,))
    with pytest.raises(ValueError, match="optim.fused_loss needs an actor .* got ProbabilisticActor with TanhNormal"):
        GaussianPPOLoss(actor, critic)


def test_compiled_fused_loss_updates_as_the_eager_one():
    """optim.fused_loss with optim.compile: the loss function compiled whole, the same update to rounding."""
    from tests.algorithms.test_ppo import _random_batch

    actor, critic, data = _random_batch()
    optims = [PPOOptimConfig(fused_loss=True, compile=c, kl_timing="before_step") for c in (False, True)]
    algos = [PPO(*copy.deepcopy((actor, critic)), PPOLossConfig(epochs=2, minibatches=2), optim=o) for o in optims]
    assert algos[1].step_loss._fn is not algos[1].step_loss._losses
    out = []
    for algo in algos:
        torch.manual_seed(1)
        out.append(algo.update(data.clone()))
    a, b = out
    assert all(a[k] == pytest.approx(b[k], rel=1e-4, abs=1e-6) for k in a)
    for x, y in zip(*[[*algo.actor.state_dict().values(), *algo.critic.state_dict().values()] for algo in algos]):
        assert torch.allclose(x, y, atol=1e-5)
