"""Render the figures of docs/env.md: the scene at reset and a scripted grasp, frame by frame.

    MUJOCO_GL=egl python docs/figures/make_env_figures.py

Needs an offscreen OpenGL (EGL or OSMesa) and pillow.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from pathlib import Path  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from PIL import Image  # noqa: E402
from torchrl.envs import StepCounter, TransformedEnv  # noqa: E402

from torchrl_dexgrasp.envs import DexGraspEnv  # noqa: E402
from torchrl_dexgrasp.modules import ScriptedGraspPolicy  # noqa: E402
from torchrl_dexgrasp.objects.builtin import builtin_task  # noqa: E402

OUT = Path(__file__).parent


def frame(env: DexGraspEnv, camera: str, size=(400, 300)) -> np.ndarray:
    model, data = env.physics.get_model(0), env.physics.get_data(0)
    mujoco.mj_forward(model, data)
    with mujoco.Renderer(model, size[1], size[0]) as renderer:
        renderer.update_scene(data, camera=camera)
        return renderer.render()


def main() -> None:
    base = DexGraspEnv([builtin_task("cylinder", 0.06)], num_envs=1, seed=3)
    env = TransformedEnv(base, StepCounter())
    policy = ScriptedGraspPolicy()
    td = env.reset()
    shots = {0: "reset", 60: "descend", 119: "closed", 199: "lifted"}
    frames = []
    for t in range(200):
        if t in shots:
            frames.append(frame(base, "overview"))
        with torch.no_grad():
            td = policy(td)
        _, td = env.step_and_maybe_reset(td)
    strip = np.concatenate(frames, axis=1)
    Image.fromarray(strip).save(OUT / "scripted_grasp.png")
    cams = [frame(base, f"cam{k}", (240, 180)) for k in range(5)]
    Image.fromarray(np.concatenate(cams, axis=1)).save(OUT / "cameras.png")
    print("wrote", OUT / "scripted_grasp.png", OUT / "cameras.png")


if __name__ == "__main__":
    main()
