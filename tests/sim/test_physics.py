import mujoco
import numpy as np
import pytest

from torchrl_dexgrasp.envs.grasp import default_tasks
from torchrl_dexgrasp.objects.generate import generate
from torchrl_dexgrasp.objects.meshes import make_record
from torchrl_dexgrasp.sim import physics as physics_module
from torchrl_dexgrasp.sim.hand import COUPLING_TENDONS, FINGER_ACTUATORS, FINGER_JOINTS
from torchrl_dexgrasp.sim.physics import MAX_QVEL, BatchedPhysics
from torchrl_dexgrasp.sim.scene import (
    CAMERA_POSITIONS,
    CAMERA_TARGET,
    TOP_CAMERA_TARGET,
    GraspScene,
    ObjectAsset,
    SceneConfig,
)


@pytest.fixture(scope="module")
def assets():
    return [ObjectAsset(t.name, t.parts) for t in default_tasks()]


def test_scene_structure(assets):
    scene = GraspScene(assets)
    m = scene.model
    assert m.nu == 24 and len(scene.finger_actuators) == len(FINGER_ACTUATORS) == 18
    assert len(scene.finger_qpos) == len(FINGER_JOINTS) == 22
    # 22 finger joints + 6 root joints + the object's free joint
    assert m.njnt == 29
    tendons = {m.tendon(i).name.split(":")[-1] for i in range(m.ntendon)}
    assert tendons == set(COUPLING_TENDONS)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(d.site_xpos[scene.palm_site], scene.config.hand_start, atol=1e-9)
    # palm down: the palm normal (-y of the palm frame) points to -z
    palm = m.body("rh_robot0:palm").id
    np.testing.assert_allclose(d.xmat[palm].reshape(3, 3) @ [0, -1, 0], [0, 0, -1], atol=1e-9)
    for k, pos in enumerate(CAMERA_POSITIONS):
        np.testing.assert_allclose(d.cam_xpos[scene.camera_ids[k]], pos)
        forward = -d.cam_xmat[scene.camera_ids[k]].reshape(3, 3)[:, 2]
        target = TOP_CAMERA_TARGET if k == len(CAMERA_POSITIONS) - 1 else CAMERA_TARGET
        to_target = np.asarray(target) - pos
        assert forward @ to_target / np.linalg.norm(to_target) > 0.9999


def test_root_is_a_damped_force_command(assets):
    """Terminal speed per unit action is force / (mass * damping rate), as in the reference."""
    scene = GraspScene(assets[:1])
    m, cfg = scene.model, scene.config
    d = mujoco.MjData(m)
    d.ctrl[scene.root_actuators[0]] = 0.5
    mujoco.mj_step(m, d, 30)
    expected = 0.5 * cfg.root_force / (scene.root_effective_inertia[0] * cfg.root_damping_rate)
    assert d.qvel[scene.root_dof[0]] == pytest.approx(expected, rel=1e-3)
    assert 1.0 < 2 * expected < 3.0  # about 1.9 m/s at full action


@pytest.fixture(scope="module")
def multipart_assets():
    """Single- and multi-part objects (1 to 17 convex parts) at scale 0.06."""
    out = []
    for i, cat in enumerate(["box", "mug", "stool", "bowl", "dumbbell"]):
        rec = make_record(cat, cat, generate(cat, np.random.default_rng(i)), i)
        out.append(ObjectAsset(cat, tuple((v * 0.06, f) for v, f in rec.parts)))
    return out


def test_per_simulation_objects_are_bit_identical(multipart_assets):
    """Sim i showing object i matches a model compiled with object i in the slot, exactly."""
    assets = multipart_assets
    k = len(assets)
    config = SceneConfig(max_parts=max(len(a.parts) for a in assets))
    assert config.max_parts > 10
    physics = BatchedPhysics(GraspScene(assets, config), nsim=k, nthread=2)
    physics.set_objects(np.arange(k), np.arange(k))
    physics.reset()
    physics.forward()
    rng = np.random.default_rng(0)
    ctrl = rng.uniform(-1, 1, (60, 24)) * np.r_[[0, 0, -0.5, 0, 0, 0], [1.0] * 18]
    for c in ctrl:
        physics.ctrl[:] = c
        assert not physics.step(2).any()
    for i in range(k):
        ref = GraspScene(assets[i:] + assets[:i], config)
        assert ref.model.body_mass[ref.object_body] == physics.batch.expanded("body_mass")[i, ref.object_body]
        d = mujoco.MjData(ref.model)
        mujoco.mj_forward(ref.model, d)
        for c in ctrl:
            d.ctrl[:] = c
            mujoco.mj_step(ref.model, d, 2)
        np.testing.assert_array_equal(physics.qpos[i], d.qpos)


@pytest.fixture(params=["numba", "numpy"])
def screen(request, monkeypatch):
    """Each divergence test on both screens: the compiled one (where numba imports) and numpy's."""
    if request.param == "numpy":
        monkeypatch.setattr(physics_module, "_screen", False)
    elif physics_module._screen_kernel() is None:
        pytest.skip("numba does not import")
    return request.param


def test_divergence_is_detected(assets, screen):
    physics = BatchedPhysics(GraspScene(assets[:1]), nsim=3, nthread=1)
    physics.reset()
    physics.forward()
    physics.qvel[1, 0] = np.nan
    failed = physics.step(2)
    assert failed.tolist() == [False, True, False]
    assert not physics.step(2).any()  # counted once


@pytest.mark.parametrize("qpos_value", [np.inf, -np.inf, np.nan])
@pytest.mark.parametrize("qvel_value", [MAX_QVEL * 2, -MAX_QVEL * 2, np.nan])
def test_absurd_state_mujoco_does_not_flag_is_detected(assets, qpos_value, qvel_value, screen):
    # what our own whole-array screens must catch after a step that raised no MuJoCo warning
    physics = BatchedPhysics(GraspScene(assets[:1]), nsim=4, nthread=1)
    physics.reset()
    physics.forward()
    batch = physics.batch

    class _LeavesAbsurdState:
        warning = batch.warning

        def step(self, **kwargs):
            batch.step(**kwargs)
            physics.qpos[0, 2] = qpos_value
            physics.qvel[2, 1] = qvel_value

    physics.batch = _LeavesAbsurdState()
    assert physics.step(1).tolist() == [True, False, True, False]


def test_bad_object_index(assets):
    physics = BatchedPhysics(GraspScene(assets[:2]), nsim=2, nthread=1)
    with pytest.raises(ValueError, match="out of range"):
        physics.set_objects([0], [5])


def test_invalid_asset():
    with pytest.raises(ValueError, match="vertices"):
        ObjectAsset("bad", ((np.zeros((2, 3)), np.zeros((1, 3), int)),))
    with pytest.raises(ValueError, match="non-finite"):
        ObjectAsset("nan", ((np.full((4, 3), np.nan), np.zeros((1, 3), int)),))


def test_scene_config_overrides_and_checks():
    cfg = SceneConfig.from_overrides({"root_force": 300.0, "target": [0.0, 0.1, 0.3]})
    assert cfg.root_force == 300.0 and cfg.target == (0.0, 0.1, 0.3) and cfg.root_torque == SceneConfig().root_torque
    assert SceneConfig.from_overrides(None) == SceneConfig()
    with pytest.raises(ValueError, match=r"unknown scene setting\(s\) \['root_forc'\]"):
        SceneConfig.from_overrides({"root_forc": 300.0})
    for bad, match in (({"root_force": 0.0}, "root_force must be > 0"), ({"substeps": 0}, "substeps"),
                       ({"friction": -1.0}, "friction"), ({"target": (0.0, 0.3)}, "target must be 3")):  # fmt: skip
        with pytest.raises(ValueError, match=match):
            SceneConfig.from_overrides(bad)


def test_scene_for_tasks_sizes_max_parts_with_a_given_config(multipart_assets):
    """A config that only changes physics still fits multi-part objects (max_parts is a capacity)."""
    from torchrl_dexgrasp.envs.grasp import scene_for_tasks

    scene = scene_for_tasks(multipart_assets, SceneConfig(root_force=300.0))
    assert scene.config.max_parts == max(len(a.parts) for a in multipart_assets) > 1
    assert scene.config.root_force == 300.0
