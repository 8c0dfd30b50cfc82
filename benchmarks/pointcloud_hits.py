"""How many real points the scene cameras see: ray hits on the hand and on the object per env, per
camera and per object scale, at the reset and through a scripted grasp, for several camera settings.

    python benchmarks/pointcloud_hits.py      # results/pointcloud_hits.json, figures/pointcloud_hits.png

Each ray hits at most one point, so the hits are the distinct points a cloud can hold; a cloud of
``num_points`` made from fewer hits repeats points (ScenePointCloud pads by repetition). Counts,
not timings: this does not need an idle machine. Tasks: the ``compare`` benchmark's 64 training
tasks (the CPU presets'), ``--envs`` envs, the scripted grasp policy.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from _meta import run_metadata
from torchrl.envs import Compose, StepCounter, TransformedEnv
from torchrl.envs.utils import step_mdp

from torchrl_dexgrasp.envs import DexGraspEnv, state_observation
from torchrl_dexgrasp.modules import ScriptedGraspPolicy
from torchrl_dexgrasp.objects.tasks import procedural_benchmark
from torchrl_dexgrasp.transforms import ScenePointCloud

RESULTS = Path(__file__).parent / "results"
FIGURES = Path(__file__).parents[1] / "docs" / "figures"
SETTINGS = [(28, 36.0), (32, 36.0), (40, 36.0), (48, 36.0), (40, 30.0), (64, 36.0)]  # (rays per side, fovy)
STEPS = (0, 50, 100, 150, 199)  # the reset, approach, grasp, lift, end


def counts(env: TransformedEnv, pc: ScenePointCloud, steps=STEPS) -> dict[int, dict]:
    """Per step of ``steps``: ``hand``/``object`` hits ``[N]`` and object hits per camera ``[N, C]``."""
    policy = ScriptedGraspPolicy()
    out = {}
    td = env.reset()
    n, cams = env.batch_size[0], len(pc.cameras)
    with torch.no_grad():
        for t in range(max(steps) + 1):
            if t in steps:
                _, labels = pc.cast()
                per_cam = labels.reshape(n, cams, -1)
                out[t] = {"hand": (labels == 1).sum(1), "object": (labels == 2).sum(1),
                          "object_per_camera": (per_cam == 2).sum(2), "hand_per_camera": (per_cam == 1).sum(2)}
            td = step_mdp(env.step(policy(td)))
    return out


def summarise(c: dict, scales: np.ndarray, cameras) -> dict:
    total = c["hand"] + c["object"]
    row = {"object_median": float(np.median(c["object"])), "hand_median": float(np.median(c["hand"])),
           "total_median": float(np.median(total)),
           "share_at_least": {str(k): float((total >= k).mean()) for k in (256, 512, 1024)},
           "object_at_least_64": float((c["object"] >= 64).mean()),
           "object_median_per_camera": dict(zip(cameras, np.median(c["object_per_camera"], 0).tolist())),
           "per_scale_object_median": {f"{s:.3f}": float(np.median(c["object"][scales == s]))
                                       for s in np.unique(scales)}}  # fmt: skip
    return row


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--envs", type=int, default=64)
    args = parser.parse_args()
    bench = procedural_benchmark("compare", seed=0)
    tasks = bench.split("train").pick(64, None)
    rows = []
    for res, fovy in SETTINGS:
        torch.manual_seed(0)
        pc = ScenePointCloud(resolution=res, fovy=fovy)
        env = TransformedEnv(DexGraspEnv(tasks, num_envs=args.envs, seed=0), Compose(StepCounter(),
                                                                                  state_observation(), pc))
        c = counts(env, pc)
        scales = np.array([tasks[int(i)].scale for i in env.base_env.task_of])
        row = {"resolution": res, "fovy": fovy, "rays_per_env": 5 * res * res,
               "steps": {str(t): summarise(c[t], scales, pc.cameras) for t in STEPS}}
        rows.append(row)
        r0 = row["steps"]["0"]
        print(res, fovy, "reset: total", r0["total_median"], "object", r0["object_median"], ">=1024:",
              r0["share_at_least"]["1024"], ">=512:", r0["share_at_least"]["512"], flush=True)
        env.close()
    record = {"benchmark": "pointcloud_hits", **run_metadata(0, "compare"), "envs": args.envs, "tasks": len(tasks),
              "steps": list(STEPS), "rows": rows}  # fmt: skip
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "pointcloud_hits.json").write_text(json.dumps(record, indent=2))
    plot(rows)


def plot(rows) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for row in rows:
        label = f"{row['resolution']}x{row['resolution']}, {row['fovy']:.0f} deg"
        axes[0].plot(STEPS, [row["steps"][str(t)]["total_median"] for t in STEPS], marker="o", label=label)
        axes[1].plot(STEPS, [row["steps"][str(t)]["object_median"] for t in STEPS], marker="o", label=label)
    for ax, title in zip(axes, ("hand + object hits (median env)", "object hits (median env)")):
        ax.set_xlabel("control step of a scripted grasp")
        ax.set_title(title)
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0].axhline(1024, color="k", ls="--", lw=0.8)
    axes[0].axhline(512, color="k", ls=":", lw=0.8)
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    FIGURES.mkdir(parents=True, exist_ok=True)
    fig.savefig(FIGURES / "pointcloud_hits.png", dpi=120)


if __name__ == "__main__":
    main()
