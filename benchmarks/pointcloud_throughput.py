"""Cost of ScenePointCloud per env-frame, and env-steps/s of the vision observation vs state only.

    python benchmarks/pointcloud_throughput.py          # writes results/pointcloud_throughput.json

For N in {32, 64} and both geom choices (collision primitives, visual meshes): ms per env-frame
of the ray casting and of the sampling, and env-steps/s of DexGraspEnv + state_observation with
and without ScenePointCloud (+ ObjectPointCloud), side by side, interleaved over rounds.
The policy is ScriptedGraspPolicy, so the hand grasps and lifts objects of the 'small' train split.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch
from _meta import run_metadata
from torchrl.envs import Compose, StepCounter, TransformedEnv

from torchrl_dexgrasp.envs import DexGraspEnv, state_observation
from torchrl_dexgrasp.modules import ScriptedGraspPolicy
from torchrl_dexgrasp.objects.tasks import procedural_benchmark
from torchrl_dexgrasp.transforms import ObjectPointCloud, ScenePointCloud

RESULTS = Path(__file__).parent / "results"


def make_env(tasks, n, seed, vision: bool, geoms: str, sampling: str, num_points: int = 1024, cull: bool = True):
    transforms = [StepCounter(), state_observation()]
    if vision:
        cloud = ScenePointCloud(geoms=geoms, sampling=sampling, num_points=num_points, cull=cull)
        transforms += [ObjectPointCloud(), cloud]
    env = TransformedEnv(DexGraspEnv(tasks, num_envs=n, seed=seed), Compose(*transforms))
    return env


def run(env, steps: int) -> tuple[float, float, float]:
    """(env-steps/s, ms/env-frame of rays, ms/env-frame of sampling) over ``steps`` scripted steps."""
    policy = ScriptedGraspPolicy()
    pc = next((t for t in env.transform if isinstance(t, ScenePointCloud)), None)
    ray_t = sample_t = 0.0
    if pc is not None:  # time the two halves of the transform by wrapping them
        name = "cast_culled" if pc.cull else "cast"
        cast, sample = getattr(pc, name), pc._sample

        def timed_cast():
            nonlocal ray_t
            t0 = time.perf_counter()
            out = cast()
            ray_t += time.perf_counter() - t0
            return out

        def timed_sample(*a):
            nonlocal sample_t
            t0 = time.perf_counter()
            out = sample(*a)
            sample_t += time.perf_counter() - t0
            return out

        setattr(pc, name, timed_cast)
        pc._sample = timed_sample
    td = env.reset()
    ray_t = sample_t = 0.0
    n = env.batch_size[0]
    start = time.perf_counter()
    for _ in range(steps):
        with torch.no_grad():
            td = policy(td)
        _, td = env.step_and_maybe_reset(td)
    wall = time.perf_counter() - start
    if pc is not None:
        setattr(pc, name, cast)
        pc._sample = sample
    return n * steps / wall, 1e3 * ray_t / (n * steps), 1e3 * sample_t / (n * steps)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--sizes", type=int, nargs="+", default=[32, 64])
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--num-points", type=int, default=1024, help="the cloud's points (the vision cpu preset: 512)")
    parser.add_argument("--only", nargs="+", default=None, help="configs to run (state, vision-collision-fps, ...)")
    parser.add_argument("--name", default="pointcloud_throughput")
    args = parser.parse_args()
    torch.set_num_threads(1)
    tasks = procedural_benchmark("small", seed=args.seed).split("train")
    configs = [("state", False, "collision", "fps", True)]
    configs += [(f"vision-{g}-{s}", True, g, s, True) for g in ("collision", "visual") for s in ("fps", "random")]
    configs += [(f"vision-{g}-fps-nocull", True, g, "fps", False) for g in ("collision", "visual")]  # every ray cast
    configs = [c for c in configs if args.only is None or c[0] in args.only]
    envs = {(name, n): make_env(tasks, n, args.seed, vision, g, s, args.num_points, cull) for n in args.sizes
            for name, vision, g, s, cull in configs}  # fmt: skip
    runs: dict = {key: [] for key in envs}
    for _ in range(args.rounds):
        for key, env in envs.items():
            runs[key].append(run(env, args.steps))
    rows = []
    for (name, n), values in runs.items():
        sps, ray, samp = (statistics.median(v[i] for v in values) for i in range(3))
        rows.append({"config": name, "N": n, "env_steps_per_s": sps, "ray_ms_per_env_frame": ray,
                     "sampling_ms_per_env_frame": samp})  # fmt: skip
    for n in args.sizes:
        base = next(r["env_steps_per_s"] for r in rows if r["N"] == n and r["config"] == "state")
        for r in rows:
            if r["N"] == n:
                r["ratio_to_state"] = r["env_steps_per_s"] / base
    print(f"\n{'config':<24}{'N':>4}{'env steps/s':>13}{'vs state':>9}{'rays ms':>9}{'sample ms':>10}")
    for r in rows:
        print(f"{r['config']:<24}{r['N']:>4}{r['env_steps_per_s']:>13,.0f}{r['ratio_to_state']:>9.2f}"
              f"{r['ray_ms_per_env_frame']:>9.2f}{r['sampling_ms_per_env_frame']:>10.2f}")  # fmt: skip
    pc = ScenePointCloud(num_points=args.num_points)
    out = {"benchmark": "pointcloud_throughput", **run_metadata(args.seed, "small"), "steps": args.steps,
           "rounds": args.rounds, "policy": "ScriptedGraspPolicy",
           "defaults": {"resolution": pc.resolution, "fovy": pc.fovy, "cameras": list(pc.cameras),
                        "num_points": pc.num_points}, "results": rows}  # fmt: skip
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{args.name}.json").write_text(json.dumps(out, indent=2))
    print(f"wrote {RESULTS / (args.name + '.json')}")


if __name__ == "__main__":
    main()
