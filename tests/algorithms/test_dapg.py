"""DAPG: PPO plus a decaying behaviour-cloning term on the teachers' demonstrations; exact resume."""

import pytest
import torch
from test_distillation import _env, _teachers  # the tests' directory is on sys.path

from torchrl_dexgrasp.algorithms.dapg import DAPG, DAPGConfig, collect_demos
from torchrl_dexgrasp.algorithms.ppo import PPOLossConfig
from torchrl_dexgrasp.modules.mlp import make_actor_critic
from torchrl_dexgrasp.runners import CheckpointConfig, CollectorConfig, Runner


def _zero(flat):
    return torch.zeros(flat.numel(), dtype=torch.long)


def _make(cfg, made):
    def make(env, device):
        teachers, _ = _teachers(constant=True)  # teacher 0 answers 0.5 everywhere
        demos = collect_demos(env, teachers, _zero, 40)
        torch.manual_seed(0)
        actor, critic = make_actor_critic(218, 24, hidden=(32,))
        made.append(DAPG(actor, critic, demos, PPOLossConfig(epochs=2, minibatches=2), config=cfg, device=device))
        return made[-1]

    return make


def _one():
    return _env(one_task=True)


def test_sampled_demonstrations_scatter_about_the_teachers_mean_and_repeat_exactly():
    teachers, nets = _teachers(constant=True)  # teacher 0: mean 0.5 everywhere, its own state-independent scale
    scale = nets[0](torch.zeros(1, 218))[1][0]
    state = torch.get_rng_state()
    demos = collect_demos(_one(), teachers, _zero, 400, actions="sample", seed=3, progress=False)
    assert torch.equal(torch.get_rng_state(), state)  # the noise comes from its own generator only
    noise = (demos["action"] - 0.5) / scale
    assert abs(noise.mean().item()) < 0.05 and abs(noise.std().item() - 1.0) < 0.05  # 400 x 24 draws
    again = collect_demos(_one(), teachers, _zero, 400, actions="sample", seed=3, progress=False)
    assert torch.equal(again["action"], demos["action"])
    other = collect_demos(_one(), teachers, _zero, 400, actions="sample", seed=4, progress=False)
    assert not torch.equal(other["action"], demos["action"])
    with pytest.raises(ValueError, match="demo_actions must be one of mean, sample"):
        DAPGConfig(demo_actions="mode")


def test_demonstrations_are_the_teachers_actions_and_pull_the_policy_toward_them(tmp_path, capsys):
    teachers, _ = _teachers(constant=True)
    demos = collect_demos(_one(), teachers, _zero, 10)
    assert len(demos) == 12 and torch.allclose(demos["action"], torch.full_like(demos["action"], 0.5))  # 3 steps x 4
    bar = capsys.readouterr().err.split("\r")[-1]  # the progress bar's last state counts every frame
    assert bar.startswith("teacher demonstrations: 100%") and "12/12" in bar
    made, seen = [], []
    cfg = DAPGConfig(demo_frames=40, bc_coeff=1.0, bc_decay=0.5, demo_minibatch=16)
    Runner(_one, _make(cfg, made), tmp_path, collector=CollectorConfig(8 * 6, 2), progress=False,
           hooks=[lambda data, m: seen.append((m["train/bc_coeff"], m["train/bc_nll"]))]).run()  # fmt: skip
    assert [c for c, _ in seen] == [1.0 * 0.5**k for k in range(6)]  # lambda_0 lambda_1^k
    strong = []
    cfg = DAPGConfig(demo_frames=40, bc_coeff=50.0, bc_decay=1.0, demo_minibatch=16)
    Runner(_one, _make(cfg, strong), tmp_path / "strong", collector=CollectorConfig(8 * 12, 2), progress=False).run()
    torch.manual_seed(0)
    fresh, _ = make_actor_critic(218, 24, hidden=(32,))
    obs = strong[0].demos.select("observation")
    with torch.no_grad():
        before = (fresh.module[0](obs.clone())["loc"] - 0.5).abs().mean()
        after = (strong[0].actor.module[0](obs.clone())["loc"] - 0.5).abs().mean()
    assert after < 0.5 * before, (before, after)
    with pytest.raises(ValueError, match="bc_decay"):
        DAPGConfig(bc_decay=0.0)


def test_dapg_resumes_exactly(tmp_path, same_weights):
    cfg = DAPGConfig(demo_frames=40, demo_minibatch=16)

    def run(out, frames, resume=False):
        return Runner(_one, _make(cfg, []), out, collector=CollectorConfig(frames, 2), checkpoint=CheckpointConfig(1),
                      progress=False).run(resume=resume)  # fmt: skip

    whole = run(tmp_path / "whole", 8 * 4)
    run(tmp_path / "split", 8 * 2)
    resumed = run(tmp_path / "split", 8 * 4, resume=True)
    assert resumed.algorithm.updates == 4
    same_weights(whole.algorithm.modules, resumed.algorithm.modules)


def test_the_kl_before_the_step_is_the_ppo_losss_not_the_demonstrations():
    """optim.kl_timing=before_step reads the KL from the loss's forward pass; DAPG's behaviour-cloning
    term runs the actor again on its demonstrations, and that output must not be taken for it."""
    from tensordict import TensorDict

    from torchrl_dexgrasp.algorithms.ppo import PPOOptimConfig

    teachers, _ = _teachers(constant=True)
    demos = collect_demos(_one(), teachers, _zero, 40)
    algos = []
    for from_loss in (True, False):
        torch.manual_seed(0)
        actor, critic = make_actor_critic(218, 24, hidden=(32,))
        algo = DAPG(actor, critic, demos, PPOLossConfig(epochs=2, minibatches=2),
                    optim=PPOOptimConfig(kl_timing="before_step"), config=DAPGConfig(demo_minibatch=8))  # fmt: skip
        algo.kl_from_loss_forward = from_loss
        algos.append(algo)
    torch.manual_seed(1)
    obs = torch.randn(4, 3, 218)
    no = torch.zeros(4, 3, 1, dtype=torch.bool)
    data = TensorDict({"observation": obs, "next": {"observation": obs + 0.1, "reward": torch.randn(4, 3, 1),
                       "done": no, "terminated": no.clone()}}, [4, 3]).refine_names(None, "time")  # fmt: skip
    with torch.no_grad():
        algos[0].actor(data)
    data["loc"] = data["loc"] + 0.05  # the collecting policy differed: a KL above zero from the first minibatch
    metrics = []
    for algo in algos:
        torch.manual_seed(2)
        metrics.append(algo.update(data.clone()))
    assert metrics[0] == metrics[1] and metrics[0]["train/kl"] > 0
