import numpy as np
import pytest

from torchrl_dexgrasp.envs.rewards import PaperReward, ReferenceReward, make_reward, object_at_target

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


def test_reference_bonus_near_target():
    obj, tips, palm = _state([0.0, 0.01, 0.28], tip_dist=0.05, palm_dist=0.05)
    d = np.hypot(0.01, 0.02)
    r = ReferenceReward()(obj, tips, palm, TARGET, np.array([0.0]))
    assert r["bonus"][0] == pytest.approx(1 / (1 + 10 * d))


def test_success_tolerance():
    pos = np.array([[0.0, 0.0, 0.3], [0.0, 0.0, 0.251], [0.0, 0.0, 0.249], [0.05, 0.0, 0.3]])
    assert object_at_target(pos, TARGET).tolist() == [True, True, False, True]


def test_make_reward():
    assert make_reward("paper").components == ("reach", "lift", "move")
    with pytest.raises(ValueError):
        make_reward("x")
