"""GeoCurriculum, object curriculum, clustering and routing on hand-built latents with known answers;
the bank's P_0 is the env's; the curriculum hook advances stages and resumes exactly."""

import numpy as np
import pytest
import torch
from torchrl.envs import Compose, TransformedEnv

from torchrl_dexgrasp.curriculum import (
    Clustering,
    Curriculum,
    Stage,
    TaskBank,
    build_bank,
    draw_entries,
    geo_levels,
    initial_cloud,
    level_stages,
    object_curriculum_levels,
)
from torchrl_dexgrasp.envs import DexGraspEnv, state_observation
from torchrl_dexgrasp.modules.pointnet import PointNetEncoder
from torchrl_dexgrasp.objects.builtin import builtin_task
from torchrl_dexgrasp.runners import CheckpointConfig, CollectorConfig
from torchrl_dexgrasp.stages.ppo import MLPConfig, train_ppo
from torchrl_dexgrasp.transforms import ObjectPointCloud

PLUS = np.array([[0, 0], [1, 0], [-1, 0], [0, 1], [0, -1]], float) * 0.5


def _blobs(centres):
    """A plus of five points about each centre (the centre itself included): the blob's mean is its centre."""
    return np.concatenate([PLUS + c for c in centres])


CORNERS = np.array([[-10, -10], [-10, 10], [10, -10], [10, 10]], float)


def test_level_zero_is_the_task_nearest_the_centre():
    z = np.random.default_rng(0).normal(size=(200, 5))
    assert geo_levels(z, [1])[0].tolist() == [int(np.linalg.norm(z - z.mean(0), axis=1).argmin())]


def test_level_one_picks_the_task_at_each_cluster_centre():
    z = _blobs(CORNERS)
    levels = geo_levels(z, [1, 4])
    assert sorted(map(tuple, z[levels[1]])) == sorted(map(tuple, CORNERS))


def test_level_two_splits_every_cluster_and_picks_the_task_nearest_each_sub_centre():
    subs = np.concatenate([[c + [-3, 0], c + [3, 0]] for c in CORNERS])  # two sub-blobs per corner
    z = _blobs(subs)
    levels = geo_levels(z, [1, 4, 8])
    assert len(levels[1]) == 4 and len({tuple(np.sign(p)) for p in z[levels[1]]}) == 4  # one per corner
    assert sorted(map(tuple, z[levels[2]])) == sorted(map(tuple, subs))


def test_level_sizes_are_checked():
    with pytest.raises(ValueError, match="must start at 1"):
        geo_levels(np.zeros((10, 2)), [2, 4])
    with pytest.raises(ValueError, match="larger than the bank"):
        geo_levels(np.zeros((10, 2)), [1, 20])


def test_geo_clustering_routes_a_new_task_to_its_nearest_centre():
    z = _blobs(CORNERS)
    cl = Clustering("geo", n=4, seed=0)
    labels = cl.fit(z, np.array(["a"] * len(z)), np.arange(len(z)).astype(str))
    assert len(set(labels.tolist())) == 4 and all(len(set(labels[i * 5:(i + 1) * 5])) == 1 for i in range(4))
    new = np.array([[9.0, 11.0], [-12.0, -9.0], [0.5, 8.0]])
    expected = ((new[:, None] - cl.centres[None]) ** 2).sum(-1).argmin(1)
    assert cl.route(new).tolist() == expected.tolist()
    assert cl.route(new[:2]).tolist() == [labels[15], labels[0]]  # the corners' own clusters
    again = Clustering.from_state_dict(cl.state_dict())
    assert again.route(new).tolist() == expected.tolist()


def test_latent_routing_reads_z_from_the_end_of_the_observation():
    from tensordict import TensorDict

    from torchrl_dexgrasp.curriculum import latent_router

    z = _blobs(CORNERS)
    cl = Clustering("geo", n=4, seed=0)
    cl.fit(z, np.array(["a"] * len(z)), np.arange(len(z)).astype(str))
    new = np.array([[9.0, 11.0], [-12.0, -9.0], [0.5, 8.0], [-9.5, 10.5]])
    obs = torch.cat([torch.randn(4, 7), torch.as_tensor(new, dtype=torch.float32)], dim=1)  # state, then z
    route = latent_router(cl)
    assert route(TensorDict({"observation": obs}, [4])).tolist() == cl.route(new).tolist()
    with pytest.raises(ValueError, match="needs a fitted geo clustering"):
        latent_router(Clustering("category", n=2))


def test_category_and_random_clustering_split_evenly_and_route_by_name():
    cats = np.array([f"c{i}" for i in range(6) for _ in range(3)], dtype=object)
    objs = np.array([f"o{i}" for i in range(18)], dtype=object)
    cl = Clustering("category", n=3)
    labels = cl.fit(np.zeros((18, 2)), cats, objs)
    assert np.bincount(labels).tolist() == [6, 6, 6]
    assert cl.route(category=np.array(["c5"]), object_id=np.array(["x"])).tolist() == [labels[-1]]
    with pytest.raises(KeyError, match="were not in the tasks it was fitted on"):
        cl.route(category=np.array(["new"]), object_id=np.array(["x"]))
    rnd = Clustering("random", n=3, seed=1)
    assert np.bincount(rnd.fit(np.zeros((18, 2)), cats, objs)).tolist() == [6, 6, 6]


def test_task_routing_sends_each_sample_to_its_tasks_named_group():
    from tensordict import TensorDict

    from torchrl_dexgrasp.curriculum import task_router

    cats = np.array([f"c{i}" for i in range(6) for _ in range(3)], dtype=object)  # task t: category c{t // 3}
    objs = np.array([f"o{i}" for i in range(18)], dtype=object)
    cl = Clustering("category", n=3)
    labels = cl.fit(np.zeros((18, 2)), cats, objs)
    route = task_router(cl, objs, cats)
    task = torch.tensor([[17], [0], [4], [4]])  # the env's ("info", "task_id") column
    assert route(TensorDict({"info": {"task_id": task}}, [4])).tolist() == labels[[17, 0, 4, 4]].tolist()
    with pytest.raises(ValueError, match="routes by the latent"):
        task_router(Clustering("geo", n=2), objs, cats)


def test_object_curriculum_goes_object_category_representatives():
    z = np.concatenate([_blobs([c]) for c in CORNERS] + [_blobs([[0.2, 0.1]])])
    cats = np.repeat(np.array(["a", "b", "c", "d", "e"], dtype=object), 5)
    objs = np.array([f"{c}{i % 2}" for i, c in enumerate(cats)], dtype=object)  # two objects per category
    one, cat, reps = object_curriculum_levels(z, cats, objs, representative=2)
    first = int(np.linalg.norm(z - z.mean(0), axis=1).argmin())
    assert set(objs[one]) == {objs[first]} and set(cats[cat]) == {cats[first]}
    assert set(cats[reps]) >= {cats[first]} and len(set(cats[reps])) <= 3


def _tasks():
    return [builtin_task("box", 0.06), builtin_task("sphere", 0.08), builtin_task("cylinder", 0.07)]


def test_bank_clouds_are_what_the_env_shows_and_the_bank_is_cached(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCHRL_DEXGRASP_CACHE", str(tmp_path))
    tasks = _tasks()
    torch.manual_seed(0)
    encoder = PointNetEncoder()
    bank = build_bank(tasks, encoder, num_samples=12, seed=3, progress=False)
    assert len(bank) == 12 and bank.z.shape == (12, 65) and sorted(set(bank.task.tolist())) == [0, 1, 2]
    env = TransformedEnv(DexGraspEnv(tasks, num_envs=12, seed=0, nthread=1), Compose(ObjectPointCloud()))
    env.base_env.task_sampler = bank.sampler(mode="fixed")
    shown = env.reset()["pointcloud", "object_initial"].numpy()
    for i in range(12):
        assert np.allclose(shown[i], initial_cloud(tasks[bank.task[i]], bank.pose[i], bank.yaw[i]), atol=1e-5)
    same = build_bank(tasks, encoder, num_samples=12, seed=3, progress=False)  # from the cache
    assert len(list((tmp_path / "banks").glob("*.npz"))) == 1 and np.array_equal(same.z, bank.z)
    other = build_bank(tasks, PointNetEncoder(), num_samples=12, seed=3, progress=False)  # other weights
    assert len(list((tmp_path / "banks").glob("*.npz"))) == 2 and not np.allclose(other.z, bank.z)
    loaded = TaskBank.load(next((tmp_path / "banks").glob("*.npz")))
    assert loaded.z.dtype == np.float32 and set(loaded.category.tolist()) <= {"box", "sphere", "cylinder"}


def test_draw_entries_visits_every_task_and_draws_poses_by_their_probabilities():
    tasks = _tasks()
    task, pose, yaw = draw_entries(tasks, 300, seed=0)
    assert np.bincount(task).tolist() == [100, 100, 100] and ((0 <= yaw) & (yaw < 2 * np.pi)).all()
    for t in range(3):
        assert (pose[task == t] < len(tasks[t].rest_quats)).all()
    with pytest.raises(ValueError, match="must be >= the number of tasks"):
        draw_entries(tasks, 2, seed=0)


class _Seen:
    """Records the tasks that each batch ran, by curriculum stage."""

    def __init__(self, curriculum):
        self.curriculum, self.tasks = curriculum, []

    def on_batch(self, data, metrics):
        self.tasks.append((metrics["curriculum/stage"], set(data["next", "info", "task_id"].reshape(-1).tolist())))


def _bank():
    z = np.arange(6, dtype=np.float32)[:, None]
    return TaskBank(np.array([0, 1, 2, 0, 1, 2]), np.zeros(6, np.int64), np.zeros(6), z,
                    np.array(["box", "sphere", "cylinder"] * 2, dtype=object),
                    np.array(["box", "sphere", "cylinder"] * 2, dtype=object))  # fmt: skip


def _train(out, frames, curriculum, resume=False, seen=None):
    env = lambda: TransformedEnv(DexGraspEnv(_tasks(), num_envs=4, seed=0, nthread=1, episode_length=3),  # noqa: E731
                                 state_observation())  # fmt: skip
    return train_ppo(env, out, collector=CollectorConfig(frames, 2), model=MLPConfig(hidden=(16,)),
                     checkpoint=CheckpointConfig(1), hooks=[curriculum] + ([seen] if seen else []), progress=False,
                     resume=resume)  # fmt: skip


def test_curriculum_advances_on_budget_and_resumes_exactly(tmp_path):
    stages = level_stages([np.array([1]), np.array([1, 5])], [16, 16, 16])
    assert [s.name for s in stages] == ["level0:1", "level1:2", "all"]
    cur = Curriculum(_bank(), stages)
    seen = _Seen(cur)
    whole = _train(tmp_path / "whole", 64, cur, seen=seen)
    assert [h["stage_frames"] for h in cur.history] == [16, 16] and cur.stage == 2
    assert [h["reason"] for h in cur.history] == ["budget", "budget"]
    assert [s for s, _ in seen.tasks] == [0, 0, 1, 1, 2, 2, 2, 2]
    assert all(t == {1} for s, t in seen.tasks if s == 0)  # bound before the first reset: only entry 1's task
    assert all(t <= {1, 2} for s, t in seen.tasks if s == 1)  # entries 1 and 5 (tasks 1, 2)
    assert 0 in {x for s, t in seen.tasks if s == 2 for x in t}  # the final stage: all tasks
    split = Curriculum(_bank(), level_stages([np.array([1]), np.array([1, 5])], [16, 16, 16]))
    _train(tmp_path / "split", 24, split)
    resumed_cur = Curriculum(_bank(), level_stages([np.array([1]), np.array([1, 5])], [16, 16, 16]))
    resumed = _train(tmp_path / "split", 64, resumed_cur, resume=True)
    assert resumed_cur.history == cur.history and resumed_cur.stage == 2
    for (k, a), b in zip(whole.algorithm.actor.state_dict().items(), resumed.algorithm.actor.state_dict().values()):
        assert torch.equal(a, b), k


def test_saturation_ends_a_stage_early():
    cur = Curriculum(_bank(), [Stage("a", np.array([0]), 10_000), Stage("b", None, 10)], saturation=0.5, window=2)

    class _Env:
        tasks = [0, 1, 2]
        task_sampler = None

        def set_tasks(self, ids):
            self.task_sampler = list(ids)

    cur.bind(_Env())
    data = torch.zeros(8)
    for held in (0.2, 0.9, 0.9):
        cur.on_batch(data, {"train/success_held": held, "frames": 8})
    assert cur.stage == 1 and cur.history[0]["reason"] == "saturated" and cur.env.task_sampler == [0, 1, 2]
