"""The optional MuJoCo Warp backend against mujoco.batch: same objects per world (multi-part ones and
ones with fewer parts), same controls, same trajectories within float32 tolerance; the env on it."""

import numpy as np
import pytest
import torch

from torchrl_dexgrasp.envs import DexGraspEnv
from torchrl_dexgrasp.envs.grasp import scene_for_tasks
from torchrl_dexgrasp.objects.tasks import procedural_benchmark
from torchrl_dexgrasp.sim.physics import BatchedPhysics
from torchrl_dexgrasp.sim.warp_physics import warp_available

pytestmark = pytest.mark.skipif(warp_available() is not None, reason=str(warp_available()))


def _tasks():
    tasks = list(procedural_benchmark("tiny", seed=0, progress=False).split("train"))
    by_parts = sorted(tasks, key=lambda t: len(t.parts))
    picked = [by_parts[0], by_parts[-1], by_parts[len(by_parts) // 2]]
    assert len(picked[0].parts) < len(picked[1].parts)  # a world whose object leaves slot parts unused
    return picked


def _pair(scene, objects, lift, aside=0.0):
    from torchrl_dexgrasp.sim.warp_physics import WarpPhysics

    ref, warp = BatchedPhysics(scene, len(objects), 1), WarpPhysics(scene, len(objects), device="cpu")
    for p in (ref, warp):
        p.set_objects(np.arange(len(objects)), objects)
        p.reset()
        p.qpos[:, scene.object_qpos] += aside
        p.qpos[:, scene.object_qpos + 2] += lift
        p.forward()
    return ref, warp


def _drive(ref, warp, steps=8, substeps=5, seed=0):
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        ctrl = rng.uniform(-0.2, 0.2, size=ref.ctrl.shape)
        ref.ctrl[:], warp.ctrl[:] = ctrl, ctrl
        assert not ref.step(substeps).any() and not warp.step(substeps).any()
        yield


def test_warp_worlds_follow_mujoco_batch_with_per_world_objects():
    """Without contact the two backends agree to float32 rounding. (Through 10 cm drops onto the table
    they part by 3-7 mm in 40 substeps, differently from run to run: impacts are chaotic and Warp's
    contact sets differ; resting contact is checked through the env below.)"""
    scene = scene_for_tasks(_tasks())
    objects = np.array([1, 0, 2, 1])
    ref, warp = _pair(scene, objects, lift=0.4, aside=1.0)  # the objects fall freely, away from hand and table
    assert np.abs(ref.xpos - warp.xpos).max() < 1e-6 and np.abs(ref.sensordata - warp.sensordata).max() < 1e-5
    for _ in _drive(ref, warp):
        assert np.abs(ref.qpos - warp.qpos).max() < 1e-4 and np.abs(ref.qvel - warp.qvel).max() < 1e-3
        assert np.abs(ref.xmat - warp.xmat).max() < 1e-4 and np.abs(ref.site_xpos - warp.site_xpos).max() < 1e-4
    state = warp.get_state()  # and the state round trip of the env-state protocol
    from torchrl_dexgrasp.sim.warp_physics import WarpPhysics

    again = WarpPhysics(scene, 4, device="cpu")
    again.set_state(state)
    assert (again.object_of == objects).all() and np.array_equal(again.qpos, warp.qpos)
    assert np.abs(again.xpos - warp.xpos).max() < 1e-6


def test_the_env_on_warp_gives_the_env_on_mujoco_batch():
    """Objects resting on the table (the env's reset) and the hand driven by the same actions."""
    tasks = _tasks()
    envs = [DexGraspEnv(tasks, num_envs=3, seed=0, nthread=1, episode_length=20, physics=p, warp_device="cpu")
            for p in ("mujoco", "warp")]  # fmt: skip
    tds = [e.reset() for e in envs]
    gen = torch.Generator().manual_seed(0)
    for _ in range(4):
        action = torch.rand(3, 24, generator=gen) * 2 - 1
        tds = [e.step(td.set("action", action)) for e, td in zip(envs, tds)]
        a, b = (td["next"] for td in tds)
        for key in (("robot", "joint_pos"), ("robot", "fingertip_pos"), ("object", "pos"), ("object", "rot")):
            assert torch.allclose(a[key], b[key], atol=2e-3), key
        assert torch.allclose(a["reward"], b["reward"], atol=2e-2)
        tds = [td["next"].clone() for td in tds]
    assert (envs[0].task_of == envs[1].task_of).all()


def test_bad_physics_settings_are_refused_in_one_line():
    with pytest.raises(ValueError, match="physics must be 'mujoco' or 'warp', got 'bullet'"):
        DexGraspEnv(num_envs=1, physics="bullet")
    with pytest.raises(ValueError, match="warp_device='tpu'"):
        DexGraspEnv(num_envs=1, physics="warp", warp_device="tpu")
