"""UniDexGrasp's object curriculum (OCL, method.md 5.4 end) on the latents of a task bank."""

from __future__ import annotations

import numpy as np

from torchrl_dexgrasp.curriculum.geo import kmeans, nearest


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
    centres, _ = kmeans(means, min(representative, len(cats)), seed)
    chosen = {cat, *cats[nearest(means, centres)].tolist()}
    return [np.flatnonzero(object_id == obj), np.flatnonzero(category == cat),
            np.flatnonzero(np.isin(category, sorted(chosen)))]  # fmt: skip
