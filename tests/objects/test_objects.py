
import numpy as np
import pytest
import torch
import trimesh
from torchrl.envs import StepCounter, TransformedEnv

from torchrl_dexgrasp.envs import DexGraspEnv
from torchrl_dexgrasp.modules import ScriptedGraspPolicy
from torchrl_dexgrasp.objects.generate import CATEGORIES, generate
from torchrl_dexgrasp.objects.loaders import load_unidexgrasp, parse_unidexgrasp_split
from torchrl_dexgrasp.objects.meshes import BadMeshError, check_mesh, make_record, union
from torchrl_dexgrasp.objects.tasks import (
    HELD_OUT,
    PRESETS,
    SCALES,
    TaskSet,
    _plan,
    procedural_benchmark,
)
from torchrl_dexgrasp.stages.evaluate import split_tasks


@pytest.mark.parametrize("category", list(CATEGORIES))
def test_every_category_is_valid_at_every_scale(category):
    parts = generate(category, np.random.default_rng(7))
    verts = np.vstack([p.vertices for p in parts])
    assert np.linalg.norm(verts, axis=1).max() == pytest.approx(1.0)
    for p in parts:
        assert p.is_watertight and p.is_convex and p.volume > 0
    surface = union(parts)
    assert surface.is_watertight and surface.volume > 0
    rec = make_record(category, category, parts, seed=0)
    ts = TaskSet([rec], [0] * len(SCALES), SCALES, ["train"] * len(SCALES))
    for task in ts:
        for v, f in task.parts:
            mesh = trimesh.Trimesh(v, f)
            check_mesh(mesh)
            assert mesh.is_convex
        radius = np.linalg.norm(np.vstack([v for v, _ in task.parts]), axis=1).max()
        assert radius == pytest.approx(task.scale)
        assert task.point_cloud.shape == (1024, 3)
        assert np.linalg.norm(task.point_cloud, axis=1).max() <= task.scale * (1 + 1e-5)
    np.testing.assert_allclose(np.linalg.norm(rec.rest_quats, axis=1), 1.0)
    assert rec.rest_probs.sum() == pytest.approx(1.0) and 1 <= len(rec.rest_quats) <= 100


def test_at_least_24_categories():
    assert len(CATEGORIES) >= 24
    assert len(set(HELD_OUT)) >= 5 and set(HELD_OUT) <= set(CATEGORIES)


@pytest.mark.parametrize("preset", list(PRESETS))
def test_split_plan_sizes_and_disjointness(preset):
    plan = _plan(preset, seed=0)
    n_train, n_obj, n_cat = PRESETS[preset]
    pairs = [(name, cat, s, split) for name, cat, _, rows in plan for s, split in rows]
    count = lambda split: sum(p[3] == split for p in pairs)  # noqa: E731
    assert (count("train"), count("unseen_object"), count("unseen_category")) == (n_train, n_obj, n_cat)
    objs = {split: {p[0] for p in pairs if p[3] == split} for split in ("train", "unseen_object", "unseen_category")}
    cats = {split: {p[1] for p in pairs if p[3] == split} for split in objs}
    assert not objs["train"] & objs["unseen_object"] and not objs["train"] & objs["unseen_category"]
    assert cats["unseen_object"] <= cats["train"]  # unseen objects of seen categories
    assert not cats["unseen_category"] & cats["train"]  # categories never seen in training
    if preset == "default":
        assert len(cats["unseen_category"]) >= 5
        assert len(cats["train"]) == len(CATEGORIES) - len(HELD_OUT)


def test_benchmark_is_deterministic_and_cached(tmp_path):
    a = procedural_benchmark("tiny", seed=3, progress=False)
    files = list((tmp_path / "cache").glob("procedural-*.npz"))
    assert len(files) == 1
    b = procedural_benchmark("tiny", seed=3, progress=False)  # from the cache
    c = procedural_benchmark("tiny", seed=3, cache=False, progress=False, workers=1)  # rebuilt serially
    for other in (b, c):
        assert len(other) == len(a)
        np.testing.assert_array_equal(other.task_scale, a.task_scale)
        assert other.task_split.tolist() == a.task_split.tolist()
        for x, y in zip(a.objects, other.objects):
            assert x.name == y.name and x.category == y.category
            np.testing.assert_array_equal(x.cloud, y.cloud)
            np.testing.assert_array_equal(x.rest_quats, y.rest_quats)
            for (v1, f1), (v2, f2) in zip(x.parts, y.parts):
                np.testing.assert_array_equal(v1, v2)
                np.testing.assert_array_equal(f1, f2)
    d = procedural_benchmark("tiny", seed=4, progress=False)
    assert not np.array_equal(d.objects[0].cloud, a.objects[0].cloud)
    assert a.split("unseen_category").categories and set(a.split("unseen_category").categories) <= set(HELD_OUT)
    train = a.split("train")
    few = train.pick(2, num_categories=2)
    assert len(few) == 2 and few.categories == train.categories[:2]
    assert [t.name for t in train.pick(3)] == [t.name for t in train.subset(range(3))]
    # the evaluation's train tasks are the PPO recipe's when given the same num_categories
    names = [t.name for t in split_tasks(a, ["train", "unseen_object"], 2, num_categories=2)]
    unseen = a.split("unseen_object")
    assert names == [t.name for t in few] + [t.name for t in unseen.subset(range(min(2, len(unseen))))]
    with pytest.raises(ValueError, match="categories"):
        train.pick(100, num_categories=len(train.categories) + 1)


def _write(mesh: trimesh.Trimesh, path):
    path.parent.mkdir(parents=True, exist_ok=True)
    mesh.export(path)


def test_check_mesh_reasons():
    with pytest.raises(BadMeshError, match="degenerate"):
        check_mesh(trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], [[0, 1, 2], [1, 3, 2]]),
                   require_watertight=False)  # fmt: skip


def test_unidexgrasp_layout(tmp_path):
    root = tmp_path / "assets"
    code = "sem/Car-669043a8"
    for sss in ("006", "008"):
        s = int(sss) / 100
        top = trimesh.creation.box((0.4, 0.4, 0.3)).apply_translation((0, 0, 0.3))
        pieces = [trimesh.creation.box((1.0, 0.4, 0.3)), top]
        mesh = trimesh.util.concatenate(pieces)
        mesh.apply_scale(s / np.linalg.norm(mesh.vertices, axis=1).max())
        _write(mesh, root / "meshdatav3_scaled" / code / "coacd" / f"decomposed_{sss}.obj")
    other = "core/bottle-b13f"
    _write(trimesh.creation.cylinder(0.03, 0.1), root / "meshdatav3_scaled" / other / "coacd" / "decomposed_010.obj")
    (root / "cfg").mkdir()
    (root / "cfg" / "train_set.yaml").write_text(f"'{code}':[0.06],\n'{code}':[0.08],\n'{other}':[0.10],\n")
    (root / "cfg" / "test_set_unseen_cat.yaml").write_text("'sem/Missing-0000':[0.06],\n")
    assert parse_unidexgrasp_split(root / "cfg" / "train_set.yaml")[code] == [0.06, 0.08]
    ts = load_unidexgrasp(root)
    assert len(ts) == 3  # both scales of the car kept, the missing code skipped
    car = [t for t in ts if t.object_id == code]
    assert sorted(t.scale for t in car) == [0.06, 0.08] and car[0].category == "car"
    assert len(car[0].parts) == 2  # the two convex pieces of the decomposition
    radius = np.linalg.norm(np.vstack([v for v, _ in car[1].parts]), axis=1).max()
    assert radius == pytest.approx(car[1].scale, rel=1e-6)


def test_scripted_grasp_lifts_procedural_objects():
    """Objects of several procedural categories, non-convex ones included, can be lifted."""
    cats = ["bottle", "cup", "stool", "t_shape"]
    objs = [make_record(f"{c}/0", c, generate(c, np.random.default_rng(i)), i) for i, c in enumerate(cats)]
    ts = TaskSet(objs, range(len(objs)), [0.06] * len(objs), ["train"] * len(objs))
    base = DexGraspEnv(ts, num_envs=4 * len(cats), seed=0)
    base.set_tasks(range(len(cats)), mode="blocks")
    with torch.no_grad():
        td = TransformedEnv(base, StepCounter()).rollout(200, ScriptedGraspPolicy())
    held = td["next", "info", "success_held"][:, -1, 0].reshape(len(cats), 4)
    lifted = [c for c, h in zip(cats, held) if h.any()]
    assert len(lifted) >= 3, held
