"""Env-steps/s of DexGraspEnv under random actions, side by side with raw mujoco.batch stepping
of the same model and substeps (random controls from one start state), with a raw replay of the
env's own physics work (its start state and the controls it applied, the same step call: env/replay
is what the env adds and nothing else), and with gymnasium-robotics' HandManipulateBlock-v1 through
torchrl's GymEnv; also compared per simulated second.

    python benchmarks/env_throughput.py            # N in {64, 256, 1024}, writes results/env_throughput.json
    python benchmarks/env_throughput.py --quick    # a short smoke run (N in {16, 64}), not saved

Configurations are interleaved over ``--rounds`` rounds and the median is reported, because
the machine is shared and noisy; ratios are taken within a round (env/replay within each block of
20 steps, see ``bench_replay``). Each block also times the env's own physics calls, so the env's own
time per step (outside ``mujoco.batch``'s step) and its physics over the replay's are reported beside
the ratio: the first is free of the machine's drift, the second should be 1.

    python benchmarks/env_throughput.py --reward reference_lifted   # the recipes' reward (low_z each step)
    python benchmarks/env_throughput.py --kernel numpy              # the env's numpy step path
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Sequence
from pathlib import Path

import mujoco
import mujoco.batch
import numpy as np
import torch
from _meta import TimedBatch, run_metadata

from torchrl_dexgrasp.envs import DexGraspEnv
from torchrl_dexgrasp.envs.rewards import REWARDS
from torchrl_dexgrasp.objects.tasks import procedural_benchmark
from torchrl_dexgrasp.sim.physics import _AFTER_SETCONST, _OBJECT_FIELDS

RESULTS = Path(__file__).parent / "results"


def bench_env(env: DexGraspEnv, steps: int, gen: torch.Generator) -> float:
    td = env.reset()
    for _ in range(3):  # warm up
        td["action"] = torch.rand(env.num_envs, 24, generator=gen) * 2 - 1
        _, td = env.step_and_maybe_reset(td)
    start = time.perf_counter()
    for _ in range(steps):
        td["action"] = torch.rand(env.num_envs, 24, generator=gen) * 2 - 1
        _, td = env.step_and_maybe_reset(td)
    return env.num_envs * steps / (time.perf_counter() - start)


def batch_like(env: DexGraspEnv, persistent: bool) -> mujoco.batch.Batch:
    """A fresh ``mujoco.batch.Batch`` of the env's model and threads holding the env's objects
    (their per-simulation model fields, and what ``set_const`` derives from them)."""
    batch = mujoco.batch.Batch(env.scene.model, env.num_envs, env.physics.nthread, persistent=persistent)
    for name in _OBJECT_FIELDS:
        batch.expand(name)[:] = env.physics.batch.expanded(name)
    batch.set_const()
    for name in _AFTER_SETCONST:
        batch.expand(name)[:] = env.physics.batch.expanded(name)
    return batch


def bench_raw(env: DexGraspEnv, steps: int, rng: np.random.Generator) -> float:
    """Raw physics: the same model, objects, start states and substeps in a plain Batch (not
    persistent, no derived field computed after the step), random controls, nothing else."""
    model = env.scene.model
    env.reset()
    batch = batch_like(env, persistent=False)
    batch.reset()
    batch.bind("qpos")[:] = env.physics.qpos
    ctrl = batch.bind("ctrl")
    lo, hi = model.actuator_ctrlrange[:, 0], model.actuator_ctrlrange[:, 1]
    actions = rng.uniform(lo, hi, (steps + 3, env.num_envs, model.nu))
    for k in range(3):
        ctrl[:] = actions[k]
        batch.step(nstep=env.substeps)
    start = time.perf_counter()
    for k in range(3, steps + 3):
        ctrl[:] = actions[k]
        batch.step(nstep=env.substeps)
    return env.num_envs * steps / (time.perf_counter() - start)


def bench_replay(env: DexGraspEnv, steps: int, gen: torch.Generator, block: int = 20) -> dict:
    """The env against a raw replay of its own physics work: env and replay steps/s, the max |qpos
    difference| after any block, and the medians over blocks of replay time / env time (env/replay),
    of the env's own time per step outside ``mujoco.batch``'s step call (ms), and of the env's physics
    time over the replay's (1 when the physics is the same work at the same speed).

    All episodes start together, so a window shorter than an episode has no reset in it. The window
    is timed in blocks of ``block`` steps: the env steps a block while the controls it applies are
    recorded, then a raw persistent ``mujoco.batch.Batch`` of the same model and objects, set to the
    block's start state, replays those controls with the env's own step call (``step(nstep=substeps,
    stage=mjSTAGE_VEL)``). A shift of the machine's speed then falls on both halves of a block, and the
    ratio is the median of the blocks' (the machines we share drift by tens of percent within
    seconds). It is what the env adds: action mapping, observation, reward, success, tensor
    conversion, torchrl's step machinery.
    """
    steps = min(steps, env.episode_length - 1)
    td = env.reset()
    batch = batch_like(env, persistent=True)
    ctrl, stage = batch.bind("ctrl"), int(mujoco.mjtStage.mjSTAGE_VEL)
    timed = env.physics.batch = TimedBatch(env.physics.batch)
    env_s = replay_s = diff = 0.0
    ratios, own, physics = [], [], []
    try:
        for first in range(0, steps, block):
            k = min(block, steps - first)
            start = env.physics.get_state()
            ctrls = np.empty((k, env.num_envs, env.scene.model.nu))
            actions = [torch.rand(env.num_envs, 24, generator=gen) * 2 - 1 for _ in range(k)]
            timed.seconds = 0.0
            t0 = time.perf_counter()
            for j in range(k):
                td["action"] = actions[j]
                _, td = env.step_and_maybe_reset(td)
                ctrls[j] = env.physics.ctrl
            ours = time.perf_counter() - t0
            for name in env.physics.STATE_FIELDS:
                batch.bind(name)[...] = start[name]
            batch.forward()
            t0 = time.perf_counter()
            for j in range(k):
                ctrl[:] = ctrls[j]
                batch.step(nstep=env.substeps, stage=stage)
            replay = time.perf_counter() - t0
            diff = max(diff, float(np.abs(batch.bind("qpos") - env.physics.qpos).max()))
            env_s, replay_s = env_s + ours, replay_s + replay
            ratios.append(replay / ours)
            own.append((ours - timed.seconds) / k * 1e3)
            physics.append(timed.seconds / replay)
    finally:
        env.physics.batch = timed._batch
    n = env.num_envs * steps
    return {"env_steps_per_s": n / env_s, "replay_steps_per_s": n / replay_s, "max_qpos_diff": diff,
            "ratio": statistics.median(ratios), "env_own_ms": statistics.median(own),
            "physics_over_replay": statistics.median(physics)}  # fmt: skip


def _patch_gymnasium_robotics_joint_helpers() -> None:
    """gymnasium-robotics 1.4.2's joint qpos/qvel helpers assert ``np.int32 in (mjtJoint, ...)``,
    which is False under mujoco 4 (its enums no longer compare inside a tuple), so every
    Shadow Hand env fails at reset. Replace them by equivalents that compare ints."""
    from gymnasium_robotics.utils import mujoco_utils

    ndims = {int(mujoco.mjtJoint.mjJNT_FREE): (7, 6), int(mujoco.mjtJoint.mjJNT_BALL): (4, 3)}

    def span(model, name, vel):
        joint = model.joint(name)
        qdim, vdim = ndims.get(int(model.jnt_type[joint.id]), (1, 1))
        start = int(model.jnt_dofadr[joint.id] if vel else model.jnt_qposadr[joint.id])
        return slice(start, start + (vdim if vel else qdim))

    def get_qpos(model, data, name):
        return data.qpos[span(model, name, False)].copy()

    def get_qvel(model, data, name):
        return data.qvel[span(model, name, True)].copy()

    def set_qpos(model, data, name, value):
        data.qpos[span(model, name, False)] = value

    def set_qvel(model, data, name, value):
        data.qvel[span(model, name, True)] = value

    mujoco_utils.get_joint_qpos, mujoco_utils.get_joint_qvel = get_qpos, get_qvel
    mujoco_utils.set_joint_qpos, mujoco_utils.set_joint_qvel = set_qpos, set_qvel


def bench_gym(steps: int) -> tuple[float, float] | None:
    """HandManipulateBlock-v1 through torchrl's GymEnv: (env-steps/s, simulated s per step)."""
    try:
        import gymnasium as gym
        import gymnasium_robotics
        from torchrl.envs import GymEnv
    except ImportError:
        return None
    gym.register_envs(gymnasium_robotics)
    _patch_gymnasium_robotics_joint_helpers()
    env = GymEnv("HandManipulateBlock-v1")
    dt = float(env._env.unwrapped.dt)
    td = env.reset()
    for _ in range(3):
        _, td = env.step_and_maybe_reset(env.rand_action(td))
    start = time.perf_counter()
    for _ in range(steps):
        _, td = env.step_and_maybe_reset(env.rand_action(td))
    rate = steps / (time.perf_counter() - start)
    env.close()
    return rate, dt


def bench_distinct(counts: Sequence[int], n: int, steps: int, rounds: int, seed: int) -> list[dict]:
    """Env-steps/s at N=n with k distinct procedural objects in the model, env i on task i % k."""
    train = procedural_benchmark("small", seed=seed).split("train")
    envs = {}
    for k in counts:
        start = time.perf_counter()
        env = DexGraspEnv(train.subset(range(k)), num_envs=n, seed=seed)
        env.set_tasks(range(k), mode="fixed")
        envs[k] = (env, time.perf_counter() - start)
    gen = torch.Generator().manual_seed(seed)
    runs: dict[int, list[float]] = {k: [] for k in counts}
    for _ in range(rounds):
        for k, (env, _) in envs.items():
            runs[k].append(bench_env(env, steps, gen))
    return [{"distinct_objects": k, "N": n, "env_steps_per_s": statistics.median(runs[k]),
             "max_parts": envs[k][0].scene.config.max_parts, "build_s": envs[k][1]} for k in counts]  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--sizes", type=int, nargs="+", default=[64, 256, 1024])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--frames", type=int, default=20_000, help="env-steps per measurement")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--distinct", type=int, nargs="+", default=[1, 16, 300],
                        help="distinct objects in the model for the many-objects run (N=256)")
    parser.add_argument("--reward", default="paper", choices=sorted(REWARDS),
                        help="the env's reward (paper: its default; the recipes train with reference_lifted)")
    parser.add_argument("--kernel", default="auto", choices=["auto", "numba", "numpy"],
                        help="DexGraspEnv's step kernel (auto: numba where it imports)")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--name", default="env_throughput", help="results/<name>.json")
    args = parser.parse_args()
    if args.quick:
        args.sizes, args.rounds, args.frames, args.distinct = [16, 64], 1, 2_000, [1, 4]
    torch.set_num_threads(1)
    gen = torch.Generator().manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)

    envs = {n: DexGraspEnv(num_envs=n, seed=args.seed, reward=args.reward, kernel=args.kernel) for n in args.sizes}
    control_dt = envs[args.sizes[0]].scene.config.timestep * envs[args.sizes[0]].substeps
    runs: dict[str, list[float]] = {}
    ratios: dict[int, list[float]] = {n: [] for n in args.sizes}
    replay_ratios: dict[int, list[float]] = {n: [] for n in args.sizes}
    replay_diff: dict[int, float] = {}
    for _ in range(args.rounds):
        for n, env in envs.items():
            steps = max(10, args.frames // n)
            ours = bench_env(env, steps, gen)
            raw = bench_raw(env, steps, rng)
            runs.setdefault(f"dexgrasp_N{n}", []).append(ours)
            runs.setdefault(f"raw_batch_N{n}", []).append(raw)
            ratios[n].append(ours / raw)
            rep = bench_replay(env, steps, gen)
            runs.setdefault(f"dexgrasp_window_N{n}", []).append(rep["env_steps_per_s"])
            runs.setdefault(f"raw_replay_N{n}", []).append(rep["replay_steps_per_s"])
            runs.setdefault(f"env_own_ms_N{n}", []).append(rep["env_own_ms"])
            runs.setdefault(f"physics_over_replay_N{n}", []).append(rep["physics_over_replay"])
            replay_ratios[n].append(rep["ratio"])
            replay_diff[n] = max(replay_diff.get(n, 0.0), rep["max_qpos_diff"])
        gym_run = bench_gym(max(200, args.frames // 20))
        if gym_run is not None:
            runs.setdefault("gym_block", []).append(gym_run[0])
            gym_dt = gym_run[1]

    rows = []
    for n in args.sizes:
        ours = statistics.median(runs[f"dexgrasp_N{n}"])
        raw = statistics.median(runs[f"raw_batch_N{n}"])
        rows.append({"N": n, "dexgrasp_env_steps_per_s": ours, "raw_batch_env_steps_per_s": raw,
                     "ratio_env_over_raw": statistics.median(ratios[n]),
                     "raw_replay_env_steps_per_s": statistics.median(runs[f"raw_replay_N{n}"]),
                     "ratio_env_over_raw_replay": statistics.median(replay_ratios[n]),
                     "ratio_env_over_raw_replay_rounds": replay_ratios[n],
                     "replay_max_qpos_diff": replay_diff[n],
                     "env_own_ms_per_step": statistics.median(runs[f"env_own_ms_N{n}"]),
                     "env_physics_over_replay": statistics.median(runs[f"physics_over_replay_N{n}"]),
                     "dexgrasp_sim_seconds_per_s": ours * control_dt})  # fmt: skip
    gym = None
    if "gym_block" in runs:
        rate = statistics.median(runs["gym_block"])
        gym = {"env": "HandManipulateBlock-v1 via torchrl GymEnv (1 env)", "env_steps_per_s": rate,
               "sim_seconds_per_step": gym_dt, "sim_seconds_per_s": rate * gym_dt}  # fmt: skip

    print(f"\nDexGraspEnv vs raw mujoco.batch ({envs[args.sizes[0]].physics.nthread} threads, "
          f"{envs[args.sizes[0]].substeps} substeps of {envs[args.sizes[0]].scene.config.timestep:.5f} s; "
          f"median of {args.rounds} rounds)")  # fmt: skip
    print(f"{'N':>6}{'env steps/s':>14}{'raw steps/s':>14}{'env/raw':>9}{'replay/s':>12}{'env/replay':>11}"
          f"{'own ms':>8}{'phys/replay':>12}{'sim s/s':>10}")  # fmt: skip
    for r in rows:
        print(f"{r['N']:>6}{r['dexgrasp_env_steps_per_s']:>14,.0f}{r['raw_batch_env_steps_per_s']:>14,.0f}"
              f"{r['ratio_env_over_raw']:>9.2f}{r['raw_replay_env_steps_per_s']:>12,.0f}"
              f"{r['ratio_env_over_raw_replay']:>11.2f}{r['env_own_ms_per_step']:>8.2f}"
              f"{r['env_physics_over_replay']:>12.3f}{r['dexgrasp_sim_seconds_per_s']:>10.1f}")  # fmt: skip
    if gym:
        best = max(rows, key=lambda r: r["dexgrasp_sim_seconds_per_s"])
        speedup = best["dexgrasp_sim_seconds_per_s"] / gym["sim_seconds_per_s"]
        print(f"{gym['env']}: {gym['env_steps_per_s']:,.0f} env-steps/s, {gym['sim_seconds_per_s']:.1f} sim s/s "
              f"(dt {gym['sim_seconds_per_step']} s); DexGraspEnv at N={best['N']} simulates "
              f"{speedup:.1f}x more seconds per second")  # fmt: skip
    distinct = bench_distinct(args.distinct, 256, max(10, args.frames // 256), args.rounds, args.seed)
    print("\nmany objects in one model (procedural 'small' train tasks, N=256, random actions)")
    print(f"{'objects':>8}{'max parts':>10}{'env steps/s':>14}{'build s':>9}")
    for r in distinct:
        print(f"{r['distinct_objects']:>8}{r['max_parts']:>10}{r['env_steps_per_s']:>14,.0f}{r['build_s']:>9.2f}")
    if not args.quick:
        RESULTS.mkdir(exist_ok=True)
        out = {"benchmark": "env_throughput", **run_metadata(args.seed, "default"), "reward": args.reward,
               "kernel": envs[args.sizes[0]].kernel,
               "rounds": args.rounds,
               "frames_per_measurement": args.frames, "policy": "uniform random actions in [-1, 1]",
               "results": rows, "gym_baseline": gym, "distinct_objects": distinct, "raw_runs": runs}  # fmt: skip
        path = RESULTS / f"{args.name}.json"
        path.write_text(json.dumps(out, indent=2))
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
