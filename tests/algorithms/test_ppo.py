"""algorithms.PPO: torchrl's loss on our keys, the update's effect, its state, config validation."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import TransformedEnv
from torchrl.objectives import ClipPPOLoss

from torchrl_dexgrasp.algorithms import PPO, PPOLossConfig, PPOOptimConfig
from torchrl_dexgrasp.envs import DexGraspEnv, state_observation
from torchrl_dexgrasp.modules.mlp import find_norm, make_actor_critic


def _batch(actor, n=4, t=8):
    env = TransformedEnv(DexGraspEnv(num_envs=n, seed=0, nthread=1), state_observation())
    with torch.no_grad():
        td = env.rollout(t, actor)
    td.refine_names(..., "time")
    return td


def _random_batch(n=8, t=4, d=12, extra=False, hidden=(16,)):
    """A small actor-critic and a random [n, t] batch it acted on (episodes end at the last step)."""
    torch.manual_seed(0)
    actor, critic = make_actor_critic(d, 3, hidden=hidden)
    done = torch.zeros(n, t, 1, dtype=torch.bool)
    done[:, -1] = True
    data = TensorDict({"observation": torch.randn(n, t, d),
                       "next": {"observation": torch.randn(n, t, d), "reward": torch.randn(n, t, 1), "done": done,
                                "terminated": torch.zeros_like(done), "truncated": done.clone()}},
                      [n, t]).refine_names(None, "time")  # fmt: skip
    if extra:  # a key the loss never reads
        data["extra"] = torch.randn(n, t, 100)
    with torch.no_grad():
        actor(data)
    return actor, critic, data


def test_loss_keys_and_shapes():
    actor, critic = make_actor_critic(218, 24, hidden=(32, 32))
    td = _batch(actor, 4, 5)
    assert td["action"].shape == (4, 5, 24) and td["action_log_prob"].shape == (4, 5)
    loss = ClipPPOLoss(actor, critic, entropy_bonus=False, critic_coeff=1.0)
    loss.make_value_estimator(gamma=0.96, lmbda=0.95)
    with torch.no_grad():
        loss.value_estimator(td)
    out = loss(td.reshape(-1))
    assert isinstance(out, TensorDict)
    for key in ("loss_objective", "loss_critic", "kl_approx"):
        assert out[key].shape == () and torch.isfinite(out[key])


def test_update_learns_and_adapts_the_lr():
    torch.manual_seed(0)
    actor, critic = make_actor_critic(218, 24, hidden=(32, 32))
    ppo = PPO(actor, critic, PPOLossConfig(epochs=3, minibatches=2))
    td = _batch(actor)
    before = {k: v.clone() for k, v in critic.state_dict().items()}
    m1 = ppo.update(td.clone())
    m2 = ppo.update(td.clone())
    assert m2["train/loss_critic"] < m1["train/loss_critic"]  # the value fit improves on the same batch
    assert any(not torch.equal(before[k], v) for k, v in critic.state_dict().items())
    assert m1["train/kl"] > 0 and m1["train/lr_mean"] != 3e-4  # the KL-adaptive schedule moved the lr
    assert find_norm(actor).count == 2 * 32  # statistics folded in once per update, after the epochs


def test_the_adaptive_lr_keeps_to_optim_min_lr_and_max_lr():
    from torchrl_dexgrasp.modules.specs import mlp_policy_spec

    spec = mlp_policy_spec(218, 24, hidden=(8,))
    low = PPO(**spec.build(), optim=PPOOptimConfig(lr=2e-6, min_lr=1e-7), spec=spec)
    low.schedule.step(1.0)  # a KL far above target lowers the lr, here under the reference's 1e-5 floor
    assert low.optim.param_groups[0]["lr"] == pytest.approx(2e-6 / 1.5)
    default = PPO(**spec.build(), optim=PPOOptimConfig(lr=2e-6), spec=spec)
    default.schedule.step(1.0)  # the reference's floor: a fine-tuning lr under it is raised to it
    assert default.optim.param_groups[0]["lr"] == pytest.approx(1e-5)
    with pytest.raises(ValueError, match="min_lr"):
        PPOOptimConfig(min_lr=0.1, max_lr=0.01)


def test_state_dict_restores_optimiser_and_schedule():
    torch.manual_seed(0)
    actor, critic = make_actor_critic(218, 24, hidden=(16,))
    ppo = PPO(actor, critic)
    ppo.update(_batch(actor))
    state = ppo.state_dict()
    other = PPO(*make_actor_critic(218, 24, hidden=(16,)))
    other.load_state_dict(state)
    assert other.optim.param_groups[0]["lr"] == ppo.optim.param_groups[0]["lr"] != 3e-4
    assert other.optim.state_dict()["state"][0]["step"] == ppo.optim.state_dict()["state"][0]["step"]


def test_analytic_and_approx_kl_drive_the_lr_differently():
    lrs = {}
    for kl in ("analytic", "approx"):
        torch.manual_seed(0)
        actor, critic = make_actor_critic(218, 24, hidden=(16,))
        ppo = PPO(actor, critic, optim=PPOOptimConfig(kl=kl))
        torch.manual_seed(1)
        lrs[kl] = ppo.update(_batch(actor))["train/lr_mean"]
    assert lrs["analytic"] != lrs["approx"]


@pytest.mark.parametrize("cls, field, value, match", [
    (PPOOptimConfig, "kl", "exact", "kl must be"), (PPOOptimConfig, "precision", "fp16", "precision must be"),
    (PPOLossConfig, "minibatches", 0, "minibatches"), (PPOOptimConfig, "desired_kl", 0.0, "desired_kl"),
    (PPOLossConfig, "gamma", 1.5, "gamma"), (PPOLossConfig, "epochs", 2.5, "epochs"),
])  # fmt: skip
def test_config_rejects_bad_values(cls, field, value, match):
    with pytest.raises(ValueError, match=match):
        cls(**{field: value})


def test_the_minibatches_gather_only_what_the_loss_reads_with_the_same_result():
    import copy

    actor, critic, data = _random_batch(extra=True)
    for kl in ("analytic", "approx"):
        lean, full = (PPO(*copy.deepcopy((actor, critic)), optim=PPOOptimConfig(kl=kl)) for _ in range(2))
        full.train_keys = None  # every key of the batch
        assert "extra" not in lean.train_keys and ("next", "observation") not in lean.train_keys
        for _ in range(2):
            torch.manual_seed(1)
            a = lean.update(data.clone())
            torch.manual_seed(1)
            b = full.update(data.clone())
        assert a == b
        for x, y in zip([*lean.actor.state_dict().values(), *lean.critic.state_dict().values()],
                        [*full.actor.state_dict().values(), *full.critic.state_dict().values()]):  # fmt: skip
            assert torch.equal(x, y)


def test_a_compiled_loss_updates_as_the_eager_one():
    """optim.compile=true: torch.compile'd loss forward and backward, the same update to float rounding."""
    import copy

    actor, critic, data = _random_batch()
    eager, compiled = (PPO(*copy.deepcopy((actor, critic)), PPOLossConfig(epochs=2, minibatches=2),
                           optim=PPOOptimConfig(compile=c)) for c in (False, True))  # fmt: skip
    assert compiled.step_loss is not compiled.loss_fn and eager.step_loss is eager.loss_fn
    for _ in range(2):
        torch.manual_seed(1)
        a = eager.update(data.clone())
        torch.manual_seed(1)
        b = compiled.update(data.clone())
        assert a.keys() == b.keys() and all(a[k] == pytest.approx(b[k], rel=1e-4, abs=1e-6) for k in a)
    for x, y in zip([*eager.actor.state_dict().values(), *eager.critic.state_dict().values()],
                    [*compiled.actor.state_dict().values(), *compiled.critic.state_dict().values()]):  # fmt: skip
        assert torch.allclose(x, y, atol=1e-5)
    assert any(not torch.equal(x, y) for x, y in zip(actor.state_dict().values(), eager.actor.state_dict().values()))


def test_auto_precision_picks_bf16_only_for_wide_networks_on_native_bf16_cpus():
    from torchrl_dexgrasp.algorithms.ppo import auto_precision

    small, wide = make_actor_critic(12, 3, hidden=(256, 256, 128)), make_actor_critic(12, 3, hidden=(1024, 512))
    amx, avx2 = ["amx_bf16", "avx512f"], ["avx2", "fma"]
    assert auto_precision(wide, "cpu", amx) == "bf16"
    assert auto_precision(wide, "cpu", ["avx512_bf16"]) == "bf16"
    assert auto_precision(wide, "cpu", avx2) == "fp32"  # emulated bf16: slower
    assert auto_precision(small, "cpu", amx) == "fp32"  # measured no gain at 256 wide
    ppo = PPO(*make_actor_critic(12, 3, hidden=(16,)), optim=PPOOptimConfig(precision="auto"))
    assert ppo.precision == "fp32"
    with pytest.raises(ValueError, match="optim.precision must be 'fp32', 'bf16' or 'auto'"):
        PPOOptimConfig(precision="fp16")


def test_kl_before_the_step_adapts_the_lr_of_that_step_as_the_reference(monkeypatch):
    """optim.kl_timing=before_step: the KL of each minibatch with the current parameters sets the lr
    its own step uses; the first minibatch's KL is 0 (parameters as at collection), so its lr stays.
    It is read from the loss's own forward pass, the same as a second forward would give."""
    import copy

    from torchrl_dexgrasp.algorithms import ppo as ppo_module

    actor, critic, data = _random_batch()
    timings = ("before_step", "after_step", "before_step")
    ref, ours, second = (PPO(*copy.deepcopy((actor, critic)), PPOLossConfig(epochs=2, minibatches=2),
                             optim=PPOOptimConfig(kl_timing=t)) for t in timings)  # fmt: skip
    second.kl_from_loss_forward = False
    seen = []
    real = ppo_module.gaussian_kl
    monkeypatch.setattr(ppo_module, "gaussian_kl", lambda *a: seen.append(float(real(*a))) or real(*a))
    forwards = []
    ref.actor.module[0].register_forward_hook(lambda *_: forwards.append(1))
    torch.manual_seed(1)
    a = ref.update(data.clone())
    assert len(forwards) == 4  # one actor forward per minibatch: the loss's
    monkeypatch.setattr(ppo_module, "gaussian_kl", real)
    torch.manual_seed(1)
    b = ours.update(data.clone())
    torch.manual_seed(1)
    c = second.update(data.clone())
    assert a == c  # the loss's forward gives the KL a second forward gives, to the bit
    for p, q in zip(ref.actor.parameters(), second.actor.parameters(), strict=True):
        assert torch.equal(p, q)
    assert len(seen) == 4 and seen[0] == pytest.approx(0.0, abs=1e-12) and seen[1] > 0
    lr, used = 3e-4, []  # the reference's rule on the KLs read before each step, applied to that step
    for kl in seen:
        if kl > 2 * 0.016:
            lr = max(1e-5, lr / 1.5)
        elif 0 < kl < 0.016 / 2:
            lr = min(1e-2, lr * 1.5)
        used.append(lr)
    assert a["train/lr_mean"] == pytest.approx(sum(used) / 4) and a["train/lr"] == pytest.approx(used[-1])
    assert b["train/lr_mean"] == pytest.approx(3e-4 * (1 + 1.5 + 1.5**2 + 1.5**3) / 4)  # after: from the 2nd on
    with pytest.raises(ValueError, match="optim.kl_timing=before_step reads the analytic KL"):
        PPOOptimConfig(kl="approx", kl_timing="before_step")
    with pytest.raises(ValueError, match="optim.kl_timing must be"):
        PPOOptimConfig(kl_timing="never")


def test_critic_lr_keeps_the_critic_off_the_adaptive_lr():
    """optim.critic_lr: the critic's parameter group keeps its constant lr while the KL adapts the
    actor's; the same update otherwise (without it, both share one adapted lr, as the reference)."""
    actor, critic, data = _random_batch()
    ppo = PPO(actor, critic, PPOLossConfig(epochs=2, minibatches=2), optim=PPOOptimConfig(critic_lr=1e-3))
    groups = ppo.optim.param_groups
    assert [len(g["params"]) for g in groups] == [len(list(actor.parameters())), len(list(critic.parameters()))]
    before = [p.detach().clone() for p in critic.parameters()]
    metrics = ppo.update(data.clone())
    assert groups[1]["lr"] == 1e-3 and groups[0]["lr"] == metrics["train/lr"] != 3e-4  # the KL moved the actor's
    assert any(not torch.equal(a, b) for a, b in zip(before, critic.parameters(), strict=True))
    shared = PPO(*make_actor_critic(12, 3, hidden=(16,)))
    assert len(shared.optim.param_groups) == 1
    with pytest.raises(ValueError, match="optim.critic_lr must be > 0"):
        PPOOptimConfig(critic_lr=0.0)


def test_critic_warmup_trains_the_critic_alone_for_its_frames_then_ppo_and_resumes():
    """optim.critic_warmup_frames: the first updates (by frames, counted across resumes) change the
    critic only: the actor's parameters, its observation statistics and the adaptive lr stay; then
    the usual PPO update."""
    actor, critic, data = _random_batch()  # 32 frames per update
    assert find_norm(actor) is not None  # its statistics are in the actor's state dict
    ppo = PPO(actor, critic, PPOLossConfig(epochs=2, minibatches=2),
              optim=PPOOptimConfig(critic_lr=1e-3, critic_warmup_frames=40))  # fmt: skip
    actor_before = {k: v.clone() for k, v in actor.state_dict().items()}
    critic_before = [p.detach().clone() for p in critic.parameters()]
    for _ in range(2):  # 0 and 32 frames seen: both under 40, both warm-up
        metrics = ppo.update(data.clone())
        assert metrics["train/critic_warmup"] == 1.0 and metrics["train/lr"] == 3e-4
    assert all(torch.equal(v, actor.state_dict()[k]) for k, v in actor_before.items())  # statistics included
    assert any(not torch.equal(a, b) for a, b in zip(critic_before, critic.parameters(), strict=True))
    resumed = PPO(actor, critic, PPOLossConfig(epochs=2, minibatches=2),
                  optim=PPOOptimConfig(critic_lr=1e-3, critic_warmup_frames=40))  # fmt: skip
    resumed.load_state_dict(ppo.state_dict())
    assert resumed.frames == 64
    metrics = resumed.update(data.clone())  # 64 >= 40: PPO
    assert metrics["train/critic_warmup"] == 0.0 and "train/kl" in metrics
    assert any(not torch.equal(v, actor.state_dict()[k]) for k, v in actor_before.items())
    with pytest.raises(ValueError, match="critic_warmup_frames must be an integer >= 0"):
        PPOOptimConfig(critic_warmup_frames=-1)
