"""Bad input, tried as a user would and by hypothesis: the env never emits a non-finite observation
and never raises anything but our own one-line errors."""

import functools

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from torchrl_dexgrasp.envs import DexGraspEnv
from torchrl_dexgrasp.objects.builtin import builtin_task
from torchrl_dexgrasp.stages.configs import EnvConfig

N = 4
SETTINGS = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@functools.cache
def _env(nan_action: str) -> DexGraspEnv:
    tasks = [builtin_task("box", 0.06), builtin_task("sphere", 0.08)]
    return DexGraspEnv(tasks, num_envs=N, seed=0, nthread=1, episode_length=6, nan_action=nan_action)


def _finite(td) -> bool:
    return all(torch.isfinite(v).all() for k, v in td.items(include_nested=True, leaves_only=True)
               if v.dtype.is_floating_point)  # fmt: skip


any_float = st.floats(allow_nan=True, allow_infinity=True, width=32)


@SETTINGS
@given(actions=st.lists(arrays(np.float32, (N, 24), elements=any_float), min_size=1, max_size=8))
def test_any_action_values_give_finite_observations_or_our_error(actions):
    env = _env("zero")
    td = env.reset()
    assert _finite(td)
    for a in actions:
        td["action"] = torch.from_numpy(a)
        out, td = env.step_and_maybe_reset(td)
        assert _finite(out["next"]) and _finite(td.exclude("action"))  # the action is the caller's
    strict = _env("raise")
    td = strict.reset()
    for a in actions:
        td["action"] = torch.from_numpy(a)
        if not np.isfinite(a).all():
            with pytest.raises(ValueError, match=r"^non-finite action in envs \[.*\]; pass nan_action='zero'"):
                strict.step(td)
            break
        _, td = strict.step_and_maybe_reset(td)
        assert _finite(td.exclude("action"))


@SETTINGS
@given(shape=st.lists(st.integers(1, 30), min_size=1, max_size=3).filter(lambda s: s[-1] != 24 or len(s) != 1))
def test_any_wrong_action_shape_is_our_error(shape):
    env = _env("raise")
    td = env.reset()
    td = td.set("action", torch.zeros(N, *shape), inplace=False) if shape != [24] else td
    if list(td["action"].shape) == [N, 24]:
        return
    with pytest.raises(ValueError, match=rf"^DexGraspEnv.step: action of shape \[{N}, .*\]; expected \[{N}, 24\]"):
        env.step(td)


def test_no_action_is_our_error():
    env = _env("raise")
    with pytest.raises(KeyError, match="DexGraspEnv.step: no 'action' in the tensordict"):
        env.step(env.reset())


@SETTINGS
@given(ids=st.lists(st.one_of(st.integers(-3, 5), st.floats(-2, 5, allow_nan=False)), max_size=5))
def test_any_task_ids_are_taken_or_refused_by_us(ids):
    env = _env("raise")
    try:
        env.set_tasks(ids)
    except (TypeError, ValueError) as err:
        assert str(err).startswith("task ids"), err
        assert not ids or any(isinstance(i, float) for i in ids) or min(ids) < 0 or max(ids) >= 2
        return
    assert ids and all(isinstance(i, int) and 0 <= i < 2 for i in ids)
    assert _finite(env.reset())


@SETTINGS
@given(value=st.one_of(st.integers(-2, 3), st.floats(-1, 3), st.text(max_size=3), st.booleans(), st.none()))
def test_any_num_envs_is_taken_or_refused_by_us(value):
    try:
        env = DexGraspEnv([builtin_task("box", 0.06)], num_envs=value, nthread=1)
    except TypeError as err:
        assert str(err) == f"num_envs must be an integer, got {value!r} ({type(value).__name__})"
        return
    except ValueError as err:
        assert str(err).startswith("num_envs and episode_length must be >= 1") and value < 1
        return
    assert isinstance(value, int) and value >= 1 and env.batch_size == torch.Size([value])


@SETTINGS
@given(field=st.sampled_from(["num_envs", "episode_length", "nthread", "num_tasks", "num_categories", "reward", "split",
                              "objects"]),
       value=st.one_of(st.integers(-3, 3), st.text(max_size=4), st.none()))
def test_env_config_values_are_taken_or_refused_in_our_words(field, value):
    try:
        EnvConfig(**{"objects": "procedural", field: value})
    except (ValueError, TypeError) as err:
        assert f"env.{field}" in str(err) or (field == "objects" and "is not 'builtin', 'procedural'" in str(err))
        assert "\n" not in str(err)


@pytest.mark.parametrize("probs, message", [
    ([0.5, 0.3], "rest_probs sum to 0.8; they must sum to 1"),
    ([1.5, -0.5], "rest_probs must be 2 non-negative numbers"),
    ([1.0], "rest_probs must be 2 non-negative numbers (one per pose)"),
])  # fmt: skip
def test_a_hand_made_task_with_bad_pose_probabilities_is_refused(probs, message):
    import dataclasses

    box = builtin_task("box", 0.1)
    with pytest.raises(ValueError, match=rf"^task 'box@0.10': {message.replace('(', '.').replace(')', '.')}"):
        dataclasses.replace(box, rest_quats=np.tile([1.0, 0.0, 0.0, 0.0], (2, 1)), rest_probs=np.array(probs))
