"""GeoCurriculum (supplementary Algorithm 2), UniDexGrasp's object curriculum, and GeoClustering with
online routing (method.md 5.4-5.5), on the latents of a :class:`~torchrl_dexgrasp.curriculum.bank.TaskBank`.

k-means is scikit-learn's (``KMeans``, k-means++ initialisation, fixed seed); what is ours is the
hierarchy (each cluster split into sub-clusters, the task nearest each sub-centre picked), the
category-level curriculum and the routing.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from sklearn.cluster import KMeans


def nearest(points: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """``[C]`` index of the point nearest each centre (the lowest index on a tie)."""
    d = ((centres[:, None, :] - points[None, :, :]) ** 2).sum(-1)
    return d.argmin(axis=1)


def _kmeans(z: np.ndarray, k: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``(centres [k, D], labels [M])``; ``k >= M`` gives every point its own cluster."""
    if k >= len(z):
        return z.copy(), np.arange(len(z))
    km = KMeans(n_clusters=k, n_init=3, random_state=seed).fit(z)
    return km.cluster_centers_, km.labels_


def geo_levels(z: np.ndarray, sizes: Sequence[int], seed: int = 0) -> list[np.ndarray]:
    """The GeoCurriculum's task subsets, one per level, as indices into ``z``'s rows.

    Level 0 is the single task nearest the centre (mean) of the feature space. Level ``l`` splits
    every cluster of level ``l - 1`` into ``round(sizes[l] / sizes[l - 1])`` sub-clusters by
    k-means and takes the task nearest each sub-centre, so a level has about ``sizes[l]`` tasks
    spread over the whole space; each level contains the previous one's tasks' neighbourhoods, not
    necessarily the tasks themselves. The stage after the last level trains on all tasks.

    Args:
        z: ``[M, D]`` latents.
        sizes: the levels' sizes, starting with 1 (the paper: 1, 300, 900; then all).
        seed: k-means seed.
    """
    sizes = [int(s) for s in sizes]
    if not sizes or sizes[0] != 1 or any(b < a for a, b in zip(sizes, sizes[1:])):
        raise ValueError(f"level sizes must start at 1 and not decrease, got {sizes}")
    if sizes[-1] > len(z):
        raise ValueError(f"the last level ({sizes[-1]} tasks) is larger than the bank ({len(z)} tasks)")
    z = np.asarray(z, np.float64)
    levels = [nearest(z, z.mean(axis=0, keepdims=True))]
    clusters = [np.arange(len(z))]  # the members of each cluster of the last level
    for level, size in enumerate(sizes[1:], start=1):
        split = max(1, round(size / sizes[level - 1]))
        picks, children = [], []
        for c, members in enumerate(clusters):
            centres, labels = _kmeans(z[members], split, seed + 1000 * level + c)
            for k in range(len(centres)):
                sub = members[labels == k]
                if len(sub):
                    picks.append(sub[nearest(z[sub], centres[k : k + 1])[0]])
                    children.append(sub)
        levels.append(np.asarray(picks, np.int64))
        clusters = children
    return levels


def object_curriculum_levels(z: np.ndarray, category: np.ndarray, object_id: np.ndarray,
                             representative: int = 3, seed: int = 0) -> list[np.ndarray]:  # fmt: skip
    """UniDexGrasp's object curriculum (OCL) as subsets of bank entries: one object (that of the
    entry nearest the latent centre), then its category, then ``representative`` categories (those
    whose mean latent is nearest each of ``representative`` k-means centres of the category means,
    the first one's always included); the stage after trains on all."""
    z = np.asarray(z, np.float64)
    first = int(nearest(z, z.mean(axis=0, keepdims=True))[0])
    obj, cat = object_id[first], category[first]
    cats = np.array(sorted(set(category.tolist())), dtype=object)
    means = np.stack([z[category == c].mean(axis=0) for c in cats])
    centres, _ = _kmeans(means, min(representative, len(cats)), seed)
    chosen = {cat, *cats[nearest(means, centres)].tolist()}
    return [np.flatnonzero(object_id == obj), np.flatnonzero(category == cat),
            np.flatnonzero(np.isin(category, sorted(chosen)))]  # fmt: skip


class Clustering:
    """A partition of the task space into ``n`` clusters, with online routing of new tasks.

    ``kind="geo"`` (GeoClustering): k-means on z; a task goes to its nearest centre. ``"random"``:
    objects assigned to clusters at random (evenly); ``"category"``: categories split evenly into
    ``n`` groups (the paper's Table F ablations); both route by the task's object / category.

    Args:
        kind: ``"geo"``, ``"random"`` or ``"category"``.
        n: number of clusters (the paper: 20).
        seed: k-means / assignment seed.
    """

    def __init__(self, kind: str = "geo", n: int = 20, seed: int = 0):
        if kind not in ("geo", "random", "category"):
            raise ValueError(f"kind must be 'geo', 'random' or 'category', got {kind!r}")
        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        self.kind, self.n, self.seed = kind, int(n), int(seed)
        self.centres: np.ndarray | None = None
        self.table: dict[str, int] = {}  # object or category -> cluster (random, category)

    def fit(self, z: np.ndarray, category: np.ndarray, object_id: np.ndarray) -> np.ndarray:
        """Fit on a bank's entries; returns each entry's cluster."""
        if self.kind == "geo":
            if len(z) < self.n:
                raise ValueError(f"{self.n} clusters need at least {self.n} tasks, got {len(z)}")
            self.centres, labels = _kmeans(np.asarray(z, np.float64), self.n, self.seed)
            return self.route(z)
        keys = object_id if self.kind == "random" else category
        names = sorted(set(np.asarray(keys).tolist()))
        if len(names) < self.n:
            raise ValueError(f"{self.n} clusters need at least {self.n} {self.kind} groups, got {len(names)}")
        order = np.random.default_rng(self.seed).permutation(len(names)) if self.kind == "random" else range(len(names))
        self.table = {names[i]: k * self.n // len(names) for k, i in enumerate(order)}
        return self.route(z, category, object_id)

    def route(self, z: np.ndarray | None = None, category: np.ndarray | None = None,
              object_id: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
        """The cluster of each task: its nearest centre (``geo``), or its object's / category's group."""
        if self.kind == "geo":
            if self.centres is None:
                raise RuntimeError("fit the clustering before routing")
            z = np.asarray(z, np.float64)
            return ((z[:, None, :] - self.centres[None]) ** 2).sum(-1).argmin(axis=1)
        keys = object_id if self.kind == "random" else category
        missing = sorted(set(np.asarray(keys).tolist()) - set(self.table))
        if missing:
            raise KeyError(f"{self.kind} clustering: {missing[:3]} were not in the tasks it was fitted on")
        return np.array([self.table[k] for k in np.asarray(keys).tolist()], np.int64)

    def state_dict(self) -> dict:
        return {"kind": self.kind, "n": self.n, "seed": self.seed, "centres": self.centres, "table": dict(self.table)}

    @classmethod
    def from_state_dict(cls, state: dict) -> Clustering:
        out = cls(state["kind"], state["n"], state["seed"])
        out.centres = None if state["centres"] is None else np.asarray(state["centres"], np.float64)
        out.table = dict(state["table"])
        return out
