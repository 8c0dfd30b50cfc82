"""Frames/s of a vision specialist (the vision loop's PPO with the backbone frozen) with and without
the frozen backbone's features computed once per update (``modules.vision.FrozenFeatures``),
beside env-only frames/s of the same vision env.

    python benchmarks/vision_specialist_throughput.py    # writes results/vision_specialist_throughput.json
    python benchmarks/vision_specialist_throughput.py --quick   # a smoke run (tiny benchmark), not saved

One round measures, back to back: ``env`` (the student's env under random actions, no policy) and
``specialist_cached`` / ``specialist_plain``: ``stages.ppo.train_ppo`` from the committed VG_1
(``--start``), its backbone frozen as the vision stage does, the vision recipe's CPU preset and the
specialists' PPO settings (64 envs x ``igsl.rollout_steps`` = 8 steps per update, Table B's 5 epochs
x 4 minibatches, the KL after every step), the same frames each; "plain" recomputes the backbone in
every pass (the code before the cache). Frames/s and the collection / update split are the runner's
own metrics. Rounds are interleaved and the median taken.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import tempfile
from pathlib import Path

import torch
from _meta import RESULTS, repo_path, run_metadata, write_result
from vision_train_throughput import bench_env, vision_config

from torchrl_dexgrasp.modules.specs import load_policy
from torchrl_dexgrasp.modules.vision import FrozenFeatures, freeze_backbone
from torchrl_dexgrasp.runners import CollectorConfig
from torchrl_dexgrasp.stages.igsl import specialists_optim
from torchrl_dexgrasp.stages.ppo import train_ppo
from torchrl_dexgrasp.stages.train import load_teachers, recipe_setup, vision_student

TEACHERS = RESULTS / "policies" / "igsl_kl4_specialists_it0.pt"
START = RESULTS / "policies" / "vision_pn_ss_2M.pt"


@contextlib.contextmanager
def no_cache():
    """PPO as before the cache: ``FrozenFeatures.of`` finds nothing to reuse."""
    of = FrozenFeatures.__dict__["of"]
    FrozenFeatures.of = classmethod(lambda cls, *a, **k: None)
    try:
        yield
    finally:
        FrozenFeatures.of = of


def bench_specialist(cfg, student, start: Path, updates: int, cached: bool) -> dict:
    """``updates`` PPO updates of a vision specialist from ``start``, its backbone frozen."""
    loaded = load_policy(start)
    actor, critic = loaded.modules["actor"], loaded.modules["critic"]
    freeze_backbone(actor)
    steps = cfg.igsl.rollout_steps
    frames = cfg.env.num_envs * steps * updates
    with tempfile.TemporaryDirectory() as tmp, contextlib.nullcontext() if cached else no_cache():
        res = train_ppo(student.make_env, tmp, collector=CollectorConfig(frames, steps), loss=cfg.loss,
                        optim=specialists_optim(cfg.optim, cfg.igsl), actor=actor, critic=critic, spec=loaded.spec,
                        seed=cfg.seed, progress=False)  # fmt: skip
    m = res.metrics
    return {"fps": m["time/fps"], "collect_s": m["time/collect_s"], "update_s": m["time/update_s"],
            "frames": m["frames"], "updates": m["updates"]}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--teachers", type=Path, default=TEACHERS, help="the state teachers VG_1 was distilled from")
    parser.add_argument("--start", type=Path, default=START, help="a saved vision student (VG_1) with its critic")
    parser.add_argument("--updates", type=int, default=12, help="PPO updates per measurement")
    parser.add_argument("--env-steps", type=int, default=60)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: all cores)")
    parser.add_argument("--name", default="vision_specialist_throughput")
    args = parser.parse_args()
    for flag, path in (("--teachers", args.teachers), ("--start", args.start)):
        if not path.exists():
            parser.error(f"{flag} {path}: no such policy")
    torch.set_num_threads(args.threads or os.cpu_count())
    overrides = [f"teachers={args.teachers.resolve()}", f"threads={args.threads}"]
    if args.quick:
        overrides += ["env.num_envs=8", "eval.max_tasks=1"]
    cfg, _ = vision_config(overrides)
    setup = recipe_setup(cfg, "vision")
    student, _ = vision_student(cfg, setup, load_teachers(cfg.teachers).spec)
    rounds, updates = (1, 2) if args.quick else (args.rounds, args.updates)
    rows = []
    for r in range(rounds):
        row = {"env_fps": bench_env(cfg, 5 if args.quick else args.env_steps)}
        for cached in (True, False):
            key = "cached" if cached else "plain"
            row[f"specialist_{key}"] = bench_specialist(cfg, student, args.start, updates, cached)
            row[f"ratio_{key}_env"] = row[f"specialist_{key}"]["fps"] / row["env_fps"]
        rows.append(row)
        print(f"round {r}", json.dumps(row))
    med = {"env_fps": statistics.median(r["env_fps"] for r in rows)}
    for key in ("cached", "plain"):
        med[f"specialist_{key}_fps"] = statistics.median(r[f"specialist_{key}"]["fps"] for r in rows)
        med[f"ratio_{key}_env"] = statistics.median(r[f"ratio_{key}_env"] for r in rows)
        med[f"update_s_{key}"] = statistics.median(r[f"specialist_{key}"]["update_s"] for r in rows)
        med[f"collect_s_{key}"] = statistics.median(r[f"specialist_{key}"]["collect_s"] for r in rows)
    med["speedup_cached_over_plain"] = med["specialist_cached_fps"] / med["specialist_plain_fps"]
    out = {"benchmark": "vision_specialist_throughput",
           **run_metadata(cfg.seed, "quick" if args.quick else cfg.preset_name),
           "teachers": repo_path(args.teachers), "start": repo_path(args.start), "num_envs": cfg.env.num_envs,
           "rollout_steps": cfg.igsl.rollout_steps, "loss": {"epochs": cfg.loss.epochs,
                                                             "minibatches": cfg.loss.minibatches},
           "cloud": {"num_points": cfg.cloud.num_points, "resolution": cfg.cloud.resolution},
           "backbone": cfg.model.backbone, "backbone_kwargs": cfg.model.chosen_kwargs(), "updates": updates,
           "median": med, "rounds": rows,
           "note": "env: the student's env with random actions; specialist_cached / specialist_plain: train_ppo "
                   "from the saved VG_1 with its backbone frozen, with and without FrozenFeatures; fps, collect_s "
                   "and update_s are the runner's own metrics (update_s, collect_s: totals)"}  # fmt: skip
    print(json.dumps(med, indent=2))
    if not args.quick:
        write_result(args.name, out)


if __name__ == "__main__":
    main()
