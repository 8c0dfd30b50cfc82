"""A small built-in object set (box, cylinder, sphere, capsule, ellipsoid) as convex meshes.

Each mesh is normalised as in the reference dataset: centred on its bounding box and scaled
so that its farthest vertex lies on the unit sphere, then multiplied by the task scale ``s``,
so ``s`` is the bounding radius in metres (method.md 1.5).
"""

from __future__ import annotations

import numpy as np
import trimesh

from torchrl_dexgrasp.objects.meshes import normalise, surface_cloud
from torchrl_dexgrasp.objects.tasks import Task


def _quat_about(axis: str, angle: float) -> tuple[float, float, float, float]:
    vec = {"x": (1, 0, 0), "y": (0, 1, 0), "z": (0, 0, 1)}[axis]
    s = np.sin(angle / 2)
    return (float(np.cos(angle / 2)), vec[0] * s, vec[1] * s, vec[2] * s)


_IDENTITY = (1.0, 0.0, 0.0, 0.0)


def _builtin_meshes() -> dict[str, tuple[trimesh.Trimesh, tuple[tuple[float, ...], ...]]]:
    """Unit-sphere meshes and their resting orientations (w, x, y, z quaternions)."""
    lying = _quat_about("x", np.pi / 2)
    return {
        "box": (trimesh.creation.box((1.0, 0.8, 0.6)), (_IDENTITY, lying, _quat_about("y", np.pi / 2))),
        "cube": (trimesh.creation.box((1.0, 1.0, 1.0)), (_IDENTITY,)),
        "cylinder": (trimesh.creation.cylinder(radius=0.35, height=1.0, sections=32), (_IDENTITY, lying)),
        "sphere": (trimesh.creation.icosphere(subdivisions=2), (_IDENTITY,)),
        "capsule": (trimesh.creation.capsule(height=0.8, radius=0.3, count=(16, 16)), (lying,)),
        "ellipsoid": (_ellipsoid((1.0, 0.7, 0.5)), (_IDENTITY,)),
    }


def _ellipsoid(radii: tuple[float, float, float]) -> trimesh.Trimesh:
    mesh = trimesh.creation.icosphere(subdivisions=2)
    mesh.apply_scale(radii)
    return mesh


BUILTIN_NAMES: tuple[str, ...] = tuple(_builtin_meshes())


def builtin_task(category: str, scale: float = 0.10) -> Task:
    """The built-in object ``category`` at bounding radius ``scale`` metres."""
    meshes = _builtin_meshes()
    if category not in meshes:
        raise ValueError(f"unknown built-in object {category!r}; choose from {sorted(meshes)}")
    if not 0.01 <= scale <= 0.5:
        raise ValueError(f"scale must be a bounding radius in metres in [0.01, 0.5], got {scale}")
    mesh, quats = meshes[category]
    mesh = normalise(mesh)
    mesh.apply_scale(scale)
    parts = ((np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int32)),)
    quats = np.asarray(quats, np.float64)
    rest = trimesh.transformations.quaternion_matrix(quats[0])[:3, :3]
    cloud = (surface_cloud(mesh, seed=0) @ rest.T.astype(np.float32)).astype(np.float32)  # P_0 in the first pose
    return Task(f"{category}@{scale:.2f}", category, float(scale), parts, quats, object_id=category,
                point_cloud=cloud)


def builtin_tasks(categories: tuple[str, ...] = BUILTIN_NAMES, scale: float = 0.10) -> list[Task]:
    """Every built-in category at one scale."""
    return [builtin_task(c, scale) for c in categories]
