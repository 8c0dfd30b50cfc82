"""The iGSL tables (issue 17): loops (``recipes/igsl.py`` runs, or ``recipes/vision.py`` runs with
``loop=true``) side by side, and optionally PPO runs on the same frames: per iteration the
specialists' own-cluster success and the generalist's per cluster and per split; one plot of the
generalists' held success per split against total frames.

    python benchmarks/igsl_table.py igsl=outputs/igsl --ppo ppo=outputs/compare_latent --name igsl_compare
    python benchmarks/igsl_table.py dagger=outputs/igsl_dagger bc=outputs/igsl_bc dapg=outputs/igsl_dapg \\
        gail=outputs/igsl_gail ppo_sg1=outputs/igsl_ppo_cont --name table_d   # the distillers (Table D)
    python benchmarks/igsl_table.py k1=... k2=... k4=... k8=... --name table_e   # the clusters (Table E)
    python benchmarks/igsl_table.py k4=benchmarks/results/igsl_compare.json#kl4 k2=outputs/igsl_k2 ...
        # an arm from a committed table (its run directory gone)
        -> benchmarks/results/<name>.json, docs/figures/<name>.png

A loop's frames count its start policy's (from ``start_meta`` or the start run's ``result.json``
where found) plus every iteration's specialists and distillation (not the specialists' for a DAPG
arm with ``dapg.bc_coeff=0``, which learns nothing from them: PPO from the start on the same frames,
``ppo_sg1=...`` below). A loop still running is read as far as its ``igsl.json`` got (an iteration
whose specialists are evaluated and not yet distilled: a row with ``"pending": true`` and no generalist).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib
from _meta import label_and_path, repo_path, run_metadata

from torchrl_dexgrasp.configs.objects import SPLITS

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _start_frames(run: Path) -> int:
    """The frames of the loop's start policy: as its result file records them (``start_meta``), else
    from the start run's ``result.json`` where its result file (or, for a loop still running, its hydra
    config) names the start run, else a vision run's own VG_1 distillation (else 0). A vision loop is
    read from its run directory (``outputs/<run>``, not ``<run>/loop``) for its start to be found."""
    result, config = run / "result.json", run / ".hydra" / "config.yaml"
    if result.is_file():
        record = json.loads(result.read_text())
        if "frames" in (record.get("start_meta") or {}):
            return int(record["start_meta"]["frames"])
        start = record.get("start")
        if not start and "loop" in record:  # a vision run that distilled its VG_1 itself: that run's frames
            return int((record.get("final") or {}).get("frames", 0))
    elif config.is_file():
        import yaml

        start = (yaml.safe_load(config.read_text()) or {}).get("start")
    else:
        return 0
    start = (Path(start) if Path(start).is_absolute() else ROOT / start) if start else None
    if start is not None and (start / "result.json").is_file():
        return int(json.loads((start / "result.json").read_text())["final"]["frames"])
    if start is not None and start.is_file():  # a policy file (a committed one): its meta has its frames
        import torch

        return int(torch.load(start, map_location="cpu", weights_only=True).get("meta", {}).get("frames", 0))
    return 0


def _teachers_teach(run: Path) -> bool:
    """False for a DAPG arm whose BC weight is 0 (``dapg.bc_coeff=0``: PPO from the start policy on
    the same frames, the control of Table D): its specialists teach it nothing, so their frames are
    not counted in its own."""
    result = run / "result.json"
    if not result.is_file():
        return True
    config = json.loads(result.read_text()).get("config") or {}
    dapg = (config.get("igsl") or {}).get("distiller") == "dapg"
    return not (dapg and (config.get("dapg") or {}).get("bc_coeff") == 0)


def loop(run: Path) -> dict:
    """One loop: ``{"iterations": [{frames, specialists, generalist, splits, gain}], ...}``."""
    path = run / "igsl.json" if (run / "igsl.json").is_file() else run / "loop" / "igsl.json"
    record = json.loads(path.read_text())
    frames = _start_frames(run)
    teach = _teachers_teach(run)
    rows = [{"iteration": -1, "frames": frames, "generalist": record["initial"]["mean_held"],
             "splits": _splits(record["initial"])}]  # fmt: skip
    for it in record["iterations"]:
        frames += (it["specialist_frames"] if teach else 0) + it["distill_frames"]
        g = it["generalist"]  # None: the stop rule ended the loop on these specialists, before distilling
        rows.append({"iteration": it["iteration"], "frames": frames, "specialists": it["specialists"]["mean_held"],
                     "own_cluster": it["specialists"]["own_cluster_held"], "generalist": g and g["mean_held"],
                     "generalist_over_specialists": it.get("generalist_over_specialists"), "gain": it["gain"],
                     "splits": _splits(g or {}), "seconds": it.get("seconds")})  # fmt: skip
    pending = record.get("pending")  # specialists evaluated, the loop stopped while distilling them
    if pending and pending["iteration"] >= len(record["iterations"]):
        frames += pending["specialist_frames"] if teach else 0
        spec = pending["specialists"]
        rows.append({"iteration": pending["iteration"], "frames": frames, "specialists": spec["mean_held"],
                     "own_cluster": spec["own_cluster_held"], "generalist": None,
                     "generalist_over_specialists": None, "gain": None, "splits": {}, "pending": True})  # fmt: skip
    return {"run": repo_path(run), "stage": record.get("stage", "StateStage"), "clusters": record["clusters"],
            "distiller": record["config"].get("distiller", "dagger"), "teachers_teach": teach,
            "rows": rows}  # fmt: skip


def loop_or_committed(source: str) -> dict:
    """A loop from its run directory, or ``<table>.json#<label>``: the loop ``label`` of a table this
    script wrote before (a committed one), for an arm whose run directory is gone."""
    path, _, label = source.partition("#")
    if not label:
        return loop(Path(path))
    loops = json.loads(Path(path).read_text())["loops"]
    if label not in loops:
        raise SystemExit(f"igsl_table: {path} has no loop {label!r} (it has {sorted(loops)})")
    return loops[label]


def _splits(generalist: dict) -> dict:
    return {s: {"held": v["success_held"], "reached": v["success"], "per_scale": v.get("per_scale")}
            for s, v in (generalist.get("splits") or {}).items() if s in SPLITS}  # fmt: skip


def ppo(run: Path) -> dict:
    result = json.loads((run / "result.json").read_text())
    return {"run": repo_path(run), "frames": result["final"]["frames"],
            "splits": {s: {"held": v["success_held"], "reached": v["success"], "per_scale": v.get("per_scale")}
                       for s, v in (result.get("eval") or {}).items() if s in SPLITS}}  # fmt: skip


BAR_GROUPS = ("own clusters", *SPLITS)


def bar_values(loops: dict) -> dict[str, list]:
    """Per arm of one iteration, its generalist's held on its own clusters and on each split (None where
    not measured), after ``"start"``: the start's where every arm has the same (Table E's arms share it
    on the splits, not on their own clusters)."""

    def values(row):
        return [row["generalist"], *(row["splits"].get(s, {}).get("held") for s in SPLITS)]

    starts = [values(lp["rows"][0]) for lp in loops.values()]
    start = [v[0] if all(u == v[0] for u in v) else None for v in zip(*starts)]
    return ({"start": start} if any(v is not None for v in start) else {}) | {
        k: values(lp["rows"][1]) for k, lp in loops.items()}


def bars(loops: dict, path: Path, floor: float = 0.6) -> None:
    """Arms of one iteration each side by side (:func:`bar_values`), as bars from ``floor`` (a bar below
    it is drawn at the floor with its value written on it)."""
    groups, arms = BAR_GROUPS, bar_values(loops)
    width = 0.8 / len(arms)
    fig, ax = plt.subplots(figsize=(11, 4.2))
    for i, (label, vals) in enumerate(arms.items()):
        xs = [g + (i - (len(arms) - 1) / 2) * width for g in range(len(groups))]
        shown = [max(v, floor) if v is not None else floor for v in vals]  # None: no bar
        ax.bar(xs, [v - floor for v in shown], width, bottom=floor, label=label,
               color="lightgray" if label == "start" else None, edgecolor="black", linewidth=0.4)  # fmt: skip
        for x, v in zip(xs, vals):
            if v is not None:
                ax.text(x, max(v, floor) + 0.004, f"{100 * v:.1f}", ha="center", va="bottom", fontsize=6, rotation=90)
    ax.set_xticks(range(len(groups)), groups)
    ax.set_ylim(floor, 1.04)
    ax.set_ylabel("generalist held (deterministic)")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=7, ncol=len(arms), loc="lower center", bbox_to_anchor=(0.5, 1.0), frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("loops", nargs="+", metavar="LABEL=RUN")
    parser.add_argument("--ppo", nargs="*", default=[], metavar="LABEL=RUN", help="PPO runs to compare with")
    parser.add_argument("--name", default="igsl_compare")
    args = parser.parse_args()
    loops = {label: loop_or_committed(path) for label, path in (label_and_path(a, "igsl_table") for a in args.loops)}
    ppos = {label: ppo(Path(path)) for label, path in (label_and_path(a, "igsl_table") for a in args.ppo)}
    print(f"{'arm':>10} {'iter':>5} {'frames':>11} {'SS own':>8} {'G':>8} " + " ".join(f"{s:>16}" for s in SPLITS))
    for label, lp in loops.items():
        for r in lp["rows"]:
            cells = [f"{r['splits'][s]['held']:.3f}/{r['splits'][s]['reached']:.3f}" if s in r["splits"] else "-"
                     for s in SPLITS]  # fmt: skip
            ss = f"{r['specialists']:.3f}" if "specialists" in r else "-"
            g = "-" if r["generalist"] is None else f"{r['generalist']:.3f}"
            print(f"{label:>10} {r['iteration']:>5} {r['frames']:>11,} {ss:>8} {g:>8} "
                  + " ".join(f"{c:>16}" for c in cells))  # fmt: skip
    for label, p in ppos.items():
        cells = [f"{p['splits'][s]['held']:.3f}/{p['splits'][s]['reached']:.3f}" if s in p["splits"] else "-"
                 for s in SPLITS]  # fmt: skip
        print(f"{label:>10} {'ppo':>5} {p['frames']:>11,} {'-':>8} {'-':>8} " + " ".join(f"{c:>16}" for c in cells))
    record = {"benchmark": "igsl_table", **run_metadata(0, "compare"), "loops": loops, "ppo": ppos}
    (ROOT / "benchmarks" / "results" / f"{args.name}.json").write_text(json.dumps(record, indent=2))
    if not ppos and all(len(lp["rows"]) == 2 for lp in loops.values()):  # one iteration each: Table D, E
        bars(loops, ROOT / "docs" / "figures" / f"{args.name}.png")
        return
    fig, axes = plt.subplots(1, len(SPLITS), figsize=(13, 3.6), sharey=True)
    for ax, split in zip(axes, SPLITS):
        for label, lp in loops.items():
            pts = [(r["frames"], r["splits"][split]["held"]) for r in lp["rows"] if split in r["splits"]]
            if pts:
                ax.plot(*zip(*pts), marker="o", label=label)
        for label, p in ppos.items():
            if split in p["splits"]:
                ax.scatter([p["frames"]], [p["splits"][split]["held"]], marker="x", s=60, label=f"{label} (PPO)")
        ax.set_title(f"{split}: generalist held")
        ax.set_xlabel("frames")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("success (held)")
    axes[-1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(ROOT / "docs" / "figures" / f"{args.name}.png", dpi=120)


if __name__ == "__main__":
    main()
