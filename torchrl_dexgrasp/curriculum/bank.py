"""The task bank: tasks at the paper's level (object, scale, resting pose, yaw) with the geometry
latent z = E(P_0) of each, what the curriculum and the clustering are computed on (method.md 5.4).

A bank entry's P_0 is the task's cached surface cloud, scaled and rotated by the spawn orientation
(:func:`~torchrl_dexgrasp.envs.grasp.initial_quat`), exactly what
:class:`~torchrl_dexgrasp.transforms.ObjectPointCloud` writes at a reset to that entry, so z here is
the z the policy sees in its state.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from torchrl_dexgrasp.envs.grasp import PoseTaskSampler, TaskDraw, initial_quat, register_task_sampler
from torchrl_dexgrasp.objects.meshes import cache_dir
from torchrl_dexgrasp.objects.tasks import Task, quat_to_mat
from torchrl_dexgrasp.transforms.geometry import size_feature
from torchrl_dexgrasp.utils.files import atomic_savez

logger = logging.getLogger(__name__)


def env_groups(num_envs: int, groups: int) -> np.ndarray:
    """``[num_envs]`` the group of each env when a batch is split into ``groups`` contiguous equal
    blocks (env ``i`` in group ``i * groups // num_envs``)."""
    return np.arange(num_envs) * groups // num_envs


@register_task_sampler
class GroupedPoseSampler:
    """Pose-level tasks per env group: env ``i`` of group ``g = env_groups(num_envs, G)[i]`` draws
    uniformly from the triples ``offsets[g]:offsets[g + 1]`` (:meth:`TaskBank.grouped_sampler`)."""

    def __init__(self, tasks: np.ndarray, poses: np.ndarray, yaws: np.ndarray, offsets: np.ndarray, num_envs: int):
        self.tasks, self.poses = np.asarray(tasks, np.int64), np.asarray(poses, np.int64)
        self.yaws, self.offsets = np.asarray(yaws, np.float64), np.asarray(offsets, np.int64)
        self.group = env_groups(int(num_envs), len(self.offsets) - 1)

    def __call__(self, env_ids: np.ndarray, generators: Sequence[np.random.Generator]) -> TaskDraw:
        if len(env_ids) and int(np.max(env_ids)) >= len(self.group):
            raise ValueError(f"the grouped sampler was made for {len(self.group)} envs, got env {int(np.max(env_ids))}")
        lo, hi = self.offsets[self.group[env_ids]], self.offsets[self.group[env_ids] + 1]
        pick = np.array([lo[j] + generators[i].integers(hi[j] - lo[j]) for j, i in enumerate(env_ids)], np.int64)
        return TaskDraw(self.tasks[pick], self.poses[pick], self.yaws[pick])


def object_frame_cloud(task: Task) -> np.ndarray:
    """``[1024, 3]`` the task's surface cloud in the object frame, metres (``task.point_cloud`` is
    given in the first resting pose)."""
    if task.point_cloud is None:
        raise ValueError(f"task {task.name!r} has no point cloud; build tasks from a TaskSet")
    return task.point_cloud.astype(np.float64) @ quat_to_mat(np.asarray(task.rest_quats[0], np.float64))


def initial_cloud(task: Task, pose: int, yaw: float) -> np.ndarray:
    """P_0 of ``task`` spawned in resting pose ``pose`` turned by ``yaw``: ``[1024, 3]`` float32."""
    rot = quat_to_mat(initial_quat(task.rest_quats[pose], yaw))
    return (object_frame_cloud(task) @ rot.T).astype(np.float32)


@dataclasses.dataclass
class TaskBank:
    """``M`` tasks at the paper's level and their latents.

    Args:
        task: ``[M]`` task ids (into the task list the env is built with).
        pose: ``[M]`` resting-pose indices.
        yaw: ``[M]`` yaw angles, radians.
        z: ``[M, D]`` float32 latents (with the size appended where the bank was built so).
        category: ``[M]`` object categories.
        object_id: ``[M]`` object names.
        meta: how the bank was built (encoder, seed, sizes).
    """

    task: np.ndarray
    pose: np.ndarray
    yaw: np.ndarray
    z: np.ndarray
    category: np.ndarray
    object_id: np.ndarray
    meta: dict = dataclasses.field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.task)

    def sampler(self, entries: Sequence[int] | None = None, mode: str = "uniform") -> PoseTaskSampler:
        """A task sampler over ``entries`` (all if None): each reset draws one of them."""
        idx = np.arange(len(self)) if entries is None else np.asarray(entries, np.int64)
        return PoseTaskSampler(self.task[idx], self.pose[idx], self.yaw[idx], mode=mode)

    def grouped_sampler(self, groups: Sequence[Sequence[int]], num_envs: int) -> GroupedPoseSampler:
        """A sampler giving env group ``g`` (:func:`env_groups`) the entries ``groups[g]``: the K
        specialists trained at once, each on its cluster's share of the env batch."""
        if num_envs % len(groups):
            raise ValueError(f"{num_envs} envs do not split into {len(groups)} equal groups")
        entries = [np.asarray(g, np.int64) for g in groups]
        if any(not len(e) for e in entries):
            raise ValueError(f"group {[len(e) for e in entries].index(0)} has no bank entry")
        idx = np.concatenate(entries)
        return GroupedPoseSampler(self.task[idx], self.pose[idx], self.yaw[idx],
                                  np.cumsum([0] + [len(e) for e in entries]), num_envs)  # fmt: skip

    def save(self, path: str | Path) -> None:
        atomic_savez(path, task=self.task, pose=self.pose, yaw=self.yaw, z=self.z, category=self.category.astype(str),
                     object_id=self.object_id.astype(str), meta=np.array(json.dumps(self.meta)))  # fmt: skip

    @classmethod
    def load(cls, path: str | Path) -> TaskBank:
        with np.load(path, allow_pickle=False) as d:
            return cls(d["task"], d["pose"], d["yaw"], d["z"], d["category"].astype(object),
                       d["object_id"].astype(object), json.loads(str(d["meta"])))  # fmt: skip


def draw_entries(tasks: Sequence[Task], num_samples: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``num_samples`` (task, pose, yaw): tasks in turn (every task ``num_samples // T`` or one more
    times), each pose drawn by the task's ``rest_probs``, each yaw uniform, as a reset draws them."""
    if num_samples < len(tasks):
        raise ValueError(f"num_samples ({num_samples}) must be >= the number of tasks ({len(tasks)})")
    rng = np.random.default_rng(seed)
    task = np.arange(num_samples) % len(tasks)
    pose = np.empty(num_samples, np.int64)
    for t in range(len(tasks)):
        sel = task == t
        probs = tasks[t].rest_probs
        pose[sel] = rng.choice(len(tasks[t].rest_quats), size=int(sel.sum()), p=probs)
    yaw = rng.uniform(0.0, 2 * np.pi, num_samples)
    return task.astype(np.int64), pose, yaw


@torch.no_grad()
def encode_entries(tasks: Sequence[Task], task: np.ndarray, pose: np.ndarray, yaw: np.ndarray, encoder: nn.Module,
                   append_scale: bool = True, batch: int = 256, progress: bool = True) -> np.ndarray:  # fmt: skip
    """``[M, D]`` z = E(P_0) of every entry (and the size feature of
    :class:`~torchrl_dexgrasp.transforms.GeometryFeature`), in batches."""
    encoder = encoder.eval()
    out = []
    for start in tqdm(range(0, len(task), batch), desc="encoding the task bank", unit="batch", disable=not progress,
                      leave=False):  # fmt: skip
        ids = range(start, min(start + batch, len(task)))
        clouds = torch.from_numpy(np.stack([initial_cloud(tasks[task[i]], int(pose[i]), float(yaw[i])) for i in ids]))
        z = encoder(clouds)
        if append_scale:
            z = torch.cat([z, size_feature(clouds)], dim=-1)
        out.append(z.float().numpy())
    return np.concatenate(out)


def _encoder_digest(encoder: nn.Module) -> str:
    h = hashlib.sha256()
    for k, v in sorted(encoder.state_dict().items()):
        h.update(k.encode())
        h.update(v.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


def build_bank(tasks: Sequence[Task], encoder: nn.Module, num_samples: int, seed: int = 0, *,
               append_scale: bool = True, cache: bool = True, progress: bool = True) -> TaskBank:  # fmt: skip
    """Draw ``num_samples`` entries over ``tasks``, encode each P_0, cache the bank on disk.

    Cached under :func:`~torchrl_dexgrasp.objects.meshes.cache_dir` by the task names, the
    encoder's weights, ``num_samples``, ``seed`` and ``append_scale``.
    """
    tasks = list(tasks)
    key = hashlib.sha256(json.dumps([[t.name for t in tasks], _encoder_digest(encoder), num_samples, seed,
                                     append_scale]).encode()).hexdigest()[:16]  # fmt: skip
    path = cache_dir() / "banks" / f"bank-{key}.npz"
    if cache and path.is_file():
        return TaskBank.load(path)
    task, pose, yaw = draw_entries(tasks, num_samples, seed)
    z = encode_entries(tasks, task, pose, yaw, encoder, append_scale=append_scale, progress=progress)
    bank = TaskBank(task, pose, yaw, z, np.array([tasks[t].category for t in task], dtype=object),
                    np.array([tasks[t].object_id or tasks[t].name for t in task], dtype=object),
                    {"num_samples": num_samples, "seed": seed, "tasks": len(tasks), "append_scale": append_scale,
                     "encoder": _encoder_digest(encoder)})  # fmt: skip
    if cache:
        bank.save(path)
    return bank
