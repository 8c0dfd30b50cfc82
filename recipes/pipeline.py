"""The whole method, stage after stage, each through its own recipe (Algorithm A of the paper):

    1. autoencoder   recipes/train_autoencoder.py   the geometry encoder E on the benchmark's P_0 clouds
    2. curriculum    recipes/curriculum.py          GeoCurriculum PPO with z = E(P_0) in the state: SG_1
    3. igsl          recipes/igsl.py                specialists per GeoCluster, distilled, repeated
    4. vision        recipes/vision.py              the last state specialists into the vision student

    python recipes/pipeline.py --out outputs/pipeline                    # every stage, the CPU presets
    python recipes/pipeline.py --out outputs/pipeline --stages igsl vision   # from a finished curriculum
    python recipes/pipeline.py --out outputs/pipeline --set curriculum:collector.total_frames=5000000 \\
        --set all:logger.backend=csv                                      # any recipe setting, per stage
    python recipes/pipeline.py --out /tmp/smoke --smoke                   # tiny settings: minutes, not a result
    python recipes/pipeline.py --out outputs/pipeline --dry-run           # print the commands only

Stage ``s`` runs in ``<out>/<s>`` and feeds the next (the encoder, the curriculum's run, the iGSL
run). Run it again after a kill and it goes on where it stopped: a stage with a ``result.json`` is
done and skipped, one that started resumes exactly (``resume=true``), the rest start. Every stage
runs on the benchmark ``--benchmark`` (the recipes' CPU presets use ``compare``). The log of each
stage is ``<out>/<s>.log``; the pipeline's record (commands, seconds, state) is ``<out>/pipeline.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from torchrl_dexgrasp.utils.files import atomic_write_json

ROOT = Path(__file__).resolve().parent.parent
STAGES = ("autoencoder", "curriculum", "igsl", "vision")
SCRIPTS = {"autoencoder": "train_autoencoder.py", "curriculum": "curriculum.py", "igsl": "igsl.py",
           "vision": "vision.py"}  # fmt: skip

#: tiny settings of every stage (on the ``tiny`` benchmark), for a smoke run of the chain and its test
SMOKE = {
    "autoencoder": ["data.num_samples=64", "data.points=128", "optim.steps=3",
                    "optim.batch_size=4", "eval.every=3", "checkpoint.every=3"],
    "curriculum": ["env.num_tasks=6", "env.num_envs=8", "env.episode_length=16", "model.hidden=[32]",
                   "collector.total_frames=256", "curriculum.levels=[1,3]", "curriculum.stage_frames=[64,128]",
                   "curriculum.bank_samples=24", "eval.episodes_per_task=1", "eval.max_tasks=1"],
    "igsl": ["env.num_tasks=6", "env.num_envs=8", "env.episode_length=16", "igsl.clusters=2",
             "igsl.max_iterations=1", "igsl.specialist_frames=32", "igsl.distill_frames=16", "igsl.rollout_steps=2",
             "igsl.eval_entries=2", "igsl.bank_samples=24", "distill.buffer_steps=4", "distill.epochs=1",
             "eval.episodes_per_task=1", "eval.max_tasks=1"],
    "vision": ["env.num_tasks=6", "env.num_envs=4", "env.episode_length=16", "cloud.resolution=8",
               "cloud.num_points=32", "model.pn={point_widths:[8,16],head_widths:[16],out_dim:8}",
               "model.hidden=[16]", "model.critic_hidden=[16]", "collector.total_frames=16", "distill.buffer_steps=4",
               "distill.epochs=1", "eval.episodes_per_task=1", "eval.max_tasks=1"],
}  # fmt: skip


def stage_state(stage: str, run: Path) -> str:
    """``"done"`` (its ``result.json`` is written), ``"started"`` (a checkpoint to resume) or ``"new"``."""
    if (run / "result.json").exists():
        return "done"
    started = (run / "checkpoint.pt").exists() or (stage == "igsl" and (run / "iter_0").exists())
    return "started" if started else "new"


def stage_command(stage: str, out: Path, benchmark: str, extra: list[str]) -> list[str]:
    """The recipe command of ``stage`` in ``out/<stage>``, fed by the stages before it."""
    run = out / stage
    encoder = out / "autoencoder" / "encoder.pt"
    links = {"autoencoder": [f"benchmark.preset={benchmark}"],
             "curriculum": [f"env.benchmark_preset={benchmark}", f"env.latent={encoder}"],
             "igsl": [f"env.benchmark_preset={benchmark}", f"env.latent={encoder}", f"start={out / 'curriculum'}"],
             "vision": [f"env.benchmark_preset={benchmark}", f"env.latent={encoder}", f"teachers={out / 'igsl'}"]}
    script = os.path.relpath(ROOT / "recipes" / SCRIPTS[stage])  # relative: the record holds no local path
    cmd = [sys.executable, script, f"hydra.run.dir={run}", *links[stage], *extra]
    if stage_state(stage, run) == "started":
        cmd.append("resume=true")
    return cmd


def parse_sets(values: list[str]) -> dict[str, list[str]]:
    """``--set stage:key=value`` (``all:`` for every stage) as each stage's extra overrides."""
    extra: dict[str, list[str]] = {s: [] for s in STAGES}
    for value in values:
        stage, sep, override = value.partition(":")
        if not sep or "=" not in override or (stage not in STAGES and stage != "all"):
            raise ValueError(f"--set {value!r}: expected <stage>:<key>=<value> with stage one of "
                             f"{', '.join(STAGES)} or all")  # fmt: skip
        for s in STAGES if stage == "all" else [stage]:
            extra[s].append(override)
    return extra


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    parser.add_argument("--out", type=Path, required=True, help="the pipeline's directory (one run per stage)")
    parser.add_argument("--stages", nargs="+", choices=STAGES, default=list(STAGES))
    parser.add_argument("--benchmark", default="compare", help="the procedural benchmark preset of every stage")
    parser.add_argument("--set", action="append", default=[], metavar="STAGE:KEY=VALUE",
                        help="a recipe setting of one stage (or all:), repeatable")
    parser.add_argument("--smoke", action="store_true", help="tiny settings everywhere (a check of the chain)")
    parser.add_argument("--dry-run", action="store_true", help="print the commands, run nothing")
    args = parser.parse_args(argv)
    try:
        extra = parse_sets(args.set)
    except ValueError as err:
        parser.error(str(err))
    out = args.out
    first = STAGES.index(args.stages[0])
    for before in STAGES[:first]:  # a later stage needs the earlier ones' results
        if before in ("autoencoder", "curriculum", "igsl") and stage_state(before, out / before) != "done":
            parser.error(f"--stages {args.stages[0]} needs the {before} stage finished in {out / before} "
                         f"(no result.json there): run it first")  # fmt: skip
    benchmark = "tiny" if args.smoke else args.benchmark
    record_path = out / "pipeline.json"
    record = json.loads(record_path.read_text()) if record_path.exists() else {"stages": {}}
    env = {**os.environ, "WANDB_MODE": os.environ.get("WANDB_MODE", "offline")}
    for stage in args.stages:
        run = out / stage
        state = stage_state(stage, run)
        overrides = (SMOKE[stage] if args.smoke else []) + extra[stage]
        cmd = stage_command(stage, out, benchmark, overrides)
        shown = " ".join(cmd[1:])
        if state == "done":
            print(f"[pipeline] {stage}: done ({run / 'result.json'}), skipped", flush=True)
            continue
        print(f"[pipeline] {stage}: {'resuming' if state == 'started' else 'starting'}: {shown}", flush=True)
        if args.dry_run:
            continue
        out.mkdir(parents=True, exist_ok=True)
        start = time.perf_counter()
        with open(out / f"{stage}.log", "a") as log:
            proc = subprocess.run(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)
        seconds = time.perf_counter() - start
        entry = record["stages"].setdefault(stage, {"runs": []})
        entry["runs"].append({"command": cmd[1:], "seconds": seconds, "returncode": proc.returncode,
                              "resumed": state == "started"})  # fmt: skip
        atomic_write_json(record, record_path)
        if proc.returncode != 0:
            tail = (out / f"{stage}.log").read_text().strip().splitlines()[-1:] or ["(no output)"]
            print(f"[pipeline] {stage} failed (exit {proc.returncode}): {tail[0]}; log: {out / f'{stage}.log'}",
                  file=sys.stderr)  # fmt: skip
            return proc.returncode
        print(f"[pipeline] {stage}: finished in {seconds:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
