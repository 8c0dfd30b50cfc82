"""Tasks (object, scale, resting poses), task sets with splits, the procedural benchmark and
loaders for real meshes (:mod:`~torchrl_dexgrasp.objects.loaders`).

A :class:`TaskSet` holds objects at unit scale and a table of tasks ``(object, scale, split)``.
The embedded default is :func:`procedural_benchmark`: 28 generated categories, 6 of them held
out, split like the UniDexGrasp++ benchmark (3,200 train pairs, about 140 pairs of unseen
objects of seen categories, about 100 pairs of unseen categories), built in under two minutes on
two cores and cached on disk.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import multiprocessing
import os
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import numpy as np
import trimesh
from tqdm import tqdm

from torchrl_dexgrasp.configs.objects import SPLITS as SPLITS  # re-exported
from torchrl_dexgrasp.objects.generate import CATEGORIES, GENERATOR_VERSION, generate
from torchrl_dexgrasp.objects.meshes import (
    ObjectRecord,
    cache_dir,
    make_record,
    pack_parts,
    unpack_parts,
)
from torchrl_dexgrasp.utils.files import atomic_savez

logger = logging.getLogger(__name__)

#: The reference dataset's scales (bounding radius, metres) and how often its train set uses each.
SCALES: tuple[float, ...] = (0.06, 0.08, 0.10, 0.12, 0.15)
SCALE_WEIGHTS: tuple[float, ...] = (1342, 913, 543, 281, 121)
#: Categories never seen in training in the procedural benchmark.
HELD_OUT: tuple[str, ...] = ("mug", "torus", "star", "stool", "lamp", "wedge")

#: Named sizes of the procedural benchmark: (train, unseen-object, unseen-category) pairs.
PRESETS: dict[str, tuple[int, int, int]] = {
    "default": (3200, 140, 100),
    "small": (300, 40, 30),  # CPU experiments
    "tiny": (30, 8, 6),  # tests
    "compare": (64, 24, 24),  # every comparison of methods on 2 cores (docs/objects.md)
}
#: Presets restricted to some categories and scales: preset -> (train categories, held-out
#: categories, scales). The others use every category and scale.
RESTRICTED: dict[str, tuple[tuple[str, ...], tuple[str, ...], tuple[float, ...]]] = {
    "compare": (("box", "cylinder", "sphere", "bottle", "cup", "cross", "hammer", "rock"),
                ("mug", "torus", "wedge", "star"), (0.06, 0.08, 0.10)),
}


@dataclasses.dataclass(frozen=True)
class Task:
    """A grasping task: an object at a scale, with its pool of resting orientations.

    Args:
        name: unique task name, e.g. ``"bottle/0042@0.08"``.
        category: object category.
        scale: bounding radius in metres.
        parts: convex collision parts ``(vertices [V, 3], faces [F, 3])`` in metres.
        rest_quats: ``[P, 4]`` resting orientations (w, x, y, z); each reset draws one and
            adds a uniform random yaw.
        rest_probs: ``[P]`` probability of each (uniform if None).
        object_id: the object's id.
        split: ``"train"``, ``"unseen_object"`` or ``"unseen_category"`` (or None).
        point_cloud: ``[1024, 3]`` surface points of the object in its first resting pose,
            metres, centred on the object origin (P_0 of the paper before the yaw).
    """

    name: str
    category: str
    scale: float
    parts: tuple[tuple[np.ndarray, np.ndarray], ...]
    rest_quats: np.ndarray
    rest_probs: np.ndarray | None = None
    object_id: str | None = None
    split: str | None = None
    point_cloud: np.ndarray | None = None

    def __post_init__(self):
        where = f"task {self.name!r}"
        if not (isinstance(self.scale, (int, float, np.floating)) and np.isfinite(self.scale) and self.scale > 0):
            raise ValueError(f"{where}: scale must be a positive number, got {self.scale!r}")
        if not self.parts:
            raise ValueError(f"{where}: no convex parts")
        quats = np.asarray(self.rest_quats, np.float64)
        if quats.ndim != 2 or quats.shape[1] != 4 or not len(quats) or not np.isfinite(quats).all():
            raise ValueError(f"{where}: rest_quats must be a finite [P, 4] array (w, x, y, z), got shape "
                             f"{list(quats.shape)}")  # fmt: skip
        if not np.allclose(np.linalg.norm(quats, axis=1), 1.0, atol=1e-3):
            raise ValueError(f"{where}: rest_quats must be unit quaternions")
        if self.rest_probs is not None:
            probs = np.asarray(self.rest_probs, np.float64)
            if probs.shape != (len(quats),) or not np.isfinite(probs).all() or (probs < 0).any():
                raise ValueError(f"{where}: rest_probs must be {len(quats)} non-negative numbers (one per pose), "
                                 f"got {probs.tolist()[:6]}")  # fmt: skip
            if abs(probs.sum() - 1.0) > 1e-6:
                raise ValueError(f"{where}: rest_probs sum to {probs.sum():.6g}; they must sum to 1 "
                                 f"(or be None: uniform)")  # fmt: skip


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """The rotation matrix ``[3, 3]`` of a unit quaternion ``(w, x, y, z)`` (MuJoCo's order)."""
    return trimesh.transformations.quaternion_matrix(q)[:3, :3]


class TaskSet:
    """Objects at unit scale and the tasks ``(object, scale, split)`` built on them.

    Args:
        objects: the objects.
        task_object: ``[T]`` object index of each task.
        task_scale: ``[T]`` scale of each task.
        task_split: ``[T]`` split name of each task.
        meta: how the set was made (preset, seed, source), recorded in results.

    Examples:
        >>> ts = procedural_benchmark("tiny", seed=0, cache=False, progress=False)
        >>> sorted(ts.split_sizes())
        ['train', 'unseen_category', 'unseen_object']
        >>> train = ts.split("train")
        >>> len(train) == ts.split_sizes()["train"]
        True
    """

    def __init__(self, objects: Sequence[ObjectRecord], task_object, task_scale, task_split, meta=None):
        self.objects = list(objects)
        self.task_object = np.asarray(task_object, np.int64)
        self.task_scale = np.asarray(task_scale, np.float64)
        self.task_split = np.asarray(task_split, dtype=object)
        self.meta = dict(meta or {})
        if not (len(self.task_object) == len(self.task_scale) == len(self.task_split)):
            raise ValueError("task arrays must have the same length")
        if len(self.task_object) and (self.task_object.min() < 0 or self.task_object.max() >= len(self.objects)):
            raise ValueError("task_object indexes past the objects")

    def __len__(self) -> int:
        return len(self.task_object)

    def __iter__(self) -> Iterator[Task]:
        return (self[i] for i in range(len(self)))

    def __getitem__(self, i: int) -> Task:
        obj = self.objects[int(self.task_object[i])]
        s = float(self.task_scale[i])
        r0 = quat_to_mat(obj.rest_quats[0])
        return Task(
            name=f"{obj.name}@{s:.2f}",
            category=obj.category,
            scale=s,
            parts=tuple((v * s, f) for v, f in obj.parts),
            rest_quats=obj.rest_quats,
            rest_probs=obj.rest_probs,
            object_id=obj.name,
            split=str(self.task_split[i]),
            point_cloud=(obj.cloud @ r0.T.astype(np.float32)) * np.float32(s),
        )

    @property
    def categories(self) -> list[str]:
        """Categories of the tasks, in order of first appearance."""
        return list(dict.fromkeys(self.objects[o].category for o in self.task_object))

    def task_categories(self) -> np.ndarray:
        return np.array([self.objects[o].category for o in self.task_object], dtype=object)

    def split_sizes(self) -> dict[str, int]:
        names, counts = np.unique(self.task_split.astype(str), return_counts=True)
        return dict(zip(names.tolist(), counts.tolist()))

    def subset(self, ids: Sequence[int]) -> TaskSet:
        """The tasks ``ids`` (objects they do not use are dropped)."""
        ids = np.asarray(ids, np.int64)
        used, inverse = np.unique(self.task_object[ids], return_inverse=True)
        return TaskSet([self.objects[i] for i in used], inverse, self.task_scale[ids], self.task_split[ids],
                       {**self.meta, "subset_of": len(self)})  # fmt: skip

    def pick(self, num_tasks: int, num_categories: int | None = None) -> TaskSet:
        """The first ``num_tasks`` tasks, or, with ``num_categories``, the first
        ``num_tasks // num_categories`` tasks of each of the first ``num_categories`` categories
        (all of a category's tasks, with a warning, where it has fewer).
        """
        if num_categories is None:
            return self.subset(range(min(num_tasks, len(self))))
        cats = self.categories
        if num_categories > len(cats):
            raise ValueError(f"asked for {num_categories} categories; this set has {len(cats)}")
        per = num_tasks // num_categories
        if per < 1:
            raise ValueError(f"num_tasks ({num_tasks}) must be >= num_categories ({num_categories})")
        of = self.task_categories()
        ids = []
        for c in cats[:num_categories]:
            mine = np.flatnonzero(of == c)[:per]
            if len(mine) < per:
                logger.warning("category %s has %d tasks, fewer than the %d asked for", c, len(mine), per)
            ids += mine.tolist()
        return self.subset(ids)

    def split(self, name: str) -> TaskSet:
        """The tasks of split ``name``."""
        if name not in set(self.task_split.tolist()):
            raise ValueError(f"no task in split {name!r}; splits: {self.split_sizes()}")
        return self.subset(np.flatnonzero(self.task_split == name))

    def point_clouds(self) -> np.ndarray:
        """``[T, 1024, 3]`` float32: every task's P_0."""
        return np.stack([t.point_cloud for t in self])

    # ------------------------------------------------------------------ persistence
    def save(self, path: Path) -> None:
        """Write the set to one ``.npz`` file, atomically."""
        objs = self.objects
        arrays = {
            **pack_parts([part for o in objs for part in o.parts]),
            "part_offsets": np.cumsum([0] + [len(o.parts) for o in objs]),
            "quats": np.vstack([o.rest_quats for o in objs]),
            "probs": np.concatenate([o.rest_probs for o in objs]),
            "pose_offsets": np.cumsum([0] + [len(o.rest_quats) for o in objs]),
            "clouds": np.stack([o.cloud for o in objs]),
            "task_object": self.task_object,
            "task_scale": self.task_scale,
            "task_split": self.task_split.astype(str),
            "names": np.array([o.name for o in objs]),
            "cats": np.array([o.category for o in objs]),
            "meta": np.array(json.dumps(self.meta)),
        }
        atomic_savez(path, **arrays)

    @classmethod
    def load(cls, path: Path) -> TaskSet:
        with np.load(path, allow_pickle=False) as npz:
            d = dict(npz)  # each read of an npz entry decompresses it again: read each once
        po, qo = d["part_offsets"], d["pose_offsets"]
        quats, probs, clouds = d["quats"], d["probs"], d["clouds"]
        objects = []
        for i, (name, cat) in enumerate(zip(d["names"].tolist(), d["cats"].tolist())):
            parts = unpack_parts(d, po[i], po[i + 1])
            objects.append(ObjectRecord(name, cat, parts, quats[qo[i]:qo[i + 1]], probs[qo[i]:qo[i + 1]], clouds[i]))
        return cls(objects, d["task_object"], d["task_scale"], d["task_split"].astype(object),
                   json.loads(str(d["meta"])))  # fmt: skip


# --------------------------------------------------------------------------- procedural
def _scales_for(rng: np.random.Generator, scales: Sequence[float] = SCALES) -> np.ndarray:
    k = int(rng.choice([1, 2, 3], p=[0.6, 0.3, 0.1]))
    w = np.array([SCALE_WEIGHTS[SCALES.index(s)] for s in scales], float)
    return np.sort(rng.choice(scales, size=k, replace=False, p=w / w.sum()))


def _plan(preset: str, seed: int) -> list[tuple[str, str, int, list[float]]]:
    """(object name, category, object seed, [(scale, split)]) for every object of the benchmark."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose from {sorted(PRESETS)}")
    n_train, n_obj, n_cat = PRESETS[preset]
    seen = [c for c in CATEGORIES if c not in HELD_OUT]
    held_out, scales = list(HELD_OUT), SCALES
    if preset in RESTRICTED:
        seen, held_out, scales = (list(x) for x in RESTRICTED[preset])
    plan = []
    counter = 0
    for split, cats, target in (("train", seen, n_train), ("unseen_object", seen, n_obj),
                                ("unseen_category", held_out, n_cat)):  # fmt: skip
        made = 0
        k = 0
        while made < target:
            cat = cats[k % len(cats)]
            obj_seed = int(np.random.SeedSequence([seed, counter]).generate_state(1)[0])
            chosen = _scales_for(np.random.default_rng(obj_seed), scales)[: target - made]
            plan.append((f"{cat}/{counter:05d}", cat, obj_seed, [(float(s), split) for s in chosen]))
            made += len(chosen)
            counter += 1
            k += 1
    return plan


def _build_object(item: tuple[str, str, int, list]) -> ObjectRecord:
    name, cat, obj_seed, _ = item
    return make_record(name, cat, generate(cat, np.random.default_rng(obj_seed)), obj_seed)


def procedural_benchmark(preset: str = "default", seed: int = 0, *, cache: bool = True, progress: bool = True,
                         workers: int | None = None) -> TaskSet:  # fmt: skip
    """The embedded benchmark: procedural objects, splits, resting poses and point clouds.

    Deterministic from ``(preset, seed)``; cached in :func:`~torchrl_dexgrasp.objects.meshes.cache_dir`
    under a key of the generator version, the preset's sizes and the seed.

    Args:
        preset: ``"default"`` (3,200 / 140 / 100 pairs), ``"small"`` (300 / 40 / 30), ``"tiny"``, or
            ``"compare"`` (64 / 24 / 24 pairs of 8 train and 4 held-out categories at scales 0.06-0.10).
        seed: benchmark seed.
        cache: read and write the on-disk cache.
        progress: show a progress bar while building.
        workers: processes used to build (default: all CPUs).
    """
    plan = _plan(preset, seed)
    restricted = [RESTRICTED[preset]] if preset in RESTRICTED else []  # the others keep their old keys
    key = hashlib.sha256(json.dumps([GENERATOR_VERSION, preset, PRESETS[preset], seed, sorted(CATEGORIES),
                                     HELD_OUT, SCALES, *restricted]).encode()).hexdigest()[:12]  # fmt: skip
    path = cache_dir() / f"procedural-v{GENERATOR_VERSION}-{preset}-seed{seed}-{key}.npz"
    if cache and path.is_file():
        try:
            return TaskSet.load(path)
        except Exception as err:  # a corrupt or foreign file: rebuild
            logger.warning("ignoring unreadable cache %s (%s)", path, err)
    workers = workers or os.cpu_count() or 1
    bar = tqdm(total=len(plan), desc=f"building {preset} benchmark", unit="obj", disable=not progress)
    objects: list[ObjectRecord] = []
    if workers > 1 and len(plan) > 16:
        # a worker that dies (it should not) costs speed, not the build: the rest is built here
        try:
            # spawn, not fork: a child forked from a process whose thread pools already run (manifold3d's
            # booleans of an earlier build, torch) can deadlock on a lock copied held (seen in CI)
            with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
                for rec in pool.map(_build_object, plan, chunksize=16):
                    objects.append(rec)
                    bar.update()
        except (BrokenProcessPool, RuntimeError) as err:
            logger.warning("parallel build failed (%s); building in this process", err)
    for item in plan[len(objects):]:
        objects.append(_build_object(item))
        bar.update()
    bar.close()
    rows = [(i, s, split) for i, item in enumerate(plan) for s, split in item[3]]
    obj, scale, split = zip(*rows)
    meta = {"source": "procedural", "preset": preset, "seed": seed, "generator_version": GENERATOR_VERSION,
            "held_out": list(HELD_OUT)}  # fmt: skip
    ts = TaskSet(objects, obj, scale, split, meta)
    if cache:
        ts.save(path)
    return ts
