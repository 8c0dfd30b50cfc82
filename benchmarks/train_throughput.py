"""Frames/s of full PPO training vs env-only stepping, side by side, at the CPU preset's and the
paper's sizes; plus the learner step in fp32 and bf16 and with 1 or all torch threads.

    python benchmarks/train_throughput.py            # writes results/train_throughput.json
    python benchmarks/train_throughput.py --quick    # a smoke run, not saved
    python benchmarks/train_throughput.py --device cuda --sizes paper   # GPU learner, CPU physics:
                                                     # writes results/train_throughput_cuda.json

For each size (envs, hidden widths) one round measures, back to back:

* ``env``: DexGraspEnv stepped with random actions (no policy), the ceiling: with one torch thread
  (``env_fps``, the ratios' denominator) and with all (``env_fps_<n>t``);
* ``collect``: the torchrl Collector with the actor (env + policy inference) on one torch thread,
  as the runner collects by default (``collector.policy_threads=1``), and on all (``collect_fps_<n>t``);
* ``train``: ``train_ppo`` for a few updates (collection + GAE + 5 epochs x 4 minibatches);
* ``learner``: one PPO minibatch step (loss, backward, clip, Adam, KL) with 1 thread and with all
  threads, and fp32 vs bf16 autocast on a 256-sample minibatch.

The ratio train/env is issue 15's target (>= 0.35 at the CPU preset). Two bounds beside it: the
FLOP bound (``flop_bound_ratio_*``): collection at env-only speed, then an update whose matmul FLOPs
(counted by FlopCounterMode, ``update_gflop``) run at the machine's measured fp32 peak, either a large
matmul's or one minibatch through the widest hidden layer's (``matmul_gflops_layer``; ``_onednn``: the same
product through oneDNN, ``optim.linear=onednn``, where this torch has it); and the bound
for overlapping collection with learning, ``(t_collect + t_update) / max(t_collect, t_update)``
applied to the measured times (on this 2-core machine both phases already use both cores).
Rounds are repeated and the median taken, because the machine is shared and noisy.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

import torch
from _meta import BatchClock, run_metadata
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.envs import TransformedEnv

from torchrl_dexgrasp.algorithms.ppo import PPO, PPOLossConfig, PPOOptimConfig, minibatch_step, update_autocast
from torchrl_dexgrasp.envs import DexGraspEnv, state_observation
from torchrl_dexgrasp.modules.linear import onednn_linear, onednn_missing
from torchrl_dexgrasp.modules.mlp import make_actor_critic
from torchrl_dexgrasp.objects.builtin import builtin_task
from torchrl_dexgrasp.runners import CheckpointConfig, CollectorConfig, learner_device
from torchrl_dexgrasp.stages.ppo import MLPConfig, train_ppo
from torchrl_dexgrasp.utils.logging import cpu_info

RESULTS = Path(__file__).parent / "results"
SIZES = {"cpu": (256, (256, 256, 128)), "paper": (1024, (1024, 1024, 512, 512))}


def make_env(num_envs: int):
    return TransformedEnv(DexGraspEnv([builtin_task("box", 0.10)], num_envs=num_envs, seed=0), state_observation())


def bench_env(env, steps: int) -> float:
    td = env.reset()
    gen = torch.Generator().manual_seed(0)
    n = env.batch_size[0]
    for _ in range(2):
        _, td = env.step_and_maybe_reset(td.set("action", torch.rand(n, 24, generator=gen) * 2 - 1))
    start = time.perf_counter()
    for _ in range(steps):
        _, td = env.step_and_maybe_reset(td.set("action", torch.rand(n, 24, generator=gen) * 2 - 1))
    return n * steps / (time.perf_counter() - start)


def collect(env, actor, batches: int):
    """One batch ``[N, 8]`` of ``env`` under ``actor`` (its time dim named, as PPO reads it), then
    ``batches`` more timed: the first batch and the frames/s of the others (None for ``batches=0``)."""
    n = env.batch_size[0]
    devices = dict.fromkeys(("env_device", "policy_device", "storing_device"), env.device)  # as the runner names them
    col = Collector(env, actor, frames_per_batch=n * 8, total_frames=n * 8 * (batches + 1), track_traj_ids=False,
                    auto_register_policy_transforms=False, **devices)  # fmt: skip
    it = iter(col)
    data = next(it)  # also the warm-up
    start = time.perf_counter()
    for _ in range(batches):
        next(it)
    fps = n * 8 * batches / (time.perf_counter() - start) if batches else None
    col.shutdown(close_env=False)
    return data.refine_names(..., "time"), fps


def bench_collect(env, actor, batches: int) -> float:
    return collect(env, actor, batches)[1]


def bench_train(num_envs: int, hidden, updates: int, device: str = "cpu", optim: PPOOptimConfig | None = None,
                warmup: int = 0, policy_threads: int = 1, loss: PPOLossConfig | None = None) -> dict:  # fmt: skip
    """``train_ppo`` for ``warmup + updates`` updates; ``fps`` over the timed ones (after ``warmup``
    batches: a compiled loss compiles in the first), ``collect_s``/``update_s`` over all. ``loss``: another
    schedule than Table B's (epochs, minibatches), for the variants that change it."""
    clock = BatchClock()
    frames = num_envs * 8 * (updates + warmup)
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        collector = CollectorConfig(frames, policy_threads=policy_threads)
        res = train_ppo(lambda: make_env(num_envs), tmp, collector=collector, loss=loss,
                        model=MLPConfig(hidden=hidden), checkpoint=CheckpointConfig(10**9), device=device,
                        optim=optim, hooks=[clock], progress=False)  # fmt: skip
    m = res.metrics
    times = [start, *(t for t, _ in clock.times)]
    fps = num_envs * 8 * updates / (times[-1] - times[warmup]) if warmup else m["time/fps"]
    return {"fps": fps, "collect_s": m["time/collect_s"], "update_s": m["time/update_s"],
            "wall_s": m["time/wall_s"], "frames": m["frames"], "timed_updates": updates}  # fmt: skip


def bench_learner(hidden, minibatch: int, precision: str, steps: int, device: str = "cpu") -> float:
    """Seconds per PPO minibatch step."""
    device = learner_device(device)
    actor, critic = (m.to(device) for m in make_actor_critic(218, 24, hidden))
    td = TensorDict({"observation": torch.randn(minibatch, 218)}, [minibatch], device=device)
    with torch.no_grad():
        actor(td)
    td["advantage"] = torch.randn(minibatch, 1, device=device)
    td["value_target"] = torch.randn(minibatch, 1, device=device)
    ppo = PPO(actor, critic, device=device)
    autocast = update_autocast(precision, device.type)

    def step():
        minibatch_step(ppo.loss_fn, ppo.optim, td, 1.0, autocast)
        float(ppo.gaussian_kl(td))  # the adaptive lr reads it on the host: a sync, as in training

    step()
    start = time.perf_counter()
    for _ in range(steps):
        step()
    return (time.perf_counter() - start) / steps


#: the optim settings ``--variants`` trains with besides the default (issue 15); "before": the
#: reference's KL timing, read from the loss's own forward (one actor forward per minibatch fewer);
#: "fused": torch's fused Adam; "floss": optim.fused_loss (objectives/gaussian_ppo.py); "policy_all":
#: the default optim with collector.policy_threads=0 (the policy collects on all threads, as before it)
VARIANTS = {"compile": {"compile": True}, "fused": {"adam": "fused"},
            "compile+fused": {"compile": True, "adam": "fused"}, "before": {"kl_timing": "before_step"},
            "before+fused": {"kl_timing": "before_step", "adam": "fused"}, "floss": {"fused_loss": True},
            "floss+fused": {"fused_loss": True, "adam": "fused"},
            "floss+compile+fused": {"fused_loss": True, "compile": True, "adam": "fused"},
            "floss+before+fused": {"fused_loss": True, "kl_timing": "before_step", "adam": "fused"},
            "floss+compile+before+fused": {"fused_loss": True, "compile": True, "kl_timing": "before_step",
                                           "adam": "fused"},
            "policy_all": {"policy_threads": 0},
            # the update under bf16 autocast (optim.precision=bf16; =auto picks it on AMX/AVX512-BF16 CPUs for the
            # paper's widths), alone and with the fast settings
            "bf16": {"precision": "bf16"},
            "bf16+floss+compile+before+fused": {"precision": "bf16", "fused_loss": True, "compile": True,
                                                "kl_timing": "before_step", "adam": "fused"},
            # another schedule than Table B's (not the same algorithm: measure its learning before using it)
            "epochs3": {"epochs": 3},
            "epochs3+floss+compile+before+fused": {"epochs": 3, "fused_loss": True, "compile": True,
                                                   "kl_timing": "before_step", "adam": "fused"},
            # the networks' linear layers through oneDNN (optim.linear=onednn; =auto, in optim=fast, picks it
            # on AMD CPUs with AVX-512, where MKL runs its AVX2 path), alone and with the other fast settings
            "onednn": {"linear": "onednn"},
            "onednn+floss+compile+before+fused": {"linear": "onednn", "fused_loss": True, "compile": True,
                                                  "kl_timing": "before_step", "adam": "fused"}}  # fmt: skip
#: the variants' settings that are the loss's (the schedule), not the optimiser's
SCHEDULE = ("epochs", "minibatches")


def bench_matmul(dtype: torch.dtype, threads: int, reps: int = 10, shape: tuple[int, int, int] = (2048, 1024, 1024),
                 backend: str = "aten") -> float:  # fmt: skip
    """GFLOP/s of an ``m x k @ k x n`` matmul; by default 2048x1024 @ 1024x1024 (a paper-size layer on
    one minibatch); the median of ``reps`` timed calls (at least 20 for a small one). ``backend``:
    torch's ``a @ b`` ("aten") or a linear layer's product through oneDNN ("onednn", modules/linear.py)."""
    torch.set_num_threads(threads)
    m, k, n = shape
    a, b = torch.randn(m, k, dtype=dtype), torch.randn(k, n, dtype=dtype)
    if backend == "onednn":
        b_t = b.t().contiguous()  # a layer's weight, [n, k]
        product = lambda: onednn_linear(a, b_t, None)  # noqa: E731
    else:
        product = lambda: a @ b  # noqa: E731
    product()
    inner = max(1, 2 * 10**8 // (2 * m * k * n))  # calls per timing: ~0.2 GFLOP each
    times = []
    for _ in range(max(reps, 1 if m * k * n >= 10**9 else 20)):
        start = time.perf_counter()
        for _ in range(inner):
            product()
        times.append((time.perf_counter() - start) / inner)
    return 2 * m * k * n / statistics.median(times) / 1e9


#: the update whose FLOPs bound the learner: the fused loss reading the KL from its own forward
#: (optim.kl_timing=before_step), the fewest passes of the paper's schedule (the default adds one
#: actor forward per minibatch for the KL after the step)
LEAN_UPDATE = {"fused_loss": True, "kl_timing": "before_step"}


def update_flops(actor, critic, data) -> int:
    """Matmul FLOPs (forward and backward) of one lean PPO update (:data:`LEAN_UPDATE`) of ``data``:
    GAE + 5 epochs x 4 minibatches, counted by torch's FlopCounterMode on copies of the modules
    (uncompiled: the count of the same operations; the optimiser's element-wise work is not counted).
    Not of the default loss: inside ClipPPOLoss, FlopCounterMode's module tracker raises (a tensordict's
    truth value taken in its weak-key lookup)."""
    from torch.utils.flop_counter import FlopCounterMode

    a, c = copy.deepcopy((actor, critic))
    algo = PPO(a, c, optim=PPOOptimConfig(**LEAN_UPDATE))
    with FlopCounterMode(display=False) as counter:
        algo.update(data.clone())
    return counter.get_total_flops()


def flop_bound(frames: int, flops: int, env_fps: float, gflops: dict[str, float]) -> dict[str, float]:
    """The learner's FLOP bound on train/env: collection at env-only speed (the policy's inference
    free) and then an update of ``flops`` matmul FLOPs at each peak of ``gflops``, sequential (the
    paper's schedule): ``t_env / (t_env + flops / peak)``, for each peak name."""
    t_env = frames / env_fps
    return {f"flop_bound_ratio_{k}": t_env / (t_env + flops / (g * 1e9)) for k, g in gflops.items()}


def cpu_flags() -> list[str]:
    return cpu_info()[1]


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--device", default="cpu", help="the learner's device (cpu | cuda); physics stays on CPU")
    parser.add_argument("--sizes", nargs="+", choices=sorted(SIZES), default=sorted(SIZES))
    parser.add_argument("--updates", type=int, default=None, help="timed updates per training run (6 / 2 by size)")
    parser.add_argument("--variants", nargs="*", default=[], choices=list(VARIANTS),
                        help="also train with these optim settings (timed after 2 warm-up updates)")
    parser.add_argument("--out", type=Path, default=None,
                        help="result file (default: results/train_throughput.json, _cuda.json for --device cuda)")
    args = parser.parse_args()
    try:  # fail before any work on a machine without that device
        device = learner_device(args.device)
    except ValueError as err:
        parser.error(str(err))
    cores = os.cpu_count()
    sizes = {"cpu": (32, (64, 64))} if args.quick else {k: SIZES[k] for k in args.sizes}
    rounds = 1 if args.quick else args.rounds
    out = {"sizes": {}, "cpu_flags": cpu_flags(), "matmul_gflops": {
        f"{name}_{t}t": bench_matmul(dtype, t, 2 if (args.quick or name == "bf16") else 10)
        for name, dtype in (("fp32", torch.float32), ("bf16", torch.bfloat16)) for t in sorted({1, cores})}}
    print("matmul GFLOP/s", out["matmul_gflops"], "flags", out["cpu_flags"])
    for name, (num_envs, hidden) in sizes.items():
        updates = 2 if args.quick else args.updates or (6 if name == "cpu" else 2)
        if device.type != "cpu" and not args.quick:
            updates = 12  # a GPU update takes milliseconds: amortise CUDA's start-up (context, cuBLAS)
        rows = []
        torch.set_num_threads(cores)
        env = make_env(num_envs)
        actor, critic = make_actor_critic(218, 24, hidden)
        batch, _ = collect(env, actor, 0)
        env.close()
        flops = update_flops(actor, critic, batch)
        minibatch = num_envs * 8 // 4
        layer = (minibatch, hidden[0], hidden[1])  # the update's widest hidden layer on one minibatch
        for r in range(rounds):
            torch.set_num_threads(cores)
            env = make_env(num_envs)
            actor, _ = make_actor_critic(218, 24, hidden)
            row = {"matmul_gflops_layer": bench_matmul(torch.float32, cores, 2 if args.quick else 10, layer)}
            if onednn_missing() is None:  # the same layer's product through oneDNN (optim.linear=onednn)
                row["matmul_gflops_layer_onednn"] = bench_matmul(torch.float32, cores, 2 if args.quick else 10, layer,
                                                                 backend="onednn")  # fmt: skip
            for threads in sorted({1, cores}):  # the runner's default collector.policy_threads=1, and all
                torch.set_num_threads(threads)
                suffix = "" if threads == 1 else f"_{threads}t"
                row[f"env_fps{suffix}"] = bench_env(env, 20 if args.quick else 100)
                row[f"collect_fps{suffix}"] = bench_collect(env, actor, 2 if args.quick else 5)
            torch.set_num_threads(cores)
            env.close()
            row["train"] = bench_train(num_envs, hidden, updates, args.device)
            for variant in args.variants:  # the same training with optim settings of issue 15
                settings = dict(VARIANTS[variant])
                threads = settings.pop("policy_threads", 1)
                schedule = {k: settings.pop(k) for k in SCHEDULE if k in settings}
                row[f"train_{variant}"] = bench_train(num_envs, hidden, updates, args.device,
                                                      PPOOptimConfig(**settings), warmup=2, policy_threads=threads,
                                                      loss=PPOLossConfig(**schedule) if schedule else None)  # fmt: skip
                row[f"ratio_train_{variant}_env"] = row[f"train_{variant}"]["fps"] / row["env_fps"]
            row["ratio_train_env"] = row["train"]["fps"] / row["env_fps"]
            t_c, t_u = row["train"]["collect_s"], row["train"]["update_s"]
            row["update_over_collect"] = t_u / t_c
            row["overlap_bound_ratio"] = row["ratio_train_env"] * (t_c + t_u) / max(t_c, t_u)
            steps = 1 if args.quick else 3
            if device.type == "cpu":
                for threads in sorted({1, cores}):
                    torch.set_num_threads(threads)
                    row[f"learner_step_s_fp32_{threads}t"] = bench_learner(hidden, minibatch, "fp32", steps)
                torch.set_num_threads(cores)
                # bf16 is emulated (very slow) on CPUs without AVX512-BF16/AMX: compare on a 256-sample minibatch
                small = {p: bench_learner(hidden, 256, p, steps) for p in ("fp32", "bf16")}
                row["bf16_speedup_mb256"] = small["fp32"] / small["bf16"]
            else:
                for p in ("fp32", "bf16"):
                    row[f"learner_step_s_{p}_{args.device}"] = bench_learner(hidden, minibatch, p, 10, args.device)
            rows.append(row)
            print(name, f"round {r}", json.dumps(row))
        med = {k: statistics.median(r[k] for r in rows) for k in rows[0] if not isinstance(rows[0][k], dict)}
        med["train_fps"] = statistics.median(r["train"]["fps"] for r in rows)
        for variant in args.variants:
            med[f"train_{variant}_fps"] = statistics.median(r[f"train_{variant}"]["fps"] for r in rows)
        if device.type == "cpu":  # the peaks are the CPU's: no bound for a learner elsewhere
            peaks = {"matmul": out["matmul_gflops"][f"fp32_{cores}t"], "layer": med["matmul_gflops_layer"]}
            if "matmul_gflops_layer_onednn" in med:
                peaks["layer_onednn"] = med["matmul_gflops_layer_onednn"]
            med.update(flop_bound(num_envs * 8, flops, med["env_fps"], peaks))
        out["sizes"][name] = {"num_envs": num_envs, "hidden": list(hidden), "minibatch": minibatch,
                              "update_gflop": flops / 1e9, "median": med,
                              "rounds": rows}  # fmt: skip
    out["meta"] = run_metadata(0, "+".join(args.sizes) if not args.quick else "quick")
    out["learner_device"] = args.device
    if device.type == "cuda":
        out["gpu"] = torch.cuda.get_device_name(device)
    out["note"] = ("env: DexGraspEnv with random actions, 1 torch thread (env_fps_<n>t: n threads); "
                   "collect: Collector with the actor on CPU, 1 torch thread "
                   "(collect_fps_<n>t: n threads); train: train_ppo (collector.policy_threads=1) "
                   "(Table B: 8 steps/env per update, 5 epochs, 4 minibatches; learner on learner_device); "
                   "learner_step: one minibatch step, s; bf16_speedup_mb256: fp32 time / bf16 autocast time "
                   "of a 256-sample minibatch step; "
                   "overlap_bound_ratio: train/env if collection and update overlapped perfectly; "
                   "update_gflop: matmul GFLOP of one update (FlopCounterMode) with fused_loss + "
                   "kl_timing=before_step, the fewest passes of the same schedule (the default adds one actor "
                   "forward per minibatch); "
                   "flop_bound_ratio_<peak>: train/env with env-only collection and the lean update at that fp32 "
                   "GFLOP/s on all threads: matmul (2048x1024 @ 1024x1024) or layer (one minibatch through the "
                   "widest hidden layer, matmul_gflops_layer)")  # fmt: skip
    print(json.dumps({k: v["median"] for k, v in out["sizes"].items()}, indent=2))
    if not args.quick:
        name = "train_throughput.json" if device.type == "cpu" else f"train_throughput_{device.type}.json"
        path = args.out or RESULTS / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(out, indent=2))
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
