import warnings

import numpy as np
import pytest
import torch
from torchrl.envs import StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs

from torchrl_dexgrasp.envs import STATE_DIM, DexGraspEnv, state_observation
from torchrl_dexgrasp.modules import ScriptedGraspPolicy
from torchrl_dexgrasp.objects.builtin import builtin_task, builtin_tasks


@pytest.mark.parametrize("num_envs", [1, 4])
@pytest.mark.parametrize("reward", ["paper", "reference"])
def test_check_env_specs(num_envs, reward):
    env = DexGraspEnv(num_envs=num_envs, reward=reward, seed=0, nthread=1)
    check_env_specs(env, seed=0)
    tenv = TransformedEnv(env, state_observation())
    check_env_specs(tenv, seed=0)
    assert tenv.reset()["observation"].shape == (num_envs, STATE_DIM)


def _random_rollout(env, steps, seed=0):
    gen = torch.Generator().manual_seed(seed)
    td = env.reset()
    out = []
    for _ in range(steps):
        td["action"] = torch.rand(env.num_envs, 24, generator=gen) * 2 - 1
        td = env.step(td)
        out.append(td["next"].clone())
        td = td["next"]
    return torch.stack(out, 1)


def test_determinism():
    roll = lambda seed: _random_rollout(DexGraspEnv(num_envs=3, seed=seed, nthread=2), 40)
    a, b, c = roll(1), roll(1), roll(2)
    assert (a == b).all()
    assert not torch.equal(a["object", "rot"][:, 0], c["object", "rot"][:, 0])  # yaw differs


def test_partial_reset_only_touches_masked_envs():
    env = DexGraspEnv(num_envs=4, seed=0, nthread=1)
    td = env.reset()
    for _ in range(5):
        td["action"] = torch.ones(4, 24) * 0.3
        td = env.step(td)["next"]
    before_qpos = env.physics.qpos.copy()
    steps_before = env.step_count.copy()
    reset_td = td.clone()
    reset_td["_reset"] = torch.tensor([[True], [False], [True], [False]])
    out = env.reset(reset_td)
    np.testing.assert_array_equal(env.physics.qpos[[1, 3]], before_qpos[[1, 3]])
    assert not np.array_equal(env.physics.qpos[0], before_qpos[0])
    assert env.step_count.tolist() == [0, steps_before[1], 0, steps_before[3]]
    # the untouched rows keep their observation, the reset rows start over
    torch.testing.assert_close(out["robot", "root_pos"][[1, 3]], td["robot", "root_pos"][[1, 3]])
    torch.testing.assert_close(out["robot", "root_pos"][0], torch.tensor([0.0, 0.0, 0.2]), atol=1e-6, rtol=0)
    assert not out["done"].any()


def test_truncation_after_episode_length():
    env = DexGraspEnv(num_envs=2, episode_length=5, seed=0, nthread=1)
    td = env.rollout(12, break_when_any_done=False)
    done = td["next", "done"][..., 0]
    assert done[:, 4].all() and done[:, 9].all() and done.sum() == 4
    assert not td["next", "terminated"].any()
    assert (td["next", "truncated"] == td["next", "done"]).all()


def test_injected_divergence_is_truncated_counted_and_reset():
    env = DexGraspEnv(num_envs=3, seed=0, nthread=1)
    td = env.reset()
    env.physics.qvel[1, :] = 1e12  # an exploded simulation
    td = env.rand_step(td)
    nxt = td["next"]
    assert nxt["info", "sim_unstable"][:, 0].tolist() == [False, True, False]
    assert nxt["truncated"][:, 0].tolist() == [False, True, False]
    assert env.num_unstable == 1
    assert nxt["reward"][1].item() == 0.0
    for key in nxt.keys(True, True):
        value = nxt[key]
        if value.is_floating_point():
            assert torch.isfinite(value).all(), key
    # the collector's auto-reset brings it back
    _, after = env.step_and_maybe_reset(td.set("action", torch.zeros(3, 24)))
    assert after["robot", "root_pos"][1].tolist() == pytest.approx([0.0, 0.0, 0.2], abs=1e-2)


def test_nan_actions():
    env = DexGraspEnv(num_envs=2, seed=0, nthread=1)
    td = env.reset()
    td["action"] = torch.zeros(2, 24)
    td["action"][1, 3] = float("nan")
    with pytest.raises(ValueError, match=r"non-finite action in envs \[1\]"):
        env.step(td)
    env = DexGraspEnv(num_envs=2, seed=0, nthread=1, nan_action="zero")
    td = env.reset()
    td["action"] = torch.full((2, 24), float("inf"))
    out = env.step(td)["next"]
    assert env.num_bad_actions == 2
    assert torch.isfinite(out["robot", "prev_action"]).all()


def test_action_dtypes_step_alike_and_prev_action_is_the_clipped_action():
    """float32 (the policy's), float64, float16 and integer actions of the same values step the same;
    the observed prev_action is the action clipped to [-1, 1]."""
    values = torch.tensor([-2.0, -1.0, -0.5, 0.0, 0.5, 1.0, 2.0, 0.25] * 3).expand(2, 24)
    outs = {}
    for dtype in (torch.float32, torch.float64, torch.float16, torch.int64):
        env = DexGraspEnv(num_envs=2, seed=0, nthread=1)
        td = env.reset()
        action = values.round() if dtype == torch.int64 else values
        outs[dtype] = env.step(td.set("action", action.to(dtype)))["next"]
    assert (outs[torch.float32] == outs[torch.float64]).all() and (outs[torch.float32] == outs[torch.float16]).all()
    assert torch.equal(outs[torch.float32]["robot", "prev_action"], values.clamp(-1, 1))
    assert torch.equal(outs[torch.int64]["robot", "prev_action"], values.round().clamp(-1, 1))


def test_done_truncated_and_terminated_are_written_independently():
    env = DexGraspEnv(num_envs=2, seed=0, nthread=1, episode_length=1)
    out = env.step(env.reset().set("action", torch.zeros(2, 24)))["next"]
    assert out["done"].all() and out["truncated"].all() and not out["terminated"].any()
    out["done"][0] = False  # an in-place write to one leaves the others as they were
    out["terminated"][1] = True
    assert out["truncated"].all() and out["done"][1] and not out["terminated"][0]


def test_an_observation_value_beyond_float32_becomes_the_clip_silently():
    env = DexGraspEnv(num_envs=2, seed=0, nthread=1)
    env.reset()
    env.prev_action[1, 0], env.prev_action[1, 1] = 1e300, -1e300
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = env._observe(np.zeros(2), np.zeros(2, bool), np.zeros(2, bool))
    assert out["robot", "prev_action"][1, :2].tolist() == [env.obs_clip, -env.obs_clip]


def test_non_finite_observation_values_become_zero_or_the_clip():
    # the observation's screen (a sum) must still find one NaN or inf among finite values
    env = DexGraspEnv(num_envs=3, seed=0, nthread=1)
    env.reset()
    clean = env._observe(np.zeros(3), np.zeros(3, bool), np.zeros(3, bool))
    env.prev_action[0, 3] = np.nan
    env.prev_action[2, 5] = np.inf
    env.prev_action[2, 6] = -np.inf
    out = env._observe(np.zeros(3), np.zeros(3, bool), np.zeros(3, bool))
    prev = out["robot", "prev_action"]
    assert prev[0, 3].item() == 0.0
    assert prev[2, 5].item() == env.obs_clip and prev[2, 6].item() == -env.obs_clip
    assert torch.equal(prev[1], clean["robot", "prev_action"][1])
    for key in out.keys(True, True):
        if out[key].is_floating_point():
            assert torch.isfinite(out[key]).all(), key


def test_bad_arguments():
    with pytest.raises(ValueError, match="num_envs"):
        DexGraspEnv(num_envs=0)
    with pytest.raises(ValueError, match="unknown reward"):
        DexGraspEnv(num_envs=1, reward="nope")
    with pytest.raises(ValueError, match="unknown built-in"):
        builtin_task("teapot")
    env = DexGraspEnv(num_envs=1)
    with pytest.raises(ValueError, match="task ids"):
        env.set_tasks([99])


def test_set_tasks_reassigns_without_rebuilding():
    tasks = builtin_tasks()
    env = DexGraspEnv(tasks, num_envs=6, seed=0, nthread=1)
    model = env.physics.batch.model
    env.set_tasks([2, 4], mode="fixed")
    td = env.reset()
    assert td["info", "task_id"][:, 0].tolist() == [2, 4, 2, 4, 2, 4]
    assert env.physics.batch.model is model
    mass = env.physics.batch.expanded("body_mass")[:, env.scene.object_body]
    expected = [env.scene.catalogue.body_mass[env.scene.catalogue.body(f"cat{t}").id] for t in [2, 4] * 3]
    np.testing.assert_array_equal(mass, expected)
    env.set_tasks([1], mode="uniform")
    td = env.reset()
    assert (td["info", "task_id"] == 1).all()
    env.set_tasks([0, 1, 2], mode="blocks")
    assert env.reset()["info", "task_id"][:, 0].tolist() == [0, 0, 1, 1, 2, 2]


@pytest.mark.parametrize("category", ["box", "cylinder"])
def test_scripted_grasp_lifts_to_target(category):
    """The hand, friction and force limits allow the task: a scripted grasp lifts the object."""
    env = TransformedEnv(DexGraspEnv([builtin_task(category, 0.06)], num_envs=8, seed=0), StepCounter())
    with torch.no_grad():
        td = env.rollout(200, ScriptedGraspPolicy())
    final = td[:, -1]["next"]
    reached = final["info", "success"][:, 0]
    held = final["info", "success_held"][:, 0]
    # most of 8 random resting poses and yaws succeed, by both definitions
    assert reached.sum() >= 5, reached
    assert held.sum() >= 5, held
    assert (final["object", "pos"][held, 2] > 0.25).all()


def test_state_observation_keeps_the_documented_order():
    from torchrl_dexgrasp.envs import STATE_KEYS

    env = TransformedEnv(DexGraspEnv(num_envs=2, seed=0, nthread=1), state_observation())
    td = env.reset()
    expected = torch.cat([td[key] for key in STATE_KEYS], dim=-1)
    torch.testing.assert_close(td["observation"], expected)
    assert td["observation"][:, :22].equal(td["robot", "joint_pos"])  # joint positions come first


def test_pose_level_tasks_set_the_initial_pose_and_yaw():
    """A sampler may assign (task, resting pose, yaw): the object spawns exactly in that orientation."""
    from torchrl_dexgrasp.envs import PoseTaskSampler, TaskDraw, initial_quat

    env = DexGraspEnv(num_envs=3, seed=0, nthread=1)
    env.task_sampler = PoseTaskSampler([0, 2, 2], poses=[0, 1, 0], yaws=[0.0, 0.5, -1.0], mode="fixed")
    env.reset()
    assert env.task_of.tolist() == [0, 2, 2] and env.initial_pose.tolist() == [0, 1, 0]
    for i, (task, pose, yaw) in enumerate([(0, 0, 0.0), (2, 1, 0.5), (2, 0, -1.0)]):
        expected = initial_quat(env.tasks[task].rest_quats[pose], yaw)
        assert np.allclose(env.initial_object_quat[i], expected)
    # a plain task-level sampler draws pose and yaw as before; -1 / NaN ask the env to draw them
    env.task_sampler = lambda ids, gens: TaskDraw(np.zeros(len(ids), np.int64), np.full(len(ids), -1),
                                                  np.full(len(ids), np.nan))  # fmt: skip
    env.reset()
    assert len({tuple(q.round(6)) for q in env.initial_object_quat}) == 3  # three random yaws
    env.task_sampler = lambda ids, gens: np.full(len(ids), 99)
    with pytest.raises(ValueError, match="task sampler must return"):
        env.reset()
