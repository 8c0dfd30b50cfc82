"""GeoCurriculum (supplementary Algorithm 2) on the latents of a
:class:`~torchrl_dexgrasp.curriculum.bank.TaskBank`.

k-means is scikit-learn's (``KMeans``, k-means++ initialisation, fixed seed); what is ours is the
hierarchy: each cluster split into sub-clusters, the task nearest each sub-centre picked.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def nearest(points: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """``[C]`` index of the point nearest each centre (the lowest index on a tie)."""
    d = ((centres[:, None, :] - points[None, :, :]) ** 2).sum(-1)
    return d.argmin(axis=1)


def kmeans(z: np.ndarray, k: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``(centres [k, D], labels [M])``; ``k >= M`` gives every point its own cluster."""
    if k >= len(z):
        return z.copy(), np.arange(len(z))
    from sklearn.cluster import KMeans  # here: scikit-learn costs ~1 s of every recipe's start-up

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
            centres, labels = kmeans(z[members], split, seed + 1000 * level + c)
            for k in range(len(centres)):
                sub = members[labels == k]
                if len(sub):
                    picks.append(sub[nearest(z[sub], centres[k : k + 1])[0]])
                    children.append(sub)
        levels.append(np.asarray(picks, np.int64))
        clusters = children
    return levels
