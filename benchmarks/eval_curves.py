"""Learning per frame and per training second: the periodic deterministic evaluations (``eval.every``)
of several runs side by side, e.g. the vision distiller's data reuse (issue 18):

    python benchmarks/eval_curves.py r1=outputs/vision_pn_ss r0.5=outputs/vision_pn_ss_r0.5 \\
        r2=outputs/vision_pn_ss_r2 --max-frames 500000 --throughput vision_train_throughput_amd \\
        --name vision_reuse
        -> benchmarks/results/<name>.json, docs/figures/<name>.png
    # any runner recipe's runs, e.g. one PPO configuration over seeds, and when each first met a bar
    python benchmarks/eval_curves.py s0=outputs/box010_runner_amd s1=outputs/box010_runner_s1 --bar 0.8 \
        --name box010_seeds

A run is read from its ``result.json``, or, while it still trains, from its ``checkpoint.pt``; or from a
committed result, so that a run whose directory is gone can still be compared: a recipe's record kept
by ``benchmarks/learning_curves.py`` (``results/ppo_box010_runner_amd_12M.json``) or one run of an earlier
``eval_curves`` result (``results/vision_leak.json#honest``), e.g.

    python benchmarks/eval_curves.py s0=benchmarks/results/ppo_box010_runner_amd_12M.json \
        s1=outputs/box010_runner_s1 --bar 0.8 --max-frames 10000000 --name box010_seeds

Each
evaluation has its frames and the run's training seconds so far (collection + updates, across resumes;
evaluations excluded), which depend on what else shared the CPU. ``--throughput <result>`` adds a second
clock that does not: frames / the idle frames/s that ``benchmarks/vision_train_throughput.py`` measured
for the run's ``distill.replay_ratio`` and ``collector.rollout_steps``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib
from _meta import RESULTS, label_and_path, repo_path, run_metadata, write_result

from torchrl_dexgrasp.configs.objects import SPLITS

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def read_run(run: Path) -> tuple[list[dict], dict, bool]:
    """The run's periodic evaluations, its recorded config, and whether it has finished."""
    if (run / "result.json").is_file():
        record = json.loads((run / "result.json").read_text())
        return record["evals"], record.get("config", {}), True
    if (run / "checkpoint.pt").is_file():
        from torchrl_dexgrasp.utils.checkpoint import safe_load

        ckpt = safe_load(run / "checkpoint.pt")
        return ckpt["evals"], ckpt.get("config", {}), False
    raise SystemExit(f"eval_curves: {run} has neither result.json nor checkpoint.pt")


def read_source(source: str) -> tuple[list[dict] | None, list[dict] | None, dict, bool, dict]:
    """``(evals, rows, config, finished, recorded)`` of a run directory or a committed result: a run's
    raw evaluations (``evals``), or the rows an earlier ``eval_curves`` result kept (``rows``) with what it
    recorded of that run (seed, preset, knobs). ``source`` is a directory, ``<result>.json`` (a recipe's
    record, as ``learning_curves.py`` keeps it under ``"result"``) or ``<result>.json#<label>``."""
    path_s, _, label = source.partition("#")
    path = ROOT / path_s if not Path(path_s).is_absolute() else Path(path_s)
    if path.is_dir() or not path_s.endswith(".json"):
        if label:
            raise SystemExit(f"eval_curves: {source!r}: '#<label>' picks a run of a result file, not of a directory")
        evals, config, finished = read_run(path)
        return evals, None, config, finished, {}
    if not path.is_file():
        raise SystemExit(f"eval_curves: no result file {path_s}")
    data = json.loads(path.read_text())
    if "runs" in data:  # an earlier eval_curves result: its rows, as it kept them
        if label not in data["runs"]:
            raise SystemExit(f"eval_curves: {source!r}: pick one of its runs with '#<label>', one of "
                             f"{sorted(data['runs'])}")  # fmt: skip
        run = data["runs"][label]
        return None, run["evals"], {}, run.get("finished", True), run
    if label:
        raise SystemExit(f"eval_curves: {path_s} holds one run; drop '#{label}'")
    record = data.get("result", data)  # learning_curves.py keeps the run's result.json under "result"
    if "evals" not in record:
        raise SystemExit(f"eval_curves: {path_s} holds no run's periodic evaluations")
    recorded = {"run": data["run"]} if "run" in data else {}
    return record["evals"], None, record.get("config", data.get("config", {})), True, recorded


def eval_rows(evals: list[dict], max_frames: float | None, fps: float | None) -> list[dict]:
    """A run's periodic evaluations as rows: frames, clocks, held and reached per split."""
    rows = []
    for e in evals:
        if max_frames is not None and e["frames"] > max_frames + 1000:  # the batch that crosses it
            continue
        row = {"frames": e["frames"], "train_s": e.get("time/train_s"), "eval_s": e.get("time/eval_s"),
               **({"idle_s": e["frames"] / fps} if fps else {})}  # fmt: skip
        for split in SPLITS:
            if f"eval/{split}/success_held" in e:
                row[split] = {"held": e[f"eval/{split}/success_held"], "reached": e[f"eval/{split}/success"]}
        rows.append(row)
    return rows


def _knob(config: dict, group: str, name: str, default: float) -> float:
    return float((config.get(group) or {}).get(name, default))


def idle_fps(throughput: dict, ratio: float, steps: int) -> float | None:
    """The idle frames/s ``vision_train_throughput.py`` measured at replay ratio ``ratio`` and ``steps``
    env steps per update (its keys ``train_r<r>[_t<T>]_fps``), or None where it did not measure them."""
    r = f"{ratio:g}"
    key = f"train_r{r}_fps" if steps == 1 else f"train_r{r}_t{steps}_fps"
    return throughput.get("median", {}).get(key)


def first_at(rows: list[dict], bar: float) -> int | None:
    """The frames of the first evaluation whose held rate is at least ``bar`` on every split it has."""
    return next((r["frames"] for r in rows if all(r[s]["held"] >= bar for s in SPLITS if s in r)), None)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", metavar="LABEL=RUN")
    parser.add_argument("--max-frames", type=float, help="only evaluations up to this many frames")
    parser.add_argument("--throughput", help="a vision_train_throughput result name (benchmarks/results/<it>.json)")
    parser.add_argument("--bar", type=float,
                        help="report the first evaluation whose held rate reaches this on every split")  # fmt: skip
    parser.add_argument("--name", required=True)
    parser.add_argument("--note", default="")
    args = parser.parse_args()

    throughput = json.loads((RESULTS / f"{args.throughput}.json").read_text()) if args.throughput else None
    runs = {}
    for item in args.runs:
        label, path = label_and_path(item, "eval_curves")
        evals, kept, config, finished, recorded = read_source(path)
        ratio = recorded.get("replay_ratio", _knob(config, "distill", "replay_ratio", 1.0))
        steps = int(recorded.get("rollout_steps", _knob(config, "collector", "rollout_steps", 1)))
        fps = idle_fps(throughput, ratio, steps) if throughput else None
        if kept is None:
            rows = eval_rows(evals, args.max_frames, fps)
        else:  # already rows: only the frame limit and this call's idle clock apply
            rows = [{**{k: v for k, v in r.items() if k != "idle_s"}, **({"idle_s": r["frames"] / fps} if fps else {})}
                    for r in kept if args.max_frames is None or r["frames"] <= args.max_frames + 1000]  # fmt: skip
        if not rows:
            raise SystemExit(f"eval_curves: {path} has no periodic evaluation (train with eval.every > 0)")
        runs[label] = {"run": recorded.get("run") or repo_path(ROOT / path.partition("#")[0]), "source": path,
                       "finished": finished, "seed": recorded.get("seed", config.get("seed")),
                       "preset": recorded.get("preset", config.get("preset_name")), "replay_ratio": ratio,
                       "rollout_steps": steps, "idle_fps": fps, "evals": rows}  # fmt: skip
        if args.bar is not None:  # the first evaluation at the bar on every split, None if none reached it
            runs[label]["first_at_bar"] = first_at(rows, args.bar)
        last = rows[-1]
        print(f"{label:>8}  r={ratio:g} T={steps}  {last['frames']:>9,} frames  train {last['train_s'] or 0:8.0f} s"
              + (f"  idle {last['idle_s']:7.0f} s" if fps else "")
              + "".join(f"  {s} {last[s]['held']:.3f}" for s in SPLITS if s in last)
              + (f"  first at {args.bar:g}: {runs[label]['first_at_bar']}" if args.bar is not None else "")
              )  # fmt: skip

    presets = {r["preset"] for r in runs.values()}
    first = next(iter(runs.values()))
    preset = presets.pop() if len(presets) == 1 else "mixed"
    out = {"benchmark": "eval_curves", **run_metadata(first["seed"] or 0, preset),
           "throughput": args.throughput, "bar": args.bar, "runs": runs, "note": args.note}  # fmt: skip
    write_result(args.name, out)

    most = max(r["frames"] for run in runs.values() for r in run["evals"])
    clocks = [("frames", "frames (M)", 1e6) if most > 2e6 else ("frames", "frames (k)", 1e3),
              ("train_s", "training seconds (shared CPU, h)", 3600)]  # fmt: skip
    if throughput:
        clocks.append(("idle_s", f"seconds at the idle rate of {args.throughput} (h)", 3600))
    splits = [s for s in SPLITS if any(s in r for run in runs.values() for r in run["evals"])]
    fig, ax = plt.subplots(len(clocks), len(splits), figsize=(5 * len(splits), 3.6 * len(clocks)), squeeze=False)
    for i, (clock, xlabel, scale) in enumerate(clocks):
        for j, split in enumerate(splits):
            for k, (label, run) in enumerate(runs.items()):  # a run keeps its colour where a clock lacks others
                pts = [(r[clock] / scale, r[split]["held"]) for r in run["evals"] if r.get(clock) and split in r]
                if pts:
                    ax[i][j].plot(*zip(*pts), marker="o", label=label, color=f"C{k % 10}")
            ax[i][j].set_xlabel(xlabel)
            if args.bar is not None:
                ax[i][j].axhline(args.bar, color="gray", ls="--", lw=0.8)
            ax[i][j].set_ylabel(f"{split}: held (periodic eval)")
            ax[i][j].grid(alpha=0.3)
    ax[0][-1].legend(fontsize=8)
    fig.suptitle(args.name)
    fig.tight_layout()
    path = ROOT / "docs" / "figures" / f"{args.name}.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
