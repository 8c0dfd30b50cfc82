"""PPO on DexGraspEnv: one object or a set of procedural tasks (the PPO stage of the pipeline).

    python recipes/ppo.py                                   # CPU preset, box at s=0.10
    python recipes/ppo.py preset=paper                      # Table B sizes
    python recipes/ppo.py env.objects=procedural env.num_tasks=30 env.num_categories=10 collector.total_frames=20000000
    python recipes/ppo.py env.scene.root_force=833.3        # any SceneConfig field (here: the reference root)
    python recipes/ppo.py optim.kl=approx loss.epochs=3     # any field of PPORecipeConfig (stages/configs.py)
    python recipes/ppo.py eval.every=1000000                # eval/* every 1M frames
    python recipes/ppo.py env.latent=<autoencoder run>/encoder.pt   # the geometry latent z = E(P_0) in the state
    python recipes/ppo.py resume=true hydra.run.dir=outputs/ppo/<run>   # continue a killed run exactly
    python recipes/ppo.py preset=paper device=cuda          # learner on a GPU (a CUDA build of torch)

Writes checkpoint.pt, policy.pt (spec + weights, safe to load), metrics.json and result.json (with
commit, versions, seed, preset) to the run directory; W&B logs offline unless logger.backend says
otherwise.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # for the evaluation video, before mujoco is imported

import hydra  # noqa: E402
import torch  # noqa: E402
from omegaconf import DictConfig, OmegaConf  # noqa: E402
from torchrl.envs import TransformedEnv  # noqa: E402

from torchrl_dexgrasp.envs import DexGraspEnv  # noqa: E402
from torchrl_dexgrasp.modules.pointnet import load_encoder  # noqa: E402
from torchrl_dexgrasp.modules.specs import (  # noqa: E402
    build_observation,
    latent_state_observation,
    state_observation_stack,
)
from torchrl_dexgrasp.runners import learner_device  # noqa: E402
from torchrl_dexgrasp.stages import configs  # noqa: E402
from torchrl_dexgrasp.stages.evaluate import evaluate, training_eval_sets  # noqa: E402
from torchrl_dexgrasp.stages.ppo import train_ppo  # noqa: E402
from torchrl_dexgrasp.utils.config import check_overrides  # noqa: E402
from torchrl_dexgrasp.utils.logging import make_logger, run_metadata  # noqa: E402

configs.register()


@hydra.main(config_path="config/ppo", config_name="ppo", version_base=None)
def main(raw: DictConfig) -> None:
    cfg: configs.PPORecipeConfig = configs.to_object(raw, "ppo")
    torch.set_num_threads(cfg.threads or os.cpu_count())
    out = Path(hydra.core.hydra_config.HydraConfig.get().runtime.output_dir)
    if cfg.resume and not (out / "checkpoint.pt").exists():
        raise SystemExit(f"resume=true needs the run directory of the run to continue: pass "
                         f"hydra.run.dir=<that directory> (no checkpoint.pt in {out})")  # fmt: skip
    try:  # a bad value or an unusable device ends the run before any work, in one line
        scene = configs.scene_from(cfg.env.scene)
        learner_device(cfg.device)
    except ValueError as err:
        raise SystemExit(f"ppo: {err}") from None
    tasks, eval_sets = training_eval_sets(cfg.env, cfg.eval.max_tasks, seed=cfg.seed)
    env_kwargs = {"reward": cfg.env.reward, "scene_config": scene, "nthread": cfg.env.nthread}
    observation = state_observation_stack(cfg.model.obs_key)  # the paper's S^S = (R_t, O_t, z) with env.latent:
    if cfg.env.latent:
        try:
            encoder = load_encoder(cfg.env.latent)
        except (OSError, KeyError, RuntimeError) as err:
            raise SystemExit(f"ppo: env.latent: cannot load an encoder from {cfg.env.latent!r} ({err})") from None
        observation = latent_state_observation(encoder, append_scale=cfg.env.latent_size, out_key=cfg.model.obs_key)

    def make_env():
        return TransformedEnv(DexGraspEnv(tasks, num_envs=cfg.env.num_envs, seed=cfg.seed, **env_kwargs),
                              build_observation(observation))  # fmt: skip

    def run_eval(policy, sets=eval_sets, video=None) -> dict:
        every = [t for ts in sets.values() for t in ts]
        res = evaluate(policy, every, episodes_per_task=cfg.eval.episodes_per_task, num_envs=cfg.env.num_envs,
                       env_transform=lambda: build_observation(observation), seed=cfg.seed + 1,
                       video=video, progress=False, **env_kwargs)  # other initial poses than training's
        return res

    def periodic(policy) -> dict:
        summary = run_eval(policy).summary()
        return {f"{split}/{m}": s[m] for split, s in summary.items() for m in ("success", "success_held")}

    meta = run_metadata(cfg.seed, cfg.preset_name)  # at the start: the code that trains
    config = OmegaConf.to_container(raw, resolve=True)
    log = make_logger(cfg.logger.backend, out, cfg.logger.exp_name, cfg.logger.project, config)
    result = train_ppo(make_env, out, collector=cfg.collector, loss=cfg.loss, optim=cfg.optim, model=cfg.model,
                       checkpoint=cfg.checkpoint, seed=cfg.seed, device=cfg.device, log=log,
                       log_every=cfg.logger.every, evaluator=periodic if cfg.eval.every else None,
                       eval_every=cfg.eval.every, observation=observation, config=config,
                       resume=cfg.resume)  # fmt: skip
    evaluation = None
    if cfg.eval.episodes_per_task > 0:  # deterministic actions on the training tasks and the unseen splits
        res = run_eval(result.algorithm.policy, video=out / "rollout.gif" if cfg.eval.video else None)
        evaluation = {**res.summary(), "video": res.video}
        print(json.dumps({k: {m: v[m] for m in ("tasks", "success", "success_held")} for k, v in evaluation.items()
                          if k != "video"}, indent=2))  # fmt: skip
    record = {"recipe": "ppo", **meta, "final": result.metrics, "evals": result.evals, "eval": evaluation,
              "scene": dataclasses.asdict(scene), "config": config}  # fmt: skip
    (out / "result.json").write_text(json.dumps(record, indent=2))
    print(json.dumps(result.metrics, indent=2))
    print(f"run directory: {out}")
    if log is not None and hasattr(log, "experiment") and hasattr(log.experiment, "finish"):
        log.experiment.finish()


if __name__ == "__main__":
    check_overrides(configs.PPORecipeConfig, sys.argv[1:], "ppo")
    main()
