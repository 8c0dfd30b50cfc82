"""stages.evaluate: success counts match a hand-written rollout; splits, categories, chunks, no-GL video."""

import logging

import mujoco
import numpy as np
import pytest
import torch
from torchrl.envs import Compose, StepCounter, TransformedEnv
from torchrl.envs.utils import ExplorationType

from torchrl_dexgrasp.envs import DexGraspEnv
from torchrl_dexgrasp.modules import ScriptedGraspPolicy
from torchrl_dexgrasp.objects.builtin import builtin_task
from torchrl_dexgrasp.stages.evaluate import EvalResult, evaluate


def test_scripted_policy_gets_its_known_success():
    task = builtin_task("box", 0.06)
    res = evaluate(ScriptedGraspPolicy(), [task], episodes_per_task=4, env_transform=StepCounter, progress=False)
    # the same four episodes by hand: same seed, same envs
    env = TransformedEnv(DexGraspEnv([task], num_envs=4, seed=0), StepCounter())
    with torch.no_grad():
        td = env.rollout(200, ScriptedGraspPolicy(), break_when_any_done=False)
    reached = int(td["next", "info", "success"][:, -1].sum())
    held = int(td["next", "info", "success_held"][:, -1].sum())
    assert (res.success.tolist(), res.success_held.tolist()) == ([reached], [held])
    assert held >= 3  # the scripted grasp lifts this box (docs/env.md: 15/16 held)
    s = res.summary()["train"]
    assert s["episodes"] == 4 and s["success_held"] == held / 4


def test_chunks_count_every_episode_once(monkeypatch):
    """9 episodes in chunks of 4: the last chunk pads 3 envs with repeated tasks, which must not count.
    Each env's outcome is made a known function of its task, so the counts are known exactly."""
    from torchrl_dexgrasp.stages import evaluate as ev

    def fake_chunk(env, base, policy, recorder, frames):
        tasks = base.task_sampler.assignment
        return tasks != 1, tasks == 0  # task 0 reaches and holds, 1 never reaches, 2 reaches only

    monkeypatch.setattr(ev, "_run_chunk", fake_chunk)
    tasks = [builtin_task("box", 0.06), builtin_task("cylinder", 0.06), builtin_task("box", 0.05)]
    res = evaluate(ScriptedGraspPolicy(), tasks, episodes_per_task=3, num_envs=4, env_transform=StepCounter,
                   progress=False)  # fmt: skip
    assert res.episodes.tolist() == [3, 3, 3]
    assert res.success.tolist() == [3, 0, 3] and res.success_held.tolist() == [3, 0, 0]
    s = res.summary()["train"]
    assert s["per_category"]["box"] == {"tasks": 2, "success": 1.0, "success_held": 0.5}
    assert s["per_scale"] == {"0.05": {"tasks": 1, "success": 1.0, "success_held": 0.0},
                              "0.06": {"tasks": 2, "success": 0.5, "success_held": 0.5}}  # fmt: skip


def test_unseen_objects_come_from_the_trained_categories():
    """With a category subset, unseen objects are drawn only from the categories trained on."""
    from torchrl_dexgrasp.objects.tasks import procedural_benchmark
    from torchrl_dexgrasp.stages.configs import EnvConfig
    from torchrl_dexgrasp.stages.evaluate import split_tasks, training_eval_sets

    cfg = EnvConfig(objects="procedural", benchmark_preset="tiny", num_tasks=6, num_categories=3)
    train, sets, meta = training_eval_sets(cfg, max_tasks=30)
    assert meta["source"] == "procedural" and meta["preset"] == "tiny"
    trained = {t.category for t in train}
    assert len(trained) == 3 and sets["unseen_object"]
    assert {t.category for t in sets["unseen_object"]} <= trained
    assert not {t.category for t in sets["unseen_category"]} & trained
    bench = procedural_benchmark("tiny", seed=0, progress=False)
    picked = split_tasks(bench, ["train", "unseen_object"], 6, num_categories=3)
    assert {t.category for t in picked if t.split == "unseen_object"} <= {t.category for t in picked
                                                                           if t.split == "train"}


def test_summary_averages_over_objects_and_categories():
    res = EvalResult(["a", "b", "c", "d"], ["x", "x", "y", "y"], ["train", "train", "train", "unseen_object"],
                     np.array([4, 4, 4, 2]), np.array([4, 0, 2, 1]), np.array([2, 0, 1, 0]))  # fmt: skip
    s = res.summary()
    assert s["train"]["success"] == pytest.approx((1 + 0 + 0.5) / 3)
    assert s["train"]["category_mean_success"] == pytest.approx((0.5 + 0.5) / 2)
    assert s["unseen_object"]["success_held"] == 0.0 and s["unseen_object"]["tasks"] == 1


def test_video_without_gl_warns_and_carries_on(monkeypatch, caplog, tmp_path):
    def no_gl(*args, **kwargs):
        raise mujoco.FatalError("gladLoadGL error")

    monkeypatch.setattr(mujoco, "Renderer", no_gl)
    with caplog.at_level(logging.WARNING):
        res = evaluate(ScriptedGraspPolicy(), [builtin_task("box", 0.06)], episodes_per_task=2,
                       env_transform=StepCounter, video=tmp_path / "v.gif", progress=False)  # fmt: skip
    assert res.video is None and not (tmp_path / "v.gif").exists()
    assert "no offscreen OpenGL" in caplog.text
    assert res.episodes.tolist() == [2]


def test_bad_arguments_are_rejected():
    with pytest.raises(ValueError, match="episodes_per_task"):
        evaluate(ScriptedGraspPolicy(), [builtin_task("box", 0.06)], episodes_per_task=0)
    with pytest.raises(ValueError, match="no tasks"):
        evaluate(ScriptedGraspPolicy(), [])


def test_a_policy_without_its_scene_is_evaluated_in_the_default_one_with_a_warning(tmp_path, caplog):
    from torchrl_dexgrasp.modules.specs import mlp_policy_spec, save_policy
    from torchrl_dexgrasp.sim.scene import SceneConfig
    from torchrl_dexgrasp.stages.evaluate import policy_scene

    spec = mlp_policy_spec(218, 24, hidden=(8,))
    save_policy(tmp_path / "with.pt", spec, spec.build(), meta={"scene": {"root_force": 277.8, "max_parts": 4}})
    assert policy_scene(tmp_path / "with.pt") == SceneConfig(root_force=277.8)
    save_policy(tmp_path / "without.pt", spec, spec.build())
    with caplog.at_level(logging.WARNING):
        assert policy_scene(tmp_path / "without.pt") == SceneConfig()
    assert "records no scene" in caplog.text


def test_episode_length_sets_how_many_steps_each_evaluated_episode_runs():
    class Counting(ScriptedGraspPolicy):
        calls = 0

        def forward(self, tensordict):
            self.calls += 1
            return super().forward(tensordict)

    policy = Counting()
    res = evaluate(policy, [builtin_task("box", 0.06)], episodes_per_task=3, env_transform=StepCounter,
                   progress=False, episode_length=7)  # fmt: skip
    assert policy.calls == 7 and res.episodes.tolist() == [3]  # one chunk of three envs, seven steps
    assert res.success_held.tolist() == [0]  # the scripted grasp has not lifted the box after 7 steps


def test_a_policy_is_evaluated_for_the_episode_length_it_was_trained_with(tmp_path):
    from torchrl_dexgrasp.modules.specs import mlp_policy_spec, save_policy
    from torchrl_dexgrasp.stages.evaluate import policy_episode_length

    spec = mlp_policy_spec(218, 24, hidden=(8,))
    save_policy(tmp_path / "short.pt", spec, spec.build(), meta={"config": {"env": {"episode_length": 50}}})
    save_policy(tmp_path / "before.pt", spec, spec.build(), meta={"config": {"env": {"num_envs": 4}}})
    save_policy(tmp_path / "bare.pt", spec, spec.build())
    assert [policy_episode_length(tmp_path / f"{n}.pt") for n in ("short", "before", "bare")] == [50, 200, 200]


def test_bank_entries_run_at_their_pose_and_yaw_one_episode_each(monkeypatch):
    from torchrl_dexgrasp.curriculum import TaskBank
    from torchrl_dexgrasp.stages import evaluate as ev
    from torchrl_dexgrasp.stages.evaluate import evaluate_entries

    tasks = [builtin_task("box", 0.06), builtin_task("sphere", 0.06)]
    bank = TaskBank(np.array([0, 1, 0]), np.zeros(3, np.int64), np.array([0.0, 0.5, 1.0]), np.zeros((3, 2)),
                    np.array(["box", "sphere", "box"], object), np.array(["b", "s", "b"], object))  # fmt: skip
    seen = []
    run_chunk = ev._run_chunk

    def spy(env, base, policy, recorder, frames, deterministic=True):
        out = run_chunk(env, base, policy, recorder, frames, deterministic)
        seen.append((base.task_of.tolist(), base.task_sampler.yaws[np.arange(base.num_envs)].tolist()))
        return out

    monkeypatch.setattr(ev, "_run_chunk", spy)
    res = evaluate_entries(ScriptedGraspPolicy(), tasks, bank, [2, 1, 0], num_envs=2, env_transform=StepCounter)
    assert res["entries"] == 3 and 0.0 <= res["success_held"] <= res["success"] <= 1.0
    assert [s[0] for s in seen] == [[0, 1], [0, 0]]  # chunks of 2 envs: entries 2, 1 then 0 (padded)
    assert seen[0][1] == [1.0, 0.5] and seen[1][1][0] == 0.0
    with pytest.raises(ValueError, match="no bank entries"):
        evaluate_entries(ScriptedGraspPolicy(), tasks, bank, [], env_transform=StepCounter)
    from torchrl.envs.utils import exploration_type

    modes = []

    def policy(td):  # the scripted grasp, recording how the evaluation asks it to act
        modes.append(exploration_type())
        return scripted(td)

    scripted = ScriptedGraspPolicy()
    for deterministic in (True, False):
        modes.clear()
        evaluate_entries(policy, tasks, bank, [0], num_envs=1, env_transform=StepCounter, deterministic=deterministic)
        assert set(modes) == {ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM}


def test_a_vision_rollout_video_draws_the_cloud_beside_the_camera(tmp_path):
    from torchrl_dexgrasp.stages.evaluate import draw_cloud
    from torchrl_dexgrasp.transforms import ScenePointCloud

    points = np.array([[0.0, 0.0, 0.2], [0.1, 0.0, 0.1], [0.2, 0.0, 0.3]])
    mask = np.array([[1, 0], [0, 1], [0, 0]], np.float32)  # a hand point, an object point, padding
    img = draw_cloud(points, mask, (100, 80))
    blue, red = (img == [70, 110, 240]).all(-1).sum(), (img == [235, 80, 50]).all(-1).sum()
    assert img.shape == (80, 100, 3) and blue == 4 and red == 4  # 2 x 2 dots; padding not drawn
    try:
        mujoco.Renderer(DexGraspEnv(num_envs=1).physics.get_model(0), 8, 8).close()
    except Exception:
        pytest.skip("no offscreen OpenGL context")
    res = evaluate(ScriptedGraspPolicy(), [builtin_task("box", 0.06)], episodes_per_task=1, num_envs=1,
                   env_transform=lambda: Compose(StepCounter(), ScenePointCloud(resolution=12, num_points=64)),
                   video=tmp_path / "v.gif", video_envs=1, progress=False)  # fmt: skip
    from PIL import Image

    with Image.open(res.video) as gif:
        assert gif.size == (2 * 240, 180)  # the camera, then the cloud


def test_a_policy_is_evaluated_in_eval_mode_and_left_in_its_own_mode():
    """transpn's Transformer has dropout: a deterministic evaluation must act without it, and training
    after it must find the policy as it was."""
    import torch

    from torchrl_dexgrasp.modules.modes import eval_mode

    net = torch.nn.Sequential(torch.nn.Linear(4, 4), torch.nn.Dropout(0.5))
    net[0].eval()  # a submodule in its own mode
    x = torch.ones(1000, 4)
    with eval_mode(net):
        assert not any(m.training for m in net.modules())
        assert torch.equal(net(x), net(x))  # no dropout: the same actions twice
    assert net.training and net[1].training and not net[0].training
    assert not torch.equal(net(x), net(x))  # dropout again
    with eval_mode(lambda td: td):  # a plain callable (the scripted grasp) is left alone
        pass
    # inside an evaluation: eval mode and no autograd graph; the policy's own mode after it
    seen = []

    class Watched(ScriptedGraspPolicy):
        def __init__(self):
            super().__init__()
            self.drop = torch.nn.Dropout(0.5)

        def forward(self, td):
            seen.append((torch.is_grad_enabled(), self.drop.training))
            return super().forward(td)

    policy = Watched()
    evaluate(policy, [builtin_task("box", 0.06)], episodes_per_task=1, env_transform=StepCounter, progress=False)
    assert seen and not any(grad or training for grad, training in seen)
    assert policy.drop.training
