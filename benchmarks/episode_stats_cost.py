"""What torchrl's RewardSum + StepCounter (the runner's episode statistics) cost in collection.

    python benchmarks/episode_stats_cost.py [--rounds 3] -> benchmarks/results/episode_stats_cost.json

Collects with the same actor (the CPU preset's MLP, 256 envs, the box) through torchrl's Collector,
with and without the two transforms appended, alternating rounds so that drift on a shared machine
falls on both; reports frames/s of each and their ratio.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch
from _meta import run_metadata
from torchrl.collectors import Collector
from torchrl.envs import TransformedEnv

from torchrl_dexgrasp.envs import DexGraspEnv, state_observation
from torchrl_dexgrasp.modules.mlp import make_actor_critic
from torchrl_dexgrasp.objects.builtin import builtin_task
from torchrl_dexgrasp.runners.runner import with_episode_stats

RESULTS = Path(__file__).parent / "results"


def collect_fps(stats: bool, num_envs: int, batches: int) -> float:
    env = TransformedEnv(DexGraspEnv([builtin_task("box", 0.10)], num_envs=num_envs, seed=0), state_observation())
    if stats:
        env = with_episode_stats(env)
    torch.manual_seed(0)
    actor, _ = make_actor_critic(218, 24, hidden=(256, 256, 128), init_std=0.5)
    col = Collector(env, actor, frames_per_batch=num_envs * 8, total_frames=num_envs * 8 * (batches + 1),
                    track_traj_ids=False, auto_register_policy_transforms=False)  # fmt: skip
    it = iter(col)
    next(it)  # warm-up
    start = time.perf_counter()
    for _ in range(batches):
        next(it)
    fps = num_envs * 8 * batches / (time.perf_counter() - start)
    col.shutdown()
    return fps


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--batches", type=int, default=25)  # one episode of 200 steps = 25 batches of 8
    parser.add_argument("--num-envs", type=int, default=256)
    args = parser.parse_args()
    runs = {"plain": [], "episode_stats": []}
    for _ in range(args.rounds):
        for name in runs:
            runs[name].append(collect_fps(name == "episode_stats", args.num_envs, args.batches))
    med = {k: statistics.median(v) for k, v in runs.items()}
    out = {**run_metadata(0, "cpu"), "num_envs": args.num_envs, "batches": args.batches, "frames_per_s": runs,
           "median": med, "ratio_stats_over_plain": med["episode_stats"] / med["plain"]}  # fmt: skip
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "episode_stats_cost.json").write_text(json.dumps(out, indent=2))
    print(f"collection frames/s, median of {args.rounds}: plain {med['plain']:.0f}, with RewardSum + StepCounter "
          f"{med['episode_stats']:.0f} (ratio {out['ratio_stats_over_plain']:.3f})")


if __name__ == "__main__":
    main()
