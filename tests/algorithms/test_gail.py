"""GAIL: the discriminator tells demonstrations from the student's transitions, PPO trains on its
reward, the env's reward kept aside; exact resume (the discriminator is in the checkpoint)."""

import torch
from test_distillation import _env, _teachers  # the tests' directory is on sys.path

from torchrl_dexgrasp.algorithms.dapg import collect_demos
from torchrl_dexgrasp.algorithms.gail import GAIL, GAILConfig
from torchrl_dexgrasp.algorithms.ppo import PPOLossConfig
from torchrl_dexgrasp.modules.mlp import make_actor_critic
from torchrl_dexgrasp.runners import CheckpointConfig, CollectorConfig, Runner


def _one():
    return _env(one_task=True)


def _make(cfg, made):
    def make(env, device):
        teachers, _ = _teachers(constant=True)
        demos = collect_demos(env, teachers, lambda flat: torch.zeros(flat.numel(), dtype=torch.long), 40)
        torch.manual_seed(0)
        actor, critic = make_actor_critic(218, 24, hidden=(32,))
        made.append(GAIL(actor, critic, demos, PPOLossConfig(epochs=2, minibatches=2), config=cfg, device=device))
        return made[-1]

    return make


def test_the_discriminator_separates_demonstrations_and_rewards_the_student(tmp_path):
    made, seen, batches = [], [], []

    def hook(data, metrics):
        seen.append(metrics)
        batches.append(data.clone())

    cfg = GAILConfig(hidden=(32,), steps=8, minibatch=16, lr=3e-3)
    Runner(_one, _make(cfg, made), tmp_path, collector=CollectorConfig(8 * 6, 2), progress=False,
           hooks=[hook]).run()  # fmt: skip
    algo = made[0]
    assert all("train/d_loss" in m and "train/gail_reward" in m for m in seen)
    assert seen[-1]["train/d_loss"] < seen[0]["train/d_loss"]
    with torch.no_grad():
        d = algo.discriminator.module
        expert = d(algo.demos["observation"], algo.demos["action"]).mean()
        student = d(batches[-1]["observation"], batches[-1]["action"]).mean()
    assert expert > student  # demonstrations look more like demonstrations
    # the batch PPO trained on carried the discriminator's reward; the runner's statistics the env's
    last = batches[-1]
    assert seen[-1]["train/gail_reward"] == last["next", "reward"].mean().item() > 0
    assert seen[-1]["train/env_reward"] == seen[-1]["train/reward"]  # batch_stats read the env's, before the update


def test_gail_resumes_exactly(tmp_path, same_weights):
    cfg = GAILConfig(hidden=(32,), steps=2, minibatch=8)

    def run(out, frames, resume=False):
        return Runner(_one, _make(cfg, []), out, collector=CollectorConfig(frames, 2), checkpoint=CheckpointConfig(1),
                      progress=False).run(resume=resume)  # fmt: skip

    whole = run(tmp_path / "whole", 8 * 4)
    run(tmp_path / "split", 8 * 2)
    resumed = run(tmp_path / "split", 8 * 4, resume=True)
    same_weights(whole.algorithm.modules, resumed.algorithm.modules)
    same_weights(whole.algorithm.discriminator, resumed.algorithm.discriminator)
