"""Main job on the embedded default: roll out DexGraspEnv with a scripted or random policy.

Builds (or loads from the cache) the procedural benchmark, then prints env-steps/s and success
(both definitions) per category. Training recipes replace this
as the PPO and curriculum stages land.

    python recipes/rollout.py                    # scripted grasp, 64 envs, procedural 'small' train split
    python recipes/rollout.py --split unseen_category
    python recipes/rollout.py --objects builtin --scale 0.06
    python recipes/rollout.py --policy random --num-envs 256
"""

from __future__ import annotations

import argparse
import time

import torch
from torchrl.envs import StepCounter, TransformedEnv
from tqdm import tqdm

from torchrl_dexgrasp.envs import DexGraspEnv
from torchrl_dexgrasp.envs.rewards import REWARDS
from torchrl_dexgrasp.modules import ScriptedGraspPolicy
from torchrl_dexgrasp.objects.builtin import BUILTIN_NAMES, builtin_tasks
from torchrl_dexgrasp.objects.loaders import load_objects, objects_kind
from torchrl_dexgrasp.objects.tasks import PRESETS, SPLITS


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", choices=["scripted", "random"], default="scripted")
    parser.add_argument("--num-envs", type=int, default=64)
    parser.add_argument("--episodes", type=int, default=1, help="episodes per env")
    parser.add_argument("--objects", default="procedural",
                        help="builtin, procedural, or a folder of meshes (<category>/<file>) or a UniDexGrasp root")
    parser.add_argument("--preset", choices=sorted(PRESETS), default="small", help="procedural benchmark size")
    parser.add_argument("--split", choices=list(SPLITS), default="train")
    parser.add_argument("--scale", type=float, default=0.06, help="bounding radius of the built-in objects, m")
    parser.add_argument("--reward", choices=sorted(REWARDS), default="paper")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--nthread", type=int, default=0, help="MuJoCo threads (0: all CPUs)")
    args = parser.parse_args()
    torch.set_num_threads(1)

    try:
        if objects_kind(args.objects) == "builtin":
            tasks = builtin_tasks(BUILTIN_NAMES, scale=args.scale)
        else:
            tasks = load_objects(args.objects, benchmark_preset=args.preset, seed=args.seed).split(args.split)
    except (ValueError, FileNotFoundError) as err:
        parser.error(str(err))
    base = DexGraspEnv(tasks, num_envs=args.num_envs, reward=args.reward, seed=args.seed, nthread=args.nthread)
    if len(tasks) <= args.num_envs:
        base.set_tasks(range(len(tasks)), mode="fixed")
    env = TransformedEnv(base, StepCounter())
    policy = ScriptedGraspPolicy() if args.policy == "scripted" else None
    steps = base.episode_length
    names = sorted({t.category for t in base.tasks})
    group = torch.tensor([names.index(t.category) for t in base.tasks])
    reached = torch.zeros(len(names))
    held = torch.zeros(len(names))
    count = torch.zeros(len(names))
    ret = 0.0
    start = time.perf_counter()
    td = env.reset()
    for _ in range(args.episodes):
        for _ in tqdm(range(steps), desc=f"{args.policy} rollout", unit="step", leave=False):
            with torch.no_grad():
                td = policy(td) if policy is not None else env.rand_action(td)
            nxt, td = env.step_and_maybe_reset(td)
            ret += nxt["next", "reward"].mean().item()
            done = nxt["next", "done"][:, 0]
            if done.any():
                task = group[nxt["next", "info", "task_id"][done, 0]]
                count.index_add_(0, task, torch.ones(len(task)))
                reached.index_add_(0, task, nxt["next", "info", "success"][done, 0].float())
                held.index_add_(0, task, nxt["next", "info", "success_held"][done, 0].float())
    elapsed = time.perf_counter() - start
    frames = args.num_envs * steps * args.episodes
    print(f"\n{args.policy} policy, {args.num_envs} envs x {args.episodes} episode(s), {base.physics.nthread} threads")
    print(f"{frames} env-steps in {elapsed:.1f} s: {frames / elapsed:,.0f} env-steps/s "
          f"({frames * base.substeps / elapsed:,.0f} physics steps/s); "
          f"mean reward/step {ret / steps / args.episodes:.3f}")  # fmt: skip
    print(f"{'category':<16}{'episodes':>9}{'reached':>9}{'held':>7}")
    for i, name in enumerate(names):
        n = max(count[i].item(), 1)
        print(f"{name:<16}{int(count[i]):>9}{reached[i] / n:>9.2f}{held[i] / n:>7.2f}")
    n = count.sum().clamp(min=1)
    print(f"{'all':<16}{int(count.sum()):>9}{reached.sum() / n:>9.2f}{held.sum() / n:>7.2f}")
    print(f"unstable simulations: {base.num_unstable}")


if __name__ == "__main__":
    main()
