"""Where a trained policy keeps the object, step by step (why "reached" > "held").

    python benchmarks/episode_trace.py outputs/<run> --scale 0.10 --name box010_std05_10M
        -> benchmarks/results/trace_box010_std05_10M.json
    python benchmarks/episode_trace.py benchmarks/results/policies/compare_state_10M.pt --benchmark-preset compare \
        --num-tasks 64 --episodes 4 --name compare_state_10M      # a procedural task set: --episodes per task

Runs ``--episodes`` deterministic episodes of the run's policy (one env each) and reports, per
step, how many objects are within the 5 cm success tolerance of the target, grasp-ready (the
reference reward's flag: its move term is non-zero) and lifted (> 5 cm above the table top), and
after the first arrival at the target, the share of steps spent there. It also counts the
grasp-ready steps in which the ``reference`` reward's lift term pays while the object has not left
the table (its origin within 3 mm of its resting height: the ``reference_rest`` gate, closed),
and those in which its origin has risen but its lowest point is still on the table (tipped onto
an edge: the ``reference_lifted`` gate, closed).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np
import torch
from _meta import run_metadata
from tensordict.nn import InteractionType, set_interaction_type
from torchrl.envs import TransformedEnv

from torchrl_dexgrasp.envs import DexGraspEnv
from torchrl_dexgrasp.envs.rewards import SUCCESS_TOLERANCE
from torchrl_dexgrasp.modules.specs import load_policy
from torchrl_dexgrasp.objects.builtin import builtin_task
from torchrl_dexgrasp.sim.scene import SceneConfig
from torchrl_dexgrasp.stages import configs
from torchrl_dexgrasp.stages.evaluate import policy_scene, training_eval_sets

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("run", type=Path)
    parser.add_argument("--category", default="box")
    parser.add_argument("--scale", type=float, default=0.10)
    parser.add_argument("--episodes", type=int, default=64, help="episodes (per task with --benchmark-preset)")
    parser.add_argument("--benchmark-preset", help="a procedural task set (e.g. compare) instead of one object")
    parser.add_argument("--num-tasks", type=int, default=64, help="its first train tasks")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--name", required=True)
    args = parser.parse_args()
    policy = load_policy(args.run)  # any saved policy, rebuilt from its spec
    actor = policy.actor
    scene = policy_scene(policy)  # the physics the policy was trained in (its record, not read again)
    if args.benchmark_preset:
        env_cfg = configs.EnvConfig(objects="procedural", benchmark_preset=args.benchmark_preset,
                                    num_tasks=args.num_tasks)  # fmt: skip
        tasks = training_eval_sets(env_cfg, 1)[0]
        what = f"procedural {args.benchmark_preset}, first {len(tasks)} train tasks"
    else:
        tasks, what = [builtin_task(args.category, args.scale)], f"{args.category} s={args.scale}"
    base = DexGraspEnv(tasks, num_envs=args.episodes * len(tasks), reward="reference", seed=args.seed,
                       scene_config=scene)  # fmt: skip
    base.set_tasks(range(len(tasks)), mode="fixed")  # env i runs task i % len(tasks)
    env = TransformedEnv(base, policy.make_transform())
    low_z = []  # the object's lowest point above the table, after each step
    with torch.no_grad(), set_interaction_type(InteractionType.DETERMINISTIC):
        td = env.rollout(base.episode_length, actor, callback=lambda *_: low_z.append(base.object_low_z()))
    low_z.append(base.object_low_z())  # the last step breaks the rollout before its callback (and resets nothing)
    on_table = np.stack(low_z, axis=1) < 0.003
    rel = td["next", "goal_rel_pos"].numpy()  # target - object origin, [E, T, 3]
    dist = np.linalg.norm(rel, axis=-1)
    height = base.scene.target[2] - rel[..., 2]
    at_target = dist <= SUCCESS_TOLERANCE
    ready = td["next", "info", "r_move"].squeeze(-1).numpy() != 0
    lifted = height > 0.05
    first = np.where(at_target.any(axis=1), at_target.argmax(axis=1), -1)  # first step at the target
    arrived = first >= 0
    after = [at_target[i, f:].mean() for i, f in enumerate(first) if f >= 0]
    held_up = ready & lifted
    unlifted = height < base.rest_height[:, None] + 0.003  # one episode per env: its resting height
    paid = td["next", "info", "r_lift"].squeeze(-1).numpy() != 0
    default_scene = SceneConfig()
    xy = np.linalg.norm(rel[..., :2], axis=-1)
    record = {
        "run": str(args.run), **run_metadata(args.seed, f"trace of {args.run}"),
        "object": what, "tasks": len(tasks), "episodes": args.episodes * len(tasks),
        "scene": {k: v for k, v in dataclasses.asdict(scene).items() if v != getattr(default_scene, k)},
        "reached": int(arrived.sum()), "held_at_last_step": int(at_target[:, -1].sum()),
        "first_arrival_step_median": float(np.median(first[arrived])) if arrived.any() else None,
        "share_of_steps_at_target_after_arrival": float(np.mean(after)) if after else None,
        "mean_height_when_ready_and_lifted_m": float(height[held_up].mean()) if held_up.any() else None,
        "mean_xy_offset_when_lifted_m": float(xy[lifted].mean()) if lifted.any() else None,
        "share_of_ready_steps_lift_paid_unlifted": float((paid & unlifted)[ready].mean()) if ready.any() else None,
        "share_of_ready_steps_unlifted": float(unlifted[ready].mean()) if ready.any() else None,
        "share_of_ready_steps_risen_on_table": float((~unlifted & on_table)[ready].mean()) if ready.any() else None,
        "mean_origin_above_rest_when_risen_on_table_m":
            float((height - base.rest_height[:, None])[ready & ~unlifted & on_table].mean())
            if (ready & ~unlifted & on_table).any() else None,
        "per_scale": per_scale(tasks, base.task_of, arrived, at_target[:, -1], ready, ~unlifted & on_table),
        "per_step": {"at_target": at_target.sum(0).tolist(), "ready": ready.sum(0).tolist(),
                     "lifted": lifted.sum(0).tolist(), "mean_distance_m": dist.mean(0).round(4).tolist()},
    }  # fmt: skip
    out = ROOT / "benchmarks" / "results" / f"trace_{args.name}.json"
    out.write_text(json.dumps(record, indent=1))
    print(json.dumps({k: v for k, v in record.items() if k not in ("per_step", "versions")}, indent=1))
    print("wrote", out)


def per_scale(tasks, task_of, arrived, held, ready, risen_on_table) -> dict:
    """Episodes, reached, held and the share of grasp-ready steps tipped onto the table, per object scale."""
    scale = np.array([tasks[t].scale for t in task_of])
    out = {}
    for s in sorted(set(scale.tolist())):
        m = scale == s
        out[f"{s:g}"] = {"episodes": int(m.sum()), "reached": int(arrived[m].sum()), "held": int(held[m].sum()),
                         "share_of_ready_steps_risen_on_table":
                             float(risen_on_table[m][ready[m]].mean()) if ready[m].any() else None}  # fmt: skip
    return out


if __name__ == "__main__":
    main()
