"""Collection beyond one process through the runner: torchrl's MultiSync/MultiAsyncCollector and
RayCollector (``collector.workers``, ``collector.backend``), weight sync after every update, refusals."""

import logging

import pytest
import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.envs import TransformedEnv

from torchrl_dexgrasp.algorithms import PPO, PPOLossConfig
from torchrl_dexgrasp.algorithms.base import Algorithm
from torchrl_dexgrasp.envs import DexGraspEnv, state_observation
from torchrl_dexgrasp.modules.specs import mlp_policy_spec
from torchrl_dexgrasp.objects.builtin import builtin_task
from torchrl_dexgrasp.runners import CheckpointConfig, CollectorConfig, Runner

NUM_ENVS, STEPS = 4, 2


def _env():
    return TransformedEnv(DexGraspEnv([builtin_task("box", 0.06)], num_envs=NUM_ENVS, seed=0, nthread=1,
                                      episode_length=3), state_observation())  # fmt: skip


def _make_ppo():
    def make(env, device):
        spec = mlp_policy_spec(env.observation_spec["observation"].shape[-1], 24, hidden=(16,))
        return PPO(**spec.build(), loss=PPOLossConfig(epochs=1, minibatches=2), device=device, spec=spec)

    return make


class _Constant(nn.Module):
    """Acts ``weight + offset`` in every dimension: a parameter and a buffer, both set by the update."""

    def __init__(self):
        super().__init__()
        self.weight = nn.Parameter(torch.zeros(()))
        self.register_buffer("offset", torch.zeros(()))

    def forward(self, obs):
        return (self.weight + self.offset).expand(*obs.shape[:-1], 24)


class _Stamp(Algorithm):
    """After update k (from 1) the policy acts 0.01 k (parameter) + 0.001 k (buffer): a batch's
    actions say which weights the workers held when they collected it."""

    def __init__(self):
        self.net = _Constant()
        self.policy = TensorDictModule(self.net, ["observation"], ["action"])
        self.modules = {"net": self.net}
        self.updates, self.seen = 0, []

    def update(self, data):
        self.seen.append((tuple(data.shape), data["action"].unique().tolist()))
        self.updates += 1
        with torch.no_grad():
            self.net.weight.fill_(0.01 * self.updates)
            self.net.offset.fill_(0.001 * self.updates)
        return {}


def _stamped(out, workers, sync, backend="process", batches=3):
    algo = _Stamp()
    runner = Runner(_env, lambda env, device: algo, out, collector=CollectorConfig(
        NUM_ENVS * STEPS * workers * batches if sync else NUM_ENVS * STEPS * batches, STEPS, workers=workers,
        backend=backend, sync=sync), checkpoint=CheckpointConfig(100), progress=False)  # fmt: skip
    res = runner.run()
    return algo, res


@pytest.mark.parametrize("sync", [True, False])
def test_workers_act_with_the_weights_and_buffers_of_the_last_update(tmp_path, sync):
    algo, res = _stamped(tmp_path, 2, sync)
    if sync:  # every batch: both workers' rollouts, flattened to one env batch, collected after update k
        assert [s for s, _ in algo.seen] == [(2 * NUM_ENVS, STEPS)] * 3
        for k, (_, actions) in enumerate(algo.seen):
            assert actions == pytest.approx([0.011 * k]), k
    else:  # one worker's rollout at a time, collected while the learner updates: weights of updates <= k
        assert [s for s, _ in algo.seen] == [(NUM_ENVS, STEPS)] * 3
        for k, (_, actions) in enumerate(algo.seen):
            assert all(any(a == pytest.approx(0.011 * j) for j in range(k + 1)) for a in actions), (k, actions)
        assert max(a for _, actions in algo.seen for a in actions) > 0  # new weights did arrive
    assert res.metrics["frames"] == res.metrics["updates"] * NUM_ENVS * STEPS * (2 if sync else 1)


def test_ppo_trains_and_resumes_with_two_process_workers(tmp_path, caplog):
    def run(frames, resume=False):
        return Runner(_env, _make_ppo(), tmp_path, collector=CollectorConfig(frames, STEPS, workers=2),
                      checkpoint=CheckpointConfig(1), progress=False).run(resume=resume)  # fmt: skip

    first = run(2 * NUM_ENVS * STEPS * 2)
    assert first.metrics["frames"] == 32 and first.metrics["updates"] == 2
    assert "train/kl" in first.metrics and torch.isfinite(torch.tensor(first.metrics["train/reward"]))
    with caplog.at_level(logging.WARNING):
        second = run(2 * NUM_ENVS * STEPS * 4, resume=True)
    assert second.metrics["frames"] == 64 and second.metrics["updates"] == 4
    assert "the workers restart from fresh resets" in caplog.text


def test_workers_refuse_what_they_cannot_do(tmp_path):
    class Curriculum:
        def bind(self, env, frames):
            pass

        def on_batch(self, data, metrics):
            pass

    runner = Runner(_env, _make_ppo(), tmp_path, collector=CollectorConfig(64, STEPS, workers=2),
                    hooks=[Curriculum()], progress=False)  # fmt: skip
    with pytest.raises(ValueError, match="Curriculum change what the env samples"):
        runner.run()
    with pytest.raises(ValueError, match="collector.workers must be an integer >= 1"):
        CollectorConfig(workers=0)
    with pytest.raises(ValueError, match="collector.backend must be one of process, ray"):
        CollectorConfig(backend="mpi")
    with pytest.raises(ValueError, match="sync=true only"):
        CollectorConfig(backend="ray", sync=False)
    with pytest.raises(ValueError, match="less than one batch \\(2 workers x 4 envs"):
        Runner(_env, _make_ppo(), tmp_path, collector=CollectorConfig(8, STEPS, workers=2), progress=False).run()


def test_ray_workers_collect_with_the_weights_of_the_last_update(tmp_path, local_ray):
    algo, res = _stamped(tmp_path, 2, True, backend="ray", batches=2)
    assert [s for s, _ in algo.seen] == [(2 * NUM_ENVS, STEPS)] * 2
    for k, (_, actions) in enumerate(algo.seen):
        assert actions == pytest.approx([0.011 * k]), k
    assert res.metrics["frames"] == 2 * 2 * NUM_ENVS * STEPS
