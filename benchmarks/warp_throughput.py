"""Env-steps/s of DexGraspEnv on MuJoCo Warp (``physics="warp"``) beside the same env on
``mujoco.batch``, random actions, one process.

    python benchmarks/warp_throughput.py --warp-device cuda --sizes 1024 4096 16384   # on a GPU machine
    python benchmarks/warp_throughput.py --warp-device cpu --sizes 16 64 --name warp_throughput_cpu

Writes results/<name>.json (default ``warp_throughput_<device type>``). The anchor of the issue is
Isaac Lab's Shadow Hand at about 200k env-steps/s on one consumer GPU. The first Warp call compiles
its kernels (minutes on a CPU; cached in ``~/.cache/warp``): it is excluded, as are 3 warm-up steps.
The env keeps numpy state on the host (docs/distributed.md), so a GPU run includes the transfers.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch
from _meta import run_metadata

from torchrl_dexgrasp.envs import DexGraspEnv
from torchrl_dexgrasp.sim.warp_physics import warp_available

RESULTS = Path(__file__).parent / "results"


def rate(env: DexGraspEnv, steps: int, gen: torch.Generator) -> float:
    td = env.reset()
    for _ in range(3):
        _, td = env.step_and_maybe_reset(td.set("action", torch.rand(env.num_envs, 24, generator=gen) * 2 - 1))
    start = time.perf_counter()
    for _ in range(steps):
        _, td = env.step_and_maybe_reset(td.set("action", torch.rand(env.num_envs, 24, generator=gen) * 2 - 1))
    return steps * env.num_envs / (time.perf_counter() - start)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[1024, 4096])
    p.add_argument("--steps", type=int, default=50)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--warp-device", default="cuda")
    p.add_argument("--name", default=None)
    args = p.parse_args()
    why = warp_available()
    if why is not None:
        raise SystemExit(f"warp_throughput: {why}")
    gen = torch.Generator().manual_seed(0)
    rows = []
    for n in args.sizes:
        envs = {"mujoco": DexGraspEnv(num_envs=n, seed=0),
                "warp": DexGraspEnv(num_envs=n, seed=0, physics="warp", warp_device=args.warp_device)}  # fmt: skip
        rate(envs["warp"], 1, gen)  # compiles the kernels
        runs = {k: [] for k in envs}
        for _ in range(args.rounds):
            for k, env in envs.items():
                runs[k].append(rate(env, args.steps, gen))
        row = {"N": n, **{f"{k}_env_steps_per_s": statistics.median(v) for k, v in runs.items()}}
        row["warp_over_mujoco"] = row["warp_env_steps_per_s"] / row["mujoco_env_steps_per_s"]
        rows.append(row)
        print(f"N={n:6d}  mujoco.batch {row['mujoco_env_steps_per_s']:10,.0f}  warp({args.warp_device}) "
              f"{row['warp_env_steps_per_s']:10,.0f}  ratio {row['warp_over_mujoco']:.2f}", flush=True)  # fmt: skip
    import warp as wp

    device = wp.get_device(args.warp_device)
    out = {**run_metadata(0, "cpu"), "warp_device": str(device), "warp_device_name": getattr(device, "name", None),
           "warp_version": wp.config.version, "rows": rows, "steps": args.steps, "rounds": args.rounds,
           "note": "DexGraspEnv, random actions, env-steps/s (N envs x steps / s), median of rounds; mujoco.batch on "
                   "all CPU cores; Warp state mirrored to numpy on the host every step"}  # fmt: skip
    name = args.name or f"warp_throughput_{device.is_cuda and 'cuda' or 'cpu'}"
    path = RESULTS / f"{name}.json"
    path.write_text(json.dumps(out, indent=2))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
