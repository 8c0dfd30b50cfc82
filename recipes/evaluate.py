"""Evaluate a policy on the train / unseen-object / unseen-category splits.

    python recipes/evaluate.py                                        # the scripted grasp on a box
    python recipes/evaluate.py policy=outputs/ppo/<run>               # any saved policy (run dir, policy.pt)
    python recipes/evaluate.py policy=box010_runner_10M               # a committed one: benchmarks/results/policies/
    python recipes/evaluate.py policy=igsl_kl4_specialists_it0        # exported specialists, each env routed to
                                                                      # the one of its GeoCluster
    python recipes/evaluate.py policy=outputs/ppo/<run> tasks.objects=procedural tasks.max_tasks=null
    python recipes/evaluate.py policy=outputs/ppo/<run> tasks.objects=procedural tasks.num_categories=10
    python recipes/evaluate.py policy=outputs/ppo/<run> tasks.objects=my_meshes/    # <category>/<file> meshes
        # the train tasks a `env.num_tasks=30 env.num_categories=10` PPO run trained on
    python recipes/evaluate.py policy=scripted scene.root_force=277.8  # other physics (SceneConfig)

The policy is rebuilt from the spec saved with it (builder, weights, observation transforms) in the
scene it was trained in; ``scene.<field>=...`` changes single constants of that scene. Writes
result.json (rates per split, category and scale, per-task counts, commit, versions, seed) and,
with an offscreen GL context (MUJOCO_GL=egl, set here by default), rollout.gif.
"""

from __future__ import annotations

import dataclasses
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported

import hydra  # noqa: E402
from omegaconf import DictConfig, OmegaConf  # noqa: E402

from torchrl_dexgrasp.stages import configs  # noqa: E402
from torchrl_dexgrasp.utils.config import check_overrides  # noqa: E402
from torchrl_dexgrasp.utils.files import atomic_write_json  # noqa: E402
from torchrl_dexgrasp.utils.logging import run_metadata  # noqa: E402

configs.register()
POLICIES = Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "policies"


def resolve_policy(name: str) -> Path:
    """A path as given, or the name of a committed policy (``benchmarks/results/policies/<name>.pt``)."""
    path = Path(name)
    if path.exists() or not (POLICIES / f"{name}.pt").exists():
        return path
    return POLICIES / f"{name}.pt"


def eval_tasks(cfg: configs.EvalTasksConfig) -> tuple[list, dict]:
    """The tasks a ``tasks:`` config block names (the first ``max_tasks`` of each split the objects
    have) and the objects' description (source, skipped files)."""
    if cfg.objects == "builtin":
        from torchrl_dexgrasp.objects.builtin import builtin_task

        return [builtin_task(cfg.category, cfg.scale)], {"source": "builtin"}
    from torchrl_dexgrasp.stages.evaluate import split_tasks

    bench = cfg.load()
    have = [s for s in cfg.splits if s in bench.split_sizes()]
    if not have:
        raise ValueError(f"tasks.splits={cfg.splits}: the objects {cfg.objects!r} have {bench.split_sizes()}")
    if len(have) < len(cfg.splits):
        print(f"evaluate: {cfg.objects} has no {', '.join(s for s in cfg.splits if s not in have)} split")
    return split_tasks(bench, have, cfg.max_tasks, cfg.num_categories), dict(bench.meta)


@hydra.main(config_path="config/evaluate", config_name="evaluate", version_base=None)
def main(raw: DictConfig) -> None:
    cfg: configs.EvaluateRecipeConfig = configs.to_object(raw, "evaluate")
    # the heavy imports after the config is checked: a bad setting is refused in under a second, not ~10 s
    import torch
    from torchrl.envs import StepCounter

    from torchrl_dexgrasp.envs.grasp import EPISODE_LENGTH
    from torchrl_dexgrasp.modules import ScriptedGraspPolicy
    from torchrl_dexgrasp.modules.specs import load_policy
    from torchrl_dexgrasp.stages.evaluate import evaluate, policy_episode_length, policy_scene

    torch.set_num_threads(cfg.threads or os.cpu_count())
    out = Path(hydra.core.hydra_config.HydraConfig.get().runtime.output_dir)
    try:
        if cfg.policy == "scripted":
            policy, transform, preset, trained = ScriptedGraspPolicy(), StepCounter, "scripted", None
            described, length = "the scripted grasp", EPISODE_LENGTH
        else:
            path = resolve_policy(cfg.policy)
            loaded = load_policy(path)
            described = "one policy"
            if loaded.spec.builder == "stacked_actor_critic":
                if "specialists" not in loaded.meta:  # a run's stacked specialists: no centres to route by
                    raise ValueError(f"{cfg.policy}: {loaded.spec.kwargs['num']} stacked specialists, each acting for "
                                     f"its own cluster's env group, without the GeoClusters' centres that route an "
                                     f"env to one: export them (stages.igsl.export_specialists) and evaluate that "
                                     f"file")  # fmt: skip
                from torchrl_dexgrasp.stages.train import routed_specialists

                policy, transform, described = routed_specialists(loaded, path)
            else:
                policy, transform = loaded.actor, loaded.make_transform
            preset = str(cfg.policy)
            trained, length = policy_scene(loaded), policy_episode_length(loaded)  # from the record just read
        scene = configs.scene_from(cfg.scene, trained)
        length = length if cfg.episode_length is None else cfg.episode_length
        if length < 1:
            raise ValueError(f"episode_length must be >= 1, got {length}")
        tasks, objects_meta = eval_tasks(cfg.tasks)
    except (TypeError, ValueError, KeyError, FileNotFoundError) as err:
        raise SystemExit(f"evaluate: {err}") from None
    result = evaluate(policy, tasks, episodes_per_task=cfg.episodes_per_task,
                      num_envs=cfg.num_envs, env_transform=transform, seed=cfg.seed,
                      video=out / "rollout.gif" if cfg.video else None, video_envs=cfg.video_envs,
                      scene_config=scene, episode_length=length)  # fmt: skip
    summary = result.summary()
    video = Path(result.video).name if result.video else None  # beside result.json
    record = {"recipe": "evaluate", **run_metadata(cfg.seed, preset), "policy_is": described,
              "summary": summary, "video": video,
              "per_task": result.per_task(), "objects": objects_meta, "tasks": [t.name for t in tasks],
              "scene": dataclasses.asdict(scene), "episode_length": length,
              "config": OmegaConf.to_container(raw, resolve=True)}  # fmt: skip
    atomic_write_json(record, out / "result.json")
    for split, s in summary.items():
        print(f"{split:>16}: {s['tasks']} tasks, success {s['success']:.3f}, held {s['success_held']:.3f} "
              f"(category mean {s['category_mean_success_held']:.3f})")
    print(f"run directory: {out}")


if __name__ == "__main__":
    check_overrides(configs.EvaluateRecipeConfig, sys.argv[1:], "evaluate")
    main()
