"""PPO on DexGraspEnv: one object or a set of procedural tasks (the PPO stage of the pipeline).

    python recipes/ppo.py                                   # CPU preset, box at s=0.10
    python recipes/ppo.py ppo_preset=paper                  # Table B sizes
    python recipes/ppo.py env.objects=procedural env.num_tasks=30 env.num_categories=10 total_frames=20000000
    python recipes/ppo.py ++env.scene.root_force=833.3      # any SceneConfig field (here: the reference root)
    python recipes/ppo.py resume=true hydra.run.dir=outputs/ppo/<run>   # continue a killed run exactly
    python recipes/ppo.py ppo_preset=paper device=cuda      # learner on a GPU (a CUDA build of torch)

Writes checkpoint.pt, metrics.json and result.json (with commit, versions, seed, preset) to the run
directory; W&B logs offline unless logger.backend says otherwise.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # for the evaluation video, before mujoco is imported

import hydra  # noqa: E402
import torch  # noqa: E402
from omegaconf import DictConfig, OmegaConf  # noqa: E402
from torchrl.envs import TransformedEnv  # noqa: E402

from torchrl_dexgrasp.envs import DexGraspEnv, state_observation  # noqa: E402
from torchrl_dexgrasp.objects.builtin import builtin_task  # noqa: E402
from torchrl_dexgrasp.objects.tasks import procedural_benchmark  # noqa: E402
from torchrl_dexgrasp.sim.scene import SceneConfig  # noqa: E402
from torchrl_dexgrasp.stages.evaluate import evaluate, split_tasks  # noqa: E402
from torchrl_dexgrasp.stages.ppo import PPOConfig, learner_device, train_ppo  # noqa: E402
from torchrl_dexgrasp.utils.logging import make_logger, run_metadata  # noqa: E402


@hydra.main(config_path="config", config_name="ppo", version_base=None)
def main(cfg: DictConfig) -> None:
    torch.set_num_threads(cfg.threads or os.cpu_count())
    out = Path(hydra.core.hydra_config.HydraConfig.get().runtime.output_dir)
    if cfg.resume and not (out / "checkpoint.pt").exists():
        raise SystemExit(f"resume=true needs the run directory of the run to continue: pass "
                         f"hydra.run.dir=<that directory> (no checkpoint.pt in {out})")  # fmt: skip
    try:
        scene = SceneConfig.from_overrides(cfg.env.get("scene"))
    except (TypeError, ValueError) as err:
        raise SystemExit(f"env.scene: {err}") from None
    try:  # a bad value or an unusable device ends the run before any work, in one line
        ppo = PPOConfig(
            total_frames=int(cfg.total_frames), rollout_steps=cfg.collector.rollout_steps,
            epochs=cfg.collector.epochs, minibatches=cfg.collector.minibatches, gamma=cfg.loss.gamma,
            gae_lambda=cfg.loss.gae_lambda, clip_epsilon=cfg.loss.clip_epsilon, entropy_coeff=cfg.loss.entropy_coeff,
            value_coeff=cfg.loss.value_coeff, lr=cfg.optim.lr, desired_kl=cfg.optim.desired_kl,
            max_grad_norm=cfg.optim.max_grad_norm, init_std=cfg.model.init_std, hidden=tuple(cfg.model.hidden),
            obs_norm=cfg.model.obs_norm, seed=cfg.seed, precision=cfg.precision, device=cfg.device,
            checkpoint_every=cfg.checkpoint.every,
        )  # fmt: skip
        learner_device(ppo.device)
    except ValueError as err:
        raise SystemExit(f"ppo: {err}") from None
    if cfg.env.objects == "builtin":
        tasks = [builtin_task(cfg.env.category, cfg.env.scale)]
        eval_sets = {"train": tasks}
    else:
        bench = procedural_benchmark(cfg.env.benchmark_preset, seed=cfg.seed)
        split = bench.split(cfg.env.split)
        tasks = split.pick(cfg.env.num_tasks, cfg.env.num_categories)
        eval_sets = {"train": list(tasks), **{name: split_tasks(bench, [name], cfg.eval.max_tasks)
                                              for name in ("unseen_object", "unseen_category")}}  # fmt: skip

    def make_env():
        return TransformedEnv(DexGraspEnv(tasks, num_envs=cfg.num_envs, reward=cfg.env.reward, seed=cfg.seed,
                                          scene_config=scene), state_observation())  # fmt: skip

    meta = run_metadata(cfg.seed, cfg.preset_name)  # at the start: the code that trains
    log = make_logger(cfg.logger.backend, out, cfg.logger.exp_name, cfg.logger.project,
                      OmegaConf.to_container(cfg, resolve=True))  # fmt: skip
    result = train_ppo(make_env, ppo, out, log=log, resume=cfg.resume)
    evaluation = None
    if cfg.eval.episodes_per_task > 0:  # deterministic actions on the training tasks and the unseen splits
        every = [t for ts in eval_sets.values() for t in ts]
        res = evaluate(result.actor, every, episodes_per_task=cfg.eval.episodes_per_task, num_envs=cfg.num_envs,
                       reward=cfg.env.reward, seed=cfg.seed + 1,  # other initial poses than training's first
                       video=out / "rollout.gif" if cfg.eval.video else None, scene_config=scene)
        evaluation = {**res.summary(), "video": res.video}
        print(json.dumps({k: {m: v[m] for m in ("tasks", "success", "success_held")} for k, v in evaluation.items()
                          if k != "video"}, indent=2))  # fmt: skip
    record = {"recipe": "ppo", **meta, "final": result.metrics,
              "eval": evaluation, "config": OmegaConf.to_container(cfg, resolve=True)}  # fmt: skip
    (out / "result.json").write_text(json.dumps(record, indent=2))
    print(json.dumps(result.metrics, indent=2))
    print(f"run directory: {out}")
    if log is not None and hasattr(log, "experiment") and hasattr(log.experiment, "finish"):
        log.experiment.finish()


if __name__ == "__main__":
    main()
