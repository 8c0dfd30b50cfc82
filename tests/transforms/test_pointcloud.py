import numpy as np
import pytest
import torch
from scipy.spatial import ConvexHull
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.utils import check_env_specs

from torchrl_dexgrasp.envs import DexGraspEnv
from torchrl_dexgrasp.modules.pointnet import PointNetEncoder
from torchrl_dexgrasp.objects.generate import generate
from torchrl_dexgrasp.objects.meshes import make_record
from torchrl_dexgrasp.objects.tasks import TaskSet
from torchrl_dexgrasp.transforms import GeometryFeature, ObjectPointCloud, ScenePointCloud


@pytest.fixture(scope="module")
def tasks():
    cats = ["mug", "bottle", "box"]
    objs = [make_record(f"{c}/0", c, generate(c, np.random.default_rng(i)), i) for i, c in enumerate(cats)]
    return TaskSet(objs, range(3), [0.08, 0.06, 0.10], ["train"] * 3)


def _object_parts_world(env: DexGraspEnv, i: int) -> list[np.ndarray]:
    """Each convex part's facet planes ``[F, 4]`` (outward normal, offset) in the world frame."""
    task = env.tasks[int(env.task_of[i])]
    pos = env.physics.xpos[i, env.scene.object_body]
    rot = env.physics.xmat[i, env.scene.object_body].reshape(3, 3)
    return [ConvexHull(v @ rot.T + pos).equations for v, _ in task.parts]


def _surface_distance(parts: list[np.ndarray], points: np.ndarray) -> np.ndarray:
    """Distance of each point to the boundary of the nearest convex part (0 on a part's surface)."""
    signed = np.stack([(points @ eq[:, :3].T + eq[:, 3]).max(axis=1) for eq in parts])  # [P, N]
    return np.abs(signed).min(axis=0)


@pytest.mark.parametrize("geoms", ["collision", "visual"])
def test_scene_point_cloud_specs_shapes_and_masks(tasks, geoms):
    env = TransformedEnv(DexGraspEnv(tasks, num_envs=3, seed=0, nthread=1), ScenePointCloud(resolution=24, geoms=geoms))
    env.base_env.set_tasks([0, 1, 2], mode="fixed")
    check_env_specs(env, seed=0)
    td = env.reset()
    for _ in range(10):
        td = env.step(td.set("action", torch.zeros(3, 24)))["next"]
    points, mask = td["pointcloud", "points"], td["pointcloud", "mask"]
    assert points.shape == (3, 1024, 3) and mask.shape == (3, 1024, 2)
    assert torch.isfinite(points).all()
    assert ((mask.sum(-1) == 1) | (mask.sum(-1) == 0)).all()  # hand xor object
    for i in range(3):
        obj = mask[i, :, 1].bool()
        assert obj.sum() > 50 and mask[i, :, 0].sum() > 50
        dist = _surface_distance(_object_parts_world(env.base_env, i), points[i, obj].double().numpy())
        assert dist.max() < 1e-4, dist.max()  # object-labelled points lie on the object
        # no table or floor point (an object settling after its drop may sink a few mm into the table)
        assert (points[i, :, 2] > -5e-3).all(), points[i, points[i, :, 2] <= -5e-3][:5]


def test_scene_point_cloud_is_deterministic_and_counts_points(tasks):
    def run():
        env = TransformedEnv(DexGraspEnv(tasks, num_envs=3, seed=1, nthread=1), ScenePointCloud(resolution=24))
        env.base_env.set_tasks([0, 1, 2], mode="fixed")
        td, out = env.reset(), []
        for _ in range(3):
            td = env.step(td.set("action", torch.full((3, 24), 0.3)))["next"]
            out.append(td["pointcloud", "points"])
        return torch.stack(out)

    torch.testing.assert_close(run(), run(), rtol=0, atol=0)


def test_scene_point_cloud_defaults_see_enough_of_the_object(tasks):
    """The default cameras give a typical object >= 200 points before sampling (docs/pointcloud.md)."""
    env = TransformedEnv(DexGraspEnv(tasks, num_envs=3, seed=0, nthread=1), ScenePointCloud())
    env.base_env.set_tasks([0, 1, 2], mode="fixed")
    env.reset()
    _, labels = env.transform.cast()
    assert np.median((labels == 2).sum(axis=1)) >= 200


def test_cast_points_are_each_rays_hit_and_zero_where_it_missed(tasks):
    """cast(): origin + distance x direction where a ray hit the hand or the object, 0 elsewhere."""
    env = TransformedEnv(DexGraspEnv(tasks, num_envs=2, seed=0, nthread=1), ScenePointCloud(resolution=8))
    env.reset()
    points, labels = env.transform.cast()
    origins, dirs, groups, _ = env.transform._rays
    dist, _ = env.base_env.physics.batch.ray(origins, dirs, geomgroup=groups, flg_static=False)
    hit = labels > 0
    assert hit.any() and (~hit).any()
    np.testing.assert_array_equal(points[hit], (origins + dirs * dist[..., None])[hit])
    assert (points[~hit] == 0).all() and not np.signbit(points[~hit]).any()


def test_sampling_without_points_gives_zeros():
    hits = np.zeros((2, 5, 3))
    hits[1, :2] = [[0.1, 0, 0], [0, 0.2, 0]]
    labels = np.array([[0, 0, 0, 0, 0], [1, 2, 0, 0, 0]])
    pts, mask = ScenePointCloud(num_points=16)._sample(hits, labels)
    assert (pts[0] == 0).all() and (mask[0] == 0).all()
    assert mask[1].sum() == 2 and (mask[1, 2:] == 0).all() and (pts[1, 2:] == 0).all()  # two real points, then zeros
    pts, mask = ScenePointCloud(num_points=16, pad="repeat")._sample(hits, labels)
    assert mask[1, :, 0].sum() + mask[1, :, 1].sum() == 16  # two points repeated


def test_dropout_removes_that_fraction_of_the_seen_points_reproducibly():
    hits = np.random.default_rng(0).uniform(-0.1, 0.1, (4, 300, 3))
    labels = np.tile(np.array([1, 2, 2]), 100)[None].repeat(4, 0)  # 300 hits per env, more than 256 points
    full_pts, full_mask = ScenePointCloud(num_points=256, sampling="random", seed=3)._sample(hits, labels)
    pts, mask = ScenePointCloud(num_points=256, sampling="random", seed=3, dropout=0.25)._sample(hits, labels)
    seen = mask.sum(-1) > 0
    assert 0.65 < seen.mean() < 0.85  # about 75 % of the 256 seen points kept
    assert (pts[~seen] == 0).all() and (mask[~seen] == 0).all()  # dropped as padding: zero point, zero mask
    assert ((mask.sum(-1) == 1) | ~seen).all()
    again, _ = ScenePointCloud(num_points=256, sampling="random", seed=3, dropout=0.25)._sample(hits, labels)
    np.testing.assert_array_equal(pts, again)
    with pytest.raises(ValueError, match="dropout"):
        ScenePointCloud(dropout=1.0)


def test_the_mask_is_a_binary_spec(tasks):
    from torchrl.data import Binary

    env = TransformedEnv(DexGraspEnv(tasks, num_envs=2, seed=0, nthread=1), ScenePointCloud(resolution=8))
    spec = env.observation_spec["pointcloud", "mask"]
    assert isinstance(spec, Binary) and spec.dtype == torch.float32 and spec.shape == (2, 1024, 2)


def test_the_cloud_holds_no_duplicated_point():
    """With pad="zeros" every masked point is its own ray hit, also where fewer hits than points."""
    from torchrl_dexgrasp.objects.builtin import builtin_task

    env = TransformedEnv(DexGraspEnv([builtin_task("box", 0.06)], num_envs=3, seed=0, nthread=1),
                         ScenePointCloud(num_points=2048, resolution=16))  # more points than the 5 x 16 x 16 rays hit
    td = env.reset()
    for i in range(3):
        seen = td["pointcloud", "mask"][i].sum(-1) > 0
        pts = td["pointcloud", "points"][i][seen]
        assert 0 < len(pts) < 2048 and len(torch.unique(pts, dim=0)) == len(pts)


def test_bad_arguments():
    with pytest.raises(ValueError, match="geoms"):
        ScenePointCloud(geoms="lidar")
    with pytest.raises(ValueError, match="sampling"):
        ScenePointCloud(sampling="grid")


def test_object_point_cloud_is_p0_and_survives_partial_resets(tasks):
    env = TransformedEnv(DexGraspEnv(tasks, num_envs=3, seed=0, nthread=1), ObjectPointCloud())
    check_env_specs(env, seed=0)
    env.base_env.set_tasks([0, 1, 2], mode="fixed")
    td = env.reset()
    base = env.base_env
    for i in range(3):  # at reset the object is at its spawn pose: P_0 + position lies on it
        cloud = td["pointcloud", "object_initial"][i].double().numpy() + base.physics.xpos[i, base.scene.object_body]
        assert _surface_distance(_object_parts_world(base, i), cloud).max() < 1e-5
    first = td["pointcloud", "object_initial"].clone()
    td = env.step(td.set("action", torch.zeros(3, 24)))["next"]
    torch.testing.assert_close(td["pointcloud", "object_initial"], first)  # constant within an episode
    td["_reset"] = torch.tensor([[False], [True], [False]])
    td["done"] = td["_reset"].clone()
    out = env.reset(td)
    torch.testing.assert_close(out["pointcloud", "object_initial"][[0, 2]], first[[0, 2]])
    assert not torch.equal(out["pointcloud", "object_initial"][1], first[1])  # a new yaw


def test_geometry_feature(tasks):
    encoder = PointNetEncoder()
    env = TransformedEnv(DexGraspEnv(tasks, num_envs=3, seed=0, nthread=1),
                         Compose(ObjectPointCloud(), GeometryFeature(encoder, scale=0.1)))  # fmt: skip
    check_env_specs(env, seed=0)
    env.base_env.set_tasks([0, 1, 2], mode="fixed")
    td = env.reset()
    with torch.no_grad():
        expected = encoder(td["pointcloud", "object_initial"]) * 0.1
    torch.testing.assert_close(td["geometry_feature"], expected)
    assert not any(p.requires_grad for p in encoder.parameters())
    nxt = env.step(td.set("action", torch.zeros(3, 24)))["next"]
    torch.testing.assert_close(nxt["geometry_feature"], expected)
    nxt["_reset"] = torch.tensor([[True], [False], [False]])
    nxt["done"] = nxt["_reset"].clone()
    out = env.reset(nxt)  # only env 0 gets a new pose, hence a new latent
    torch.testing.assert_close(out["geometry_feature"][1:], expected[1:])
    with torch.no_grad():
        fresh = encoder(out["pointcloud", "object_initial"][:1])[0] * 0.1
    torch.testing.assert_close(out["geometry_feature"][0], fresh)
    assert not torch.equal(out["geometry_feature"][0], expected[0])


def test_geometry_feature_can_append_the_object_size():
    """The unit-sphere latent cannot tell a small box from a large one; the appended size can."""
    from torchrl_dexgrasp.modules.pointnet import PointNetEncoder
    from torchrl_dexgrasp.objects.builtin import builtin_task
    from torchrl_dexgrasp.transforms import GeometryFeature, ObjectPointCloud
    from torchrl_dexgrasp.transforms.geometry import SIZE_UNIT

    tasks = [builtin_task("box", 0.06), builtin_task("box", 0.12)]
    torch.manual_seed(0)
    stack = Compose(ObjectPointCloud(), GeometryFeature(PointNetEncoder(), append_scale=True))
    env = TransformedEnv(DexGraspEnv(tasks, num_envs=2, seed=0, nthread=1), stack)
    env.set_tasks([0, 1], mode="fixed")
    z = env.reset()["geometry_feature"]
    assert z.shape == (2, 65)
    assert z[:, -1].tolist() == pytest.approx([0.06 / SIZE_UNIT, 0.12 / SIZE_UNIT], rel=0.05)


@pytest.mark.parametrize("geoms", ["collision", "visual"])
def test_culled_rays_give_every_hit_of_all_rays_in_order(tasks, geoms):
    """cast_culled(): the rays _cull() keeps contain every ray that hits the hand or the object, and
    their hits are cast()'s, bit for bit and in the same order, while the hand moves at random."""
    env = TransformedEnv(DexGraspEnv(tasks, num_envs=6, seed=2, nthread=1), ScenePointCloud(resolution=20, geoms=geoms))
    td, gen, kept = env.reset(), torch.Generator().manual_seed(0), []
    for _ in range(12):
        points, labels = env.transform.cast()
        culled, culled_labels = env.transform.cast_culled(groups=3)
        mask = env.transform._cull()
        assert not ((labels > 0) & ~mask).any()  # no hit outside the culled rays
        for i in range(6):
            hit, chit = np.flatnonzero(labels[i]), np.flatnonzero(culled_labels[i])
            np.testing.assert_array_equal(culled[i, chit], points[i, hit])
            np.testing.assert_array_equal(culled_labels[i, chit], labels[i, hit])
        kept.append(mask.mean())
        td = env.step(td.set("action", torch.rand(6, 24, generator=gen) * 2 - 1))["next"]
    assert np.mean(kept) < 0.7  # and it does leave rays out


@pytest.mark.parametrize("kw", [{}, {"geoms": "visual", "sampling": "random", "noise_std": 0.002, "dropout": 0.1},
                                {"pad": "repeat", "num_points": 128}])  # fmt: skip
def test_the_culled_cloud_equals_casting_every_ray(tasks, kw):
    """cull=True (the default) changes the cost, not the cloud: the same points and masks bit for bit
    over episodes with resets, random sub-sampling, noise and dropout included."""

    def run(cull):
        env = TransformedEnv(DexGraspEnv(tasks, num_envs=4, seed=3, nthread=1, episode_length=6),
                             ScenePointCloud(resolution=20, cull=cull, seed=5, **kw))  # fmt: skip
        td, gen, out = env.reset(), torch.Generator().manual_seed(1), []
        for _ in range(10):
            _, td = env.step_and_maybe_reset(td.set("action", torch.rand(4, 24, generator=gen) * 2 - 1))
            out.append(torch.cat([td["pointcloud", "points"], td["pointcloud", "mask"]], -1))
        return torch.stack(out)

    culled, every = run(True), run(False)
    assert (culled[..., 3:].sum(-1) > 0).any()
    torch.testing.assert_close(culled, every, rtol=0, atol=0)
