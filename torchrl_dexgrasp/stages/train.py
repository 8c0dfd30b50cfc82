"""The body shared by the training recipes (``recipes/ppo.py``, ``recipes/sac.py``): tasks and
evaluation sets from the ``env`` config, the env factory with its observation stack (the latent
included), periodic and final deterministic evaluation, and the run's ``result.json``."""

from __future__ import annotations

import dataclasses
import json
import logging
from collections.abc import Callable
from pathlib import Path

from omegaconf import DictConfig, OmegaConf
from torchrl.envs import TransformedEnv

from torchrl_dexgrasp.envs import DexGraspEnv
from torchrl_dexgrasp.modules.pointnet import load_encoder
from torchrl_dexgrasp.modules.specs import build_observation, latent_state_observation, state_observation_stack
from torchrl_dexgrasp.runners import RunResult, learner_device
from torchrl_dexgrasp.stages import configs
from torchrl_dexgrasp.stages.evaluate import EvalResult, evaluate, task_names, training_eval_sets
from torchrl_dexgrasp.utils.checkpoint import CheckpointError
from torchrl_dexgrasp.utils.logging import make_logger, run_metadata

logger = logging.getLogger(__name__)


def observation_stack(env_cfg: configs.EnvConfig, obs_key: str, prog: str) -> list[dict]:
    """The state vector, or with ``env.latent`` the paper's S^S = (R_t, O_t, z) (z from that encoder)."""
    if not env_cfg.latent:
        return state_observation_stack(obs_key)
    try:
        encoder = load_encoder(env_cfg.latent)
    except (OSError, KeyError, RuntimeError, ValueError) as err:
        raise SystemExit(f"{prog}: env.latent: cannot load an encoder from {env_cfg.latent!r} ({err})") from None
    return latent_state_observation(encoder, append_scale=env_cfg.latent_size, out_key=obs_key)


def run_training_recipe(cfg, raw: DictConfig, out: Path, prog: str, train: Callable[..., RunResult],
                        hooks: Callable[[list], list] | None = None) -> dict:  # fmt: skip
    """Train as ``cfg`` says and evaluate; write ``out/result.json`` and return it.

    Args:
        cfg: a recipe config with ``env``, ``eval``, ``logger``, ``model`` (its ``obs_key``), ``seed``,
            ``device``, ``resume``, ``preset_name``.
        raw: the composed hydra config (recorded as it was given).
        out: the run directory.
        prog: the recipe's name, in error messages and the result file.
        train: ``train(make_env, observation=, log=, evaluator=, config=) -> RunResult``, the stage with
            the recipe's own groups bound (``train_ppo`` with ``loss``, ``optim``, ...).
        hooks: ``hooks(training_tasks) -> [runner hooks]`` (a curriculum), passed to ``train`` as
            ``hooks=``; each hook's ``summary()`` is recorded in the result.
    """
    if cfg.resume and not (out / "checkpoint.pt").exists():
        raise SystemExit(f"resume=true needs the run directory of the run to continue: pass "
                         f"hydra.run.dir=<that directory> (no checkpoint.pt in {out})")  # fmt: skip
    try:  # a bad value or an unusable device ends the run before any work, in one line
        scene = configs.scene_from(cfg.env.scene)
        learner_device(cfg.device)
    except ValueError as err:
        raise SystemExit(f"{prog}: {err}") from None
    try:
        tasks, eval_sets, objects_meta = training_eval_sets(cfg.env, cfg.eval.max_tasks)
    except (ValueError, FileNotFoundError) as err:  # e.g. a folder in which no mesh is usable
        raise SystemExit(f"{prog}: {err}") from None
    env_kwargs = {"reward": cfg.env.reward, "scene_config": scene, "nthread": cfg.env.nthread}
    observation = observation_stack(cfg.env, cfg.model.obs_key, prog)

    def make_env():
        return TransformedEnv(DexGraspEnv(tasks, num_envs=cfg.env.num_envs, seed=cfg.seed, **env_kwargs),
                              build_observation(observation))  # fmt: skip

    def run_eval(policy, video=None) -> EvalResult:
        every = [t for ts in eval_sets.values() for t in ts]
        return evaluate(policy, every, episodes_per_task=cfg.eval.episodes_per_task, num_envs=cfg.env.num_envs,
                        env_transform=lambda: build_observation(observation), seed=cfg.seed + 1,
                        video=video, progress=False, **env_kwargs)  # other initial poses than training's first

    def periodic(policy) -> dict:
        return {f"{split}/{m}": s[m] for split, s in run_eval(policy).summary().items()
                for m in ("success", "success_held")}  # fmt: skip

    meta = run_metadata(cfg.seed, cfg.preset_name)  # at the start: the code that trains
    config = OmegaConf.to_container(raw, resolve=True)
    log = make_logger(cfg.logger.backend, out, cfg.logger.exp_name, cfg.logger.project, config)
    extra = {}
    if hooks is not None:
        try:
            extra["hooks"] = [h for h in hooks(tasks) if h is not None]
        except ValueError as err:
            raise SystemExit(f"{prog}: {err}") from None
    try:
        result = train(make_env, observation=observation, log=log, log_every=cfg.logger.every, config=config,
                       evaluator=periodic if cfg.eval.every else None, eval_every=cfg.eval.every, **extra)  # fmt: skip
    except CheckpointError as err:  # resume=true on a corrupt or unsafe file
        hint = " (checkpoint.allow_pickle=true reads it)" if "pickled" in str(err) else ""
        raise SystemExit(f"{prog}: {err}{hint}") from None
    evaluation = None
    if cfg.eval.episodes_per_task > 0:  # deterministic actions on the training tasks and the unseen splits
        res = run_eval(result.algorithm.policy, video=out / "rollout.gif" if cfg.eval.video else None)
        video = Path(res.video).name if res.video else None  # beside result.json; no absolute paths in results
        evaluation = {**res.summary(), "video": video, "per_task": res.per_task()}
        print(json.dumps({k: {m: v[m] for m in ("tasks", "success", "success_held")} for k, v in evaluation.items()
                          if k not in ("video", "per_task")}, indent=2))  # fmt: skip
    record = {"recipe": prog, **meta, "final": result.metrics, "evals": result.evals, "eval": evaluation,
              "objects": objects_meta, "tasks": task_names(eval_sets), "scene": dataclasses.asdict(scene),
              "config": config}  # fmt: skip
    if extra.get("hooks"):
        record["hooks"] = [h.summary() for h in extra["hooks"] if hasattr(h, "summary")]
    if hasattr(result.algorithm, "target_entropy"):
        record["target_entropy"] = result.algorithm.target_entropy
    (out / "result.json").write_text(json.dumps(record, indent=2))
    print(f"run directory: {out}")
    if log is not None and hasattr(log, "experiment") and hasattr(log.experiment, "finish"):
        log.experiment.finish()
    return record
