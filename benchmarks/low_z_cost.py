"""What ``DexGraspEnv.object_low_z()`` (the `reference_lifted` reward's table gate) costs a step.

    python benchmarks/low_z_cost.py [--num-envs 256] [--calls 300] [--rounds 5] -> results/low_z_cost.json

For one box, the six built-in shapes and the `compare` benchmark's 64 train tasks: the env's method
(one batched product over each env's own padded hull) against one product per task present (the
method before it, kept here as the baseline), in alternating rounds on the same env state after 60
steps of random actions; checks that the two agree. Microseconds per call, median over rounds.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch
from _meta import run_metadata, write_result

from torchrl_dexgrasp.envs import DexGraspEnv
from torchrl_dexgrasp.objects.builtin import builtin_task, builtin_tasks
from torchrl_dexgrasp.stages import configs
from torchrl_dexgrasp.stages.evaluate import training_eval_sets


def per_task_products(env: DexGraspEnv) -> np.ndarray:
    """The lowest points by one product per task present (the baseline)."""
    ph, body = env.physics, env.scene.object_body
    up = ph.xmat[:, body, 6:9]
    low = np.empty(env.num_envs)
    for task in np.unique(env.task_of):
        envs = np.flatnonzero(env.task_of == task)
        low[envs] = (up[envs] @ env._hulls[task].T).min(axis=1)
    return ph.xpos[:, body, 2] + low


def scenes() -> dict:
    compare_cfg = configs.EnvConfig(objects="procedural", benchmark_preset="compare", num_tasks=64)
    compare, _, _ = training_eval_sets(compare_cfg, 8)
    return {"box": [builtin_task("box", 0.10)], "builtin_six": builtin_tasks(scale=0.08), "compare_train_64": compare}


def per_call_us(fn, calls: int) -> float:
    start = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - start) / calls * 1e6


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--num-envs", type=int, default=256)
    parser.add_argument("--calls", type=int, default=300)
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(1)
    rows = {}
    for name, tasks in scenes().items():
        env = DexGraspEnv(tasks, num_envs=args.num_envs, seed=0, reward="reference_lifted", nthread=1)
        td = env.reset()
        for _ in range(60):
            td = env.rand_step(td)
        max_diff = float(np.abs(env.object_low_z() - per_task_products(env)).max())
        times = {"object_low_z": [], "per_task_products": []}
        for _ in range(args.rounds):
            times["object_low_z"].append(per_call_us(env.object_low_z, args.calls))
            times["per_task_products"].append(per_call_us(lambda env=env: per_task_products(env), args.calls))
        med = {k: statistics.median(v) for k, v in times.items()}
        rows[name] = {"tasks": len(tasks), "tasks_present": int(len(np.unique(env.task_of))),
                      "max_hull_vertices": max(len(h) for h in env._hulls), "max_abs_diff": max_diff,
                      "us_per_call": times, "median_us": med}  # fmt: skip
        print(f"{name}: {len(tasks)} tasks, object_low_z {med['object_low_z']:.0f} us, one product per task "
              f"{med['per_task_products']:.0f} us (max diff {max_diff:.1e})")
    write_result("low_z_cost", {**run_metadata(0, "cpu"), "num_envs": args.num_envs, "calls": args.calls,
                                "rounds": args.rounds, "scenes": rows})  # fmt: skip


if __name__ == "__main__":
    main()
