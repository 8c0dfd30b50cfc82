"""The compiled step kernel against the numpy path: the same outputs, bit for bit."""

import dataclasses

import numpy as np
import pytest
import torch

from torchrl_dexgrasp.envs import DexGraspEnv
from torchrl_dexgrasp.envs import kernels as K
from torchrl_dexgrasp.envs.rewards import REWARDS
from torchrl_dexgrasp.objects.builtin import builtin_tasks

pytestmark = pytest.mark.skipif(K.numba_missing() is not None, reason=str(K.numba_missing()))

N = 64


def _bits(x) -> bytes:
    return np.ascontiguousarray(x.numpy() if isinstance(x, torch.Tensor) else x).tobytes()


def _assert_same_bits(a, b) -> None:
    """Every leaf of tensordict ``a`` equals ``b``'s, bit for bit."""
    for key in a.keys(True, True):
        assert _bits(a[key]) == _bits(b[key]), key


class _Arrays:
    """Writable stand-ins for the physics arrays the observation and reward read (MuJoCo's derived
    arrays are read-only), laid out as the physics' own (qpos and qvel strided, the rest contiguous)."""

    def __init__(self, ph):
        for name in ("qpos", "qvel"):  # views of a wider buffer, as the batch's
            arr = getattr(ph, name)
            setattr(self, name, np.zeros((arr.shape[0], arr.shape[1] + 5))[:, : arr.shape[1]])
        for name in ("sensordata", "qfrc_actuator", "xpos", "xmat", "site_xpos"):
            setattr(self, name, np.zeros(getattr(ph, name).shape))


def _write_state(env: DexGraspEnv, rng: np.random.Generator) -> None:
    """Arbitrary values in every array the observation and reward read, drawn so that each branch of
    each reward is taken by some envs: objects near and far from the target, fingertips and palm near
    and far from the object, origins above and below each gate, a few NaN and huge values."""
    ph, sc, n = env.physics, env.scene, env.num_envs
    for arr in (ph.sensordata, ph.qpos, ph.qvel, ph.qfrc_actuator, ph.xpos, ph.xmat, ph.site_xpos):
        arr[...] = rng.standard_normal(arr.shape) * rng.choice([0.1, 1.0, 30.0], size=arr.shape)
    near = rng.random(n) < 0.5
    obj = np.where(near[:, None], sc.target + rng.normal(0, 0.04, (n, 3)), rng.uniform(-0.3, 0.3, (n, 3)))
    obj[:, 2] = np.where(rng.random(n) < 0.5, rng.uniform(0.0, 0.06, n), obj[:, 2])  # around the lift gates
    ph.xpos[:, sc.object_body] = obj
    tips = env._sensor_cols[:15].reshape(5, 3)
    spread = rng.choice([0.01, 0.05, 0.5], size=n)  # fingertip sums below and above the ready thresholds
    for t in range(5):
        ph.sensordata[:, tips[t]] = obj + rng.normal(0, 1, (n, 3)) * spread[:, None]
    ph.site_xpos[:, sc.palm_site] = obj + rng.normal(0, 1, (n, 3)) * rng.choice([0.02, 0.3], size=n)[:, None]
    ph.xmat[:, sc.object_body] = np.linalg.qr(rng.standard_normal((n, 3, 3)))[0].reshape(n, 9)
    env.prev_action[...] = rng.uniform(-1, 1, env.prev_action.shape)
    env.rest_height[...] = rng.uniform(0.0, 0.06, n)
    bad = rng.random(ph.sensordata.shape) < 0.002  # NaN and out-of-range sensor values
    ph.sensordata[bad] = rng.choice([np.nan, np.inf, -np.inf, 1e40], size=int(bad.sum()))


@pytest.mark.filterwarnings("ignore:overflow encountered in cast")  # the drawn 1e40s, in both paths
@pytest.mark.parametrize("reward", sorted(REWARDS))
@pytest.mark.parametrize("num_tasks", [1, 3])
def test_kernel_matches_numpy_on_arbitrary_states(reward, num_tasks):
    tasks = builtin_tasks()[:num_tasks] if num_tasks > 1 else None
    env = DexGraspEnv(tasks, num_envs=N, reward=reward, seed=0, nthread=1, kernel="numba")
    env.reset()
    env.physics = _Arrays(env.physics)
    rng = np.random.default_rng(num_tasks)
    paid = np.zeros(len(env.reward_fn.components) + 1, bool)
    for _ in range(6):
        _write_state(env, rng)
        env.task_of[...] = rng.integers(0, num_tasks, N)
        a_z = env.prev_action[:, 2]
        truncated, unstable = rng.random(N) < 0.2, rng.random(N) < 0.1
        success = rng.random(N) < 0.3
        for reset in (False, True):
            outs = []
            for path in (env._kernel, env._observe_numpy):
                env.success[...] = success
                outs.append((*path(a_z, truncated, unstable, reset), env.success.copy()))
            for name, a, b in zip(("observation", "reward columns", "flags", "success"), *outs):
                assert _bits(a) == _bits(b), f"{reward}, {num_tasks} tasks, reset={reset}: {name} differ"
            paid |= (outs[0][1] != 0).any(axis=0)
    assert paid.all(), f"{reward}: some reward part was never non-zero ({paid}): the draw misses a branch"


def test_kernel_env_rolls_out_as_the_numpy_env():
    envs = [DexGraspEnv(builtin_tasks()[:2], num_envs=8, reward="reference_lifted", seed=1, nthread=1,
                        episode_length=10, kernel=k) for k in ("numpy", "numba")]  # fmt: skip
    assert [e.kernel for e in envs] == ["numpy", "numba"]
    actions = torch.rand(25, 8, 24, generator=torch.Generator().manual_seed(0)) * 2 - 1
    tds = [e.reset() for e in envs]
    for action in actions:  # 25 steps of episodes of 10: partial resets included
        steps = []
        for i, env in enumerate(envs):
            step, tds[i] = env.step_and_maybe_reset(tds[i].set("action", action.clone()))
            steps.append(step)
        _assert_same_bits(*steps)


def test_kernel_argument():
    assert DexGraspEnv(num_envs=2, kernel="auto").kernel == "numba"
    assert DexGraspEnv(num_envs=2, kernel="numpy").kernel == "numpy"
    with pytest.raises(ValueError, match="kernel must be"):
        DexGraspEnv(num_envs=2, kernel="c++")


@pytest.mark.parametrize("nan_action", ["raise", "zero"])
def test_kernel_env_handles_non_finite_actions_as_the_numpy_env(nan_action):
    envs = [DexGraspEnv(num_envs=4, seed=2, nthread=1, nan_action=nan_action, kernel=k) for k in ("numpy", "numba")]
    tds = [e.reset() for e in envs]
    action = torch.rand(4, 24, generator=torch.Generator().manual_seed(1)) * 4 - 2  # beyond [-1, 1]: clipped
    action[1, 7], action[3, 0] = float("nan"), float("inf")
    before = [(e.prev_action.copy(), e.physics.ctrl.copy()) for e in envs]
    outs = []
    for env, td, (prev, ctrl) in zip(envs, tds, before):
        if nan_action == "raise":
            with pytest.raises(ValueError, match="non-finite action in envs \\[1, 3\\]"):
                env.step(td.set("action", action.clone()))
            assert np.array_equal(env.prev_action, prev) and np.array_equal(env.physics.ctrl, ctrl)  # nothing written
        else:
            outs.append(env.step(td.set("action", action.clone())))
            assert env.num_bad_actions == 2
    if outs:
        _assert_same_bits(*outs)


def test_a_reward_set_after_construction_is_computed_with_its_own_constants():
    """The kernel reads a preset's constants once (rewards are frozen); a reward object set on the env
    afterwards, even the same preset with other constants, takes the numpy path."""
    envs = [DexGraspEnv(num_envs=8, seed=3, nthread=1, kernel=k) for k in ("numba", "numpy")]
    for env in envs:
        env.reward_fn = dataclasses.replace(env.reward_fn, w_reach=5.0)
    tds = [e.reset() for e in envs]
    action = torch.rand(8, 24, generator=torch.Generator().manual_seed(2)) * 2 - 1
    steps = [env.step(td.set("action", action.clone()))["next"] for env, td in zip(envs, tds)]
    _assert_same_bits(*steps)
    reach = steps[0]["info", "r_reach"]
    assert (reach < 0).all() and envs[0]._kernel.params[0] == 0.5  # the new weight, not the kernel's
    untouched = DexGraspEnv(num_envs=8, seed=3, nthread=1, kernel="numba")
    base = untouched.step(untouched.reset().set("action", action.clone()))["next"]["info", "r_reach"]
    assert torch.allclose(reach, base * 10.0)
