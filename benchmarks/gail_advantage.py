"""Why GAIL collapses from SG_1 (docs/distillation.md, Table D): the advantages PPO sees on the imitation
reward through SG_1's own critic, which was fitted to the env's reward.

SG_1 acts (sampling, as in training) in its training env for ``--steps`` steps of ``--envs`` envs; GAE
(the recipe's gamma and lambda, SG_1's critic) is computed twice on the same transitions: on the env's
reward, and on a uniform imitation reward (``--imitation``, a discriminator at chance: -log(1 - 0.5)).
If the critic's V(s) ~ r_env(s) + gamma V(s'), the second advantage is about r_imitation - r_env: it
correlates negatively with the env's reward and is lowest where the object is held at the target.

    python benchmarks/gail_advantage.py --name gail_advantage
        -> benchmarks/results/gail_advantage.json
"""

from __future__ import annotations

import argparse
import math

import torch
from _meta import ROOT, run_metadata, write_result


def _corr(a: torch.Tensor, b: torch.Tensor) -> float:
    return float(torch.corrcoef(torch.stack([a.flatten().double(), b.flatten().double()]))[0, 1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--policy", default="benchmarks/results/policies/curriculum_geo4_20M.pt")
    parser.add_argument("--envs", type=int, default=256)
    parser.add_argument("--steps", type=int, default=200, help="env steps (one episode: 200)")
    parser.add_argument("--imitation", type=float, default=math.log(2.0), help="the uniform imitation reward")
    parser.add_argument("--threads", type=int, default=0)
    parser.add_argument("--name", default="gail_advantage")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    from torchrl.envs import TransformedEnv
    from torchrl.objectives.value import GAE

    from torchrl_dexgrasp.configs.algorithms import PPOLossConfig
    from torchrl_dexgrasp.envs import DexGraspEnv
    from torchrl_dexgrasp.modules.specs import load_policy
    from torchrl_dexgrasp.stages.configs import EnvConfig
    from torchrl_dexgrasp.stages.evaluate import policy_scene, training_eval_sets

    policy = load_policy(ROOT / args.policy)
    tasks, _, _ = training_eval_sets(EnvConfig(objects="procedural", benchmark_preset="compare", num_tasks=64), 1)
    env = TransformedEnv(DexGraspEnv(tasks, num_envs=args.envs, seed=0, reward="reference",
                                     scene_config=policy_scene(policy), nthread=args.threads or 0),
                         policy.make_transform())  # fmt: skip
    torch.manual_seed(0)
    with torch.no_grad():
        data = env.rollout(args.steps, policy.actor, break_when_any_done=False)  # [envs, steps]
    data.names = [None, "time"]
    critic = policy.modules["critic"]
    loss = PPOLossConfig()  # the recipe's loss.gamma and loss.gae_lambda
    gae = GAE(gamma=loss.gamma, lmbda=loss.gae_lambda, value_network=critic, average_gae=False)
    r_env = data["next", "reward"].clone()
    with torch.no_grad():
        env_adv = gae(data.clone())["advantage"]
        imit = data.clone()
        imit["next", "reward"] = torch.full_like(r_env, args.imitation)
        imit_adv = gae(imit)["advantage"]
    held = data["next", "info", "success_held"].squeeze(-1)
    out = {
        "benchmark": "gail_advantage", **run_metadata(0, "compare"), "policy": args.policy, "envs": args.envs,
        "steps": args.steps, "imitation_reward": args.imitation,
        "env_reward_mean": float(r_env.mean()),
        "corr_imitation_advantage_env_reward": _corr(imit_adv, r_env),
        "corr_env_advantage_env_reward": _corr(env_adv, r_env),
        "imitation_advantage_mean_held": float(imit_adv.squeeze(-1)[held].mean()) if held.any() else None,
        "imitation_advantage_mean_not_held": float(imit_adv.squeeze(-1)[~held].mean()),
        "env_advantage_mean_held": float(env_adv.squeeze(-1)[held].mean()) if held.any() else None,
        "env_advantage_mean_not_held": float(env_adv.squeeze(-1)[~held].mean()),
        "held_fraction_of_steps": float(held.float().mean()),
    }
    for key, v in out.items():
        if isinstance(v, float):
            print(f"{key:>40}: {v:.4f}")
    write_result(args.name, out)


if __name__ == "__main__":
    main()
