"""Pictures of the task bank: its latent in 2-D (PCA) coloured by GeoCluster with the GeoCurriculum's
levels marked, and a grid of each cluster's objects (their P_0, seen from the side).

    python benchmarks/curriculum_pictures.py      # compare benchmark, committed encoder: docs/figures/curriculum_*.png

Also writes results/curriculum_bank_compare.json: bank size and build time, level sizes, cluster sizes
and categories per cluster.
"""

from __future__ import annotations

import argparse
import json
import time
from collections import Counter
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from _meta import run_metadata  # noqa: E402
from sklearn.decomposition import PCA  # noqa: E402

from torchrl_dexgrasp.curriculum import Clustering, build_bank, geo_levels, initial_cloud  # noqa: E402
from torchrl_dexgrasp.modules.pointnet import load_encoder  # noqa: E402
from torchrl_dexgrasp.objects.tasks import procedural_benchmark  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--preset", default="compare")
    parser.add_argument("--encoder", default=str(ROOT / "benchmarks" / "results" / "ae_compare_encoder.pt"))
    parser.add_argument("--samples", type=int, default=4096)
    parser.add_argument("--levels", type=int, nargs="+", default=[1, 16, 64])
    parser.add_argument("--clusters", type=int, default=8)
    args = parser.parse_args()
    tasks = list(procedural_benchmark(args.preset, seed=0).split("train"))
    encoder = load_encoder(args.encoder)
    t0 = time.perf_counter()
    bank = build_bank(tasks, encoder, args.samples, seed=0, cache=False)
    build_s = time.perf_counter() - t0
    levels = geo_levels(bank.z, args.levels)
    clustering = Clustering("geo", n=args.clusters)
    labels = clustering.fit(bank.z, bank.category, bank.object_id)
    xy = PCA(2, random_state=0).fit_transform(bank.z)

    figs = ROOT / "docs" / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    cmap = plt.get_cmap("tab10" if args.clusters <= 10 else "tab20")
    fig, ax = plt.subplots(figsize=(8, 6.5))
    ax.scatter(xy[:, 0], xy[:, 1], s=5, c=[cmap(k % 20) for k in labels], alpha=0.5, linewidths=0)
    marks = [("*", 320, "level 0"), ("^", 70, "level 1"), ("o", 30, "level 2"), ("s", 20, "level 3")]
    for (m, size, name), ids in zip(marks, levels):
        ax.scatter(xy[ids, 0], xy[ids, 1], marker=m, s=size, facecolors="none" if m == "o" else "k",
                   edgecolors="k", linewidths=1.0, label=f"{name} ({len(ids)} tasks)")  # fmt: skip
    ax.set_title(f"task bank of the {args.preset} benchmark ({len(bank)} tasks at pose level): z in 2-D (PCA), "
                 f"coloured by GeoCluster", fontsize=9)  # fmt: skip
    ax.set_xlabel("PC 1")
    ax.set_ylabel("PC 2")
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    fig.savefig(figs / f"curriculum_bank_{args.preset}.png", dpi=120)
    plt.close(fig)

    per_row = 6
    fig, axes = plt.subplots(args.clusters, per_row, figsize=(1.6 * per_row, 1.6 * args.clusters))
    rng = np.random.default_rng(0)
    for k in range(args.clusters):
        members = np.flatnonzero(labels == k)
        pick = rng.choice(members, size=min(per_row, len(members)), replace=False)
        for j in range(per_row):
            a = axes[k, j]
            a.set_xticks([])
            a.set_yticks([])
            if j < len(pick):
                e = pick[j]
                cloud = initial_cloud(tasks[bank.task[e]], int(bank.pose[e]), float(bank.yaw[e]))
                a.scatter(cloud[:, 0], cloud[:, 2], s=0.3, color=cmap(k % 20))
                a.set_aspect("equal")
                a.set_title(tasks[bank.task[e]].name, fontsize=5)
            else:
                a.axis("off")
        axes[k, 0].set_ylabel(f"cluster {k}\n({len(members)})", fontsize=7)
    fig.suptitle("each GeoCluster's objects: P_0 seen from the side (x, z)", fontsize=9)
    fig.tight_layout()
    fig.savefig(figs / f"curriculum_clusters_{args.preset}.png", dpi=110)
    plt.close(fig)

    record = {"benchmark": "curriculum_bank", **run_metadata(0, args.preset), "tasks": len(tasks),
              "bank": len(bank), "build_s": round(build_s, 1), "levels": [len(lv) for lv in levels],
              "clusters": {str(k): {"entries": int((labels == k).sum()),
                                    "categories": dict(Counter(bank.category[labels == k].tolist()).most_common())}
                           for k in range(args.clusters)},
              "level_tasks": [[tasks[bank.task[e]].name for e in lv] for lv in levels[:2]]}  # fmt: skip
    (ROOT / "benchmarks" / "results" / f"curriculum_bank_{args.preset}.json").write_text(json.dumps(record, indent=2))
    print(json.dumps({k: record[k] for k in ("bank", "build_s", "levels", "clusters")}, indent=1))


if __name__ == "__main__":
    main()
