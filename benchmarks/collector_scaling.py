"""Frames/s of collection and of full PPO training through the runner, over collection workers:
in-process (``collector.workers=1``), torchrl's MultiSync/MultiAsyncCollector (``backend=process``)
and torchrl's RayCollector on a local Ray cluster (``backend=ray``).

    python benchmarks/collector_scaling.py              # writes results/collector_scaling.json
    python benchmarks/collector_scaling.py --quick      # a smoke run, not saved
    python benchmarks/collector_scaling.py --rows process:2:128 ray:2:128   # some rows only

A row is ``backend:workers:envs_per_worker[:async]``. Each row runs the CPU preset's PPO (256-256-128
actor and critic, 8 steps per env per update, 5 epochs x 4 minibatches) through
:class:`~torchrl_dexgrasp.runners.Runner` twice: once with PPO's update (``train``) and once with
an algorithm that learns nothing (``collect``: the collector and the weight push alone). Frames/s
are timed per batch after the warm-up batches (worker start-up excluded), medians over batches. The
physics threads are split evenly: each worker's MuJoCo pool gets ``cores // workers`` threads.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time

import torch
from _meta import BatchClock, run_metadata, write_result
from torchrl.envs import TransformedEnv

from torchrl_dexgrasp.algorithms import PPO
from torchrl_dexgrasp.algorithms.base import Algorithm
from torchrl_dexgrasp.envs import DexGraspEnv, state_observation
from torchrl_dexgrasp.modules.specs import mlp_policy_spec
from torchrl_dexgrasp.objects.builtin import builtin_task
from torchrl_dexgrasp.runners import CheckpointConfig, CollectorConfig, Runner

DEFAULT_ROWS = ["inprocess:1:256", "process:2:128", "process:2:128:async", "process:2:256", "ray:2:128"]


class EnvFactory:
    """A picklable env factory: ``num_envs`` envs of the box, ``nthread`` MuJoCo threads."""

    def __init__(self, num_envs: int, nthread: int):
        self.num_envs, self.nthread = num_envs, nthread

    def __call__(self):
        return TransformedEnv(DexGraspEnv([builtin_task("box", 0.10)], num_envs=self.num_envs, seed=0,
                                          nthread=self.nthread), state_observation())  # fmt: skip


class CollectOnly(Algorithm):
    """The CPU preset's actor and critic, no learning: the runner times collection and the weight push."""

    def __init__(self, env, device):
        spec = mlp_policy_spec(env.observation_spec["observation"].shape[-1], 24, hidden=(256, 256, 128))
        m = spec.build()
        self.policy, self.modules, self.spec = m["actor"], m, spec

    def update(self, data):
        return {}


def make_ppo(env, device):
    spec = mlp_policy_spec(env.observation_spec["observation"].shape[-1], 24, hidden=(256, 256, 128))
    return PPO(**spec.build(), device=device, spec=spec)


def bench(backend: str, workers: int, envs: int, sync: bool, algorithm, batches: int, warmup: int) -> dict:
    cores = os.cpu_count() or 1
    nthread = max(1, cores // workers)
    frames_per_batch = envs * 8 * (workers if sync else 1)
    clock = BatchClock()
    cfg = CollectorConfig(frames_per_batch * (batches + warmup), 8, workers=workers,
                          backend="process" if backend == "inprocess" else backend, sync=sync)  # fmt: skip
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        Runner(EnvFactory(envs, nthread), algorithm, tmp, collector=cfg, checkpoint=CheckpointConfig(10**9),
               hooks=[clock], progress=False).run()  # fmt: skip
    total_s = time.perf_counter() - t0
    per = [(t1 - t0_, n) for (t0_, _), (t1, n) in zip(clock.times[warmup - 1:], clock.times[warmup:])]
    fps = [n / dt for dt, n in per]
    return {"fps_median": statistics.median(fps), "fps_all": fps, "batches_timed": len(fps),
            "frames_per_batch": frames_per_batch, "mujoco_threads_per_worker": nthread,
            "wall_s_including_start": total_s}  # fmt: skip


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rows", nargs="+", default=DEFAULT_ROWS)
    p.add_argument("--batches", type=int, default=12)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--quick", action="store_true")
    p.add_argument("--name", default="collector_scaling")
    args = p.parse_args()
    if args.quick:
        args.batches, args.warmup = 2, 1
    torch.set_num_threads(os.cpu_count() or 1)
    out = {**run_metadata(0, "cpu"), "rows": {}, "torch_threads": torch.get_num_threads(),
           "batches": args.batches, "warmup": args.warmup}  # fmt: skip
    ray_started = False
    for row in args.rows:
        parts = row.split(":")
        backend, workers, envs = parts[0], int(parts[1]), int(parts[2])
        sync = not (len(parts) > 3 and parts[3] == "async")
        if backend == "ray" and not ray_started:
            import ray

            ray.init(num_cpus=os.cpu_count(), include_dashboard=False, log_to_driver=False,
                     runtime_env={"env_vars": {"PYTHONPATH": os.pathsep.join(p for p in os.sys.path if p)}})
            ray_started = True
        res = {}
        for name, algorithm in (("collect", CollectOnly), ("train", make_ppo)):
            res[name] = bench(backend, workers, envs, sync, algorithm, args.batches, args.warmup)
            print(f"{row:24s} {name:8s} {res[name]['fps_median']:9.0f} frames/s", flush=True)
        out["rows"][row] = res
    base = out["rows"].get("inprocess:1:256")
    if base:
        for r in out["rows"].values():
            for name in ("collect", "train"):
                r[name]["vs_inprocess_256"] = r[name]["fps_median"] / base[name]["fps_median"]
    out["note"] = ("rows backend:workers:envs_per_worker[:async]; collect: the runner with an algorithm that "
                   "learns nothing (collector + weight push); train: PPO CPU preset; frames/s per batch after "
                   "warm-up batches, median; MuJoCo threads per worker = cores // workers")  # fmt: skip
    if not args.quick:
        write_result(args.name, out)


if __name__ == "__main__":
    main()
