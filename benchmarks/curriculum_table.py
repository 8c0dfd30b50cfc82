"""The Table C analogue: several training runs (curriculum arms) side by side, from their CSV logs and
result files: the periodic deterministic evaluations (held and reached per split), the final ones,
and the frames each curriculum stage ended at; one plot of the evaluations against frames.

    python benchmarks/curriculum_table.py none=outputs/compare_latent ocl=outputs/curr_ocl \\
        geo3=outputs/curr_geo3 geo4=outputs/curr_geo4 --name curriculum_compare
        -> benchmarks/results/curriculum_compare.json, docs/figures/curriculum_compare.png

A run still training is read as far as it got (its last periodic evaluation), and marked so.
``--x wall`` plots against training seconds instead (collection + updates, from the CSV logs'
``time/collect_s`` and ``time/update_s`` at the last logged update before each evaluation): learning
per wall-clock second, e.g. of the vision distiller's data-reuse ratios
(``python benchmarks/curriculum_table.py r0.5=outputs/vision_r05 r1=outputs/vision_pn --x wall``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib
from _meta import label_and_path, run_metadata
from learning_curves import read_scalars

from torchrl_dexgrasp.configs.objects import SPLITS

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def arm(run: Path) -> dict:
    """One run's evaluations: ``{"evals": {split: {"held": [[frames, v]], "reached": [...]}}, "final", ...}``."""
    scalars = read_scalars(run)
    evals = {s: {"held": sorted(scalars.get(f"eval/{s}/success_held", {}).items()),
                 "reached": sorted(scalars.get(f"eval/{s}/success", {}).items())} for s in SPLITS}  # fmt: skip
    seconds = _train_seconds(scalars)
    for s in SPLITS:
        evals[s]["train_s"] = [seconds(f) for f, _ in evals[s]["held"]]
    out = {"run": run.as_posix(), "evals": evals, "finished": (run / "result.json").is_file()}
    if out["finished"]:
        result = json.loads((run / "result.json").read_text())
        out["final"] = {s: {"held": v["success_held"], "reached": v["success"], "tasks": v["tasks"]}
                        for s, v in (result.get("eval") or {}).items() if s in SPLITS}  # fmt: skip
        out["frames"] = result["final"]["frames"]
        out["stages"] = (result.get("hooks") or [{}])[0].get("history", [])
    else:
        last = {s: (evals[s]["held"][-1] if evals[s]["held"] else None) for s in SPLITS}
        out["frames"] = max((v[0] for v in last.values() if v), default=0)
        out["final"] = {s: {"held": evals[s]["held"][-1][1], "reached": evals[s]["reached"][-1][1]}
                        for s in SPLITS if evals[s]["held"]}  # fmt: skip
    return out


def _train_seconds(scalars: dict):
    """``frames -> training seconds`` (collection + updates) at the last logged update at or before
    ``frames`` (None where the logs have no timings)."""
    collect, update = scalars.get("time/collect_s", {}), scalars.get("time/update_s", {})
    logged = sorted(set(collect) & set(update))

    def at(frames: int) -> float | None:
        before = [f for f in logged if f <= frames]
        return collect[before[-1]] + update[before[-1]] if before else None

    return at


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("runs", nargs="+", metavar="LABEL=RUN")
    parser.add_argument("--name", default="curriculum_compare")
    parser.add_argument("--x", choices=("frames", "wall"), default="frames",
                        help="the plot's x axis: frames, or training seconds (collection + updates)")  # fmt: skip
    args = parser.parse_args()
    arms = {}
    for item in args.runs:
        label, path = label_and_path(item, "curriculum_table")
        arms[label] = arm(Path(path))
    print(f"{'arm':>8} {'frames':>10} " + " ".join(f"{s + ' held/reached':>28}" for s in SPLITS))
    for label, a in arms.items():
        cells = [f"{a['final'][s]['held']:.3f} / {a['final'][s]['reached']:.3f}" if s in a["final"] else "-"
                 for s in SPLITS]  # fmt: skip
        print(f"{label:>8} {a['frames']:>10,} " + " ".join(f"{c:>28}" for c in cells)
              + ("" if a["finished"] else "  (still training)"))
    fig, axes = plt.subplots(1, 3, figsize=(15, 4), sharey=True)
    for ax, split in zip(axes, SPLITS):
        for label, a in arms.items():
            pts, seconds = a["evals"][split]["held"], a["evals"][split]["train_s"]
            if args.x == "wall":
                xs = [t / 3600 if t is not None else None for t in seconds]
                pts = [(x, v) for x, (_, v) in zip(xs, pts, strict=True) if x is not None]
            else:
                pts = [(f / 1e6, v) for f, v in pts]
            if pts:
                ax.plot([x for x, _ in pts], [v for _, v in pts], marker="o", label=label)
        ax.set_title(f"{split.replace('_', ' ')}: held (deterministic)")
        ax.set_xlabel("frames (M)" if args.x == "frames" else "training hours (collection + updates)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("success rate")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(ROOT / "docs" / "figures" / f"{args.name}.png", dpi=100)
    record = {"benchmark": args.name, **run_metadata(0, "cpu"), "arms": arms}
    (ROOT / "benchmarks" / "results" / f"{args.name}.json").write_text(json.dumps(record, indent=1))


if __name__ == "__main__":
    main()
