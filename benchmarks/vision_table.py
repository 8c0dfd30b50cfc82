"""The vision students beside their state teachers (issue 18), or any evaluated policies beside a
reference: held and reached success per split with 95 % intervals, each policy's ratio to the
reference, the goal (vision >= 90 % of the teacher's success on every split; ``--goal 0`` for
none), and, where both are ``recipes/evaluate.py`` runs on the same tasks, the paired difference
from the reference (mean over tasks of the per-task held rate's difference, same tasks and seeds,
with a 95 % t-interval over tasks: the tasks as the sample, so it asks whether the gap would hold on
other tasks like them, and it can be wider than the rates' own intervals over episodes); one bar
plot.

    python benchmarks/vision_table.py SG_1=outputs/curr_geo4 VG_1=outputs/vision_pn_sg1 \\
        leak=outputs/vision_leak_sg1 --reference SG_1 --name vision_compare
        -> benchmarks/results/vision_compare.json, docs/figures/vision_compare.png
    python benchmarks/vision_table.py SG_1=outputs/eval_curr_geo4 SG_2=outputs/eval_igsl_kl4_sg2 \\
        --reference SG_1 --goal 0 --name state_compare

Each ``LABEL=RUN`` is a run directory with a ``result.json``: a ``recipes/vision.py`` run (its
student, and its routed teachers on the same evaluation as ``LABEL (teachers)``), a
``recipes/evaluate.py`` run (its policy, e.g. a student re-evaluated on more episodes), or a state
training run (its final evaluation). A vision run's own evaluation is the recipe's (``eval.max_tasks``
tasks per split): compare students and teachers evaluated on the same episodes, or re-evaluate both
with ``recipes/evaluate.py``.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import matplotlib
from _meta import label_and_path, repo_path, run_metadata
from scipy import stats

from torchrl_dexgrasp.configs.objects import SPLITS

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
GOAL = 0.9  # the bar: vision >= 90 % of the teacher's success on every split


def per_task_held(run: Path) -> dict[str, dict[str, float]] | None:
    """``{split: {task name: held rate}}`` of a ``recipes/evaluate.py`` run, or None for another run."""
    result = json.loads((run / "result.json").read_text())
    if result.get("recipe") != "evaluate" or not result.get("per_task"):
        return None
    out: dict[str, dict[str, float]] = {}
    for t in result["per_task"]:
        out.setdefault(t["split"], {})[t["name"]] = t["success_held"] / t["episodes"]
    return out


def paired_difference(a: dict[str, float], ref: dict[str, float]) -> dict | None:
    """Mean over the tasks both hold of ``a - ref``, with a 95 % t-interval over tasks."""
    names = sorted(set(a) & set(ref))
    if len(names) < 2:
        return None
    d = [a[n] - ref[n] for n in names]
    mean = sum(d) / len(d)
    sd = math.sqrt(sum((x - mean) ** 2 for x in d) / (len(d) - 1))
    half = float(stats.t.ppf(0.975, len(d) - 1)) * sd / math.sqrt(len(d))
    return {"mean": mean, "ci95": half, "tasks": len(d)}


def _split(v: dict, episodes_per_task: int | None) -> dict:
    episodes = v.get("episodes") or (v["tasks"] * episodes_per_task if episodes_per_task else None)
    held, reached = v["success_held"], v["success"]
    half = 1.96 * math.sqrt(held * (1 - held) / episodes) if episodes else None
    return {"held": held, "reached": reached, "tasks": v["tasks"], "episodes": episodes, "held_ci95": half,
            "per_scale": v.get("per_scale", {})}  # fmt: skip


def policies(label: str, run: Path) -> dict[str, dict]:
    """``{label: {split: {...}}}`` for the policy (or policies) of one run's ``result.json``."""
    path = run / "result.json"
    if not path.is_file():
        raise SystemExit(f"vision_table: {run} has no result.json (a finished run or evaluation is needed)")
    result = json.loads(path.read_text())
    per_task = (result.get("config") or {}).get("eval", {}).get("episodes_per_task") \
        or (result.get("config") or {}).get("episodes_per_task")  # fmt: skip
    recipe = result.get("recipe")
    if recipe == "vision":
        ev = result["eval"]
        return {label: {s: _split(ev["student"][s], per_task) for s in SPLITS if s in ev["student"]},
                f"{label} (teachers)": {s: _split(ev["teachers"][s], per_task) for s in SPLITS
                                        if s in ev["teachers"]}}  # fmt: skip
    ev = result["summary"] if recipe == "evaluate" else result.get("eval") or {}
    return {label: {s: _split(ev[s], per_task) for s in SPLITS if s in ev}}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("runs", nargs="+", metavar="LABEL=RUN")
    parser.add_argument("--reference", help="the label of the teacher the goal compares with (default: none)")
    parser.add_argument("--goal", type=float, default=GOAL,
                        help="the bar as a fraction of the reference's held success (0: no goal)")
    parser.add_argument("--ymin", type=float, default=0.0, help="the plot's lowest success (bars start there)")
    parser.add_argument("--name", default="vision_compare")
    args = parser.parse_args()
    if not 0 <= args.goal <= 1:
        parser.error(f"--goal must be in [0, 1], got {args.goal}")
    rows: dict[str, dict] = {}
    sources: dict[str, str] = {}
    tasks: dict[str, dict | None] = {}
    for item in args.runs:
        label, path = label_and_path(item, "vision_table")
        for name, splits in policies(label, Path(path)).items():
            rows[name], sources[name] = splits, repo_path(Path(path))
            tasks[name] = per_task_held(Path(path)) if name == label else None
    if args.reference is not None and args.reference not in rows:
        parser.error(f"--reference {args.reference!r} is none of the labels {sorted(rows)}")
    ref = rows.get(args.reference)
    ref_tasks = tasks.get(args.reference)
    for name, splits in rows.items():
        if ref is not None and name != args.reference:
            ratios = {s: splits[s]["held"] / ref[s]["held"] if s in ref and ref[s]["held"] else None for s in splits}
            splits["ratio_to_reference"] = ratios
            if args.goal:
                splits["goal_met"] = all(r is not None and r >= args.goal for r in ratios.values()) and len(ratios) == 3
            if ref_tasks and tasks[name]:
                splits["paired_difference"] = {s: paired_difference(tasks[name][s], ref_tasks[s])
                                               for s in SPLITS if s in tasks[name] and s in ref_tasks}  # fmt: skip
    head = " ".join(f"{s.replace('_', ' ') + ' held / reached':>34}" for s in SPLITS)
    print(f"{'policy':>22} {head}")
    for name, splits in rows.items():
        cells = []
        for s in SPLITS:
            v = splits.get(s)
            ci = f" +-{v['held_ci95'] * 100:.1f}" if v and v["held_ci95"] is not None else ""
            cells.append(f"{v['held'] * 100:.1f}{ci} / {v['reached'] * 100:.1f} ({v['episodes']})" if v else "-")
        goal = splits.get("goal_met")
        print(f"{name:>22} " + " ".join(f"{c:>34}" for c in cells)
              + ("" if goal is None else f"  goal {'met' if goal else 'not met'}"))
        paired = splits.get("paired_difference")
        if paired:
            cells = [f"{p['mean'] * 100:+.1f} +-{p['ci95'] * 100:.1f} ({p['tasks']} tasks)"
                     if (p := paired.get(s)) else "-" for s in SPLITS]  # fmt: skip
            print(f"{'- ' + str(args.reference) + ', paired':>22} " + " ".join(f"{c:>34}" for c in cells))
    fig, ax = plt.subplots(figsize=(10, 4))
    width = 0.8 / len(rows)
    for k, (name, splits) in enumerate(rows.items()):
        xs = [i + (k - (len(rows) - 1) / 2) * width for i, s in enumerate(SPLITS) if s in splits]
        vals = [splits[s]["held"] for s in SPLITS if s in splits]
        errs = [splits[s]["held_ci95"] or 0.0 for s in SPLITS if s in splits]
        ax.bar(xs, [v - args.ymin for v in vals], width, bottom=args.ymin, yerr=errs, capsize=3, label=name)
    if ref is not None and args.goal:
        for i, s in enumerate(SPLITS):
            if s in ref:
                ax.hlines(args.goal * ref[s]["held"], i - 0.45, i + 0.45, colors="k", linestyles="dashed")
        ax.plot([], [], "k--", label=f"{args.goal:.0%} of {args.reference}")
    ax.set_xticks(range(len(SPLITS)), [s.replace("_", " ") for s in SPLITS])
    ax.set_ylabel("held success (deterministic), 95 % CI")
    ax.set_ylim(args.ymin, 1.02 if args.ymin else 1.05)
    ax.legend(fontsize=8, loc="lower left")
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    fig.savefig(ROOT / "docs" / "figures" / f"{args.name}.png", dpi=100)
    record = {"benchmark": args.name, **run_metadata(0, "cpu"), "reference": args.reference, "goal": args.goal or None,
              "sources": sources, "policies": rows}  # fmt: skip
    (ROOT / "benchmarks" / "results" / f"{args.name}.json").write_text(json.dumps(record, indent=1))


if __name__ == "__main__":
    main()
