"""GeoClustering with online routing (method.md 5.5), and the random and category clusterings of the
paper's Table F ablation."""

from __future__ import annotations

import numpy as np

from torchrl_dexgrasp.configs.stages import KINDS
from torchrl_dexgrasp.curriculum.geo import kmeans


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
        if kind not in KINDS:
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
            self.centres, labels = kmeans(np.asarray(z, np.float64), self.n, self.seed)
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


def latent_router(clustering: Clustering, obs_key: str = "observation", latent_dims: int | None = None):
    """``batch -> [B]`` cluster of every sample, read online from the latent in its observation (the
    paper's routing of a newly sampled task): the last ``latent_dims`` entries of ``batch[obs_key]``
    (``z`` and the size, as :func:`~torchrl_dexgrasp.modules.specs.latent_state_observation` appends
    them; by default as many as the clustering's centres have), routed to the nearest centre. For
    :class:`~torchrl_dexgrasp.algorithms.Distillation` ``route``."""
    import torch

    if clustering.kind != "geo" or clustering.centres is None:
        raise ValueError("latent routing needs a fitted geo clustering (random and category clusterings route by name)")
    dims = clustering.centres.shape[1] if latent_dims is None else int(latent_dims)
    centres = torch.as_tensor(clustering.centres, dtype=torch.float32)

    def route(batch) -> torch.Tensor:
        z = batch[obs_key][..., -dims:].reshape(-1, dims).float()
        return torch.cdist(z, centres.to(z.device)).argmin(dim=1)

    return route


def task_router(clustering: Clustering, task_object: np.ndarray, task_category: np.ndarray,
                key=("info", "task_id")):  # fmt: skip
    """``batch -> [B]`` cluster of every sample by its task (``batch[key]``, the env's task id): the
    group of the task's object (``random``) or category (``category``), for the clusterings whose
    groups are named, not placed in the latent (the paper's Table F). ``task_object[t]`` and
    ``task_category[t]`` name task ``t``'s object and category."""
    import torch

    if clustering.kind == "geo":
        raise ValueError("a geo clustering routes by the latent (latent_router)")
    table = torch.as_tensor(clustering.route(None, np.asarray(task_category), np.asarray(task_object)))

    def route(batch) -> torch.Tensor:
        task = batch[key].reshape(-1)
        return table.to(task.device)[task]

    return route
