"""Render docs/figures/objects.png: three random instances of every procedural category.

    MUJOCO_GL=egl python docs/figures/make_object_figures.py

Instances are shown at unit scale (their bounding sphere has radius 1) on a grey floor, in
their most probable resting pose. Needs an offscreen OpenGL (EGL or OSMesa) and pillow.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from pathlib import Path  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from PIL import Image, ImageDraw  # noqa: E402

from torchrl_dexgrasp.objects.generate import CATEGORIES, generate  # noqa: E402
from torchrl_dexgrasp.objects.meshes import resting_poses, union  # noqa: E402
from torchrl_dexgrasp.objects.tasks import HELD_OUT  # noqa: E402

OUT = Path(__file__).parent
CELL = (240, 150)
COLUMNS = 7


def render_category(category: str, seeds=(0, 1, 2)) -> np.ndarray:
    spec = mujoco.MjSpec()
    spec.visual.global_.offwidth, spec.visual.global_.offheight = CELL
    spec.worldbody.add_light(pos=[0, -2, 6], dir=[0, 0.3, -1], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[10, 10, 0.1], rgba=[0.85, 0.85, 0.85, 1])
    color = [0.85, 0.3, 0.25, 1] if category in HELD_OUT else [0.25, 0.45, 0.8, 1]
    for j, seed in enumerate(seeds):
        parts = generate(category, np.random.default_rng(1000 + seed))
        quat = resting_poses(union(parts))[0][0]
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, quat)
        rot = rot.reshape(3, 3)
        lowest = min((p.vertices @ rot.T)[:, 2].min() for p in parts)
        body = spec.worldbody.add_body(pos=[2.3 * (j - 1), 0, -lowest], quat=quat.tolist())
        for k, p in enumerate(parts):
            name = f"m{j}_{k}"
            spec.add_mesh(name=name, uservert=p.vertices.reshape(-1).tolist(), userface=p.faces.reshape(-1).tolist())
            body.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name, rgba=color)
    cam_pos = np.array([0.0, -6.2, 3.2])
    forward = np.array([0.0, 0.0, 0.6]) - cam_pos
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0, 0, 1])
    right /= np.linalg.norm(right)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.stack([right, np.cross(right, forward), -forward], axis=1).reshape(-1))
    spec.worldbody.add_camera(name="cam", pos=cam_pos.tolist(), quat=quat.tolist(), fovy=40)
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    with mujoco.Renderer(model, CELL[1], CELL[0]) as renderer:
        renderer.update_scene(data, camera="cam")
        return renderer.render()


def main() -> None:
    cats = list(CATEGORIES)
    rows = (len(cats) + COLUMNS - 1) // COLUMNS
    grid = Image.new("RGB", (CELL[0] * COLUMNS, CELL[1] * rows), "white")
    draw = ImageDraw.Draw(grid)
    for i, cat in enumerate(cats):
        x, y = CELL[0] * (i % COLUMNS), CELL[1] * (i // COLUMNS)
        grid.paste(Image.fromarray(render_category(cat)), (x, y))
        label = cat + (" (held out)" if cat in HELD_OUT else "")
        draw.text((x + 6, y + 6), label, fill="white")
    grid.save(OUT / "objects.png")
    print("wrote", OUT / "objects.png")


if __name__ == "__main__":
    main()
