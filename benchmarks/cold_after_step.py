"""What a physics step does to the code that runs after it: the time of a few of the env's own
operations right after ``mujoco.batch``'s step call against the same operation repeated at once
(warm), at N=256. The env's own time per step (``env_overhead.py``: about 2 ms at N=256) is spent in
forty-odd such operations, each the first of its kind since the physics streamed the simulations'
data through the caches.

    python benchmarks/cold_after_step.py     # writes results/cold_after_step.json

Each operation is timed ``--steps`` times right after a step (``cold``) and again immediately after
that (``warm``); medians. ``after_wait`` waits 1 ms (busy) between the step and the operation: if the
slowdown were the MuJoCo worker threads still spinning, it would vanish there.
"""

from __future__ import annotations

import argparse
import statistics
import time

import mujoco
import numpy as np
import torch
from _meta import run_metadata, write_result
from tensordict import TensorDict

from torchrl_dexgrasp.envs import DexGraspEnv


def operations(env: DexGraspEnv) -> dict:
    """A few of the env's own per-step operations, each a zero-argument callable on fresh inputs."""
    n, dims = env.num_envs, env._obs_dims
    flat = np.ones((n, sum(dims)), np.float32)
    sensors = env.physics.sensordata

    def tensordict():
        views = torch.from_numpy(flat).split(dims, dim=1)
        return TensorDict._new_unsafe({"robot": {f"k{i}": v for i, v in enumerate(views[:-1])}, "goal": views[-1]},
                                      batch_size=[n])  # fmt: skip

    return {
        "torch from_numpy + split into 17 views": lambda: torch.from_numpy(flat).split(dims, dim=1),
        "TensorDict._new_unsafe of those views": tensordict,
        "numpy gather of the sensor columns": lambda: sensors[:, env._sensor_cols],
        "numpy clip of the [N, 218] observation": lambda: np.clip(flat, -5.0, 5.0, out=flat),
    }


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--num-envs", type=int, default=256)
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--name", default="cold_after_step", help="results/<name>.json")
    args = parser.parse_args()
    torch.set_num_threads(1)
    rows = []
    for nthread in (2, 1):
        env = DexGraspEnv(num_envs=args.num_envs, seed=args.seed, nthread=nthread)
        env.reset()
        batch, stage = env.physics.batch, int(mujoco.mjtStage.mjSTAGE_VEL)
        for name, op in operations(env).items():
            times = {"cold": [], "warm": [], "after_wait": []}
            for _ in range(args.steps):
                batch.step(nstep=env.substeps, stage=stage)
                for kind in ("cold", "warm"):
                    start = time.perf_counter()
                    op()
                    times[kind].append(time.perf_counter() - start)
                batch.step(nstep=env.substeps, stage=stage)
                wait = time.perf_counter()
                while time.perf_counter() - wait < 1e-3:
                    pass
                start = time.perf_counter()
                op()
                times["after_wait"].append(time.perf_counter() - start)
            row = {"operation": name, "mujoco_threads": nthread,
                   **{f"{k}_us": statistics.median(v) * 1e6 for k, v in times.items()}}  # fmt: skip
            row["cold_over_warm"] = row["cold_us"] / row["warm_us"]
            rows.append(row)
            print(f"{nthread} MuJoCo threads  {name:<42} cold {row['cold_us']:7.1f} us  warm {row['warm_us']:6.1f} us"
                  f"  after 1 ms {row['after_wait_us']:7.1f} us  ({row['cold_over_warm']:.1f}x)")  # fmt: skip
        env.close()
    write_result(args.name, {"benchmark": "cold_after_step", **run_metadata(args.seed, "default"),
                             "num_envs": args.num_envs, "steps": args.steps, "results": rows})  # fmt: skip


if __name__ == "__main__":
    main()
