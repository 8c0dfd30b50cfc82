"""What collection costs under a trained policy against a fresh one: the physics of grasping.

    python benchmarks/trained_collect_cost.py      # writes results/trained_collect_cost.json
    python benchmarks/trained_collect_cost.py --quick

``benchmarks/train_throughput.py`` times a few updates from scratch: a fresh policy that flails and
rarely touches the object. Mid-training, the box run's log shows collection 1.5-1.8x slower per batch
than that benchmark's, while its update costs what the benchmark says (docs/results.md). This
measures why, on the box s = 0.10 with the CPU preset's scene (256 envs, root force 277.8): torchrl's
Collector with sampled actions, as the runner collects, under a fresh CPU-preset actor and under
committed trained ones (``benchmarks/results/policies``), beside the env stepped with uniform random
actions; each after one full episode of warm-up (200 steps: the envs start in step), then timed over
one more (25 batches of 8 steps), and MuJoCo's contact count (``ncon``) read after every timed batch.
Configurations take turns, ``--rounds`` times, and medians are reported.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch
from _meta import run_metadata, write_result
from torchrl.collectors import Collector
from torchrl.envs import TransformedEnv

from torchrl_dexgrasp.configs.scene import SceneConfig
from torchrl_dexgrasp.envs import DexGraspEnv, state_observation
from torchrl_dexgrasp.modules.mlp import make_actor_critic
from torchrl_dexgrasp.modules.specs import load_policy
from torchrl_dexgrasp.objects.builtin import builtin_task
from torchrl_dexgrasp.runners.runner import with_episode_stats

POLICIES = Path(__file__).parent / "results" / "policies"
STEPS = 8  # the CPU preset's rollout_steps


def make_env(num_envs: int) -> TransformedEnv:
    scene = SceneConfig(root_force=277.8)  # the CPU preset's (recipes/config/ppo/preset/cpu.yaml)
    env = DexGraspEnv([builtin_task("box", 0.10)], num_envs=num_envs, seed=0, scene_config=scene)
    return with_episode_stats(TransformedEnv(env, state_observation()))


def contacts(env) -> float:
    return float(env.base_env.physics.batch.bind("ncon")[:].mean())


class Config:
    """One measured configuration: an env with a persistent collector (or random actions)."""

    def __init__(self, num_envs: int, actor, batches: int):
        self.env, self.batches, self.n = make_env(num_envs), batches, num_envs
        self.gen = torch.Generator().manual_seed(0)
        if actor is None:
            self.td = self.env.reset()
            self.it = None
        else:
            col = Collector(self.env, actor, frames_per_batch=num_envs * STEPS, total_frames=-1,
                            track_traj_ids=False, auto_register_policy_transforms=False)  # fmt: skip
            self.it = iter(col)
        self.measure()  # warm-up: one full episode

    def _batch(self) -> None:
        if self.it is not None:
            next(self.it)
            return
        for _ in range(STEPS):
            self.td["action"] = torch.rand(self.n, 24, generator=self.gen) * 2 - 1
            _, self.td = self.env.step_and_maybe_reset(self.td)

    def measure(self) -> tuple[float, float]:
        """Frames/s over ``batches`` batches and the mean contact count after each."""
        ncon, elapsed = [], 0.0
        for _ in range(self.batches):
            start = time.perf_counter()
            self._batch()
            elapsed += time.perf_counter() - start
            ncon.append(contacts(self.env))
        return self.n * STEPS * self.batches / elapsed, statistics.mean(ncon)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true", help="16 envs, 4 batches, one round; not saved")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--policies", nargs="*", default=["box010_runner_s1_10M", "box010_runner_amd_12M"],
                        help="committed policies (benchmarks/results/policies/<name>.pt) to collect with")  # fmt: skip
    args = parser.parse_args()
    num_envs, batches, rounds = (16, 4, 1) if args.quick else (256, 200 // STEPS, args.rounds)
    torch.set_num_threads(1)  # the runner's collector.policy_threads=1
    torch.manual_seed(0)
    fresh, _ = make_actor_critic(218, 24, hidden=(256, 256, 128), init_std=0.5)  # the CPU preset's
    actors = {"random_actions": None, "fresh_policy": fresh}
    for name in args.policies:
        path = POLICIES / f"{name}.pt"
        if not path.exists():
            parser.error(f"--policies: no committed policy {path.name} in {POLICIES}")
        actors[name] = load_policy(path).actor
    configs = {name: Config(num_envs, actor, batches) for name, actor in actors.items()}
    runs = {name: [] for name in configs}
    for r in range(rounds):
        for name, cfg in configs.items():
            runs[name].append(cfg.measure())
        print(f"round {r}", {k: f"{v[-1][0]:.0f} frames/s, ncon {v[-1][1]:.1f}" for k, v in runs.items()}, flush=True)
    med = {k: {"fps": statistics.median(f for f, _ in v), "ncon": statistics.median(c for _, c in v)}
           for k, v in runs.items()}  # fmt: skip
    base = med["fresh_policy"]["fps"]
    for k, m in med.items():
        m["time_per_frame_over_fresh"] = base / m["fps"]
        print(f"{k:24s} {m['fps']:8.0f} frames/s  x{m['time_per_frame_over_fresh']:.2f} the fresh policy's time  "
              f"contacts {m['ncon']:.1f}")  # fmt: skip
    out = {"num_envs": num_envs, "batches_per_measurement": batches, "rollout_steps": STEPS,
           "median": med, "rounds": {k: [{"fps": f, "ncon": c} for f, c in v] for k, v in runs.items()},
           "meta": run_metadata(0, "cpu"),
           "note": "Collector frames/s (sampled actions, 1 torch thread) under each policy, random_actions: "
                   "the env stepped with uniform random actions; ncon: MuJoCo's contacts per env after each "
                   "timed batch, mean; time_per_frame_over_fresh: the fresh policy's frames/s over this "
                   "one's"}  # fmt: skip
    if not args.quick:
        write_result("trained_collect_cost", out)


if __name__ == "__main__":
    main()
