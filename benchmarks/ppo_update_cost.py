"""Seconds per PPO update of one CPU-preset batch, for each learner variant, interleaved (issue 15).

    python benchmarks/ppo_update_cost.py                  # writes results/ppo_update_cost.json
    python benchmarks/ppo_update_cost.py --quick          # a smoke run, not saved

One batch is collected once (256 envs x 8 steps of the box task, the CPU preset's 256-256-128 actor);
every variant then updates a fresh copy of the same actor and critic on a copy of that batch (GAE, 5
epochs x 4 minibatches of 512, the KL-adaptive lr), and the variants take turns, ``--rounds`` times,
so that the machine's drifts fall on all of them alike; the median is reported. A compiled variant
compiles in its first (untimed) update. Training frames/s follow as ``frames / (collect + update)``
with the collection measured in the same run (the runner's default: the policy on one torch thread).
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time

import torch
from _meta import run_metadata, write_result
from train_throughput import collect, make_env, update_flops

from torchrl_dexgrasp.algorithms.ppo import PPO, PPOLossConfig, PPOOptimConfig
from torchrl_dexgrasp.modules.mlp import make_actor_critic

VARIANTS = {
    "default": {},
    "adam_fused": {"adam": "fused"},
    "fused_loss": {"fused_loss": True},
    "fused_loss+adam_fused": {"fused_loss": True, "adam": "fused"},
    "fused_loss+compile+adam_fused": {"fused_loss": True, "compile": True, "adam": "fused"},
    "before+fused_loss+adam_fused": {"fused_loss": True, "adam": "fused", "kl_timing": "before_step"},
    "before+fused_loss+compile+adam_fused": {"fused_loss": True, "compile": True, "adam": "fused",
                                             "kl_timing": "before_step"},
}  # fmt: skip


def collect_batch(num_envs: int, hidden, batches: int):
    """The actor, critic, one collected batch ``[N, 8]`` and the collection's frames/s (1 torch thread)."""
    threads = torch.get_num_threads()
    env = make_env(num_envs)
    actor, critic = make_actor_critic(env.observation_spec["observation"].shape[-1], 24, hidden)
    torch.set_num_threads(1)  # as the runner collects (collector.policy_threads=1)
    data, fps = collect(env, actor, batches)
    env.close()
    torch.set_num_threads(threads)
    return actor, critic, data, fps


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--rounds", type=int, default=8)
    parser.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=list(VARIANTS))
    args = parser.parse_args()
    num_envs, hidden = (32, (64, 64)) if args.quick else (256, (256, 256, 128))
    rounds = 2 if args.quick else args.rounds
    actor, critic, data, collect_fps = collect_batch(num_envs, hidden, 2 if args.quick else 10)
    algos = {}
    for name in args.variants:
        a, c = copy.deepcopy((actor, critic))
        algos[name] = PPO(a, c, PPOLossConfig(), PPOOptimConfig(**VARIANTS[name]))
        algos[name].update(data.clone())  # warm-up (and compilation)
    times = {name: [] for name in algos}
    for r in range(rounds):
        for name, algo in algos.items():
            batch = data.clone()
            start = time.perf_counter()
            algo.update(batch)
            times[name].append(time.perf_counter() - start)
        print(f"round {r}", {k: round(v[-1] * 1e3, 1) for k, v in times.items()}, flush=True)
    frames = data.numel()
    collect_s = frames / collect_fps
    flops = update_flops(actor, critic, data)
    med = {name: statistics.median(v) for name, v in times.items()}
    out = {
        "num_envs": num_envs, "hidden": list(hidden), "frames_per_update": frames, "minibatch": frames // 4,
        "threads": torch.get_num_threads(), "collect_fps_1t": collect_fps,
        "update_s_median": med, "update_s_rounds": times,
        "speedup_over_default": {k: med["default"] / v for k, v in med.items()} if "default" in med else {},
        "train_fps_estimate": {k: frames / (collect_s + v) for k, v in med.items()},
        # the matmul FLOPs of the lean update (FlopCounterMode; the default's KL adds one actor forward
        # per minibatch) over each variant's time: how close the update runs to the machine's peak
        "update_gflop": flops / 1e9, "update_gflops_achieved": {k: flops / v / 1e9 for k, v in med.items()},
        "variants": {k: VARIANTS[k] for k in algos},
        "meta": run_metadata(0, "quick" if args.quick else "cpu"),
        "note": "median seconds of PPO.update on one collected batch (GAE + 5 epochs x 4 minibatches), variants "
                "interleaved; train_fps_estimate = frames / (frames / collect_fps_1t + update_s)",
    }  # fmt: skip
    for k in med:
        print(f"{k:40s} {med[k] * 1e3:7.1f} ms  x{out['speedup_over_default'].get(k, float('nan')):.2f}  "
              f"train ~{out['train_fps_estimate'][k]:.0f} frames/s  "
              f"{out['update_gflops_achieved'][k]:.0f} GFLOP/s")  # fmt: skip
    if not args.quick:
        write_result("ppo_update_cost", out)


if __name__ == "__main__":
    main()
