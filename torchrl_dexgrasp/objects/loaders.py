"""Real meshes as task sets: a folder of mesh files, the UniDexGrasp / DexGraspNet layout, and
:func:`load_objects`, the one function through which every recipe turns its ``objects`` setting
(``procedural``, a mesh folder or a UniDexGrasp root) into a :class:`~torchrl_dexgrasp.objects.tasks.TaskSet`.

Files from the real world are messy: vertices split at texture and normal seams, small holes, open
shells, NaNs, files that are not what their suffix says. Each mesh goes through
:func:`read_mesh` (geometry-only vertex merge), :func:`repair_mesh` (holes filled, normals fixed)
and the checks of :func:`~torchrl_dexgrasp.objects.meshes.check_mesh`; a mesh that stays open is
decomposed by CoACD with its manifold preprocessing, which makes a closed volume of it. A file that
cannot become an object is skipped with its true reason. Meshes are built in parallel processes, each
with a time cap.
"""

from __future__ import annotations

import hashlib
import json
import logging
import multiprocessing
import multiprocessing.connection
import os
import re
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import trimesh
from tqdm import tqdm

from torchrl_dexgrasp.configs.objects import SPLITS, MeshBuildConfig, objects_kind
from torchrl_dexgrasp.configs.objects import is_unidexgrasp_root as is_unidexgrasp_root  # re-exported
from torchrl_dexgrasp.objects.meshes import (
    BadMeshError,
    ObjectRecord,
    cache_dir,
    check_mesh,
    convex_parts,
    is_nearly_convex,
    make_record,
    normalise,
    normalise_parts,
)
from torchrl_dexgrasp.objects.tasks import TaskSet, procedural_benchmark

logger = logging.getLogger(__name__)

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".off", ".glb")
#: Thinnest extent of an object's oriented bounding box, as a fraction of its largest: below, a
#: sheet the hand cannot pick up from a table.
MIN_THICKNESS = 0.02


# --------------------------------------------------------------------------- one mesh
def read_mesh(path: str | Path) -> trimesh.Trimesh:
    """The triangle mesh in ``path``, with vertices merged by position only (texture coordinates
    and normals, which split vertices at seams, are dropped), degenerate and duplicate faces removed.

    Raises:
        BadMeshError: the file is empty, unreadable, holds no triangles, or has non-finite coordinates.
    """
    path = Path(path)
    if path.stat().st_size == 0:
        raise BadMeshError("empty file (0 bytes)")
    try:  # process=False: trimesh's own processing drops NaN vertices before we could see them
        mesh = trimesh.load(path, process=False)
        if isinstance(mesh, trimesh.PointCloud):
            raise BadMeshError(f"no faces (only {len(mesh.vertices)} points)")
        if isinstance(mesh, trimesh.Scene):  # several meshes (a glb, an obj with groups): one mesh of them all
            mesh = trimesh.load(path, force="mesh", process=False)
    except BadMeshError:
        raise
    except Exception as err:  # noqa: BLE001 (trimesh raises many types for unreadable files)
        first = str(err).splitlines()[0] if str(err) else ""
        raise BadMeshError(f"unreadable ({type(err).__name__}: {first})") from err
    if not isinstance(mesh, trimesh.Trimesh) or (len(mesh.vertices) == 0 and len(mesh.faces) == 0):
        raise BadMeshError(f"unreadable: no geometry could be read (is it really a {path.suffix} file?)")
    if len(mesh.faces) == 0:
        raise BadMeshError(f"no faces (only {len(mesh.vertices)} points)")
    bad = ~np.isfinite(mesh.vertices).all(axis=1)
    if bad.any():
        raise BadMeshError(f"non-finite vertex coordinates ({int(bad.sum())} of {len(mesh.vertices)} vertices)")
    mesh = trimesh.Trimesh(np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64), process=False)
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.update_faces(mesh.unique_faces())
    mesh.remove_unreferenced_vertices()
    return mesh


def cap_holes(mesh: trimesh.Trimesh) -> int:
    """Close every hole whose rim is a simple loop of boundary edges with a fan of triangles about
    the rim's centroid (an open bottle neck, a cut-off base), in place; returns the holes capped
    (0, and the mesh unchanged, where a rim is not a simple loop)."""
    faces = np.asarray(mesh.faces)
    edges = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)  # directed, as the faces wind
    _, inverse, counts = np.unique(np.sort(edges, axis=1), axis=0, return_inverse=True, return_counts=True)
    boundary = edges[counts[inverse.reshape(-1)] == 1]
    nxt: dict[int, int] = {}
    for a, b in boundary.tolist():
        if a in nxt:  # two rims meet at a vertex: not a simple loop
            return 0
        nxt[a] = b
    loops, seen = [], set()
    for start in nxt:
        if start in seen:
            continue
        loop, v = [start], nxt[start]
        seen.add(start)
        while v != start:
            if v in seen or v not in nxt:
                return 0
            loop.append(v)
            seen.add(v)
            v = nxt[v]
        loops.append(loop)
    verts, new_faces = [np.asarray(mesh.vertices)], [faces]
    for k, loop in enumerate(loops):
        centre = len(mesh.vertices) + k
        verts.append(np.asarray(mesh.vertices)[loop].mean(axis=0, keepdims=True))
        # the cap runs each rim edge the other way round, as a neighbouring face would
        new_faces.append(np.array([[b, a, centre] for a, b in zip(loop, loop[1:] + loop[:1])]))
    mesh.vertices, mesh.faces = np.vstack(verts), np.vstack(new_faces)
    return len(loops)


def repair_mesh(mesh: trimesh.Trimesh) -> list[str]:
    """Close holes (trimesh's fill for small ones, :func:`cap_holes` for simple rims) and make the
    winding consistent and outward, in place; returns notes of what was done (empty if nothing)."""
    notes = []
    if not mesh.is_watertight:
        trimesh.repair.fill_holes(mesh)
        if mesh.is_watertight:
            notes.append("holes filled")
    if not mesh.is_watertight:
        before = (mesh.vertices.copy(), mesh.faces.copy())
        capped = cap_holes(mesh)
        if capped and mesh.is_watertight:
            notes.append(f"{capped} hole{'s' if capped > 1 else ''} capped")
        elif capped:
            mesh.vertices, mesh.faces = before
    if mesh.is_watertight:
        if not mesh.is_winding_consistent or mesh.volume < 0:
            trimesh.repair.fix_normals(mesh)
            notes.append("normals fixed")
    return notes


def check_thickness(mesh: trimesh.Trimesh, min_ratio: float = MIN_THICKNESS) -> None:
    """Raise :class:`BadMeshError` for a sheet: thinnest extent of the oriented bounding box below
    ``min_ratio`` of the largest."""
    extents = np.sort(np.asarray(mesh.bounding_box_oriented.primitive.extents))
    if extents[0] < min_ratio * extents[-1]:
        raise BadMeshError(f"too thin (its thinnest extent is {extents[0] / extents[-1]:.1%} of its largest; "
                           f"below {min_ratio:.0%} a sheet cannot be picked up from a table)")  # fmt: skip


def build_object(path: str | Path, name: str, category: str, seed: int,
                 config: MeshBuildConfig | None = None) -> tuple[ObjectRecord, list[str]]:  # fmt: skip
    """One mesh file as an object at unit scale, and notes on what was repaired.

    Raises:
        BadMeshError: why the file cannot become an object.
    """
    config = config or MeshBuildConfig()
    mesh = read_mesh(path)
    notes = repair_mesh(mesh)
    check_mesh(mesh, require_watertight=False)
    mesh = normalise(mesh)
    check_thickness(mesh)
    pieces = mesh.split(only_watertight=False) if mesh.body_count > 1 else []
    if len(pieces) > 1 and all(is_nearly_convex(p) for p in pieces):  # a file of convex parts (a decomposition)
        notes.append(f"{len(pieces)} convex pieces kept as its parts")
        return make_record(name, category, [p.convex_hull for p in pieces][: config.max_parts * 4], seed), notes
    preprocess = "auto"
    if not mesh.is_watertight:
        preprocess = "on"  # CoACD remeshes it into a manifold before decomposing: a closed volume
        notes.append("open or non-manifold after repair: closed by CoACD's manifold preprocessing")
    try:
        parts = convex_parts(mesh, threshold=config.coacd_threshold, max_parts=config.max_parts, preprocess=preprocess)
    except BadMeshError:
        raise
    except Exception as err:  # noqa: BLE001 (CoACD's own failures)
        raise BadMeshError(f"convex decomposition failed ({type(err).__name__}: {err})") from err
    if not parts:
        raise BadMeshError("open after repair: the decomposition found no volume")
    return make_record(name, category, parts, seed), notes


# --------------------------------------------------------------------------- in parallel, capped
def _child(fn: Callable, args: tuple, conn) -> None:
    try:
        conn.send(("ok", fn(*args)))
    except BadMeshError as err:
        conn.send(("bad", str(err)))
    except Exception as err:  # noqa: BLE001 (reported as the file's reason, not a crash of the build)
        conn.send(("bad", f"failed ({type(err).__name__}: {err})"))
    finally:
        conn.close()


def map_capped(fn: Callable, jobs: Sequence[tuple], workers: int, timeout_s: float, desc: str = "",
               progress: bool = True) -> list[tuple[str, object]]:  # fmt: skip
    """``fn(*job)`` for every job in up to ``workers`` processes, each killed after ``timeout_s``
    seconds; returns ``("ok", value, seconds)`` or ``("bad", reason, seconds)`` per job, in order.

    The processes fork from a forkserver that has imported this module (so a job pays no imports),
    never from the caller: a child forked from a process whose native thread pools are live (manifold3d's
    after a mesh boolean) can deadlock on a lock held by a thread that fork did not copy. ``fn`` must be
    picklable (a module-level function); the server keeps the environment it started with."""
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload([__name__])
    results: list = [None] * len(jobs)
    pending, running = list(range(len(jobs))), {}
    with tqdm(total=len(jobs), desc=desc, unit="mesh", disable=not progress, leave=False) as bar:
        while pending or running:
            while pending and len(running) < workers:
                i = pending.pop(0)
                recv, send = ctx.Pipe(duplex=False)
                proc = ctx.Process(target=_child, args=(fn, jobs[i], send), daemon=True)
                proc.start()
                send.close()
                running[i] = (proc, recv, time.monotonic())
            ready = multiprocessing.connection.wait([r for _, r, _ in running.values()], timeout=0.2)
            for i, (proc, recv, start) in list(running.items()):
                seconds = time.monotonic() - start
                if recv in ready:
                    try:
                        results[i] = (*recv.recv(), seconds)
                    except EOFError:  # the process died without a word (a crash in native code)
                        proc.join()
                        results[i] = ("bad", f"the build process died (exit code {proc.exitcode})", seconds)
                elif seconds > timeout_s:
                    proc.kill()
                    results[i] = ("bad", f"took longer than the {timeout_s:g} s cap (MeshBuildConfig.timeout_s)",
                                  seconds)  # fmt: skip
                else:
                    continue
                proc.join()
                recv.close()
                del running[i]
                bar.update()
    return results


# --------------------------------------------------------------------------- a folder
def _mesh_files(root: Path) -> tuple[list[tuple[Path, str]], bool]:
    """``(file, split)`` pairs of ``root/<category>/<file>`` or ``root/<split>/<category>/<file>``."""
    subdirs = {p.name for p in root.iterdir() if p.is_dir()}
    by_split = bool(subdirs) and subdirs <= set(SPLITS)
    if by_split:
        files = [(p, split) for split in SPLITS if split in subdirs for p in sorted((root / split).glob("*/*"))]
    else:
        files = [(p, None) for p in sorted(root.glob("*/*"))]
    return [(p, s) for p, s in files if p.is_file() and p.suffix.lower() in MESH_SUFFIXES], by_split


def load_mesh_folder(root: str | Path, scales: Sequence[float] = (0.06, 0.08, 0.10), split: str = "train",
                     seed: int = 0, config: MeshBuildConfig | None = None,
                     progress: bool = True) -> TaskSet:  # fmt: skip
    """Real meshes from ``root/<category>/<file>`` (every task in ``split``) or, where ``root``'s
    sub-folders are split names, ``root/<split>/<category>/<file>``, in any format trimesh reads.

    Each mesh is read with a geometry-only vertex merge, repaired, checked, normalised into the unit
    sphere, and kept as its convex hull if nearly convex, otherwise decomposed with CoACD (cached);
    an open mesh goes through CoACD's manifold preprocessing. Meshes are built in parallel
    (``config.workers``), each within ``config.timeout_s``. A file that cannot become an object is
    skipped with a warning naming it and the reason; ``meta["skipped"]`` lists ``(file, reason)``
    and ``meta["repaired"]`` ``(file, what was done)``, files relative to ``root``.

    Args:
        root: the folder.
        scales: the scales at which every object becomes a task.
        split: split of every task (for the flat layout).
        seed: seed of the point-cloud sampling.
        config: CoACD settings, per-mesh time cap, workers.
        progress: a progress bar.
    """
    root = Path(root)
    config = config or MeshBuildConfig()
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    if not root.is_dir():
        raise FileNotFoundError(f"mesh folder {root} does not exist")
    if not scales or any(not s > 0 for s in scales):
        raise ValueError(f"scales must be positive numbers, got {list(scales)}")
    files, by_split = _mesh_files(root)
    if not files:
        layout = f"{root}/<split>/<category>/" if by_split else f"{root}/<category>/"
        raise FileNotFoundError(f"no mesh files ({', '.join(MESH_SUFFIXES)}) in {layout}")
    names = [f"{p.parent.name}/{p.stem}" for p, _ in files]
    seen: dict[str, int] = {}
    for k, n in enumerate(names):  # the same stem twice in a category (two formats, two splits)
        seen[n] = seen.get(n, 0) + 1
        if seen[n] > 1:
            names[k] = f"{n}~{seen[n]}"
    jobs = [(str(p), names[k], p.parent.name, seed + k, config) for k, (p, _) in enumerate(files)]
    workers = config.workers or os.cpu_count() or 1
    t0 = time.perf_counter()
    # a file that ran past the cap before is not tried again under the same or a smaller cap
    slow_path = cache_dir() / "mesh-timeouts.json"
    slow = json.loads(slow_path.read_text()) if slow_path.is_file() else {}
    keys = [hashlib.sha256(p.read_bytes() + repr((config.coacd_threshold, config.max_parts)).encode()).hexdigest()[:24]
            for p, _ in files]  # fmt: skip
    todo = [k for k, key in enumerate(keys) if slow.get(key, 0) < config.timeout_s]
    results = [("bad", f"took longer than the {slow.get(key, 0):g} s cap in an earlier build (raise "
                       f"MeshBuildConfig.timeout_s to try again)", 0.0) for key in keys]  # fmt: skip
    for k, res in zip(todo, map_capped(build_object, [jobs[k] for k in todo], workers, config.timeout_s,
                                       desc="building meshes", progress=progress)):  # fmt: skip
        results[k] = res
        if res[0] == "bad" and res[1].startswith("took longer than"):
            slow[keys[k]] = config.timeout_s
    if slow:
        slow_path.parent.mkdir(parents=True, exist_ok=True)
        slow_path.write_text(json.dumps(slow))
    objects, splits, skipped, repaired, times = [], [], [], [], {}
    for (path, file_split), (status, value, secs) in zip(files, results):
        rel = path.relative_to(root).as_posix()
        times[rel] = round(secs, 2)
        if status == "ok":
            record, notes = value
            objects.append(record)
            splits.append(file_split or split)
            if notes:
                logger.info("%s: %s", path, "; ".join(notes))
                repaired.append((rel, "; ".join(notes)))
        else:
            logger.warning("skipping %s: %s", path, value)
            skipped.append((rel, value))
    seconds = time.perf_counter() - t0
    logger.info("built %d of %d meshes from %s in %.1f s (%d skipped, %d repaired)", len(objects), len(files), root,
                seconds, len(skipped), len(repaired))  # fmt: skip
    if not objects:
        raise ValueError(f"no usable mesh in {root}: all {len(files)} files were skipped "
                         f"(first: {skipped[0][0]}: {skipped[0][1]})")  # fmt: skip
    rows = [(i, float(s), splits[i]) for i in range(len(objects)) for s in scales]
    obj, scale, task_split = zip(*rows)
    slowest = max(times, key=times.get)
    meta = {"source": "folder", "root": str(root), "files": len(files), "skipped": skipped, "repaired": repaired,
            "build_s": round(seconds, 2), "workers": workers, "slowest": [slowest, times[slowest]],
            "file_s": times}  # fmt: skip
    return TaskSet(objects, obj, scale, task_split, meta)


# --------------------------------------------------------------------------- UniDexGrasp
#: Split file of the UniDexGrasp layout -> our split name.
UNIDEXGRASP_SPLITS = {
    "train_set.yaml": "train",
    "test_set_seen_cat.yaml": "unseen_object",
    "test_set_unseen_cat.yaml": "unseen_category",
}
_SPLIT_LINE = re.compile(r"""['"]?([^'":\s]+)['"]?\s*:\s*\[([^\]]*)\]""")


def parse_unidexgrasp_split(path: str | Path) -> dict[str, list[float]]:
    """``code -> [scales]`` from a UniDexGrasp split file, merging repeated codes.

    Each line reads ``'code':[scale],``; the same code appears on several lines, one per
    scale, so loading the file as one YAML mapping would keep only the last (method.md 4.1).
    """
    out: dict[str, list[float]] = {}
    for line in Path(path).read_text().splitlines():
        m = _SPLIT_LINE.search(line)
        if not m:
            continue
        scales = [float(x) for x in m.group(2).split(",") if x.strip()]
        merged = out.setdefault(m.group(1), [])
        merged.extend(s for s in scales if s not in merged)
    return out


def _category_of(code: str) -> str:
    """``sem/Car-669043...`` -> ``car``; ``core/bottle-b13f...`` -> ``bottle``."""
    return code.split("/")[-1].split("-")[0].lower()


def load_unidexgrasp(root: str | Path, splits: Sequence[str] | None = None, seed: int = 0) -> TaskSet:
    """Tasks from the UniDexGrasp / DexGraspNet layout.

    ``root/meshdatav3_scaled/<code>/coacd/decomposed_<sss>.obj`` (CoACD parts at scale
    ``sss/100``) and the split files ``train_set.yaml``, ``test_set_seen_cat.yaml``,
    ``test_set_unseen_cat.yaml`` (in ``root`` or ``root/cfg``). One object per code; its
    scales become tasks. Parts are read from the largest available scale file and kept at
    unit scale, so the per-scale files must be scaled copies of each other, as they are.
    """
    root = Path(root)
    cfg = root / "cfg" if (root / "cfg").is_dir() else root
    wanted = splits or list(UNIDEXGRASP_SPLITS.values())
    objects: list[ObjectRecord] = []
    index: dict[str, int] = {}
    rows, skipped = [], []
    for fname, split in UNIDEXGRASP_SPLITS.items():
        if split not in wanted or not (cfg / fname).is_file():
            continue
        for k, (code, scales) in enumerate(parse_unidexgrasp_split(cfg / fname).items()):
            if code not in index:
                folder = root / "meshdatav3_scaled" / code / "coacd"
                try:
                    objects.append(_unidexgrasp_object(code, folder, seed + k))
                except (BadMeshError, FileNotFoundError) as err:
                    logger.warning("skipping %s: %s", code, err)
                    skipped.append((code, str(err)))
                    continue
                index[code] = len(objects) - 1
            rows += [(index[code], s, split) for s in scales]
    if not rows:
        raise FileNotFoundError(f"no usable task under {root} (split files {list(UNIDEXGRASP_SPLITS)})")
    obj, scale, split = zip(*rows)
    return TaskSet(objects, obj, scale, split, {"source": "unidexgrasp", "root": str(root), "skipped": skipped})


def _unidexgrasp_object(code: str, folder: Path, seed: int) -> ObjectRecord:
    files = sorted(folder.glob("decomposed_*.obj"))
    if not files:
        raise FileNotFoundError(f"no decomposed_<sss>.obj in {folder}")
    path = files[-1]
    scale = int(path.stem.split("_")[-1]) / 100.0
    try:
        mesh = trimesh.load(path, force="mesh", process=True)
    except Exception as err:  # noqa: BLE001
        raise BadMeshError(f"{path.name}: unreadable ({type(err).__name__}: {err})") from err
    if not isinstance(mesh, trimesh.Trimesh) or not len(mesh.faces):
        raise BadMeshError(f"{path.name}: no triangles")
    pieces = [p for p in mesh.split(only_watertight=False) if len(p.faces) >= 4]
    if not pieces:
        raise BadMeshError(f"{path.name}: no convex piece")
    parts = normalise_parts([trimesh.convex.convex_hull(p.vertices / scale) for p in pieces])
    return make_record(code, _category_of(code), parts, seed)


# --------------------------------------------------------------------------- the recipes' one path
def load_objects(objects: str, *, benchmark_preset: str = "small", scales: Sequence[float] = (0.06, 0.08, 0.10),
                 seed: int = 0, config: MeshBuildConfig | None = None) -> TaskSet:  # fmt: skip
    """The task set an ``objects`` setting names (every recipe's one path to its objects).

    Args:
        objects: ``"procedural"`` (the ``benchmark_preset`` benchmark), a folder of meshes
            (:func:`load_mesh_folder`, at ``scales``) or a UniDexGrasp root (:func:`load_unidexgrasp`).
        benchmark_preset: the procedural benchmark's size.
        scales: the scales of a mesh folder's tasks.
        seed: benchmark seed.
        config: how a folder's meshes are built.
    """
    kind = objects_kind(objects)
    if kind == "builtin":
        raise ValueError("objects='builtin' names single tasks, not a task set (objects.builtin.builtin_task)")
    if kind == "procedural":
        return procedural_benchmark(benchmark_preset, seed=seed)
    path = Path(objects).expanduser()
    if kind == "unidexgrasp":
        return load_unidexgrasp(path, seed=seed)
    return load_mesh_folder(path, scales=scales, seed=seed, config=config)
