"""get_env_state / set_env_state: a restored env continues bit-identically."""

import numpy as np
import pytest
import torch

from torchrl_dexgrasp.envs import DexGraspEnv
from torchrl_dexgrasp.objects.builtin import builtin_task


def _run(env, td, actions):
    out = []
    for a in actions:
        nxt, td = env.step_and_maybe_reset(td.set("action", a))
        out.append(nxt["next"].exclude("info").clone())
    return out, td


@pytest.mark.parametrize("reward", ["paper", "reference_rest"])  # the second reads each env's resting height
def test_restored_env_steps_identically(reward):
    tasks = [builtin_task("box", 0.06), builtin_task("cylinder", 0.06)]
    gen = torch.Generator().manual_seed(0)
    actions = [torch.rand(4, 24, generator=gen) * 2 - 1 for _ in range(30)]
    a = DexGraspEnv(tasks, num_envs=4, seed=0, episode_length=10, reward=reward)
    _, td = _run(a, a.reset(), actions[:13])  # crosses one reset: new tasks and poses were drawn
    state, carrier = a.get_env_state(), td.clone()
    expected, _ = _run(a, td, actions[13:])

    b = DexGraspEnv(tasks, num_envs=4, seed=123, episode_length=10, reward=reward)
    b.reset()
    b.set_env_state(state)
    np.testing.assert_array_equal(b.rest_height, -np.array([a._lowest_point(t, p) for t, p in
                                                            zip(state["task_of"], state["initial_pose"])]))
    got, _ = _run(b, carrier, actions[13:])
    for e, g in zip(expected, got):
        assert (e == g).all()
    np.testing.assert_array_equal(a.task_of, b.task_of)


def test_env_state_rejects_other_shapes():
    tasks = [builtin_task("box", 0.06)]
    a = DexGraspEnv(tasks, num_envs=2, seed=0)
    with pytest.raises(ValueError, match="2 envs"):
        DexGraspEnv(tasks, num_envs=3, seed=0).set_env_state(a.get_env_state())
