"""Real-world mesh files: seams merged, holes repaired, open shells closed by CoACD, and every file
that cannot become an object skipped with its own reason; built in parallel under a time cap."""

import logging
import time

import numpy as np
import pytest
import trimesh

from torchrl_dexgrasp.objects.loaders import (
    MeshBuildConfig,
    load_mesh_folder,
    load_objects,
    map_capped,
    objects_kind,
    read_mesh,
)
from torchrl_dexgrasp.objects.meshes import BadMeshError, convex_parts, normalise


def _seamed(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """``mesh`` as modelling tools export it: every face with its own vertices, texture coordinates
    and normals (closed, but split at every seam)."""
    mesh = mesh.copy()
    mesh.unmerge_vertices()
    mesh.visual = trimesh.visual.TextureVisuals(uv=np.random.default_rng(0).random((len(mesh.vertices), 2)))
    return mesh


def _ell() -> trimesh.Trimesh:
    return trimesh.boolean.union([trimesh.creation.box((0.3, 0.1, 0.1)),
                                  trimesh.creation.box((0.1, 0.3, 0.1)).apply_translation((0.1, 0.1, 0))],
                                 engine="manifold")  # fmt: skip


def _open_tube() -> trimesh.Trimesh:
    """A bottle without its cap: a cylinder whose top disc is gone (one hole with a simple rim)."""
    tube = trimesh.creation.cylinder(0.04, 0.15, sections=24)
    tube.update_faces(tube.triangles_center[:, 2] < 0.0749)
    tube.remove_unreferenced_vertices()
    return tube


def _edge_pair() -> trimesh.Trimesh:
    """Two cubes sharing one edge: closed everywhere but not a manifold (four faces on that edge)."""
    pair = trimesh.util.concatenate([trimesh.creation.box((1, 1, 1)),
                                     trimesh.creation.box((1, 1, 1)).apply_translation((1, 1, 0))])  # fmt: skip
    pair.merge_vertices()
    return pair


def _folder(root):
    (root / "box").mkdir(parents=True)
    _seamed(trimesh.creation.box((0.1, 0.08, 0.05))).export(root / "box" / "seams.obj", include_normals=True)
    _seamed(trimesh.creation.icosphere(2)).export(root / "box" / "ball.stl")  # an STL is a triangle soup
    (root / "ell").mkdir()
    _seamed(_ell()).export(root / "ell" / "ell.obj", include_normals=True)
    holed = trimesh.creation.box((1, 1, 1))
    holed.update_faces(np.arange(len(holed.faces)) > 0)  # one triangle missing: a small hole
    (root / "box" / "holed.stl").write_bytes(trimesh.exchange.stl.export_stl(holed))
    (root / "bottle").mkdir()
    _open_tube().export(root / "bottle" / "open.obj")
    _edge_pair().export(root / "bottle" / "pair.stl")
    (root / "junk").mkdir()
    (root / "junk" / "text.stl").write_text("this is a text file, not a mesh\n" * 10)
    (root / "junk" / "empty.obj").write_bytes(b"")
    (root / "junk" / "nan.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv nan 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n")
    (root / "junk" / "points.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\n")
    sheet = trimesh.creation.box((1.0, 1.0, 0.005))
    sheet.export(root / "junk" / "sheet.stl")
    return root


def test_real_world_files_load_or_are_skipped_each_with_its_own_reason(tmp_path, caplog):
    root = _folder(tmp_path / "meshes")
    with caplog.at_level(logging.INFO):
        ts = load_mesh_folder(root, scales=(0.06, 0.08), config=MeshBuildConfig(workers=2), progress=False)
    names = sorted(o.name for o in ts.objects)
    # closed, closed once their seams merge, repaired (a small hole, a capped rim, a non-manifold edge)
    assert names == ["bottle/open", "bottle/pair", "box/ball", "box/holed", "box/seams", "ell/ell"]
    assert len(ts) == 2 * len(names) and set(ts.task_split) == {"train"}
    skipped = dict(ts.meta["skipped"])
    assert skipped == {
        "junk/empty.obj": "empty file (0 bytes)",
        "junk/nan.obj": "non-finite vertex coordinates (1 of 4 vertices)",
        "junk/points.obj": "no faces (only 4 points)",
        "junk/sheet.stl": skipped["junk/sheet.stl"],
        "junk/text.stl": "unreadable: no geometry could be read (is it really a .stl file?)",
    }
    assert skipped["junk/sheet.stl"].startswith("too thin (its thinnest extent is 0.5% of its largest")
    repaired = dict(ts.meta["repaired"])
    assert repaired["box/holed.stl"] == "holes filled"
    assert repaired["bottle/open.obj"] == "1 hole capped"
    assert repaired["bottle/pair.stl"] == "open or non-manifold after repair: closed by CoACD's manifold preprocessing"
    assert "box/seams.obj" not in repaired  # the seams close by merging alone
    for name, reason in skipped.items():  # every skip is logged with the file and its reason
        assert f"{name}: {reason}" in caplog.text
    by_name = {o.name: o for o in ts.objects}
    assert len(by_name["ell/ell"].parts) >= 2  # non-convex: decomposed by CoACD
    assert len(by_name["box/seams"].parts) == 1  # convex: its hull
    for name in ("bottle/open", "bottle/pair"):
        obj = by_name[name]
        assert np.isfinite(obj.cloud).all() and np.abs(obj.cloud).max() <= 1.0 + 1e-6 and len(obj.rest_quats) >= 1
    assert len(by_name["bottle/pair"].parts) >= 2
    assert ts.meta["files"] == 11 and ts.meta["build_s"] > 0 and len(ts.meta["file_s"]) == 11


def test_read_mesh_merges_only_by_geometry(tmp_path):
    path = tmp_path / "seams.obj"
    _seamed(trimesh.creation.box()).export(path, include_normals=True)
    assert not trimesh.load(path, force="mesh").is_watertight  # trimesh's default merge keeps the seams
    mesh = read_mesh(path)
    assert mesh.is_watertight and len(mesh.vertices) == 8


def test_split_folders_give_the_splits_and_duplicate_stems_stay_apart(tmp_path):
    root = tmp_path / "meshes"
    for split, cat in (("train", "box"), ("unseen_object", "box"), ("unseen_category", "ball")):
        (root / split / cat).mkdir(parents=True)
        trimesh.creation.box((0.1, 0.08, 0.05)).export(root / split / cat / "a.stl")
    ts = load_mesh_folder(root, scales=(0.06,), config=MeshBuildConfig(workers=1), progress=False)
    assert ts.split_sizes() == {"train": 1, "unseen_category": 1, "unseen_object": 1}
    assert sorted(o.name for o in ts.objects) == ["ball/a", "box/a", "box/a~2"]


def test_folder_loader_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_mesh_folder(tmp_path / "missing")
    (tmp_path / "cat").mkdir()
    with pytest.raises(FileNotFoundError, match="no mesh files"):
        load_mesh_folder(tmp_path)
    (tmp_path / "cat" / "bad.obj").write_text("v 0 0 0\n")
    with pytest.raises(ValueError, match=r"all 1 files were skipped \(first: cat/bad.obj: no faces"):
        load_mesh_folder(tmp_path, progress=False)
    with pytest.raises(ValueError, match="split must be one of"):
        load_mesh_folder(tmp_path, split="test")


def _slow(seconds):
    time.sleep(seconds)
    return seconds


def _boom():
    raise BadMeshError("bad on purpose")


def _parent_pid():
    import os

    return os.getppid()


def test_map_capped_keeps_order_caps_time_and_reports_failures():
    t0 = time.perf_counter()
    out = map_capped(_slow, [(0.05,), (30.0,), (0.1,)], workers=2, timeout_s=1.0, progress=False)
    assert time.perf_counter() - t0 < 10  # the 30 s job was killed at its cap
    assert out[0][:2] == ("ok", 0.05) and out[2][:2] == ("ok", 0.1) and out[0][2] >= 0.05
    assert out[1][:2] == ("bad", "took longer than the 1 s cap (MeshBuildConfig.timeout_s)") and out[1][2] > 1
    assert map_capped(_boom, [()], workers=1, timeout_s=5, progress=False)[0][:2] == ("bad", "bad on purpose")


def test_map_capped_never_forks_the_caller():
    import os

    # a child forked from a caller with live native thread pools (manifold3d's) can deadlock: the
    # jobs fork from a forkserver instead, so their parent is that server, never this process
    parents = {v for _, v, _ in map_capped(_parent_pid, [(), ()], workers=2, timeout_s=30, progress=False)}
    assert len(parents) == 1 and os.getpid() not in parents


def test_a_mesh_past_its_cap_is_not_tried_again_under_the_same_cap(tmp_path):
    root = tmp_path / "meshes"
    (root / "ell").mkdir(parents=True)
    _ell().export(root / "ell" / "ell.stl")
    cfg = MeshBuildConfig(timeout_s=0.01, workers=1)  # CoACD takes longer
    with pytest.raises(ValueError, match=r"all 1 files were skipped \(first: ell/ell.stl: took longer than the 0.01"):
        load_mesh_folder(root, config=cfg, progress=False)
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match=r"took longer than the 0.01 s cap in an earlier build \(raise"):
        load_mesh_folder(root, config=cfg, progress=False)
    assert time.perf_counter() - t0 < 1
    assert len(load_mesh_folder(root, config=MeshBuildConfig(workers=1), progress=False).objects) == 1


def test_a_file_of_convex_pieces_keeps_them_as_its_parts(tmp_path):
    pieces = trimesh.util.concatenate([trimesh.creation.box((0.3, 0.1, 0.1)),
                                       trimesh.creation.box((0.1, 0.3, 0.1)).apply_translation((0, 0.25, 0))])
    (tmp_path / "m" / "tee").mkdir(parents=True)
    pieces.export(tmp_path / "m" / "tee" / "hulls.obj")
    ts = load_mesh_folder(tmp_path / "m", config=MeshBuildConfig(workers=1), progress=False)
    assert len(ts.objects[0].parts) == 2
    assert ts.meta["repaired"] == [("tee/hulls.obj", "2 convex pieces kept as its parts")]


def test_the_coacd_cache_serves_a_second_load(tmp_path):
    parts = convex_parts(normalise(_ell()))
    assert len(parts) >= 2 and len(list((tmp_path / "cache" / "coacd").glob("*.npz"))) == 1
    assert len(convex_parts(normalise(_ell()))) == len(parts)


def test_objects_settings_resolve_through_one_function(tmp_path):
    assert objects_kind("builtin") == "builtin" and objects_kind("procedural") == "procedural"
    (tmp_path / "meshdatav3_scaled").mkdir()
    assert objects_kind(str(tmp_path)) == "unidexgrasp"
    assert objects_kind(str(tmp_path / "meshdatav3_scaled")) == "folder"
    with pytest.raises(FileNotFoundError, match=r"objects='nowhere/meshes' is not 'builtin', 'procedural', or an"):
        objects_kind("nowhere/meshes")
    with pytest.raises(ValueError, match="names single tasks"):
        load_objects("builtin")
