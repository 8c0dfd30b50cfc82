import numpy as np
import pytest
import torch
from tensordict import TensorDict

from torchrl_dexgrasp.envs.rewards import (
    PaperReward,
    ReferenceLiftedReward,
    ReferenceRestReward,
    ReferenceReward,
    make_reward,
    object_at_target,
)

TARGET = np.array([0.0, 0.0, 0.3])


def _state(obj, tip_dist, palm_dist=0.05):
    """Object at ``obj``; five fingertips each ``tip_dist`` from it along x; palm above it."""
    obj = np.asarray(obj, float)[None]
    tips = obj[:, None, :] + np.array([tip_dist, 0.0, 0.0])
    palm = obj + np.array([0.0, 0.0, palm_dist])
    return obj, np.repeat(tips, 5, axis=1), palm


def test_paper_far_from_object():
    obj, tips, palm = _state([0.0, 0.0, 0.03], tip_dist=0.2)  # sum of distances 1.0 > 0.6
    r = PaperReward()(obj, tips, palm, TARGET, np.array([1.0]))
    assert r["reach"][0] == pytest.approx(-0.5 * 1.0)
    assert r["lift"][0] == 0.0
    assert r["move"][0] == pytest.approx(-2.0 * 0.27)


def test_paper_grasped_and_lifting():
    obj, tips, palm = _state([0.0, 0.0, 0.1], tip_dist=0.05)  # sum 0.25 < 0.6, d_obj 0.2 > 0.05
    r = PaperReward()(obj, tips, palm, TARGET, np.array([0.5]))
    assert r["reach"][0] == pytest.approx(-0.125)
    assert r["lift"][0] == pytest.approx(0.1 * 1.5)
    assert r["move"][0] == pytest.approx(-0.4)


def test_paper_at_target_bonus_and_no_lift():
    obj, tips, palm = _state([0.0, 0.0, 0.28], tip_dist=0.05)  # d_obj 0.02 < 0.05: f = 1
    r = PaperReward()(obj, tips, palm, TARGET, np.array([1.0]))
    assert r["lift"][0] == 0.0
    assert r["move"][0] == pytest.approx(-0.04 + 1.0 / 1.2)


def test_reference_not_ready():
    obj, tips, palm = _state([0.0, 0.0, 0.03], tip_dist=1.0, palm_dist=0.8)  # caps apply
    r = ReferenceReward()(obj, tips, palm, TARGET, np.array([1.0]))
    assert r["reach"][0] == pytest.approx(-0.5 * 3.0)
    assert r["palm"][0] == pytest.approx(-0.5)
    assert r["lift"][0] == r["move"][0] == r["bonus"][0] == 0.0


@pytest.mark.parametrize(
    ("z", "a_z", "lift"),
    [(0.02, 1.0, 0.0), (0.05, 0.5, 0.15), (0.21, -1.0, 0.2)],
)
def test_reference_lift_thresholds(z, a_z, lift):
    obj, tips, palm = _state([0.0, 0.0, z], tip_dist=0.05, palm_dist=0.05)
    r = ReferenceReward()(obj, tips, palm, TARGET, np.array([a_z]))
    assert r["lift"][0] == pytest.approx(lift)
    assert r["move"][0] == pytest.approx(0.9 - 2 * (0.3 - z))


@pytest.mark.parametrize(
    ("z", "lift_table", "lift_rest"),
    [(0.0424, 0.1, 0.0), (0.0450, 0.1, 0.0), (0.0460, 0.1, 0.1), (0.025, 0.0, 0.1), (0.21, 0.2, 0.2)],
)
def test_reference_rest_gates_at_the_resting_height(z, lift_table, lift_rest):
    # a box resting with its origin 4.24 cm up (s = 0.10): the table gate (3 cm) pays at rest,
    # the rest gate only 3 mm above it; an object resting at 2.2 cm passes the rest gate at 2.5 cm
    rest = np.array([0.0424 if z > 0.03 else 0.022])
    obj, tips, palm = _state([0.0, 0.0, z], tip_dist=0.05, palm_dist=0.05)
    table = ReferenceReward()(obj, tips, palm, TARGET, np.array([0.0]), rest)
    gated = ReferenceRestReward()(obj, tips, palm, TARGET, np.array([0.0]), rest)
    assert table["lift"][0] == pytest.approx(lift_table)
    assert gated["lift"][0] == pytest.approx(lift_rest)
    for part in ("reach", "palm", "move", "bonus"):  # only the gate differs
        assert gated[part][0] == table[part][0]
    with pytest.raises(ValueError, match="rest_z"):
        ReferenceRestReward()(obj, tips, palm, TARGET, np.array([0.0]))


@pytest.mark.parametrize(("low_z", "lift"), [(0.0, 0.0), (0.0029, 0.0), (0.003, 0.1), (0.05, 0.1)])
def test_reference_lifted_pays_only_off_the_table(low_z, lift):
    obj, tips, palm = _state([0.0, 0.0, 0.085], tip_dist=0.05, palm_dist=0.05)  # a tipped box's origin height
    r = ReferenceLiftedReward()(obj, tips, palm, TARGET, np.array([0.0]), np.array([0.0424]), np.array([low_z]))
    assert r["lift"][0] == pytest.approx(lift)
    with pytest.raises(ValueError, match="low_z"):
        ReferenceLiftedReward()(obj, tips, palm, TARGET, np.array([0.0]), np.array([0.0424]))


def test_reference_bonus_near_target():
    obj, tips, palm = _state([0.0, 0.01, 0.28], tip_dist=0.05, palm_dist=0.05)
    d = np.hypot(0.01, 0.02)
    r = ReferenceReward()(obj, tips, palm, TARGET, np.array([0.0]))
    assert r["bonus"][0] == pytest.approx(1 / (1 + 10 * d))


def test_success_tolerance():
    pos = np.array([[0.0, 0.0, 0.3], [0.0, 0.0, 0.251], [0.0, 0.0, 0.249], [0.05, 0.0, 0.3]])
    assert object_at_target(pos, TARGET).tolist() == [True, True, False, True]


def test_the_recipes_know_every_reward_preset():
    from torchrl_dexgrasp.envs.rewards import REWARDS
    from torchrl_dexgrasp.stages.configs import REWARD_PRESETS

    assert sorted(REWARD_PRESETS) == sorted(REWARDS)


def test_make_reward():
    assert make_reward("paper").components == ("reach", "lift", "move")
    assert make_reward("reference_rest").name == "reference_rest"
    with pytest.raises(ValueError):
        make_reward("x")


def test_env_rest_height_is_where_the_object_settles():
    from torchrl_dexgrasp.envs import DexGraspEnv
    from torchrl_dexgrasp.objects.builtin import builtin_tasks

    env = DexGraspEnv(builtin_tasks(("box", "cylinder"), scale=0.10), num_envs=8, reward="reference_rest", seed=0,
                      nthread=1)  # fmt: skip
    env.reset()
    zero = torch.zeros(8, 24)
    for _ in range(60):  # the object falls from its spawn height and settles; the hand stays away
        env.step(TensorDict({"action": zero}, [8]))
    obj = env.physics.xpos[:, env.scene.object_body].copy()
    assert len(np.unique(env.rest_height.round(4))) > 1  # several resting poses drawn
    np.testing.assert_allclose(obj[:, 2], env.rest_height, atol=0.002)  # within 2 mm: under the 3 mm margin
    # a grasp-ready hand on the resting objects: the table gate pays the lift term, the rest gate does not
    tips, palm = np.repeat(obj[:, None, :], 5, axis=1) + [0.05, 0.0, 0.0], obj + [0.0, 0.0, 0.05]
    a_z = np.zeros(8)
    assert (ReferenceReward()(obj, tips, palm, TARGET, a_z, env.rest_height)["lift"] == 0.1).all()
    assert (ReferenceRestReward()(obj, tips, palm, TARGET, a_z, env.rest_height)["lift"] == 0.0).all()


def test_env_low_z_is_the_lowest_point_of_the_posed_object():
    from torchrl_dexgrasp.envs import DexGraspEnv
    from torchrl_dexgrasp.objects.builtin import builtin_tasks

    tasks = builtin_tasks(("box", "cylinder", "ellipsoid"), scale=0.08)
    env = DexGraspEnv(tasks, num_envs=6, reward="reference_lifted", seed=0, nthread=1)
    env.reset()
    gen = torch.Generator().manual_seed(0)
    for _ in range(40):  # random actions: the hand knocks some objects about
        env.step(TensorDict({"action": torch.rand(6, 24, generator=gen) * 2 - 1}, [6]))
    ph, body, adr = env.physics, env.scene.object_body, env.scene.object_qpos

    def expected():
        return [ph.xpos[i, body, 2] + env.scene.object_lowest_point(int(t), ph.qpos[i, adr + 3 : adr + 7])
                for i, t in enumerate(env.task_of)]  # fmt: skip

    np.testing.assert_allclose(env.object_low_z(), expected(), atol=1e-9)
    assert (np.abs(env.object_low_z()) < 0.01).sum() >= 3  # most still stand on the table
    # partial resets that give envs other tasks: their cached hulls follow
    before = env.task_of.copy()
    for _ in range(20):
        env.reset(TensorDict({"_reset": torch.tensor([True, False, True, False, True, False])[:, None]}, [6]))
        if (env.task_of != before).any():
            break
    assert (env.task_of != before).any() and (env.task_of[1::2] == before[1::2]).all()
    np.testing.assert_allclose(env.object_low_z(), expected(), atol=1e-9)
