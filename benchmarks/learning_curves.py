"""Turn a PPO run directory (CSV logs, result/eval JSON) into a committed result file and a plot.

    python benchmarks/learning_curves.py outputs/ppo/<run> --name box_ref
        -> benchmarks/results/ppo_box_ref.json, docs/figures/ppo_box_ref.png

The JSON keeps the curves (every logged update: frames, wall seconds, episode return, success
rates, reward components, KL, lr), the run's recorded config and metadata, and the final
deterministic evaluation (``recipes/evaluate.py`` result.json, if given with ``--eval``).
The plot shows success and reward components against frames and against wall time.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import matplotlib
import yaml
from _meta import label_and_path, run_metadata

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def read_scalars(run: Path) -> dict[str, dict[int, float]]:
    """``{"train/success_held": {frames: value}, ...}`` from a torchrl CSVLogger directory."""
    out = {}
    for path in sorted(run.glob("*/scalars/**/*.csv")):
        parts = path.with_suffix("").parts
        key = "/".join(parts[parts.index("scalars") + 1 :])  # "train/success_held", "eval/train/success_held"
        with path.open() as f:
            out[key] = {int(float(step)): float(value) for step, value in csv.reader(f)}
    if not out:
        raise SystemExit(f"no CSV scalars under {run} (train with logger.backend=csv)")
    return out


def curves(scalars: dict[str, dict[int, float]]) -> dict[str, list]:
    frames = sorted(scalars["time/wall_s"])
    keys = [k for k in scalars if k.startswith("train/")] + ["time/wall_s", "time/fps"]
    out = {"frames": frames}
    for key in keys:  # 5 significant digits: the curves are for plotting, not for bit-exact checks
        out[key] = [None if (v := scalars[key].get(f)) is None else float(f"{v:.5g}") for f in frames]
    evals = {k: sorted(v.items()) for k, v in scalars.items() if k.startswith("eval/")}
    if evals:  # periodic deterministic evaluations (eval.every): [[frames, value], ...]
        out["eval"] = {k: [[f, float(f"{v:.5g}")] for f, v in pts] for k, pts in evals.items()}
    return out


def _moving_mean(v, window: int) -> list[float]:
    return [sum(v[i - window + 1 : i + 1]) / window for i in range(window - 1, len(v))]


def plot(c: dict[str, list], title: str, path: Path, window: int = 25) -> None:
    frames = [f / 1e6 for f in c["frames"]]
    hours = [w / 3600 if w is not None else None for w in c["time/wall_s"]]
    ep = [(f, h, s, h2, r) for f, h, s, h2, r in zip(frames, hours, c.get("train/success", []),
          c.get("train/success_held", []), c.get("train/episode_return", [])) if s is not None]  # fmt: skip
    fig, ax = plt.subplots(1, 3, figsize=(15, 4))
    if ep:
        f, h, s, s2, r = zip(*ep)
        for axis, x, label in ((ax[0], f, "frames (M)"), (ax[1], h, "wall time (h)")):
            axis.plot(x, s2, label="held at the last step (paper)")
            axis.plot(x, s, label="reached at some step (reference)", alpha=0.7)
            axis.set_xlabel(label)
            axis.set_ylabel("train success rate")
            axis.set_ylim(-0.02, 1.02)
            axis.grid(alpha=0.3)
        ax[0].legend(loc="upper left", fontsize=8)
        twin = ax[1].twinx()
        twin.plot(h, r, color="gray", alpha=0.5)
        twin.set_ylabel("episode return", color="gray")
    for key in sorted(k for k in c if k.startswith("train/r_")):
        pts = [(x, v) for x, v in zip(frames, c[key]) if v is not None]
        x, v = zip(*pts)
        ax[2].plot(x[window - 1 :], _moving_mean(v, window), label=key.removeprefix("train/r_"), lw=0.8)
    ax[2].set_xlabel("frames (M)")
    ax[2].set_ylabel(f"mean reward per step, by component\n(mean over {window} updates = one episode)")
    ax[2].legend(fontsize=8)
    ax[2].grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)


def plot_compare(runs: dict[str, dict], title: str, path: Path, max_frames: float | None) -> None:
    """Episode return and held success of several runs against frames."""
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for label, c in runs.items():
        rows = zip(c["frames"], c.get("train/episode_return", []), c.get("train/success_held", []))
        pts = [(f / 1e6, r, s) for f, r, s in rows if r is not None and (max_frames is None or f <= max_frames)]
        f, r, s = zip(*pts)
        ax[0].plot(f, r, label=label)
        ax[1].plot(f, s, label=label)
    ax[0].set_ylabel("episode return")
    ax[1].set_ylabel("train success (held)")
    for a in ax:
        a.set_xlabel("frames (M)")
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("run", type=Path)
    parser.add_argument("--compare", nargs="*", default=[], metavar="LABEL=RUN",
                        help="also plot these runs' returns against this one's (first label: --label)")
    parser.add_argument("--compare-result", nargs="*", default=[], metavar="LABEL=JSON",
                        help="also plot the curves of these committed result files (benchmarks/results/ppo_*.json)")
    parser.add_argument("--label", default="this run")
    parser.add_argument("--max-frames", type=float, help="compare up to this many frames")
    parser.add_argument("--name", required=True)
    parser.add_argument("--eval", type=Path, help="result.json of recipes/evaluate.py on this run's policy")
    parser.add_argument("--note", default="")
    parser.add_argument("--code-commit", help="commit that trained the run, for runs stopped before result.json")
    args = parser.parse_args()
    c = curves(read_scalars(args.run))
    record = {"run": str(args.run), "note": args.note, "curves": c}
    for name in ("result.json", "metrics.json"):
        if (args.run / name).exists():
            record[name.removesuffix(".json")] = json.loads((args.run / name).read_text())
    hydra_cfg = args.run / ".hydra" / "config.yaml"
    if hydra_cfg.exists():
        cfg = yaml.safe_load(hydra_cfg.read_text())
        record["config"] = cfg
        # what trained it: result.json's commit (recorded at the start of training), else the one given
        commit = record.get("result", {}).get("commit") or args.code_commit or "unknown"
        record["meta"] = {**run_metadata(cfg.get("seed", 0), cfg.get("preset_name", "?")), "commit": commit,
                          "dirty": record.get("result", {}).get("dirty")}  # fmt: skip
    if args.eval:
        record["evaluation"] = json.loads(args.eval.read_text())
    out = ROOT / "benchmarks" / "results" / f"ppo_{args.name}.json"
    plot(c, args.note or args.name, ROOT / "docs" / "figures" / f"ppo_{args.name}.png")
    if args.compare or args.compare_result:
        runs = {args.label: c}
        record["compared_with"] = {}
        for item in args.compare_result:
            label, path = label_and_path(item, "learning_curves", "JSON")
            runs[label] = json.loads(Path(path).read_text())["curves"]
            record["compared_with"][label] = {"result_file": path}
        for item in args.compare:
            label, run = label_and_path(item, "learning_curves", "RUN")
            runs[label] = curves(read_scalars(Path(run)))
            overrides = Path(run) / ".hydra" / "overrides.yaml"
            record["compared_with"][label] = {
                "run": run, "overrides": yaml.safe_load(overrides.read_text()) if overrides.exists() else None,
                "curves": runs[label]}  # fmt: skip
        plot_compare(runs, args.note or args.name, ROOT / "docs" / "figures" / f"ppo_{args.name}_compare.png",
                     args.max_frames)  # fmt: skip
    out.write_text(json.dumps(record, separators=(",", ":")))
    print("wrote", out, ROOT / "docs" / "figures" / f"ppo_{args.name}.png")


if __name__ == "__main__":
    main()
