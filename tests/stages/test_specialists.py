"""Specialists: clones of the generalist, each trained on its own cluster's tasks; the generalist is
untouched; a killed stage resumes to the same specialists."""

import numpy as np
import pytest
import torch
from torchrl.envs import TransformedEnv

from torchrl_dexgrasp.curriculum import TaskBank
from torchrl_dexgrasp.envs import DexGraspEnv, state_observation
from torchrl_dexgrasp.modules.mlp import find_norm
from torchrl_dexgrasp.modules.specs import mlp_policy_spec
from torchrl_dexgrasp.objects.builtin import builtin_task
from torchrl_dexgrasp.runners import CheckpointConfig, CollectorConfig
from torchrl_dexgrasp.stages.specialists import train_specialists

NAMES = ["box", "sphere", "cylinder"]


def _env():
    tasks = [builtin_task(n, 0.06) for n in NAMES]
    return TransformedEnv(DexGraspEnv(tasks, num_envs=4, seed=0, nthread=1, episode_length=3), state_observation())


def _bank():
    return TaskBank(np.array([0, 1, 2, 0, 1, 2]), np.zeros(6, np.int64), np.zeros(6), np.zeros((6, 2), np.float32),
                    np.array(NAMES * 2, dtype=object), np.array(NAMES * 2, dtype=object))  # fmt: skip


def _generalist():
    torch.manual_seed(0)
    spec = mlp_policy_spec(218, 24, hidden=(16,))
    m = spec.build()
    return m["actor"], m["critic"], spec


class _Tasks:
    def __init__(self):
        self.seen = set()

    def on_batch(self, data, metrics):
        self.seen |= set(data["next", "info", "task_id"].reshape(-1).tolist())


def _stage(out, frames, resume=False, seen=None, mode="sequential"):
    actor, critic, spec = _generalist()
    labels = np.array([0, 1, 0, 0, 1, 0])  # cluster 0: tasks 0 and 2; cluster 1: task 1
    res = train_specialists(_env, out, actor=actor, critic=critic, spec=spec, bank=_bank(), labels=labels, mode=mode,
                            collector=CollectorConfig(frames, 2), checkpoint=CheckpointConfig(1), resume=resume,
                            hooks=[seen] if seen else [], progress=False)  # fmt: skip
    return res, actor


def test_each_specialist_trains_on_its_cluster_and_the_generalist_is_untouched(tmp_path):
    before = {k: v.clone() for k, v in _generalist()[0].state_dict().items()}
    seen = _Tasks()
    res, actor = _stage(tmp_path, 24, seen=seen)
    assert res.clusters == [0, 1] and (tmp_path / "specialist_1" / "policy.pt").exists()
    for k, v in actor.state_dict().items():
        assert torch.equal(v, before[k]), k
    a0, a1 = res.actors[0].state_dict(), res.actors[1].state_dict()
    assert any(not torch.equal(a0[k], before[k]) for k in a0) and any(not torch.equal(a0[k], a1[k]) for k in a0)
    one = _Tasks()
    actor, critic, spec = _generalist()
    train_specialists(_env, tmp_path / "one", actor=actor, critic=critic, spec=spec, bank=_bank(),
                      labels=np.array([0, 1, 0, 0, 1, 0]), clusters=[1], collector=CollectorConfig(24, 2),
                      hooks=[one], progress=False)  # fmt: skip
    assert one.seen == {1}  # cluster 1 runs task 1 only


@pytest.mark.parametrize("mode", ["sequential", "stacked"])
def test_a_killed_stage_resumes_to_the_same_specialists(tmp_path, mode):
    whole, _ = _stage(tmp_path / "whole", 24, mode=mode)
    _stage(tmp_path / "split", 16, mode=mode)  # "killed" with every specialist at 16 of 24 frames
    resumed, _ = _stage(tmp_path / "split", 24, resume=True, mode=mode)
    for k in (0, 1):
        a, b = whole.actors[k].state_dict(), resumed.actors[k].state_dict()
        for name in a:
            assert torch.equal(a[name], b[name]), (k, name)
        critic_a, critic_b = whole.critics[k].state_dict(), resumed.critics[k].state_dict()
        assert all(torch.equal(critic_a[n], critic_b[n]) for n in critic_a)


class _GroupTasks:
    """The tasks each env group ran (rows of the [N, T] batch)."""

    def __init__(self, groups):
        self.groups, self.seen = groups, [set() for _ in range(groups)]

    def on_batch(self, data, metrics):
        ids = data["next", "info", "task_id"].squeeze(-1)
        for i in range(ids.shape[0]):
            self.seen[i * self.groups // ids.shape[0]] |= set(ids[i].tolist())
        self.metrics = metrics


def test_stacked_specialists_run_each_cluster_in_its_env_group_and_keep_the_shared_statistics(tmp_path):
    before = {k: v.clone() for k, v in _generalist()[0].state_dict().items()}
    seen = _GroupTasks(2)
    res, actor = _stage(tmp_path, 48, seen=seen, mode="stacked")
    assert seen.seen == [{0, 2}, {1}]  # envs 0-1: cluster 0's tasks, envs 2-3: cluster 1's
    assert (tmp_path / "stacked" / "policy.pt").exists() and "train/lr_1" in seen.metrics
    for k, v in actor.state_dict().items():
        assert torch.equal(v, before[k]), k
    for a, c in zip(res.actors, res.critics):
        norm_a, norm_c = find_norm(a), find_norm(c)
        assert norm_a is norm_c and norm_a.count > before["module.0.module.0.count"]  # one shared, updated norm
    a0, a1 = res.actors[0].state_dict(), res.actors[1].state_dict()
    assert any(not torch.equal(a0[k], a1[k]) for k in a0)
    with pytest.raises(ValueError, match="equal groups"):
        actor, critic, spec = _generalist()
        train_specialists(_env, tmp_path / "three", actor=actor, critic=critic, spec=spec, bank=_bank(),
                          labels=np.array([0, 1, 2, 0, 1, 2]), mode="stacked", collector=CollectorConfig(24, 2),
                          progress=False)  # fmt: skip


def test_ray_mode_trains_the_sequential_modes_specialists_as_ray_tasks(tmp_path, local_ray):
    remote, _ = _stage(tmp_path / "ray", 24, mode="ray")
    local, _ = _stage(tmp_path / "seq", 24)
    assert remote.clusters == local.clusters == [0, 1] and (tmp_path / "ray" / "specialist_1" / "policy.pt").exists()
    for k in (0, 1):  # the same runs (seeds, clusters); torch's thread count may change the last bits
        for mine, theirs in ((remote.actors[k], local.actors[k]), (remote.critics[k], local.critics[k])):
            a, b = mine.state_dict(), theirs.state_dict()
            assert a.keys() == b.keys() and all(torch.allclose(a[n], b[n], atol=1e-5) for n in a), k
        assert find_norm(remote.actors[k]) is find_norm(remote.critics[k])  # still one shared normaliser
        assert remote.results[f"specialist_{k}"].metrics["frames"] == 24
