"""Per-object processing: validation, convex parts, resting poses and a surface point cloud.

An object is kept at unit scale (its farthest point on the unit sphere); a task multiplies it
by its scale. Everything here is numpy + trimesh (+ manifold3d, fpsample, coacd): no TorchRL,
no MuJoCo.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import os
from pathlib import Path

import fpsample
import numpy as np
import trimesh

from torchrl_dexgrasp.utils.files import atomic_savez

logger = logging.getLogger(__name__)

#: Points of the per-object surface cloud (P_0 of the paper).
CLOUD_POINTS = 1024
#: Resting poses kept per object, as the reference keeps 100 drops.
MAX_POSES = 100
#: Vertices of the hull on which resting poses are computed (speed; the physics settles the rest).
_POSE_HULL_VERTICES = 48


def cache_dir() -> Path:
    """Where built task sets and CoACD decompositions are cached.

    ``$TORCHRL_DEXGRASP_CACHE``, else ``$XDG_CACHE_HOME/torchrl_dexgrasp``, else
    ``~/.cache/torchrl_dexgrasp``.
    """
    env = os.environ.get("TORCHRL_DEXGRASP_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "torchrl_dexgrasp"


@dataclasses.dataclass
class ObjectRecord:
    """One object at unit scale.

    Args:
        name: unique object id, e.g. ``"bottle/0042"``.
        category: its category.
        parts: convex collision parts ``(vertices [V, 3] float64, faces [F, 3] int32)``.
        rest_quats: ``[P, 4]`` resting orientations (w, x, y, z), most probable first.
        rest_probs: ``[P]`` their probabilities (sum 1).
        cloud: ``[1024, 3]`` float32 surface points in the object frame (not posed).
    """

    name: str
    category: str
    parts: list[tuple[np.ndarray, np.ndarray]]
    rest_quats: np.ndarray
    rest_probs: np.ndarray
    cloud: np.ndarray


class BadMeshError(ValueError):
    """A mesh that cannot become a simulated object; the message says why."""


def check_mesh(mesh: trimesh.Trimesh, require_watertight: bool = True) -> None:
    """Raise :class:`BadMeshError` if ``mesh`` is empty, degenerate, absurd or not watertight."""
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0 or len(mesh.vertices) < 4:
        raise BadMeshError("empty mesh (no faces)")
    if not np.isfinite(mesh.vertices).all():
        raise BadMeshError("non-finite vertex coordinates")
    extent = float(np.ptp(mesh.vertices, axis=0).max())
    if not 1e-6 < extent < 1e6:
        raise BadMeshError(f"absurd size (largest extent {extent:.3g} units)")
    if np.linalg.matrix_rank(mesh.vertices - mesh.vertices.mean(axis=0), tol=1e-9 * extent) < 3:
        raise BadMeshError("degenerate mesh (flat or a line: no volume)")
    if require_watertight and not mesh.is_watertight:
        raise BadMeshError("not watertight")
    if mesh.is_watertight and abs(mesh.volume) < 1e-9 * extent**3:
        raise BadMeshError("degenerate mesh (zero volume)")


def normalise_parts(parts: list[trimesh.Trimesh]) -> list[trimesh.Trimesh]:
    """Centre the parts on their joint bounding box and scale them into the unit sphere (copies)."""
    verts = np.vstack([p.vertices for p in parts])
    centre = (verts.min(axis=0) + verts.max(axis=0)) / 2
    radius = float(np.linalg.norm(verts - centre, axis=1).max())
    out = []
    for p in parts:
        q = p.copy()
        q.apply_translation(-centre)
        q.apply_scale(1.0 / radius)
        out.append(q)
    return out


def normalise(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """One mesh centred on its bounding box and scaled into the unit sphere (a copy)."""
    return normalise_parts([mesh])[0]


def pack_parts(parts: list[tuple[np.ndarray, np.ndarray]]) -> dict[str, np.ndarray]:
    """Variable-size parts ``(vertices, faces)`` as four flat arrays (for ``.npz`` files)."""
    return {
        "verts": np.vstack([v for v, _ in parts]),
        "faces": np.vstack([f for _, f in parts]),
        "vert_offsets": np.cumsum([0] + [len(v) for v, _ in parts]),
        "face_offsets": np.cumsum([0] + [len(f) for _, f in parts]),
    }


def unpack_parts(data, start: int = 0, stop: int | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
    """Parts ``start:stop`` of arrays written by :func:`pack_parts` (faces index their own part)."""
    verts, faces, vo, fo = data["verts"], data["faces"], data["vert_offsets"], data["face_offsets"]
    stop = len(vo) - 1 if stop is None else stop
    return [(verts[vo[k]:vo[k + 1]], faces[fo[k]:fo[k + 1]]) for k in range(start, stop)]


def union(parts: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    """Boolean union of convex parts (manifold3d): the object's outer surface."""
    if len(parts) == 1:
        return parts[0]
    return trimesh.boolean.union(parts, engine="manifold")


def resting_poses(surface: trimesh.Trimesh, max_poses: int = MAX_POSES) -> tuple[np.ndarray, np.ndarray]:
    """Stable resting orientations on a plane, most probable first: ``([P, 4] quats, [P] probs)``.

    Computed by ``trimesh.poses.compute_stable_poses`` on the convex hull (subsampled to 48
    vertices for speed), about the true centre of mass of ``surface``.
    """
    hull = surface.convex_hull
    if len(hull.vertices) > _POSE_HULL_VERTICES:
        pts = hull.vertices.astype(np.float32)
        idx = fpsample.bucket_fps_kdline_sampling(pts, _POSE_HULL_VERTICES, h=3, start_idx=0)
        hull = trimesh.convex.convex_hull(hull.vertices[idx])
    com = surface.center_mass if surface.is_watertight else hull.center_mass
    transforms, probs = trimesh.poses.compute_stable_poses(hull, center_mass=com, n_samples=1)
    order = np.argsort(-probs, kind="stable")[:max_poses]
    quats = np.array([trimesh.transformations.quaternion_from_matrix(transforms[i]) for i in order])
    probs = probs[order]
    quats[quats[:, 0] < 0] *= -1  # one sign per rotation
    return quats.astype(np.float64), (probs / probs.sum()).astype(np.float64)


def surface_cloud(surface: trimesh.Trimesh, seed: int, n: int = CLOUD_POINTS, dense: int = 4096) -> np.ndarray:
    """``n`` farthest-point-sampled points (fpsample, from the first point: deterministic) out of
    ``dense`` uniform surface samples."""
    pts, _ = trimesh.sample.sample_surface(surface, dense, seed=seed)
    idx = fpsample.bucket_fps_kdline_sampling(pts.astype(np.float32), n, h=5, start_idx=0)
    return pts[idx].astype(np.float32)


def make_record(name: str, category: str, parts: list[trimesh.Trimesh], seed: int) -> ObjectRecord:
    """An :class:`ObjectRecord` from convex parts already normalised into the unit sphere."""
    for p in parts:
        check_mesh(p)
    surface = union(parts)
    check_mesh(surface)
    quats, probs = resting_poses(surface)
    return ObjectRecord(
        name=name,
        category=category,
        parts=[(np.asarray(p.vertices, np.float64), np.asarray(p.faces, np.int32)) for p in parts],
        rest_quats=quats,
        rest_probs=probs,
        cloud=surface_cloud(surface, seed),
    )


# --------------------------------------------------------------------------- convex parts
def is_nearly_convex(mesh: trimesh.Trimesh, tol: float = 0.02) -> bool:
    """Whether ``mesh`` fills its convex hull to within ``tol`` of the hull's volume."""
    return bool(mesh.is_watertight and mesh.volume >= (1.0 - tol) * mesh.convex_hull.volume)


def convex_parts(mesh: trimesh.Trimesh, threshold: float = 0.08, max_parts: int = 16,
                 cache: Path | None = None, preprocess: str = "auto") -> list[trimesh.Trimesh]:  # fmt: skip
    """Convex collision parts of ``mesh``: its hull if nearly convex, else a CoACD decomposition.

    CoACD results are cached on disk by a hash of the mesh and the parameters (threshold 0.08
    as the reference's decomposition log; at most ``max_parts`` parts, merged by CoACD).
    ``preprocess`` is CoACD's manifold preprocessing: ``"auto"`` (where the mesh is not a
    manifold), ``"on"`` (always: an open mesh becomes a closed volume), ``"off"``.
    """
    if preprocess not in ("auto", "on", "off"):
        raise ValueError(f"preprocess must be 'auto', 'on' or 'off', got {preprocess!r}")
    if is_nearly_convex(mesh):
        return [mesh.convex_hull]
    import coacd

    key = hashlib.sha256()
    key.update(np.ascontiguousarray(mesh.vertices, np.float64).tobytes())
    key.update(np.ascontiguousarray(mesh.faces, np.int64).tobytes())
    version = getattr(coacd, "__version__", "")
    key.update(f"coacd-{version}-{threshold}-{max_parts}{'' if preprocess == 'auto' else '-' + preprocess}".encode())
    path = (cache or cache_dir() / "coacd") / f"{key.hexdigest()[:24]}.npz"
    if path.is_file():
        with np.load(path) as data:
            return [trimesh.Trimesh(v, f, process=False) for v, f in unpack_parts(dict(data))]
    coacd.set_log_level("error")
    result = coacd.run_coacd(coacd.Mesh(mesh.vertices, mesh.faces), threshold=threshold, max_convex_hull=max_parts,
                             preprocess_mode=preprocess, seed=0)  # fmt: skip
    parts = [trimesh.convex.convex_hull(v) for v, _ in result]
    atomic_savez(path, **pack_parts([(p.vertices, p.faces) for p in parts]))
    return parts
