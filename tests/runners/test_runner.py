"""runners.Runner: exact resume (point-cloud transforms included), any batched env, hooks, periodic
evaluation that leaves training untouched, episode statistics, learner devices."""

import logging

import pytest
import torch
from torchrl.envs import Compose, SerialEnv, TransformedEnv

from torchrl_dexgrasp.algorithms import PPO, PPOLossConfig
from torchrl_dexgrasp.envs import DexGraspEnv, state_observation
from torchrl_dexgrasp.modules.pointnet import PointNetEncoder
from torchrl_dexgrasp.modules.specs import load_policy, mlp_policy_spec
from torchrl_dexgrasp.objects.builtin import builtin_task
from torchrl_dexgrasp.objects.tasks import procedural_benchmark
from torchrl_dexgrasp.runners import CheckpointConfig, CollectorConfig, Runner
from torchrl_dexgrasp.runners.runner import EpisodeWindow, batch_stats
from torchrl_dexgrasp.stages.evaluate import evaluate
from torchrl_dexgrasp.transforms import GeometryFeature, ObjectPointCloud


def _env(device="cpu"):
    return TransformedEnv(DexGraspEnv([builtin_task("box", 0.06)], num_envs=8, seed=0, nthread=1, episode_length=10,
                                      device=device), state_observation())  # fmt: skip


def _make_ppo(obs_key="observation"):
    def make(env, device):
        spec = mlp_policy_spec(env.observation_spec[obs_key].shape[-1], 24, hidden=(16, 16), obs_key=obs_key)
        m = spec.build()
        return PPO(m["actor"].to(device), m["critic"].to(device), PPOLossConfig(epochs=2, minibatches=2),
                   device=device, spec=spec)  # fmt: skip

    return make


def _run(out, frames, env=_env, resume=False, make=None, **kw):
    runner = Runner(env, make or _make_ppo(), out, collector=CollectorConfig(frames, 4),
                    checkpoint=CheckpointConfig(100), progress=False, **kw)  # fmt: skip
    return runner.run(resume=resume)


def _same_weights(a, b):
    for name in a.algorithm.modules:
        sa, sb = a.algorithm.modules[name].state_dict(), b.algorithm.modules[name].state_dict()
        assert sa.keys() == sb.keys()
        for k in sa:
            assert torch.equal(sa[k], sb[k]), (name, k)


def test_resume_reaches_the_same_result(tmp_path):
    """Five batches in one go == three, a new process state, then two more resumed."""
    whole = _run(tmp_path / "whole", 8 * 4 * 5)
    _run(tmp_path / "split", 8 * 4 * 3)  # "killed" after its checkpoint
    torch.manual_seed(1234)  # whatever happened in between must not matter
    resumed = _run(tmp_path / "split", 8 * 4 * 5, resume=True)
    _same_weights(whole, resumed)
    for key in ("frames", "updates", "train/reward", "train/kl", "train/lr", "train/episode_return"):
        assert whole.metrics[key] == resumed.metrics[key], key
    other = _run(tmp_path / "other", 8 * 4 * 5, seed=1)  # and the comparison can fail: another seed differs
    assert other.metrics["train/reward"] != whole.metrics["train/reward"]


def _pointcloud_env():
    bench = procedural_benchmark("tiny", seed=0, progress=False)
    torch.manual_seed(0)
    encoder = PointNetEncoder()
    stack = Compose(ObjectPointCloud(), GeometryFeature(encoder), state_observation(
        [*state_observation().transforms[0].in_keys, "geometry_feature"]))
    return TransformedEnv(DexGraspEnv(list(bench.split("train"))[:4], num_envs=4, seed=0, nthread=1,
                                      episode_length=6), stack)  # fmt: skip


def test_resume_is_exact_with_point_cloud_episode_constants(tmp_path):
    """P_0 and its latent are part of the saved env state: a resumed run sees the same latents."""
    whole = _run(tmp_path / "whole", 4 * 4 * 4, env=_pointcloud_env)
    _run(tmp_path / "split", 4 * 4 * 2, env=_pointcloud_env)
    resumed = _run(tmp_path / "split", 4 * 4 * 4, env=_pointcloud_env, resume=True)
    _same_weights(whole, resumed)
    assert whole.metrics["train/reward"] == resumed.metrics["train/reward"]


def test_serial_env_trains_and_resumes_statistically(tmp_path, caplog):
    """A SerialEnv of two DexGraspEnvs (batch [2, 4]) trains; it has no state protocol, so a resume
    starts from fresh resets and says so."""
    def serial():
        return TransformedEnv(SerialEnv(2, lambda: DexGraspEnv([builtin_task("box", 0.06)], num_envs=4, seed=0,
                                                                nthread=1, episode_length=10)),
                              state_observation())  # fmt: skip

    res = _run(tmp_path / "serial", 2 * 4 * 4 * 2, env=serial)
    assert res.metrics["frames"] == 64 and res.metrics["updates"] == 2
    with caplog.at_level(logging.WARNING):
        res = _run(tmp_path / "serial", 2 * 4 * 4 * 3, env=serial, resume=True)
    assert res.metrics["frames"] == 96 and "fresh resets" in caplog.text
    assert load_policy(tmp_path / "serial").spec.kwargs["obs_dim"] == 218


class _Recorder:
    """A hook that counts per-task episodes, with a state saved in the checkpoint."""

    def __init__(self):
        self.batches, self.tasks_seen = 0, set()

    def on_batch(self, data, metrics):
        self.batches += 1
        self.tasks_seen |= set(data["next", "info", "task_id"].unique().tolist())
        assert metrics["frames"] == self.batches * data.numel()

    def state_dict(self):
        return {"batches": self.batches}

    def load_state_dict(self, state):
        self.batches = state["batches"]


def test_hooks_see_every_batch_and_their_state_resumes(tmp_path):
    hook = _Recorder()
    _run(tmp_path / "run", 8 * 4 * 3, hooks=[hook])
    assert hook.batches == 3 and hook.tasks_seen == {0}
    again = _Recorder()
    _run(tmp_path / "run", 8 * 4 * 5, hooks=[again], resume=True)
    assert again.batches == 5  # restored to 3, then two more batches


def test_the_policy_collects_on_policy_threads_and_the_update_runs_on_the_learners(tmp_path, monkeypatch):
    """collector.policy_threads=1 (the default): torch's threads are 1 while the collector runs the
    policy, the learner's during the update and the hooks, and the learner's again after the run; with
    0 they never change."""
    seen = {"policy": set(), "update": set()}
    make = _make_ppo()

    def make_recording(env, device):
        algo = make(env, device)
        algo.policy.register_forward_pre_hook(lambda *a: seen["policy"].add(torch.get_num_threads()))
        update = algo.update
        algo.update = lambda data: (seen["update"].add(torch.get_num_threads()), update(data))[1]
        return algo

    monkeypatch.setattr(torch, "get_num_threads", lambda: 3)  # the learner's, as the runner reads them
    calls = []
    monkeypatch.setattr(torch, "set_num_threads", lambda n: (calls.append(n), monkeypatch.setattr(
        torch, "get_num_threads", lambda: n)))  # fmt: skip
    _run(tmp_path / "one", 8 * 4 * 3, make=make_recording)
    assert seen == {"policy": {1}, "update": {3}} and calls[-1] == 3
    seen = {"policy": set(), "update": set()}
    calls.clear()
    monkeypatch.setattr(torch, "get_num_threads", lambda: 3)
    runner = Runner(_env, make_recording, tmp_path / "zero", collector=CollectorConfig(8 * 4 * 2, 4, policy_threads=0),
                    checkpoint=CheckpointConfig(100), progress=False)  # fmt: skip
    runner.run()
    assert seen == {"policy": {3}, "update": {3}} and set(calls) == {3}
    with pytest.raises(ValueError, match="collector.policy_threads must be an integer >= 0"):
        CollectorConfig(policy_threads=-1)


def test_periodic_evaluation_is_logged_and_leaves_training_unchanged(tmp_path):
    calls = []

    def evaluator(policy):
        calls.append(1)
        res = evaluate(policy, [builtin_task("box", 0.06)], episodes_per_task=2, progress=False)
        torch.rand(100)  # an evaluator that draws from the global RNG must not change training either
        return {"train/success_held": res.summary()["train"]["success_held"]}

    plain = _run(tmp_path / "plain", 8 * 4 * 4)
    evald = _run(tmp_path / "eval", 8 * 4 * 4, evaluator=evaluator, eval_every=64)
    assert len(calls) == 2 and [e["frames"] for e in evald.evals] == [64, 128]
    assert 0 < evald.evals[0]["time/train_s"] < evald.evals[1]["time/train_s"]
    assert "eval/train/success_held" in evald.metrics
    _same_weights(plain, evald)


@pytest.mark.parametrize("update_in_train_mode", [False, True])
def test_the_policy_acts_in_eval_mode_and_updates_in_the_algorithms_mode(tmp_path, update_in_train_mode):
    """transpn has dropout: collection and evaluation act without it; a PPO update too (its ratio needs the
    forward pass that acted), a supervised one in train mode; a submodule kept in eval mode stays so, and
    the modules leave the run in the modes they came in."""
    phase, seen, algos = ["collect"], {"collect": [], "update": [], "eval": []}, []

    def make(env, device):
        algo = _make_ppo()(env, device)
        algo.update_in_train_mode = update_in_train_mode
        layers = [m for m in algo.actor.modules() if isinstance(m, torch.nn.Linear)]
        layers[-1].eval()  # frozen, in its own eval mode
        for layer in (layers[0], layers[-1]):
            layer.register_forward_hook(lambda m, i, o: seen[phase[0]].append(m.training))
        update = algo.update

        def watched(data):
            phase[0] = "update"
            out = update(data)
            phase[0] = "collect"
            return out

        algo.update = watched
        algos.append(algo)
        return algo

    def evaluator(policy):
        phase[0] = "eval"
        evaluate(policy, [builtin_task("box", 0.06)], episodes_per_task=1, progress=False)
        phase[0] = "collect"
        return {}

    _run(tmp_path / "run", 8 * 4 * 2, make=make, evaluator=evaluator, eval_every=32)
    assert all(seen.values()) and not any(seen["collect"]) and not any(seen["eval"])  # eval mode, both layers
    update = seen["update"]  # the first layer's mode, then the frozen last one's, at every forward pass
    assert update[0::2] == [update_in_train_mode] * (len(update) // 2) and not any(update[1::2])
    actor = algos[0].actor
    layers = [m for m in actor.modules() if isinstance(m, torch.nn.Linear)]
    assert actor.training and layers[0].training and not layers[-1].training


def test_episode_statistics_match_the_rewards(tmp_path):
    """train/episode_return (RewardSum) is the sum of the rewards of the episodes that ended."""
    res = _run(tmp_path / "run", 8 * 4 * 3)  # episodes of 10 steps end in the third batch (steps 9-12)
    assert res.metrics["train/episode_length"] == 10.0 and res.metrics["train/episodes"] == 8


def test_batch_stats_by_hand():
    env = TransformedEnv(_env())
    from torchrl.envs import RewardSum, StepCounter

    env.append_transform(RewardSum())
    env.append_transform(StepCounter())
    with torch.no_grad():
        td = env.rollout(12, break_when_any_done=False)
    stats = batch_stats(td)
    by_hand = td["next", "reward"][:, :10].sum(1).mean().item()  # all 8 episodes end at step 10
    assert stats["train/episode_return"] == pytest.approx(by_hand, rel=1e-5)
    assert stats["train/episodes"] == 8 and stats["train/episode_length"] == 10


def test_the_progress_window_averages_episodes_across_batches():
    w = EpisodeWindow(size=10)
    assert w.postfix() == {}
    w.add({"train/reward": 0.1})  # a batch in which no episode ended adds nothing
    assert w.postfix() == {}
    for held in (1.0, 1.0, 0.0):  # one episode per batch: the batch's own rate would read 0.00 last
        w.add({"train/episodes": 1, "train/episode_return": 30.0 * held, "train/success_held": held})
    assert w.postfix() == {"ret": "20.0", "held": "0.67"}
    w.add({"train/episodes": 9, "train/episode_return": 5.0, "train/success_held": 0.0})
    # the oldest two batches fall out (the window still holds >= 10 episodes without them)
    assert w._episodes == 10 and w.postfix() == {"ret": "4.5", "held": "0.00"}
    w.add({"train/episodes": 2, "train/episode_return": 1.0})  # no success info: no held in the bar
    assert "held" not in w.postfix()
    with pytest.raises(ValueError, match="size >= 1"):
        EpisodeWindow(size=0)


def test_learner_on_another_device_than_the_env(tmp_path):
    """An env on "cpu:0" (a torch device distinct from the learner's "cpu", no GPU needed) takes the
    collector's cross-device path. It trains bit for bit as the same-device path, so the collector
    acts with the live weights."""
    same = _run(tmp_path / "same", 8 * 4 * 3, env=lambda: _env("cpu"))
    cross = _run(tmp_path / "cross", 8 * 4 * 3, env=lambda: _env("cpu:0"))
    _same_weights(same, cross)


def test_checkpoints_wait_min_seconds_but_the_last_is_always_written(tmp_path, monkeypatch):
    saved = []
    real = Runner._save
    monkeypatch.setattr(Runner, "_save", lambda self, algo, env, col, frames, *a: saved.append(frames) or
                        real(self, algo, env, col, frames, *a))  # fmt: skip
    for floor, out in ((0.0, "every"), (3600.0, "floor")):
        saved.clear()
        Runner(_env, _make_ppo(), tmp_path / out, collector=CollectorConfig(8 * 4 * 3, 4),
               checkpoint=CheckpointConfig(1, min_seconds=floor), progress=False).run()  # fmt: skip
        assert saved == ([32, 64, 96] if floor == 0 else [96]), (floor, saved)
    with pytest.raises(ValueError, match="min_seconds"):
        CheckpointConfig(min_seconds=-1)


def test_resume_without_checkpoint_says_so(tmp_path):
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        _run(tmp_path / "none", 64, resume=True)


def test_bad_arguments():
    with pytest.raises(ValueError, match="sees no CUDA|only 'cpu'"):
        Runner(_env, _make_ppo(), "x", device="cuda" if not torch.cuda.is_available() else "mps")
    with pytest.raises(ValueError, match="no evaluator"):
        Runner(_env, _make_ppo(), "x", eval_every=10)
    with pytest.raises(ValueError, match="total_frames"):
        CollectorConfig(0)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_learner_trains_resumes_and_loads_on_cpu(tmp_path):
    """GPU learner, CPU physics: trains on the GPU, resumes there, its checkpoint loads on CPU."""
    whole = _run(tmp_path / "whole", 8 * 4 * 4, device="cuda")
    assert next(whole.algorithm.actor.parameters()).device.type == "cuda"
    _run(tmp_path / "split", 8 * 4 * 2, device="cuda")
    resumed = _run(tmp_path / "split", 8 * 4 * 4, device="cuda", resume=True)
    assert resumed.metrics["frames"] == whole.metrics["frames"]
    for (k, va), vb in zip(whole.algorithm.actor.state_dict().items(), resumed.algorithm.actor.state_dict().values()):
        assert torch.allclose(va, vb, atol=1e-5), k  # CUDA kernels need not be bitwise reproducible
    assert next(load_policy(tmp_path / "whole").actor.parameters()).device.type == "cpu"
    res = evaluate(whole.algorithm.actor, [builtin_task("box", 0.06)], episodes_per_task=2, progress=False)
    assert res.summary()["train"]["episodes"] == 2


def test_resume_names_the_config_keys_that_changed(tmp_path, caplog):
    """Resuming under another config warns with each changed key, old -> new, and nothing for total_frames."""
    _run(tmp_path / "run", 8 * 4, config={"optim": {"lr": 1e-3}, "collector": {"total_frames": 32}, "seed": 0})
    with caplog.at_level(logging.WARNING, logger="torchrl_dexgrasp.runners.runner"):
        _run(tmp_path / "run", 8 * 4 * 2, resume=True,
             config={"optim": {"lr": 3e-4}, "collector": {"total_frames": 64}, "seed": 0, "env": {"reward": "x"}})
    warning = " ".join(r.getMessage() for r in caplog.records if "differs from the checkpoint" in r.getMessage())
    assert "optim.lr: 0.001 -> 0.0003" in warning
    assert "env: '<absent>' -> {'reward': 'x'}" in warning
    assert "total_frames" not in warning and "seed" not in warning
