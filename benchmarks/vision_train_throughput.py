"""Frames/s of the vision student's distillation (recipes/vision.py) beside env-only frames/s of the
same vision env, for a few values of the distiller's data reuse (``distill.replay_ratio``).

    python benchmarks/vision_train_throughput.py      # writes results/vision_train_throughput.json
    python benchmarks/vision_train_throughput.py --quick   # a smoke run (tiny benchmark), not saved

One round measures, back to back, with the vision recipe's CPU preset (compare benchmark, 64 envs,
512-point cloud, the pn backbone of the preset) and a state teacher (default: the committed Geo(4)
generalist):

* ``env``: the student's env (DexGraspEnv + the cloud + the honest robot state) stepped with random
  actions, no policy: the ceiling;
* ``train_r{r}[_t{T}][_bf16][_fused]``: ``run_vision_recipe`` with ``distill.replay_ratio=r``,
  ``collector.rollout_steps=T`` (1, the preset's, unless said) and ``distill.precision=bf16``
  where said (``--precisions``; ``_fused``/``_foreach``: ``distill.adam``, ``--adams``; ``_onednn``:
  ``distill.linear=onednn``, ``--linears``), for the
  same frames at every T
  (every update: T env steps of every env with the student acting and the teacher labelling, then
  ``distill.epochs`` epochs over ``r x 64 x T`` buffered samples in ``distill.minibatches``
  minibatches), its frames/s and the split between collection and update time from the runner's
  own metrics.

Rounds are interleaved and the median taken (the machine is shared and noisy).
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

import torch
from _meta import RESULTS, run_metadata, write_result
from hydra import compose, initialize_config_dir

from torchrl_dexgrasp.stages import configs
from torchrl_dexgrasp.stages.train import load_teachers, recipe_setup, run_vision_recipe, vision_student

ROOT = Path(__file__).resolve().parents[1]
TEACHER = RESULTS / "policies" / "curriculum_geo4_20M.pt"
configs.register()  # the recipes' structured schemas, which their yaml files extend


def vision_config(overrides: list[str]):
    """The vision recipe's config with ``overrides`` (as on its command line) and the composed raw config."""
    with initialize_config_dir(str(ROOT / "recipes" / "config" / "vision"), version_base=None):
        raw = compose("vision", overrides=overrides)
    return configs.to_object(raw, "vision"), raw


def bench_env(cfg, steps: int) -> float:
    """Env-steps/s of the student's env under uniform random actions."""
    setup = recipe_setup(cfg, "vision")
    student, _ = vision_student(cfg, setup, load_teachers(cfg.teachers).spec)
    env = student.make_env()
    gen = torch.Generator().manual_seed(0)
    n = env.batch_size[0]
    td = env.reset()
    for _ in range(3):
        _, td = env.step_and_maybe_reset(td.set("action", torch.rand(n, 24, generator=gen) * 2 - 1))
    start = time.perf_counter()
    for _ in range(steps):
        _, td = env.step_and_maybe_reset(td.set("action", torch.rand(n, 24, generator=gen) * 2 - 1))
    fps = n * steps / (time.perf_counter() - start)
    env.close()
    return fps


def bench_train(overrides: list[str], ratio: float, rollout_steps: int, updates: int, num_envs: int,
                precision: str = "fp32", adam: str = "default", policy_threads: int | None = None,
                linear: str = "aten") -> dict:  # fmt: skip
    """The vision distillation of ``num_envs`` envs for ``updates`` updates of ``rollout_steps`` env
    steps at ``replay_ratio=ratio``, ``distill.precision=precision`` and ``distill.adam=adam``: the
    runner's timings."""
    with tempfile.TemporaryDirectory() as tmp:
        frames = num_envs * rollout_steps * updates
        if policy_threads is not None:
            overrides = [*overrides, f"collector.policy_threads={policy_threads}"]
        cfg, raw = vision_config([*overrides, f"distill.replay_ratio={ratio}", f"collector.total_frames={frames}",
                                  f"collector.rollout_steps={rollout_steps}", f"distill.precision={precision}",
                                  f"distill.adam={adam}", f"distill.linear={linear}", "eval.episodes_per_task=0",
                                  "eval.every=0",
                                  "logger.backend=none"])  # fmt: skip
        final = run_vision_recipe(cfg, raw, Path(tmp))["final"]
    return {"fps": final["time/fps"], "collect_s": final["time/collect_s"], "update_s": final["time/update_s"],
            "frames": final["frames"], "updates": final["updates"],
            "gradient_samples_per_frame": cfg.distill.epochs * ratio}  # fmt: skip


def variant(ratio: float, rollout_steps: int, precision: str = "fp32", adam: str = "default",
            policy_threads: int | None = None, linear: str = "aten") -> str:  # fmt: skip
    """A measurement's key: ``r{replay_ratio}`` plus ``_t{rollout_steps}`` where it is not 1,
    ``_{precision}`` where it is not fp32, ``_{adam}`` where it is not the default Adam,
    ``_pt{policy_threads}`` where ``collector.policy_threads`` is set (not the preset's) and
    ``_{linear}`` where ``distill.linear`` is not torch's."""
    return (f"r{ratio:g}" + (f"_t{rollout_steps}" if rollout_steps != 1 else "")
            + (f"_{precision}" if precision != "fp32" else "") + (f"_{adam}" if adam != "default" else "")
            + (f"_pt{policy_threads}" if policy_threads is not None else "")
            + (f"_{linear}" if linear != "aten" else ""))


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--teacher", type=Path, default=TEACHER, help="a state policy or an iGSL run directory")
    parser.add_argument("--ratios", type=float, nargs="+", default=[0.5, 1.0, 2.0])
    parser.add_argument("--rollout-steps", type=int, nargs="+", default=[1],
                        help="env steps per update (collector.rollout_steps; the preset's is 1)")  # fmt: skip
    parser.add_argument("--updates", type=int, default=60,
                        help="updates per measurement at 1 rollout step (divided by the rollout steps: every "
                             "measurement collects the same frames)")  # fmt: skip
    parser.add_argument("--precisions", nargs="+", default=["fp32"], choices=["fp32", "bf16"],
                        help="distill.precision of the update (bf16: autocast, for CPUs with AMX/AVX512-BF16)")
    parser.add_argument("--adams", nargs="+", default=["default"], choices=["default", "foreach", "fused"],
                        help="distill.adam of the update")
    parser.add_argument("--linears", nargs="+", default=["aten"], choices=["aten", "onednn"],
                        help="distill.linear (the student's linear layers: torch's MKL or oneDNN)")
    parser.add_argument("--policy-threads", type=int, nargs="+", default=[None],
                        help="collector.policy_threads (torch threads of the collecting policy; 0: all; "
                             "default: the preset's)")  # fmt: skip
    parser.add_argument("--env-steps", type=int, default=60)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: all cores)")
    parser.add_argument("--name", default="vision_train_throughput")
    args = parser.parse_args()
    if not args.teacher.exists():
        parser.error(f"--teacher {args.teacher}: no such policy or run directory")
    torch.set_num_threads(args.threads or os.cpu_count())
    overrides = [f"teachers={args.teacher.resolve()}", f"threads={args.threads}"]
    if args.quick:
        overrides += ["env.benchmark_preset=tiny", "env.num_tasks=6", "env.num_envs=8", "cloud.num_points=64",
                      "cloud.resolution=8", "eval.max_tasks=1"]  # fmt: skip
    rounds, updates = (1, 4) if args.quick else (args.rounds, args.updates)
    cfg, _ = vision_config(overrides)
    n = cfg.env.num_envs
    variants = list(itertools.product(args.ratios, args.rollout_steps, args.precisions, args.adams,
                                      args.policy_threads, args.linears))
    rows = []
    for r in range(rounds):
        row = {"env_fps": bench_env(cfg, 5 if args.quick else args.env_steps)}
        for ratio, steps, precision, adam, pt, linear in variants:
            res = bench_train(overrides, ratio, steps, max(1, updates // steps), n, precision, adam, pt, linear)
            key = variant(ratio, steps, precision, adam, pt, linear)
            row[f"train_{key}"] = res
            row[f"ratio_train_{key}_env"] = res["fps"] / row["env_fps"]
        rows.append(row)
        print(f"round {r}", json.dumps(row))
    med = {"env_fps": statistics.median(r["env_fps"] for r in rows)}
    for ratio, steps, precision, adam, pt, linear in variants:
        key = variant(ratio, steps, precision, adam, pt, linear)
        med[f"train_{key}_fps"] = statistics.median(r[f"train_{key}"]["fps"] for r in rows)
        med[f"ratio_train_{key}_env"] = statistics.median(r[f"ratio_train_{key}_env"] for r in rows)
        med[f"update_over_collect_{key}"] = statistics.median(
            r[f"train_{key}"]["update_s"] / r[f"train_{key}"]["collect_s"] for r in rows)  # fmt: skip
    out = {"benchmark": "vision_train_throughput", **run_metadata(cfg.seed, "quick" if args.quick else cfg.preset_name),
           "teacher": str(args.teacher.resolve().relative_to(ROOT)) if args.teacher.resolve().is_relative_to(ROOT)
           else args.teacher.name,
           "num_envs": n, "cloud": {"num_points": cfg.cloud.num_points, "resolution": cfg.cloud.resolution},
           "backbone": cfg.model.backbone, "backbone_kwargs": cfg.model.chosen_kwargs(),
           "distill": {"epochs": cfg.distill.epochs, "minibatches": cfg.distill.minibatches,
                       "buffer_steps": cfg.distill.buffer_steps},
           "updates": updates, "median": med, "rounds": rows,
           "note": "env: the student's env with random actions; train_r{r}: recipes/vision.py's distillation "
                   "(student acts, teacher labels, epochs x r x frames gradient samples per update); fps, "
                   "collect_s and update_s are the runner's own metrics"}  # fmt: skip
    print(json.dumps(med, indent=2))
    if not args.quick:
        write_result(args.name, out)


if __name__ == "__main__":
    main()
