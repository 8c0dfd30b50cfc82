"""The K specialists one after another against all K at once (StackedPPO), on the same frames.

    python benchmarks/specialists_modes.py        # results/specialists_modes.json

Each specialist gets ``--frames`` frames of PPO (the CPU preset's networks and update) on its
cluster's tasks. Modes:

* ``sequential``: K runs, each on ``--envs`` envs (its batch: envs x rollout steps);
* ``stacked``: one run on ``--envs`` envs split into K groups (each member's batch is K times smaller,
  so it makes K times the updates of the sequential mode on its frames);
* ``stacked_same_batch``: one run on K x ``--envs`` envs (each member's batch as the sequential one's);
* ``sequential_1thread``: as ``sequential`` on one torch thread and one MuJoCo thread;
* ``ray``: the sequential runs as K Ray tasks of one CPU each (one torch and one MuJoCo thread), as many
  at once as the machine has cores (a local Ray cluster; its start-up is counted).

    python benchmarks/specialists_modes.py --modes sequential sequential_1thread ray --name specialists_ray_amd

Wall seconds and frames/s of the whole stage (env stepping, collection, updates; no evaluation),
on the builtin objects (K clusters of one object each; no latent, whose reset-time encoding costs
all modes alike). Run on an idle machine.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from _meta import run_metadata
from torchrl.envs import TransformedEnv

from torchrl_dexgrasp.curriculum import TaskBank
from torchrl_dexgrasp.envs import DexGraspEnv, state_observation
from torchrl_dexgrasp.modules.specs import mlp_policy_spec
from torchrl_dexgrasp.objects.builtin import builtin_task
from torchrl_dexgrasp.runners import CheckpointConfig, CollectorConfig
from torchrl_dexgrasp.stages.specialists import train_specialists

RESULTS = Path(__file__).parent / "results"
#: (row name, train_specialists mode, whether the env batch is split among the K members, one thread per run)
MODES = [("sequential", "sequential", False, False), ("stacked", "stacked", True, False),
         ("stacked_same_batch", "stacked", True, False), ("sequential_1thread", "sequential", False, True),
         ("ray", "ray", False, True)]  # fmt: skip
OBJECTS = ["box", "sphere", "cylinder", "box", "sphere", "cylinder", "box", "sphere"]
SCALES = [0.06, 0.06, 0.06, 0.08, 0.08, 0.08, 0.05, 0.05]


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--clusters", type=int, default=4)
    parser.add_argument("--envs", type=int, default=256)
    parser.add_argument("--rollout-steps", type=int, default=8)
    parser.add_argument("--frames", type=int, default=32768, help="per specialist")
    parser.add_argument("--threads", type=int, default=os.cpu_count())
    parser.add_argument("--name", default="specialists_modes")
    parser.add_argument("--modes", nargs="+", default=["sequential", "stacked", "stacked_same_batch"],
                        choices=[m for m, _, _, _ in MODES])  # fmt: skip
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    k = args.clusters
    tasks = [builtin_task(n, s) for n, s in zip(OBJECTS[:k], SCALES[:k], strict=True)]
    names = np.array([t.name for t in tasks], object)
    bank = TaskBank(np.arange(k), np.zeros(k, np.int64), np.zeros(k), np.zeros((k, 2), np.float32),
                    np.array([t.category for t in tasks], object), names)  # fmt: skip
    labels = np.arange(k)
    spec = mlp_policy_spec(218, 24, hidden=(256, 256, 128), init_std=0.5)
    rows = []
    for mode, stage_mode, per_group, one_thread in (m for m in MODES if m[0] in args.modes):
        envs = args.envs * (k if mode == "stacked_same_batch" else 1)
        threads = 1 if one_thread else args.threads
        torch.manual_seed(0)
        torch.set_num_threads(threads)
        modules = spec.build()

        def env(envs=envs, threads=threads):
            return TransformedEnv(DexGraspEnv(tasks, num_envs=envs, seed=0, nthread=threads),
                                  state_observation())  # fmt: skip

        with tempfile.TemporaryDirectory() as out:
            t0 = time.perf_counter()
            res = train_specialists(env, out, actor=modules["actor"], critic=modules["critic"], spec=spec, bank=bank,
                                    labels=labels, mode=stage_mode,
                                    collector=CollectorConfig(args.frames, args.rollout_steps),
                                    checkpoint=CheckpointConfig(10_000), progress=False)  # fmt: skip
            seconds = time.perf_counter() - t0
        torch.set_num_threads(args.threads)
        frames = args.frames * k
        collect = sum(r.metrics["time/collect_s"] for r in res.results.values())
        update = sum(r.metrics["time/update_s"] for r in res.results.values())
        member_envs = envs // (k if per_group else 1)
        rows.append({"mode": mode, "envs": envs, "threads": threads, "member_batch": member_envs * args.rollout_steps,
                     "frames": frames, "seconds": round(seconds, 2), "frames_per_s": round(frames / seconds, 1),
                     "collect_s": round(collect, 2), "update_s": round(update, 2),
                     "updates_per_member": args.frames // (member_envs * args.rollout_steps)})  # fmt: skip
        print(rows[-1], flush=True)
    base = next((r for r in rows if r["mode"] == "sequential"), rows[0])["seconds"]
    for row in rows:
        row["speed_over_sequential"] = round(base / row["seconds"], 3)
    record = {"benchmark": "specialists_modes", **run_metadata(0, "cpu"), "clusters": k,
              "rollout_steps": args.rollout_steps, "frames_per_specialist": args.frames, "threads": args.threads,
              "hidden": [256, 256, 128], "rows": rows}  # fmt: skip
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{args.name}.json").write_text(json.dumps(record, indent=2))


if __name__ == "__main__":
    main()
