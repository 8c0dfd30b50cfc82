"""SAC on DexGraspEnv (torchrl's SACLoss), through the same runner, checkpoints and evaluation as PPO.

    python recipes/sac.py                                   # box s=0.10, 64 envs, 2M frames
    python recipes/sac.py env.objects=procedural env.benchmark_preset=compare env.num_tasks=64
    python recipes/sac.py resume=true hydra.run.dir=outputs/sac/<run>

Writes checkpoint.pt (with the replay buffer unless sac.save_buffer=false), policy.pt, metrics.json
and result.json to the run directory; ``recipes/evaluate.py policy=<run>`` evaluates it again.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import hydra  # noqa: E402
import torch  # noqa: E402
from omegaconf import DictConfig, OmegaConf  # noqa: E402
from torchrl.envs import TransformedEnv  # noqa: E402

from torchrl_dexgrasp.envs import DexGraspEnv  # noqa: E402
from torchrl_dexgrasp.modules.specs import build_observation, state_observation_stack  # noqa: E402
from torchrl_dexgrasp.runners import learner_device  # noqa: E402
from torchrl_dexgrasp.stages import configs  # noqa: E402
from torchrl_dexgrasp.stages.evaluate import evaluate, training_eval_sets  # noqa: E402
from torchrl_dexgrasp.stages.sac import train_sac  # noqa: E402
from torchrl_dexgrasp.utils.config import check_overrides  # noqa: E402
from torchrl_dexgrasp.utils.logging import make_logger, run_metadata  # noqa: E402

configs.register()


@hydra.main(config_path="config/sac", config_name="sac", version_base=None)
def main(raw: DictConfig) -> None:
    cfg: configs.SACRecipeConfig = configs.to_object(raw, "sac")
    torch.set_num_threads(cfg.threads or os.cpu_count())
    out = Path(hydra.core.hydra_config.HydraConfig.get().runtime.output_dir)
    if cfg.resume and not (out / "checkpoint.pt").exists():
        raise SystemExit(f"resume=true needs the run directory of the run to continue (no checkpoint.pt in {out})")
    try:
        scene = configs.scene_from(cfg.env.scene)
        learner_device(cfg.device)
    except ValueError as err:
        raise SystemExit(f"sac: {err}") from None
    if cfg.env.latent:
        raise SystemExit("sac: env.latent is not wired into the SAC recipe yet; use recipes/ppo.py")
    tasks, eval_sets = training_eval_sets(cfg.env, cfg.eval.max_tasks, seed=cfg.seed)
    observation = state_observation_stack(cfg.model.obs_key)
    env_kwargs = {"reward": cfg.env.reward, "scene_config": scene, "nthread": cfg.env.nthread}

    def make_env():
        return TransformedEnv(DexGraspEnv(tasks, num_envs=cfg.env.num_envs, seed=cfg.seed, **env_kwargs),
                              build_observation(observation))  # fmt: skip

    def run_eval(policy, video=None):
        every = [t for ts in eval_sets.values() for t in ts]
        return evaluate(policy, every, episodes_per_task=cfg.eval.episodes_per_task, num_envs=cfg.env.num_envs,
                        env_transform=lambda: build_observation(observation), seed=cfg.seed + 1, video=video,
                        progress=False, **env_kwargs)  # fmt: skip

    def periodic(policy) -> dict:
        return {f"{split}/{m}": s[m] for split, s in run_eval(policy).summary().items()
                for m in ("success", "success_held")}  # fmt: skip

    meta = run_metadata(cfg.seed, cfg.preset_name)
    config = OmegaConf.to_container(raw, resolve=True)
    log = make_logger(cfg.logger.backend, out, cfg.logger.exp_name, cfg.logger.project, config)
    result = train_sac(make_env, out, collector=cfg.collector, sac=cfg.sac, model=cfg.model,
                       checkpoint=cfg.checkpoint, seed=cfg.seed, device=cfg.device, log=log,
                       log_every=cfg.logger.every, evaluator=periodic if cfg.eval.every else None,
                       eval_every=cfg.eval.every, observation=observation, config=config,
                       resume=cfg.resume)  # fmt: skip
    evaluation = None
    if cfg.eval.episodes_per_task > 0:
        res = run_eval(result.algorithm.policy, video=out / "rollout.gif" if cfg.eval.video else None)
        evaluation = {**res.summary(), "video": res.video}
        print(json.dumps({k: {m: v[m] for m in ("tasks", "success", "success_held")} for k, v in evaluation.items()
                          if k != "video"}, indent=2))  # fmt: skip
    record = {"recipe": "sac", **meta, "final": result.metrics, "evals": result.evals, "eval": evaluation,
              "target_entropy": result.algorithm.target_entropy, "scene": dataclasses.asdict(scene),
              "config": config}  # fmt: skip
    (out / "result.json").write_text(json.dumps(record, indent=2))
    print(f"run directory: {out}")
    if log is not None and hasattr(log, "experiment") and hasattr(log.experiment, "finish"):
        log.experiment.finish()


if __name__ == "__main__":
    check_overrides(configs.SACRecipeConfig, sys.argv[1:], "sac")
    main()
