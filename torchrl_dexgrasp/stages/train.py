"""The body shared by the training recipes (``recipes/ppo.py``, ``recipes/sac.py``): tasks and
evaluation sets from the ``env`` config, the env factory with its observation stack (the latent
included), periodic and final deterministic evaluation, and the run's ``result.json``."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.envs import TransformedEnv

from torchrl_dexgrasp.envs import DexGraspEnv
from torchrl_dexgrasp.modules.pointnet import load_encoder
from torchrl_dexgrasp.modules.specs import (
    PolicySpec,
    build_observation,
    latent_state_observation,
    save_policy,
    state_observation_stack,
)
from torchrl_dexgrasp.runners import Runner, RunResult, learner_device
from torchrl_dexgrasp.stages import configs
from torchrl_dexgrasp.stages.evaluate import EvalResult, evaluate, task_names, training_eval_sets
from torchrl_dexgrasp.utils.checkpoint import CheckpointError
from torchrl_dexgrasp.utils.files import atomic_write_json
from torchrl_dexgrasp.utils.logging import RunLogs, make_logger, record_start, run_metadata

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


@dataclasses.dataclass
class RecipeSetup:
    """What a training recipe's ``env``/``eval`` groups give: the training tasks, the evaluation
    sets, the scene, the observation stack, the env factory and the deterministic evaluation."""

    cfg: object
    tasks: list
    eval_sets: dict
    objects_meta: dict
    scene: object
    observation: list
    #: the last evaluation and the weights it saw: the recipe's final evaluation of the same weights
    #: (the periodic one at the last frame) is that one, not run twice
    _last: tuple | None = dataclasses.field(default=None, init=False, repr=False, compare=False)

    @property
    def env_kwargs(self) -> dict:
        return {"reward": self.cfg.env.reward, "scene_config": self.scene, "nthread": self.cfg.env.nthread,
                "episode_length": self.cfg.env.episode_length}

    def make_env(self) -> TransformedEnv:
        """The training env: every training task, ``env.num_envs`` envs, the observation stack."""
        return TransformedEnv(DexGraspEnv(self.tasks, num_envs=self.cfg.env.num_envs, seed=self.cfg.seed,
                                          **self.env_kwargs), build_observation(self.observation))  # fmt: skip

    def transform(self):
        return build_observation(self.observation)

    def evaluate(self, policy, video=None) -> EvalResult:
        """Deterministic episodes of every evaluation set (other initial poses than training's first).
        A policy with the same weights as the last one evaluated (without video) gets that result again:
        the episodes are deterministic, so evaluating it again would give the same."""
        weights = policy_fingerprint(policy)
        if video is None and weights is not None and self._last is not None and self._last[0] == weights:
            return self._last[1]
        every = [t for ts in self.eval_sets.values() for t in ts]
        result = evaluate(policy, every, episodes_per_task=self.cfg.eval.episodes_per_task,
                          num_envs=self.cfg.env.num_envs, env_transform=self.transform, seed=self.cfg.seed + 1,
                          video=video, progress=False, **self.env_kwargs)  # fmt: skip
        if video is None:
            self._last = (weights, result)
        return result

    def periodic(self, policy) -> dict:
        """``{split}/{success, success_held}`` of :meth:`evaluate`, for the runner's ``evaluator``."""
        return {f"{split}/{m}": s[m] for split, s in self.evaluate(policy).summary().items()
                for m in ("success", "success_held")}  # fmt: skip


def policy_fingerprint(policy) -> tuple | None:
    """What a deterministic policy's actions depend on: its module type and the bytes of its state
    (parameters and buffers); None for a policy without state (nothing to tell two such apart by). A
    :class:`~torchrl_dexgrasp.algorithms.distillation.MeanActor` is its actor's (it acts as its actor does
    under the deterministic evaluation)."""
    from torchrl_dexgrasp.algorithms.distillation import MeanActor

    while isinstance(policy, MeanActor):
        policy = policy.actor
    state = policy.state_dict() if hasattr(policy, "state_dict") else {}
    if not state:
        return None
    digest = hashlib.sha1()
    for name, value in state.items():
        digest.update(name.encode())
        if isinstance(value, torch.Tensor):
            digest.update(value.detach().cpu().contiguous().view(-1).view(torch.uint8).numpy().tobytes())
    return type(policy).__qualname__, digest.hexdigest()


def cached_json(path: Path, key: dict, compute: Callable[[], dict]) -> dict:
    """``compute()``, kept in ``path`` with ``key``: a later call with the same key (a JSON-able dict, e.g.
    the policies' fingerprints and the settings) reads it back instead of computing it again."""
    key = json.loads(json.dumps(key))  # tuples as lists, as they read back
    if path.is_file():
        kept = json.loads(path.read_text())
        if kept.get("key") == key:
            return kept["value"]
    value = compute()
    atomic_write_json({"key": key, "value": value}, path)
    return value


def recipe_setup(cfg, prog: str, obs_key: str = "observation") -> RecipeSetup:
    """The :class:`RecipeSetup` of a recipe config (``env``, ``eval``, ``seed``, ``device``); a bad
    value, an unusable device or objects without a usable task end the recipe in one line."""
    try:
        scene = configs.scene_from(cfg.env.scene)
        learner_device(cfg.device)
    except ValueError as err:
        raise SystemExit(f"{prog}: {err}") from None
    try:
        tasks, eval_sets, objects_meta = training_eval_sets(cfg.env, cfg.eval.max_tasks)
    except (ValueError, FileNotFoundError) as err:  # e.g. a folder in which no mesh is usable
        raise SystemExit(f"{prog}: {err}") from None
    return RecipeSetup(cfg, tasks, eval_sets, objects_meta, scene, observation_stack(cfg.env, obs_key, prog))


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
    setup = recipe_setup(cfg, prog, cfg.model.obs_key)
    tasks, eval_sets, objects_meta, scene = setup.tasks, setup.eval_sets, setup.objects_meta, setup.scene
    observation, make_env, run_eval, periodic = setup.observation, setup.make_env, setup.evaluate, setup.periodic

    meta = run_metadata(cfg.seed, cfg.preset_name)  # at the start: the code that trains
    meta["starts"] = record_start(out, meta, cfg.resume)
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
    atomic_write_json(record, out / "result.json")
    print(f"run directory: {out}")
    if log is not None and hasattr(log, "experiment") and hasattr(log.experiment, "finish"):
        log.experiment.finish()
    return record


@dataclasses.dataclass
class IGSLInputs:
    """What the iGSL recipe reads before its loop (:func:`igsl_inputs`): the recipe's setup, the
    start generalist, the loop's settings (``specialist_lr`` resolved), the task bank and the two
    evaluations (``on_entries(policy, entries, deterministic=True)`` on bank entries,
    ``on_splits(policy)`` per split); ``stage`` the loop's stage (None: the state stage;
    :func:`vision_loop_inputs`: a :class:`~torchrl_dexgrasp.stages.igsl.VisionStage`)."""

    setup: RecipeSetup
    start: object
    igsl: object
    bank: object
    on_entries: Callable
    on_splits: Callable
    stage: object = None


def igsl_inputs(cfg, prog: str = "igsl") -> IGSLInputs:
    """The iGSL recipe's inputs from its config (errors as one-line SystemExit): shared by
    ``recipes/igsl.py`` and the benchmarks that probe one of its parts (``specialist_sweep.py``)."""
    from torchrl_dexgrasp.curriculum import build_bank
    from torchrl_dexgrasp.stages.evaluate import evaluate_entries

    try:
        cfg.required()
    except ValueError as err:
        raise SystemExit(f"{prog}: {err}") from None
    setup = recipe_setup(cfg, prog)

    def fits(start) -> str | None:
        if not _same(start.spec.observation, setup.observation) or "critic" not in start.modules:
            return ("is not an actor-critic on this recipe's observation (env.latent and env.latent_size must be "
                    "the ones it was trained with)")  # fmt: skip
        return None

    start = load_start(cfg.start, fits, setup.scene, prog, cfg.env.reward)
    encoder = load_encoder(cfg.env.latent)
    ic = cfg.igsl
    if ic.specialist_lr is None:  # the start run's last lr, recorded in the result's igsl config
        ic = _with_specialist_lr(ic, last_ppo_lr(cfg.start), cfg.start, cfg.optim.lr)
    bank = build_bank(setup.tasks, encoder, max(ic.bank_samples, len(setup.tasks)), ic.bank_seed,
                      append_scale=cfg.env.latent_size)  # fmt: skip

    def on_entries(policy, entries, deterministic: bool = True) -> dict:
        return evaluate_entries(policy, setup.tasks, bank, entries, num_envs=cfg.env.num_envs,
                                env_transform=setup.transform, seed=cfg.seed + 1, deterministic=deterministic,
                                **setup.env_kwargs)  # fmt: skip

    def on_splits(policy) -> dict:
        return {split: {m: s[m] for m in ("tasks", "success", "success_held", "per_scale")}
                for split, s in setup.evaluate(policy).summary().items()}  # fmt: skip

    return IGSLInputs(setup, start, ic, bank, on_entries, on_splits)


def run_igsl_recipe(cfg, raw: DictConfig, out: Path, prog: str = "igsl") -> dict:
    """``recipes/igsl.py``: the iGSL loop from ``cfg.start`` on the recipe's tasks; writes
    ``out/igsl.json`` (every iteration, as it ends), ``out/policy.pt`` (the last generalist) and
    ``out/result.json``, and returns the result."""
    from torchrl_dexgrasp.stages.igsl import IGSLInputError, igsl_loop

    inputs = igsl_inputs(cfg, prog)
    setup, start, ic, bank = inputs.setup, inputs.start, inputs.igsl, inputs.bank
    on_entries, on_splits = inputs.on_entries, inputs.on_splits
    meta = run_metadata(cfg.seed, cfg.preset_name)
    meta["starts"] = record_start(out, meta, cfg.resume)
    config = OmegaConf.to_container(raw, resolve=True)
    try:
        record = igsl_loop(setup.make_env, out, actor=start.modules["actor"], critic=start.modules["critic"],
                           spec=start.spec, bank=bank, evaluate=on_entries,
                           splits=on_splits if cfg.eval.episodes_per_task > 0 else None, config=ic, loss=cfg.loss,
                           optim=cfg.optim, distill=cfg.distill, dapg=cfg.dapg, gail=cfg.gail,
                           checkpoint=cfg.checkpoint, device=cfg.device, resume=cfg.resume,
                           logs=RunLogs.from_config(cfg.logger, config))  # fmt: skip
    except (CheckpointError, IGSLInputError) as err:
        raise SystemExit(f"{prog}: {err}") from None
    frames = save_loop_policy(out / "policy.pt", record, start.spec, meta, setup.scene, config)
    result = {"recipe": prog, **meta, "start": cfg.start, "start_meta": start.meta, "frames": frames,
              "igsl": record, "objects": setup.objects_meta, "tasks": task_names(setup.eval_sets),
              "scene": dataclasses.asdict(setup.scene), "config": config}  # fmt: skip
    atomic_write_json(result, out / "result.json")
    print(json.dumps({f"iteration {it['iteration']}": {"specialists": it["specialists"]["mean_held"],
                                                       "generalist": (it["generalist"] or {}).get("mean_held"),
                                                       "gain": it["gain"]} for it in record["iterations"]},
                     indent=2))  # fmt: skip
    print(f"run directory: {out}")
    return result


def _with_specialist_lr(ic, lr: float | None, source, default: float):
    """``ic`` (an IGSLConfig) with ``specialist_lr`` set to ``lr`` read from ``source``, or ``default``
    (optim.lr) with a warning where ``source`` gives none."""
    if lr is None:
        logger.warning("igsl.specialist_lr: %s records no PPO lr; the specialists start at optim.lr=%g (fresh Adam "
                       "at a trained policy's lr can wreck it)", source, default)  # fmt: skip
    ic = dataclasses.replace(ic, specialist_lr=lr if lr is not None else default)
    logger.info("igsl.specialist_lr=%g", ic.specialist_lr)
    return ic


def last_ppo_lr(start: str | Path) -> float | None:
    """The learning rate a PPO run ended with: from ``checkpoint.pt`` in the run directory ``start``
    (or beside the ``policy.pt`` it names), else as the policy file records it (``meta["lr"]``: an
    exported policy without its run); None where neither says."""
    path = Path(start)
    ckpt = (path if path.is_dir() else path.parent) / "checkpoint.pt"
    if not ckpt.exists():
        from torchrl_dexgrasp.modules.specs import read_policy_record

        try:
            lr = read_policy_record(path).get("meta", {}).get("lr")
        except (OSError, ValueError, KeyError, CheckpointError):
            return None
        return None if lr is None else float(lr)
    try:
        from torchrl_dexgrasp.runners.runner import read_checkpoint

        groups = read_checkpoint(ckpt)["algorithm"]["optim"]["param_groups"]
    except (CheckpointError, KeyError, TypeError, IndexError):
        return None
    return float(groups[0]["lr"]) if groups else None


def _teachers_specialist_lr(teachers: str | Path) -> float | None:
    """``igsl.specialist_lr`` as the teachers' iGSL run recorded it (its ``result.json``), or None."""
    path = Path(teachers)
    path = path if path.is_dir() else path.parent
    try:
        lr = json.loads((path / "result.json").read_text())["igsl"]["config"]["specialist_lr"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return float(lr) if lr else None


def scene_difference(recorded: dict | None, scene) -> dict:
    """``{field: (recorded, ours)}`` where a policy's recorded scene differs from ``scene`` (a
    SceneConfig); empty where they agree or nothing is recorded. ``max_parts`` (a capacity the env
    sizes to its tasks) is not compared."""
    if recorded is None:
        return {}

    def plain(v):
        return list(v) if isinstance(v, (list, tuple)) else v

    ours = dataclasses.asdict(scene)
    return {k: (v, ours.get(k)) for k, v in recorded.items()
            if k != "max_parts" and plain(v) != plain(ours.get(k))}  # fmt: skip


def refuse_other_scene(recorded: dict | None, scene, who: str) -> None:
    """One line (SystemExit) where a policy that this run builds on recorded another scene than the
    run's: ``"<who> trained in another scene (<field>=<there> there, <here> here): ..."``."""
    differ = scene_difference(recorded, scene)
    if differ:
        fields = ", ".join(f"{k}={v[0]!r} there, {v[1]!r} here" for k, v in differ.items())
        raise SystemExit(f"{who} trained in another scene ({fields}): set env.scene.<field> to match")


def _same(a, b) -> bool:
    """Equality of plain containers that may hold tensors (an observation stack with its encoder)."""
    import torch

    if isinstance(a, torch.Tensor) or isinstance(b, torch.Tensor):
        return isinstance(a, torch.Tensor) and isinstance(b, torch.Tensor) and a.shape == b.shape and torch.equal(a, b)
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return a == b


class Teachers(NamedTuple):
    """The state teachers of a distillation, as :func:`load_teachers` reads them."""

    stacked: object  # a StackedModules of the teachers' actor networks
    route: Callable  # flat latent/observation batch -> teacher index per sample
    spec: PolicySpec  # one teacher's policy spec (its observation stack)
    described: str  # "one generalist" or "<k> specialists of iteration <i>" (+ " (exported)" from a file)
    scene: dict | None  # the scene they were trained in, as their policy records it (None if none)


def _geo_route(k: int, seed: int, centres) -> Callable:
    """Each sample to the specialist of its nearest GeoCluster (by the latent in its observation)."""
    import numpy as np

    from torchrl_dexgrasp.curriculum import Clustering, latent_router

    clustering = Clustering("geo", n=k, seed=seed)
    clustering.centres = np.asarray(centres, np.float64)
    return latent_router(clustering)


def exported_teachers(loaded, path: str | Path) -> Teachers:
    """The teachers in a file of exported specialists already read (``loaded``, from ``path``):
    stacked, routed by their GeoClusters' centres. Anything else is refused (ValueError)."""
    from torchrl_dexgrasp.stages.igsl import exported_member

    member, info = exported_member(loaded, path), loaded.meta["specialists"]
    return Teachers(loaded.actor.module[0].stacked, _geo_route(info["clusters"], info["seed"], info["centres"]),
                    member, f"{info['clusters']} specialists of iteration {info['iteration']} (exported)",
                    loaded.meta.get("scene"))  # fmt: skip


def load_teachers(path: str | Path, prog: str = "vision", iteration: int = -1) -> Teachers:
    """The state teachers at ``path``: a policy (run directory or ``policy.pt``: one teacher, every
    sample routed to it), an iGSL run directory (``igsl.json``: the specialists of its finished
    ``iteration``, -1 the last, routed online by its GeoClusters' centres) or the one file
    :func:`~torchrl_dexgrasp.stages.igsl.export_specialists` wrote of such specialists."""
    import torch

    from torchrl_dexgrasp.modules.ensemble import StackedModules
    from torchrl_dexgrasp.modules.specs import load_policy

    path = Path(path)
    try:
        if (path / "igsl.json").exists():
            record = json.loads((path / "igsl.json").read_text())
            finished = len(record["iterations"])
            if finished == 0:
                raise ValueError("the iGSL run has no finished iteration")
            if not -finished <= iteration < finished:
                raise ValueError(f"teachers_iteration={iteration}: the iGSL run has {finished} finished "
                                 f"iteration(s), 0..{finished - 1}")  # fmt: skip
            chosen = iteration % finished
            kind = record["config"].get("clustering", "geo")
            if kind != "geo":
                raise ValueError(f"its specialists are split by igsl.clustering={kind} (a Table F ablation); the "
                                 f"vision recipe routes teachers by GeoClusters")  # fmt: skip
            runs = path / f"iter_{chosen}" / "specialists"
            k = record["clusters"]
            if (runs / "stacked").exists():
                loaded = load_policy(runs / "stacked")
                teachers = loaded.actor.module[0].stacked
                spec = PolicySpec.from_dict(loaded.spec.kwargs["member"])
            else:
                members = [load_policy(runs / f"specialist_{i}") for i in range(k)]
                teachers = StackedModules([m.actor.module[0].module for m in members])
                spec, loaded = members[0].spec, members[0]
            return Teachers(teachers, _geo_route(k, record["config"]["seed"], record["centres"]), spec,
                            f"{k} specialists of iteration {chosen}", loaded.meta.get("scene"))  # fmt: skip
        if iteration != -1:
            raise ValueError(f"teachers_iteration={iteration} picks the specialists of an iGSL run, and this is "
                             f"no iGSL run directory (no igsl.json)")  # fmt: skip
        loaded = load_policy(path)
        if loaded.spec.builder == "stacked_actor_critic":  # one file of exported specialists
            return exported_teachers(loaded, path)
    except (OSError, ValueError, KeyError, CheckpointError) as err:
        raise SystemExit(f"{prog}: teachers={str(path)!r}: {err}") from None
    if loaded.spec.builder != "mlp_actor_critic":
        raise SystemExit(f"{prog}: teachers={str(path)!r} is a {loaded.spec.builder} policy, not a state actor-critic")

    def one(flat):
        return torch.zeros(flat.numel(), dtype=torch.long, device=flat.device)

    return Teachers(StackedModules([loaded.actor.module[0].module]), one, loaded.spec, "one generalist",
                    loaded.meta.get("scene"))  # fmt: skip


def routed_specialists(loaded, path: str | Path):
    """``(policy, make_transform, described)``: the exported specialists ``loaded`` (read from
    ``path``) as one policy, each env acting with the mean action of the specialist of its nearest
    GeoCluster (routed by the latent in their observation), as the vision recipe evaluates them as its
    teachers; and their observation stack. What ``recipes/evaluate.py`` runs for a file of exported
    specialists; anything else is refused (ValueError)."""
    from torchrl_dexgrasp.algorithms.distillation import TeacherActor

    teachers = exported_teachers(loaded, path)
    policy = TeacherActor(teachers.stacked, teachers.route, teachers.spec.in_keys[0])
    return policy, teachers.spec.make_transform, f"{teachers.described}, routed by their GeoClusters"


def vision_student(cfg, setup: RecipeSetup, teacher_spec) -> tuple[RecipeSetup, object]:
    """The vision recipe's student: its setup (the teachers' tasks, the cloud and honest robot state
    as its observation stack) and its policy spec (``cfg.model``, ``cfg.cloud``; a privileged state
    critic on the teachers' observation)."""
    from torchrl_dexgrasp.modules.specs import vision_observation_stack, vision_policy_spec

    m = cfg.model
    cloud = dataclasses.asdict(cfg.cloud)
    stack = vision_observation_stack(teacher_spec.observation, leak_object_pose=m.leak_object_pose, **cloud)
    spec = vision_policy_spec(m.backbone, teacher_spec.kwargs["action_dim"], m.hidden, m.init_std,
                              critic_dim=teacher_spec.kwargs["obs_dim"], critic_hidden=m.critic_hidden,
                              backbone_kwargs=m.chosen_kwargs(), observation=stack,
                              leak_object_pose=m.leak_object_pose)  # fmt: skip
    return dataclasses.replace(setup, observation=stack), spec


def _vision_parts(cfg, prog: str) -> tuple:
    """The vision recipe's setup, its teachers (``(teachers, route, spec, described)``, in eval mode;
    refused in one line if trained in another scene), and the student's setup and spec."""
    setup = recipe_setup(cfg, prog)
    teachers, route, teacher_spec, described, scene = load_teachers(cfg.teachers, prog, cfg.teachers_iteration)
    refuse_other_scene(scene, setup.scene, f"{prog}: teachers={str(cfg.teachers)!r} were")
    teachers.eval()
    student, spec = vision_student(cfg, setup, teacher_spec)
    return setup, (teachers, route, teacher_spec, described), student, spec


def run_vision_recipe(cfg, raw: DictConfig, out: Path, prog: str = "vision") -> dict:
    """``recipes/vision.py``: distil the state ``teachers`` into a vision student (DAgger + value);
    evaluate the student and the routed teachers on the same splits; write ``result.json``."""
    from torchrl_dexgrasp.algorithms import Distillation
    from torchrl_dexgrasp.algorithms.distillation import TeacherActor

    if not cfg.teachers:
        raise SystemExit(f"{prog}: teachers=<state policy or iGSL run directory> is required")
    kept = out / "loop" if cfg.start else out / "checkpoint.pt"  # a run from a saved VG_1 keeps only its loop
    if cfg.resume and not kept.exists():
        raise SystemExit(f"{prog}: resume=true needs hydra.run.dir=<the run to continue> (no {kept.name} in {out})")
    setup, (teachers, route, teacher_spec, described), student, spec = _vision_parts(cfg, prog)
    # refused before any work
    saved = _saved_student(cfg.start, spec, setup.scene, prog, cfg.env.reward) if cfg.start else None

    def make(env, dev):
        modules = spec.build()
        return Distillation(modules["actor"].to(dev), modules["critic"].to(dev), teachers.to(dev), route,
                            cfg.distill, device=dev, spec=spec)  # fmt: skip

    meta = run_metadata(cfg.seed, cfg.preset_name)
    meta["starts"] = record_start(out, meta, cfg.resume)
    config = OmegaConf.to_container(raw, resolve=True)
    if saved is not None:  # VG_1 is a saved student: no distillation, the loop starts from it
        (actor, critic, start_meta), metrics, evals = saved, {}, []
        if cfg.distill.student_std == "teachers":  # as its distillation would have left it (older ones kept 0.5)
            start_meta["std"] = _std_from_teachers(student, teachers, route, actor)
    else:
        log = make_logger(cfg.logger.backend, out, cfg.logger.exp_name, cfg.logger.project, config)
        runner = Runner(student.make_env, make, out, collector=cfg.collector, checkpoint=cfg.checkpoint,
                        seed=cfg.seed, device=cfg.device, log=log, log_every=cfg.logger.every, config=config,
                        evaluator=student.periodic if cfg.eval.every else None, eval_every=cfg.eval.every,
                        desc="vision distil")  # fmt: skip
        try:
            result = runner.run(resume=cfg.resume)
        except CheckpointError as err:
            raise SystemExit(f"{prog}: {err}") from None
        actor, critic, start_meta = result.algorithm.actor, result.algorithm.critic, None
        metrics, evals = result.metrics, result.evals
    evaluation = {}
    if cfg.eval.episodes_per_task > 0:
        rates = ("tasks", "success", "success_held", "per_scale")

        def evaluate_both() -> dict:
            res = student.evaluate(actor, video=out / "rollout.gif" if cfg.eval.video else None)
            both = {"student": {k: {r: v[r] for r in rates} for k, v in res.summary().items()},
                    "video": Path(res.video).name if res.video else None}  # the camera and the cloud it saw
            teacher = dataclasses.replace(setup, observation=list(teacher_spec.observation))
            summary = teacher.evaluate(TeacherActor(teachers, route, teacher_spec.in_keys[0])).summary()
            both["teachers"] = {k: {r: v[r] for r in rates} for k, v in summary.items()}
            return both

        # a resumed run (the loop's, most often) does not evaluate the same VG_1 and teachers again
        key = {"student": policy_fingerprint(actor), "teachers": policy_fingerprint(teachers),
               "routed_by": [str(cfg.teachers), cfg.teachers_iteration], "eval": dataclasses.asdict(cfg.eval),
               "seed": cfg.seed}  # fmt: skip
        evaluation.update(cached_json(out / "eval_vg1.json", key, evaluate_both))
        evaluation["student_over_teachers"] = {
            k: (evaluation["student"][k]["success_held"] / v["success_held"] if v["success_held"] > 0 else None)
            for k, v in evaluation["teachers"].items()}  # fmt: skip
        print(json.dumps({k: {s: v[s]["success_held"] for s in v} for k, v in evaluation.items()
                          if k in ("student", "teachers")}, indent=2))  # fmt: skip
    record = {"recipe": prog, **meta, "teachers": str(cfg.teachers), "teachers_are": described,
              "final": metrics, "evals": evals, "eval": evaluation, "objects": setup.objects_meta,
              "tasks": task_names(setup.eval_sets), "scene": dataclasses.asdict(setup.scene),
              "config": config}  # fmt: skip
    if cfg.start:
        record["start"], record["start_meta"] = str(cfg.start), start_meta
    if cfg.loop:
        record["loop"] = _vision_loop(cfg, setup, student, spec, actor, critic, meta, config, out / "loop")
        distilled = [it["generalist"] for it in record["loop"]["iterations"] if it["generalist"] is not None]
        last = distilled[-1].get("splits") if distilled else None
        if last and "teachers" in evaluation:
            evaluation["final_over_teachers"] = {
                k: (last[k]["success_held"] / v["success_held"] if k in last and v["success_held"] > 0 else None)
                for k, v in evaluation["teachers"].items()}  # fmt: skip
    atomic_write_json(record, out / "result.json")
    print(f"run directory: {out}")
    return record


def _std_from_teachers(student: RecipeSetup, teachers, route, actor) -> dict:
    """Set ``actor``'s std to the RMS std of the routed teachers over the first frames of the student's
    env (``distill.student_std="teachers"`` for a saved VG_1); returns the std before and after."""
    from torchrl_dexgrasp.algorithms.distillation import routed_teacher_std, set_state_independent_std
    from torchrl_dexgrasp.algorithms.ppo import policy_std

    before = policy_std(actor)
    env = student.make_env()
    try:
        std = routed_teacher_std(teachers, route, env.reset().reshape(-1))
    finally:
        env.close()
    set_state_independent_std(actor, std)
    return {"saved": before, "teachers": policy_std(actor)}


def load_start(path: str | Path, fits: Callable, scene, prog: str, reward: str | None = None):
    """The saved policy ``start=path`` (a :class:`~torchrl_dexgrasp.modules.specs.LoadedPolicy`), refused in
    one line when it cannot be read, when ``fits(loaded)`` says what is wrong with it, or when it was
    trained in another scene than ``scene``; a warning where it recorded another reward preset than
    ``reward`` (the run's ``env.reward``: its critic learned the other reward's values)."""
    from torchrl_dexgrasp.modules.specs import load_policy

    try:
        loaded = load_policy(path)
    except (OSError, ValueError, KeyError, CheckpointError) as err:
        raise SystemExit(f"{prog}: start={str(path)!r}: {err}") from None
    why = fits(loaded)
    if why:
        raise SystemExit(f"{prog}: start={str(path)!r} {why}")
    refuse_other_scene(loaded.meta.get("scene"), scene, f"{prog}: start={str(path)!r} was")
    trained = ((loaded.meta.get("config") or {}).get("env") or {}).get("reward")
    if reward is not None and trained is not None and trained != reward:
        logger.warning("%s: start=%r was trained with env.reward=%s, this run uses env.reward=%s (its critic "
                       "learned the other reward's values; set env.reward=%s to continue it as it was)",
                       prog, str(path), trained, reward, trained)  # fmt: skip
    return loaded


def _saved_student(path: str | Path, spec, scene, prog: str, reward: str | None = None):
    """``(actor, critic, meta)`` of the saved vision student ``path``, refused in one line unless it is the
    student this recipe's settings build (same builder, widths and observation stack) in this scene."""

    def fits(loaded) -> str | None:
        got = loaded.spec
        built_alike = _same(got.kwargs, spec.kwargs) and _same(got.observation, spec.observation)
        if got.builder != spec.builder or not built_alike:
            return ("is not the student these settings build (model.*, cloud.*, the teachers' observation): set "
                    "them as it was trained")  # fmt: skip
        if "critic" not in loaded.modules:
            return "has no critic: the vision specialists' PPO needs one"
        return None

    loaded = load_start(path, fits, scene, prog, reward)
    meta = {k: v for k, v in loaded.meta.items() if k in ("frames", "updates", "commit", "cpu_model")}
    return loaded.modules["actor"], loaded.modules["critic"], meta


def _vision_bank(cfg, setup: RecipeSetup, student: RecipeSetup) -> tuple:
    """The vision loop's settings (``specialist_lr`` resolved), its bank of pose-level entries (no
    latent: the stage clusters on the backbone's feature), their first frames, and its two
    evaluations (``on_entries(policy, entries, deterministic=True)``, ``on_splits(policy)``)."""
    import numpy as np

    from torchrl_dexgrasp.curriculum import TaskBank, draw_entries
    from torchrl_dexgrasp.stages.evaluate import entry_observations, evaluate_entries
    from torchrl_dexgrasp.stages.igsl import VisionStage

    ic, tasks = cfg.igsl, setup.tasks
    if ic.specialist_lr is None:  # the state loop's, or the teachers' PPO run's last lr
        ic = _with_specialist_lr(ic, _teachers_specialist_lr(cfg.teachers) or last_ppo_lr(cfg.teachers),
                                 cfg.teachers, cfg.optim.lr)  # fmt: skip
    task, pose, yaw = draw_entries(tasks, max(ic.bank_samples, len(tasks)), ic.bank_seed)
    bank = TaskBank(task, pose, yaw, np.zeros((len(task), 1), np.float32),
                    np.array([tasks[t].category for t in task], object),
                    np.array([tasks[t].object_id or tasks[t].name for t in task], object),
                    {"samples": len(task), "seed": ic.bank_seed})  # fmt: skip
    first = entry_observations(tasks, bank, np.arange(len(bank)), VisionStage.teacher_keys,
                               num_envs=cfg.env.num_envs, env_transform=student.transform, seed=cfg.seed + 2,
                               scene_config=setup.scene, nthread=cfg.env.nthread)  # fmt: skip

    def on_entries(policy, entries, deterministic: bool = True) -> dict:
        return evaluate_entries(policy, tasks, bank, entries, num_envs=cfg.env.num_envs,
                                env_transform=student.transform, seed=cfg.seed + 1, deterministic=deterministic,
                                **student.env_kwargs)  # fmt: skip

    def on_splits(policy) -> dict:
        return {split: {m: s[m] for m in ("tasks", "success", "success_held", "per_scale")}
                for split, s in student.evaluate(policy).summary().items()}  # fmt: skip

    return ic, bank, VisionStage(bank, first), on_entries, on_splits


def vision_loop_inputs(cfg, prog: str = "vision") -> IGSLInputs:
    """The vision loop's inputs from the vision recipe's config with a saved VG_1 (``start=``,
    ``loop=true``; errors as one-line SystemExit): the student's setup, VG_1 (its std the routed
    teachers' with ``distill.student_std=teachers``, as the recipe sets it), the loop's bank, stage and
    evaluations; for the benchmarks that probe one part of the loop (``specialist_sweep.py --recipe vision``)."""
    from torchrl_dexgrasp.modules.specs import LoadedPolicy

    if not (cfg.teachers and cfg.start):
        raise SystemExit(f"{prog}: the vision loop's inputs need teachers=<state specialists> and start=<VG_1>")
    setup, (teachers, route, _, _), student, spec = _vision_parts(cfg, prog)
    actor, critic, meta = _saved_student(cfg.start, spec, setup.scene, prog, cfg.env.reward)
    if cfg.distill.student_std == "teachers":
        meta["std"] = _std_from_teachers(student, teachers, route, actor)
    ic, bank, stage, on_entries, on_splits = _vision_bank(cfg, setup, student)
    start = LoadedPolicy(spec, {"actor": actor, "critic": critic}, meta)
    return IGSLInputs(student, start, ic, bank, on_entries, on_splits, stage)


def _vision_loop(cfg, setup: RecipeSetup, student: RecipeSetup, spec, actor, critic, meta: dict, config: dict,
                 loop_dir: Path) -> dict:  # fmt: skip
    """The vision loop from VG_1 (``actor``, ``critic``; in ``out/loop``): ``igsl_loop`` with the vision
    stage on :func:`_vision_bank`'s bank; writes ``out/loop/policy.pt`` (the last generalist) and
    returns the loop's record."""
    from torchrl_dexgrasp.stages.igsl import igsl_loop

    ic, bank, stage, on_entries, on_splits = _vision_bank(cfg, setup, student)
    record = igsl_loop(student.make_env, loop_dir, actor=actor, critic=critic, spec=spec,
                       bank=bank, evaluate=on_entries, splits=on_splits if cfg.eval.episodes_per_task > 0 else None,
                       config=ic, loss=cfg.loss, optim=cfg.optim, distill=cfg.distill, checkpoint=cfg.checkpoint,
                       device=cfg.device, resume=cfg.resume, stage=stage,
                       logs=RunLogs.from_config(cfg.logger, config))  # fmt: skip
    save_loop_policy(loop_dir / "policy.pt", record, spec, meta, student.scene, config)
    return record


def save_loop_policy(path: Path, record: dict, spec, meta: dict, scene, config: dict) -> int:
    """Save a loop's last generalist (``record.pop("final")``) to ``path`` with the meta the runner
    writes for every run's policy (the run's metadata, the loop's frames, its config and its scene,
    so that ``recipes/evaluate.py`` evaluates it in its own physics); returns the loop's frames."""
    final = record.pop("final")
    frames = sum(it["specialist_frames"] + it["distill_frames"] for it in record["iterations"])
    meta = {**meta, "frames": frames, "config": config, "scene": dataclasses.asdict(scene)}
    save_policy(path, spec, {k: v.cpu() for k, v in final.items()}, meta)
    return frames
