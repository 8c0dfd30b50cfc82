"""Procedural object categories, each instance a union of convex parts with random proportions.

Every generator takes a numpy ``Generator`` and returns a list of convex ``trimesh.Trimesh``
parts in arbitrary units; :func:`generate` normalises the union into the unit sphere (the
reference dataset's canonical form). Non-convex shapes (mugs, bowls, stars, ...) are built
from convex pieces, so they need no convex decomposition: the pieces are the collision
geometry, and their boolean union (manifold3d) is the surface that point clouds sample.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import trimesh

from torchrl_dexgrasp.objects.meshes import normalise_parts

Parts = list[trimesh.Trimesh]


def _hull(points) -> trimesh.Trimesh:
    return trimesh.convex.convex_hull(np.asarray(points, dtype=np.float64))


def _box(extents, center=(0, 0, 0)) -> trimesh.Trimesh:
    mesh = trimesh.creation.box(extents=np.asarray(extents, float))
    mesh.apply_translation(center)
    return mesh


def _cylinder(radius, height, z=0.0, sections=24, xy=(0.0, 0.0)) -> trimesh.Trimesh:
    mesh = trimesh.creation.cylinder(radius=radius, height=height, sections=sections)
    mesh.apply_translation((xy[0], xy[1], z))
    return mesh


def _frustum(r0, r1, z0, z1, sections=24) -> trimesh.Trimesh:
    """Convex solid between two coaxial circles."""
    a = np.linspace(0, 2 * np.pi, sections, endpoint=False)
    ring = np.stack([np.cos(a), np.sin(a)], axis=1)
    bottom = np.column_stack([ring * r0, np.full(sections, z0)])
    top = np.column_stack([ring * r1, np.full(sections, z1)])
    return _hull(np.vstack([bottom, top]))


def _revolve_solid(radii, heights, sections=24) -> Parts:
    """A solid of revolution as a stack of convex frustums (each slice is convex)."""
    return [_frustum(radii[i], radii[i + 1], heights[i], heights[i + 1], sections) for i in range(len(radii) - 1)]


def _shell(radius_fn, z0, z1, thickness, sectors, slices) -> Parts:
    """A thin-walled surface of revolution as sectors x slices of convex wall pieces."""
    parts = []
    zs = np.linspace(z0, z1, slices + 1)
    angles = np.linspace(0, 2 * np.pi, sectors + 1)
    for k in range(slices):
        for j in range(sectors):
            pts = []
            for z in (zs[k], zs[k + 1]):
                r = radius_fn(z)
                for a in (angles[j], angles[j + 1]):
                    for rr in (r, r - thickness):
                        pts.append((rr * np.cos(a), rr * np.sin(a), z))
            parts.append(_hull(pts))
    return parts


def _arc(radius, tube, start, stop, segments, plane="xz", center=(0, 0, 0)) -> Parts:
    """An arc of a torus as convex segments (capsule-like hulls between sample circles)."""
    parts = []
    angles = np.linspace(start, stop, segments + 1)
    ring = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    for j in range(segments):
        pts = []
        for a in (angles[j], angles[j + 1]):
            c = np.array([radius * np.cos(a), radius * np.sin(a)])
            n = c / np.linalg.norm(c)
            for b in ring:
                p2 = c + tube * np.cos(b) * n
                off = tube * np.sin(b)
                pts.append((p2[0], off, p2[1]) if plane == "xz" else (p2[0], p2[1], off))
        parts.append(_hull(np.asarray(pts) + np.asarray(center)))
    return parts


# --------------------------------------------------------------------------- primitives
def box(rng) -> Parts:
    return [_box(rng.uniform(0.4, 1.0, 3))]


def cylinder(rng) -> Parts:
    return [_cylinder(rng.uniform(0.2, 0.5), rng.uniform(0.6, 1.4))]


def sphere(rng) -> Parts:
    return [trimesh.creation.icosphere(subdivisions=2, radius=1.0)]


def capsule(rng) -> Parts:
    return [trimesh.creation.capsule(height=rng.uniform(0.6, 1.5), radius=rng.uniform(0.2, 0.4), count=(12, 12))]


def cone(rng) -> Parts:
    return [_frustum(rng.uniform(0.3, 0.6), rng.uniform(0.0, 0.1) + 1e-3, 0.0, rng.uniform(0.6, 1.2))]


def ellipsoid(rng) -> Parts:
    mesh = trimesh.creation.icosphere(subdivisions=2)
    mesh.apply_scale(rng.uniform(0.4, 1.0, 3))
    return [mesh]


def torus(rng) -> Parts:
    tube = rng.uniform(0.12, 0.25)
    return _arc(1.0 - tube, tube, 0, 2 * np.pi, 10, plane="xy")


def wedge(rng) -> Parts:
    w, d, h = rng.uniform(0.4, 1.0, 3)
    pts = [(0, 0, 0), (w, 0, 0), (0, 0, h), (0, d, 0), (w, d, 0), (0, d, h)]
    return [_hull(pts)]


def pyramid(rng) -> Parts:
    n = int(rng.integers(3, 6))
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    base = np.column_stack([np.cos(a), np.sin(a), np.zeros(n)]) * rng.uniform(0.4, 0.7)
    return [_hull(np.vstack([base, [(0, 0, rng.uniform(0.5, 1.2))]]))]


def prism(rng) -> Parts:
    n = int(rng.integers(5, 9))
    return [_cylinder(rng.uniform(0.25, 0.5), rng.uniform(0.3, 1.2), sections=n)]


# --------------------------------------------------------------------------- revolution
def bottle(rng) -> Parts:
    r = rng.uniform(0.2, 0.35)
    h = rng.uniform(0.8, 1.3)
    neck = r * rng.uniform(0.25, 0.45)
    shoulder = h * rng.uniform(0.55, 0.7)
    radii = [r * 0.95, r, r, (r + neck) / 2, neck, neck]
    heights = [0.0, 0.05 * h, shoulder, shoulder + 0.12 * h, shoulder + 0.2 * h, h]
    return _revolve_solid(radii, heights, sections=20)


def vase(rng) -> Parts:
    r = rng.uniform(0.2, 0.35)
    h = rng.uniform(0.7, 1.2)
    bulge = r * rng.uniform(1.2, 1.6)
    lip = r * rng.uniform(0.7, 1.1)
    radii = [r * 0.8, bulge, bulge * 0.9, r * 0.55, lip]
    heights = [0.0, 0.3 * h, 0.55 * h, 0.8 * h, h]
    return _revolve_solid(radii, heights, sections=20)


def _cup_parts(rng, r, h, taper) -> Parts:
    t = r * rng.uniform(0.1, 0.16)
    bottom = _cylinder(r, t, z=t / 2, sections=16)
    wall = _shell(lambda z: r * (1 + taper * z / h), t, h, t, sectors=8, slices=1)
    return [bottom, *wall]


def cup(rng) -> Parts:
    r = rng.uniform(0.25, 0.4)
    return _cup_parts(rng, r, r * rng.uniform(1.8, 3.0), taper=rng.uniform(0.0, 0.3))


def mug(rng) -> Parts:
    r = rng.uniform(0.3, 0.4)
    h = r * rng.uniform(1.8, 2.6)
    parts = _cup_parts(rng, r, h, taper=0.0)
    hr = h * rng.uniform(0.25, 0.35)
    return parts + _arc(hr, hr * 0.22, -np.pi / 2, np.pi / 2, 4, plane="xz", center=(r, 0, h / 2))


def bowl(rng) -> Parts:
    r = rng.uniform(0.4, 0.6)
    depth = r * rng.uniform(0.45, 0.7)
    t = r * 0.08
    bottom = _cylinder(r * 0.45, t, z=t / 2, sections=16)
    wall = _shell(lambda z: r * 0.45 + (r - r * 0.45) * np.sqrt(z / depth), t, depth, t, sectors=8, slices=2)
    return [bottom, *wall]


# --------------------------------------------------------------------------- unions
def l_shape(rng) -> Parts:
    a, b, t, d = rng.uniform(0.6, 1.0), rng.uniform(0.4, 0.8), rng.uniform(0.15, 0.3), rng.uniform(0.2, 0.5)
    return [_box((a, t, d), (a / 2, t / 2, 0)), _box((t, b, d), (t / 2, t + b / 2, 0))]


def t_shape(rng) -> Parts:
    a, b, t, d = rng.uniform(0.6, 1.0), rng.uniform(0.4, 0.8), rng.uniform(0.15, 0.3), rng.uniform(0.2, 0.5)
    return [_box((a, t, d), (0, 0, 0)), _box((t, b, d), (0, -(t + b) / 2, 0))]


def cross(rng) -> Parts:
    a, t, d = rng.uniform(0.6, 1.0), rng.uniform(0.15, 0.3), rng.uniform(0.2, 0.5)
    return [_box((a, t, d)), _box((t, (a - t) / 2, d), (0, (a + t) / 4, 0)),
            _box((t, (a - t) / 2, d), (0, -(a + t) / 4, 0))]  # fmt: skip


def star(rng) -> Parts:
    n = int(rng.integers(4, 7))
    outer, inner, d = 1.0, rng.uniform(0.3, 0.5), rng.uniform(0.15, 0.4)
    parts = []
    for k in range(n):
        a0, a1, a2 = (2 * np.pi * (k + s) / n for s in (-0.5, 0.0, 0.5))
        pts2 = [(0, 0), (inner * np.cos(a0), inner * np.sin(a0)), (outer * np.cos(a1), outer * np.sin(a1)),
                (inner * np.cos(a2), inner * np.sin(a2))]  # fmt: skip
        parts.append(_hull([(x, y, z) for x, y in pts2 for z in (-d / 2, d / 2)]))
    return parts


def dumbbell(rng) -> Parts:
    length, r, bar = rng.uniform(0.8, 1.4), rng.uniform(0.2, 0.35), rng.uniform(0.06, 0.12)
    ends = [trimesh.creation.icosphere(subdivisions=1, radius=r) for _ in range(2)]
    ends[0].apply_translation((-length / 2, 0, 0))
    ends[1].apply_translation((length / 2, 0, 0))
    handle = trimesh.creation.cylinder(radius=bar, height=length, sections=12)
    handle.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (0, 1, 0)))
    return [*ends, handle]


def rock(rng) -> Parts:
    return [_hull(rng.normal(size=(int(rng.integers(12, 40)), 3)) * rng.uniform(0.5, 1.0, 3))]


def hammer(rng) -> Parts:
    length, hr = rng.uniform(1.0, 1.6), rng.uniform(0.05, 0.1)
    head = rng.uniform([0.4, 0.12, 0.12], [0.6, 0.25, 0.25])
    handle = _box((hr * 2, hr * 2, length), (0, 0, 0))
    return [handle, _box(head, (0, 0, length / 2 + head[2] / 2))]


def plate(rng) -> Parts:
    return [_cylinder(rng.uniform(0.5, 1.0), rng.uniform(0.03, 0.08), sections=int(rng.integers(16, 28)))]


def mushroom(rng) -> Parts:
    stem_r, stem_h, cap_r = rng.uniform(0.1, 0.2), rng.uniform(0.3, 0.7), rng.uniform(0.35, 0.6)
    dome = trimesh.creation.icosphere(subdivisions=2, radius=cap_r).vertices
    dome = dome[dome[:, 2] >= -1e-9] * (1, 1, rng.uniform(0.5, 0.9)) + (0, 0, stem_h)
    return [_cylinder(stem_r, stem_h, z=stem_h / 2, sections=16), _hull(dome)]


def stool(rng) -> Parts:
    w, h, t, leg = rng.uniform(0.6, 1.0), rng.uniform(0.4, 0.8), rng.uniform(0.06, 0.12), rng.uniform(0.06, 0.1)
    parts = [_box((w, w, t), (0, 0, h))]
    for sx in (-1, 1):
        for sy in (-1, 1):
            parts.append(_box((leg, leg, h - t / 2), (sx * (w / 2 - leg / 2), sy * (w / 2 - leg / 2), (h - t / 2) / 2)))
    return parts


def arch(rng) -> Parts:
    w, h, t, d = rng.uniform(0.7, 1.0), rng.uniform(0.4, 0.8), rng.uniform(0.12, 0.25), rng.uniform(0.2, 0.5)
    return [_box((w, d, t), (0, 0, h - t / 2)), _box((t, d, h - t), (-(w - t) / 2, 0, (h - t) / 2)),
            _box((t, d, h - t), ((w - t) / 2, 0, (h - t) / 2))]  # fmt: skip


def lamp(rng) -> Parts:
    base_r, pole_h, shade_r = rng.uniform(0.3, 0.45), rng.uniform(0.5, 0.9), rng.uniform(0.3, 0.5)
    base = _cylinder(base_r, 0.08, z=0.04, sections=16)
    pole = _cylinder(0.05, pole_h, z=pole_h / 2, sections=10)
    shade = _frustum(shade_r, shade_r * 0.5, pole_h, pole_h + rng.uniform(0.25, 0.4), sections=16)
    return [base, pole, shade]


def bar(rng) -> Parts:
    return [_box((rng.uniform(1.0, 1.6), rng.uniform(0.1, 0.25), rng.uniform(0.1, 0.25)))]


#: Category name -> generator. The order is part of the benchmark's definition.
CATEGORIES: dict[str, Callable[[np.random.Generator], Parts]] = {
    "box": box, "cylinder": cylinder, "sphere": sphere, "capsule": capsule, "cone": cone,
    "ellipsoid": ellipsoid, "torus": torus, "wedge": wedge, "pyramid": pyramid, "prism": prism,
    "bottle": bottle, "vase": vase, "cup": cup, "mug": mug, "bowl": bowl,
    "l_shape": l_shape, "t_shape": t_shape, "cross": cross, "star": star, "dumbbell": dumbbell,
    "rock": rock, "hammer": hammer, "plate": plate, "mushroom": mushroom, "stool": stool,
    "arch": arch, "lamp": lamp, "bar": bar,
}  # fmt: skip

#: Bumped whenever a generator changes what it builds (part of every cache key).
GENERATOR_VERSION = 2


def generate(category: str, rng: np.random.Generator) -> Parts:
    """One random instance of ``category``: convex parts normalised into the unit sphere."""
    if category not in CATEGORIES:
        raise ValueError(f"unknown category {category!r}; choose from {sorted(CATEGORIES)}")
    return normalise_parts(CATEGORIES[category](rng))
