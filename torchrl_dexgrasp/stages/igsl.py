"""Stage: iterative generalist-specialist learning (iGSL; method.md 5.5, supplementary Algorithm A),
state policies: from a generalist, K specialists (one per GeoCluster) fine-tuned with PPO, distilled
back into the next generalist with DAgger + value, repeated until the gain is under ``min_gain``.

Each iteration lives in ``out_dir/iter_<i>/`` (``specialists/``, ``distill/``); with ``resume`` every
run that has a checkpoint continues from it (a finished one is read back) and the evaluations
already in ``igsl.json`` are reused, so a killed loop picks up in the run it stopped in. Routing is
online, by the latent in each sample's observation
(:func:`~torchrl_dexgrasp.curriculum.latent_router`), so the policies' observation must end with z
(``env.latent``).

The stop rule (``criterion``): ``"specialists"`` (the paper's state stage) compares the mean success
of the specialists SS_n, each on its own cluster, with SS_{n-1}'s, as soon as they are trained: where
the gain is under ``min_gain`` the loop ends there, without distilling SS_n (the paper goes on from
SS_n to the vision stage, supplementary A), so the last generalist is the one distilled from SS_{n-1}
and the iteration's record has ``"generalist": None``; ``"generalist"`` (the paper's vision stage)
compares the generalist G_{n+1} with G_n on all clusters.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import logging
import shutil
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torchrl.envs import EnvBase

from torchrl_dexgrasp.algorithms.dapg import DAPG, DAPGConfig, collect_demos
from torchrl_dexgrasp.algorithms.distillation import Distillation, DistillConfig
from torchrl_dexgrasp.algorithms.gail import GAIL, GAILConfig
from torchrl_dexgrasp.algorithms.ppo import PPOLossConfig, PPOOptimConfig
from torchrl_dexgrasp.configs.stages import IGSLConfig
from torchrl_dexgrasp.curriculum import Clustering, TaskBank, latent_router, task_router
from torchrl_dexgrasp.modules.ensemble import StackedModules
from torchrl_dexgrasp.modules.mlp import clone_actor_critic
from torchrl_dexgrasp.modules.specs import CHECKPOINT_FILE, LoadedPolicy, PolicySpec
from torchrl_dexgrasp.runners.runner import CheckpointConfig, CollectorConfig, Runner
from torchrl_dexgrasp.stages.specialists import Specialists, train_specialists
from torchrl_dexgrasp.utils.files import atomic_write_json
from torchrl_dexgrasp.utils.logging import RunLogs, run_log

logger = logging.getLogger(__name__)


#: ``evaluate(policy, bank_entries) -> {"success": ..., "success_held": ...}`` (one episode per entry)
EntryEvaluator = Callable[[nn.Module, np.ndarray], dict]


class StateStage:
    """The state stage of the loop: clusters fitted once on the bank (GeoClusters on the latents z
    by default, routed by the z in each sample's observation; ``kind="random"|"category"``: named
    groups, routed by each sample's task), teachers reading ``"observation"``."""

    teacher_keys = "observation"
    prepare = None

    def __init__(self, bank: TaskBank, kind: str = "geo"):
        self.bank, self.kind, self._fitted = bank, kind, None

    def cluster(self, actor: nn.Module, n: int, seed: int) -> tuple[Clustering, np.ndarray]:
        if self._fitted is None:
            clustering = Clustering(self.kind, n=n, seed=seed)
            self._fitted = clustering, clustering.fit(self.bank.z, self.bank.category, self.bank.object_id)
        return self._fitted

    def route(self, clustering: Clustering):
        if clustering.kind == "geo":
            return latent_router(clustering)
        first: dict[int, int] = {}  # each task's first bank entry: its object and category
        for i, t in enumerate(self.bank.task.tolist()):
            first.setdefault(int(t), i)
        n = int(self.bank.meta.get("tasks", max(first) + 1))
        missing = [t for t in range(n) if t not in first]
        if missing:
            raise ValueError(f"{clustering.kind} clustering routes by task: tasks {missing[:5]} have no entry in "
                             f"the bank (raise igsl.bank_samples)")  # fmt: skip
        idx = [first[t] for t in range(n)]
        return task_router(clustering, self.bank.object_id[idx], self.bank.category[idx])

    def distill_env(self, env_factory: Callable[[], EnvBase], actor: nn.Module) -> Callable[[], EnvBase]:
        return env_factory


class VisionStage:
    """The vision stage (method.md 5.5): every iteration clusters the bank on f = B(P_0), the current
    generalist's backbone feature of each entry's first frame (``first``: those frames,
    :func:`~torchrl_dexgrasp.stages.evaluate.entry_observations`); the specialists train with the
    backbone frozen; distillation samples are routed by their episode's f
    (:class:`~torchrl_dexgrasp.transforms.EpisodeFeature` of the iteration's backbone snapshot)."""

    teacher_keys = [("pointcloud", "points"), ("pointcloud", "mask"), "robot_state"]

    def __init__(self, bank: TaskBank, first):
        self.bank, self.first = bank, first

    @staticmethod
    def prepare(actor: nn.Module, critic: nn.Module) -> None:
        from torchrl_dexgrasp.modules.vision import freeze_backbone

        freeze_backbone(actor)

    def _snapshot(self, actor: nn.Module) -> nn.Module:
        return copy.deepcopy(actor.module[0].module).eval().requires_grad_(False)

    def cluster(self, actor: nn.Module, n: int, seed: int) -> tuple[Clustering, np.ndarray]:
        with torch.no_grad():
            f = self._snapshot(actor).feature(*(self.first[k] for k in self.teacher_keys)).double().numpy()
        clustering = Clustering("geo", n=n, seed=seed)
        return clustering, clustering.fit(f, self.bank.category, self.bank.object_id)

    def route(self, clustering: Clustering):
        return latent_router(clustering, obs_key="vision_feature")

    def distill_env(self, env_factory: Callable[[], EnvBase], actor: nn.Module) -> Callable[[], EnvBase]:
        from torchrl_dexgrasp.transforms import EpisodeFeature

        snapshot = self._snapshot(actor)

        def make() -> EnvBase:
            env = env_factory()
            env.append_transform(EpisodeFeature(copy.deepcopy(snapshot)))
            return env

        return make


def igsl_loop(env_factory: Callable[[], EnvBase], out_dir: str | Path, *, actor: nn.Module, critic: nn.Module,
              spec: PolicySpec, bank: TaskBank, evaluate: EntryEvaluator,
              splits: Callable[[nn.Module], dict] | None = None, config: IGSLConfig | None = None,
              loss: PPOLossConfig | None = None, optim: PPOOptimConfig | None = None,
              distill: DistillConfig | None = None, dapg: DAPGConfig | None = None, gail: GAILConfig | None = None,
              checkpoint: CheckpointConfig | None = None, device: str = "cpu", resume: bool = False,
              progress: bool = True, stage: StateStage | VisionStage | None = None,
              logs: RunLogs | None = None) -> dict:  # fmt: skip
    """Run the loop from the generalist ``actor``/``critic`` (e.g. the curriculum's SG_1).

    Args:
        env_factory: the env on all training tasks (its observation ending with z).
        out_dir: the loop's directory; ``igsl.json`` there records every iteration.
        actor, critic, spec: the first generalist (copied, never changed).
        bank: the task bank the GeoClusters are fitted on.
        evaluate: a policy's rates on bank entries (deterministic; e.g.
            :func:`~torchrl_dexgrasp.stages.evaluate.evaluate_entries`); every generalist is
            evaluated on each cluster's first ``eval_entries`` entries, every specialist on its own.
        splits: optional ``policy -> {split: rates}`` of every generalist (train / unseen splits).
        config, loss, optim, distill, dapg, gail, checkpoint: the settings of the loop and of its
            runs (``distill`` for the DAgger and BC distillers, ``loss``/``optim`` for the
            specialists' PPO and DAPG's and GAIL's, ``dapg``/``gail`` for those two).
        stage: :class:`StateStage` (the default: the state policies) or :class:`VisionStage`
            (the vision policies: clusters on the backbone's feature, frozen backbone, DAgger
            only; use ``criterion="generalist"``, the paper's for this stage).
        logs: a logger for every run of the loop, each specialist's and each distillation's
            (:class:`~torchrl_dexgrasp.utils.logging.RunLogs`: CSV rows or a W&B run under the
            run's own directory), or None.

    Returns:
        The record written to ``igsl.json`` (clusters, the first generalist's rates, and per
        iteration the specialists' and the next generalist's rates, the score, the gain, frames and
        seconds; ``"generalist": None`` for an iteration the specialists' stop rule ended before
        distilling), with ``"final"``: the last generalist's ``{"actor", "critic"}`` (not written).
    """
    cfg = config or IGSLConfig()
    stage = stage or StateStage(bank, cfg.clustering)
    if isinstance(stage, VisionStage) and (cfg.distiller != "dagger" or cfg.mode != "sequential"
                                           or cfg.clustering != "geo"):  # fmt: skip
        raise ValueError("the vision stage distils with igsl.distiller=dagger, igsl.mode=sequential and "
                         "igsl.clustering=geo")  # fmt: skip
    out_dir = Path(out_dir)
    saved = _read_record(out_dir) if resume else None
    actor, critic = clone_actor_critic(actor, critic)

    def clusters_of(policy: nn.Module):
        clustering, labels = stage.cluster(policy, cfg.clusters, cfg.seed)
        members, probe = cluster_probe(labels, cfg)
        return clustering, labels, members, probe

    clustering, labels, members, probe = clusters_of(actor)
    specialist_optim = specialists_optim(optim or PPOOptimConfig(), cfg)
    record = {"clusters": cfg.clusters, "cluster_sizes": [len(m) for m in members], "config": dataclasses.asdict(cfg),
              "stage": type(stage).__name__, **_clustering_record(clustering), "iterations": []}  # fmt: skip

    def rates(policy: nn.Module) -> list[float]:
        return [float(evaluate(policy, p)["success_held"]) for p in probe]

    if cfg.teachers_from is not None:  # before any evaluation: a bad source fails at once
        share_specialists(Path(cfg.teachers_from), out_dir / "iter_0" / "specialists", cfg, clustering)
    if saved is not None and "initial" in saved:
        record["initial"] = saved["initial"]
    else:
        record["initial"] = _generalist_record(actor, rates, splits)
    previous = record["initial"]["mean_held"] if cfg.criterion == "generalist" else None
    for i in range(cfg.max_iterations):
        start = time.perf_counter()
        it_dir = out_dir / f"iter_{i}"
        if i > 0 and isinstance(stage, VisionStage):  # the clusters of the current backbone
            clustering, labels, members, probe = clusters_of(actor)
        route = stage.route(clustering)
        shared = i == 0 and cfg.teachers_from is not None
        if shared and Path(cfg.teachers_from).is_file():
            specialists = read_specialists(cfg.teachers_from).specialists
        else:
            specialists = train_specialists(env_factory, it_dir / "specialists", actor=actor, critic=critic,
                                            spec=spec, bank=bank, labels=labels, mode=cfg.mode,
                                            collector=CollectorConfig(cfg.specialist_frames, cfg.rollout_steps),
                                            loss=loss, optim=specialist_optim, checkpoint=checkpoint,
                                            seed=cfg.run_seed + 100 * i, device=device, resume=resume or shared,
                                            progress=progress, prepare=stage.prepare, logs=logs)  # fmt: skip
        done = saved["iterations"][i] if saved is not None and i < len(saved["iterations"]) else None
        pending = (saved or {}).get("pending") or {}
        seconds = specialists.seconds  # a resumed loop read its trained specialists back: theirs were recorded
        if done is not None:
            own = done["specialists"]["own_cluster_held"]
        elif pending.get("iteration") == i:  # evaluated before the run stopped in their distillation
            own = pending["specialists"]["own_cluster_held"]
            seconds = pending.get("specialist_seconds", seconds)
        else:  # the specialists' own clusters, before distilling: the state stage may end here
            own = [float(evaluate(a, p)["success_held"]) for a, p in zip(specialists.actors, probe, strict=True)]
        mean_own = float(np.mean(own))
        logger.info("igsl iteration %d: specialists on their own clusters %s, mean %.4f", i,
                    " ".join(f"{v:.3f}" for v in own), mean_own)  # fmt: skip
        entry = done or {"iteration": i, "specialists": {"own_cluster_held": own, "mean_held": mean_own},
                         "generalist": None, "cluster_sizes": [len(m) for m in members],
                         **({"centres": clustering.centres.tolist()} if isinstance(stage, VisionStage) else {}),
                         "specialist_frames": cfg.specialist_frames * cfg.clusters, "distill_frames": 0,
                         "specialist_seconds": seconds,
                         "specialist_train_seconds": specialists.train_seconds}  # fmt: skip
        if done is None:  # recorded before distilling (``"pending"``), so that a run stopped there still ships them
            _write_record(out_dir, {**record, "pending": entry})
        if (cfg.criterion == "specialists" and previous is not None and mean_own - previous < cfg.min_gain
                and entry["generalist"] is None):  # fmt: skip
            # the paper's state stage ends at SS_n (supp. A): they go on to the vision stage, and the
            # generalist stays the last one distilled (a record written before this rule keeps its SG_{n+1})
            if done is None:
                entry.update(seconds=time.perf_counter() - start, score=mean_own, gain=mean_own - previous)
            logger.info("igsl iteration %d: specialists' gain %+.4f under %g: the loop ends before distilling them",
                        i, entry["gain"], cfg.min_gain)  # fmt: skip
        else:
            teachers = StackedModules([a.module[0].module.eval() for a in specialists.actors])
            student, student_critic = clone_actor_critic(actor, critic)
            # DAPG and GAIL fine-tune the student with PPO: the specialists' lr for the same reason
            make, frames = _distiller(cfg, student, student_critic, teachers, route, spec, loss, specialist_optim,
                                      distill, dapg, gail, stage.teacher_keys)  # fmt: skip
            distill_dir = it_dir / "distill"
            with run_log(logs, distill_dir) as log:
                runner = Runner(stage.distill_env(env_factory, actor), make, distill_dir, collector=frames,
                                checkpoint=checkpoint, seed=cfg.run_seed + 100 * i + 99, device=device,
                                progress=progress, desc=f"distil {i} ({cfg.distiller})", **log)  # fmt: skip
                result = runner.run(resume=resume and (distill_dir / CHECKPOINT_FILE).exists())
            actor, critic = result.algorithm.actor, result.algorithm.critic
            if done is None:
                entry.update(generalist=_generalist_record(actor, rates, splits), distill_frames=cfg.distill_frames,
                             seconds=time.perf_counter() - start,
                             distill_loss_actor=result.metrics.get("train/loss_actor"))  # fmt: skip
                spec_mean, gen_mean = mean_own, entry["generalist"]["mean_held"]
                entry["generalist_over_specialists"] = gen_mean / spec_mean if spec_mean > 0 else None
                entry["score"] = spec_mean if cfg.criterion == "specialists" else gen_mean
                entry["gain"] = None if previous is None else entry["score"] - previous
        record["iterations"].append(entry)
        record["best"] = best_generalist(record)
        gain = entry["gain"]
        logger.info("igsl iteration %d: score %.4f (gain %s)", i, entry["score"],
                    "n/a" if gain is None else f"{gain:+.4f}")  # fmt: skip
        _write_record(out_dir, record)
        if gain is not None and gain < cfg.min_gain:
            break
        previous = entry["score"]
    record["final"] = {"actor": actor, "critic": critic}
    return record


def best_generalist(record: dict) -> dict:
    """The loop's best generalist so far by its mean held success on the clusters' entries: the
    start's (``"initial"``) or an iteration's (the earliest of equals), and where its policy is. The
    loop's final generalist is its last; an iteration whose specialists got worse can leave it below
    an earlier one."""
    candidates = [("initial", record["initial"]["mean_held"])]
    candidates += [(it["iteration"], it["generalist"]["mean_held"]) for it in record["iterations"]
                   if it["generalist"] is not None]  # fmt: skip
    which, held = max(candidates, key=lambda c: c[1])
    return {"iteration": which, "mean_held": held,
            "policy": None if which == "initial" else f"iter_{which}/distill/policy.pt"}  # fmt: skip


def specialists_optim(optim: PPOOptimConfig, cfg: IGSLConfig) -> PPOOptimConfig:
    """The specialists' PPO optimiser settings: ``optim`` starting at ``cfg.specialist_lr`` where set;
    an lr under ``optim.min_lr`` is refused (:class:`IGSLInputError`): the adaptive lr would raise it
    to that floor at the first KL above target."""
    out = optim if cfg.specialist_lr is None else dataclasses.replace(optim, lr=cfg.specialist_lr)
    if out.lr < out.min_lr:
        raise IGSLInputError(f"igsl.specialist_lr={out.lr:g} is below optim.min_lr={out.min_lr:g}: the adaptive "
                             "lr would raise it to that floor at the first KL above target; lower optim.min_lr too")
    return out


def cluster_probe(labels: np.ndarray, cfg: IGSLConfig) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Each cluster's bank entries (``labels == k``) and the ``cfg.eval_entries`` of them, drawn
    with seed ``cfg.seed + k``, that the loop evaluates its policies on (one episode each)."""
    members = [np.flatnonzero(labels == k) for k in range(cfg.clusters)]
    probe = [m[np.random.default_rng(cfg.seed + k).permutation(len(m))[: cfg.eval_entries]]
             for k, m in enumerate(members)]  # fmt: skip
    return members, probe


class IGSLInputError(ValueError):
    """A setting of the loop that cannot work with its inputs (the recipe says it in one line)."""


class SharedTeachersError(IGSLInputError):
    """``igsl.teachers_from`` names no usable specialists (:func:`share_specialists`)."""


def _clustering_record(clustering: Clustering) -> dict:
    """What ``igsl.json`` records of the clusters: the centres (geo) or the named groups' table."""
    if clustering.kind == "geo":
        return {"centres": clustering.centres.tolist()}
    return {"centres": None, "table": dict(clustering.table)}


def share_specialists(source: Path, dest: Path, cfg: IGSLConfig, clustering: Clustering) -> None:
    """Copy the finished iteration-0 specialists of the loop run ``source`` to ``dest`` (once; a
    resumed run keeps its copy). Refuses, in one line, a source without them, with unfinished ones,
    another specialist budget, or (where its ``igsl.json`` is written) other clusters."""
    what = f"igsl.teachers_from={source}"
    if source.is_file():  # one file of export_specialists: checked here, read by the loop
        _check_exported(source, cfg, clustering, what)
        return
    if dest.exists():
        return
    src = source / "iter_0" / "specialists"
    if not src.is_dir():
        raise SharedTeachersError(f"{what}: no iter_0/specialists there (a loop run directory of recipes/igsl.py)")
    runs = ["stacked"] if cfg.mode == "stacked" else [f"specialist_{k}" for k in range(cfg.clusters)]
    for name in runs:
        metrics = src / name / "metrics.json"
        if not metrics.exists():
            raise SharedTeachersError(f"{what}: {name} has not finished there (no metrics.json; "
                                      f"igsl.mode={cfg.mode}, igsl.clusters={cfg.clusters})")  # fmt: skip
        frames = json.loads(metrics.read_text())["frames"]
        per_specialist = frames // cfg.clusters if name == "stacked" else frames
        # a run stops at the first whole batch past its budget: within 5 % is the same budget
        if not cfg.specialist_frames <= per_specialist <= 1.05 * cfg.specialist_frames:
            raise SharedTeachersError(f"{what}: {name} trained {per_specialist} frames per specialist there, "
                                      f"this run's igsl.specialist_frames is {cfg.specialist_frames}")  # fmt: skip
    record = source / "igsl.json"
    if record.exists():
        theirs, ours = json.loads(record.read_text()), _clustering_record(clustering)
        if ours["centres"] is None or theirs.get("centres") is None:
            differ = ours["centres"] is not theirs.get("centres") or theirs.get("table") != ours.get("table")
        else:
            a, b = np.asarray(theirs["centres"], np.float64), np.asarray(ours["centres"], np.float64)
            differ = a.shape != b.shape or not np.allclose(a, b, atol=1e-6)
        if differ:
            raise SharedTeachersError(f"{what}: its clusters differ from this run's (another start, bank, "
                                      "igsl.clustering or igsl.seed)")  # fmt: skip
    shutil.copytree(src, dest)
    logger.info("iteration 0's specialists copied from %s", src)


def _check_exported(path: Path, cfg: IGSLConfig, clustering: Clustering, what: str) -> None:
    """Refuse, in one line, an exported specialists file that is not this run's iteration 0."""
    try:
        info = specialists_info(path)
    except (OSError, ValueError, KeyError) as err:
        raise SharedTeachersError(f"{what}: {err}") from None
    theirs = {"clusters": info["clusters"], "clustering": "geo", "specialist_frames": info["specialist_frames"],
              "seed": info["seed"], "iteration": info["iteration"]}  # fmt: skip
    ours = {"clusters": cfg.clusters, "clustering": cfg.clustering, "specialist_frames": cfg.specialist_frames,
            "seed": cfg.seed, "iteration": 0}  # fmt: skip
    differ = {k: (theirs[k], ours[k]) for k in ours if theirs[k] != ours[k]}
    if differ:
        fields = ", ".join(f"{k}={a} there, {b} here" for k, (a, b) in differ.items())
        raise SharedTeachersError(f"{what}: other specialists than this run's iteration 0 ({fields})")
    a, b = np.asarray(info["centres"], np.float64), np.asarray(clustering.centres, np.float64)
    if a.shape != b.shape or not np.allclose(a, b, atol=1e-6):
        raise SharedTeachersError(f"{what}: its clusters differ from this run's (another start, bank or igsl.seed)")


@dataclasses.dataclass
class ExportedSpecialists:
    """An exported iteration's specialists (:func:`read_specialists`): the members as the loop trains
    them, one member's policy spec, and what ``meta["specialists"]`` records (clusters' centres,
    seed, frames, their own-cluster success)."""

    specialists: Specialists
    member: PolicySpec
    info: dict
    meta: dict


def export_specialists(run: str | Path, dest: str | Path, iteration: int = 0) -> None:
    """Write the specialists of an iteration of the iGSL run ``run`` (a ``recipes/igsl.py`` run
    directory with GeoClusters; ``iteration`` counts those whose specialists are trained and
    evaluated, distilled or not) to one file ``dest``: their actors and critics stacked
    (``stacked_actor_critic``, the observation stack once), the scene they trained in, and what a later
    run needs to route to them and to check them (``meta["specialists"]``). Safe to load, a few MB:
    what ships beside a result, so that ``recipes/vision.py teachers=<dest>`` and ``recipes/igsl.py
    igsl.teachers_from=<dest>`` need no training run on the machine."""
    from torchrl_dexgrasp.modules.ensemble import stacked_actor_critic
    from torchrl_dexgrasp.modules.specs import load_policy, save_policy, stacked_spec

    run = Path(run)
    record = json.loads((run / "igsl.json").read_text())
    trained = record["iterations"] + ([record["pending"]] if record.get("pending") else [])  # pending: not distilled
    if not -len(trained) <= iteration < len(trained):
        raise ValueError(f"{run}: iteration {iteration}: the run has trained the specialists of {len(trained)} "
                         f"iteration(s)")  # fmt: skip
    if record.get("centres") is None:
        raise ValueError(f"{run}: its specialists are split by igsl.clustering={record['config']['clustering']}, "
                         "not GeoClusters: no centres to route by")  # fmt: skip
    it = trained[iteration]
    iteration = it["iteration"]
    runs = run / f"iter_{iteration}" / "specialists"
    if (runs / "stacked").exists():
        loaded = load_policy(runs / "stacked")
        member, meta = PolicySpec.from_dict(loaded.spec.kwargs["member"]), loaded.meta
        actor, critic = loaded.modules["actor"], loaded.modules["critic"]
    else:
        members = [load_policy(runs / f"specialist_{k}") for k in range(record["clusters"])]
        member, meta = members[0].spec, members[0].meta
        actor, critic = stacked_actor_critic([m.actor for m in members], [m.modules["critic"] for m in members])
    spec = stacked_spec(dataclasses.replace(member, observation=[]), record["clusters"])
    spec = dataclasses.replace(spec, observation=list(member.observation))  # the encoder once, not twice
    info = {"iteration": iteration, "clusters": record["clusters"], "seed": record["config"]["seed"],
            "centres": record["centres"], "specialist_frames": record["config"]["specialist_frames"],
            "own_cluster_held": it["specialists"]["own_cluster_held"]}  # fmt: skip
    save_policy(dest, spec, {"actor": actor, "critic": critic},
                {"scene": meta.get("scene"), "frames": meta.get("frames"), "config": meta.get("config"),
                 "specialists": info})  # fmt: skip


def _refuse_unexported(path: str | Path, builder: str | None, meta: dict) -> None:
    if builder != "stacked_actor_critic" or "specialists" not in meta:
        raise ValueError(f"{path} is no exported specialists file (stages.igsl.export_specialists)")


def specialists_info(path: str | Path) -> dict:
    """What an exported specialists file records of them (``meta["specialists"]``: centres, seed, K,
    frames, own-cluster success), read without building a module."""
    from torchrl_dexgrasp.modules.specs import read_policy_record

    record = read_policy_record(path)
    _refuse_unexported(path, (record.get("spec") or {}).get("builder"), record.get("meta", {}))
    return dict(record["meta"]["specialists"])


def exported_member(loaded: LoadedPolicy, path: str | Path) -> PolicySpec:
    """One member's policy spec of the exported specialists ``loaded`` (read from ``path``), with the
    file's observation stack."""
    _refuse_unexported(path, loaded.spec.builder, loaded.meta)
    return PolicySpec.from_dict({**loaded.spec.kwargs["member"], "observation": list(loaded.spec.observation)})


def read_specialists(path: str | Path) -> ExportedSpecialists:
    """The specialists :func:`export_specialists` wrote to ``path``, each rebuilt from the member spec
    with its own weights (the loop trains and distils them one module each; a router that only
    reads them uses the loaded stack, as :func:`~torchrl_dexgrasp.stages.train.load_teachers` does)."""
    from torchrl_dexgrasp.modules.specs import load_policy

    loaded = load_policy(path)
    member = exported_member(loaded, path)
    actors, critics = [], []
    for k in range(int(loaded.spec.kwargs["num"])):
        built = member.build()
        loaded.actor.module[0].stacked.write_member(k, built["actor"].module[0].module)
        loaded.modules["critic"].stacked.write_member(k, built["critic"].module)
        actors.append(built["actor"])
        critics.append(built["critic"])
    specialists = Specialists(list(range(len(actors))), actors, critics, {}, "exported", 0.0)
    return ExportedSpecialists(specialists, member, dict(loaded.meta["specialists"]), loaded.meta)


def _distiller(cfg: IGSLConfig, student, student_critic, teachers, route, spec, loss, optim,
               distill: DistillConfig | None, dapg: DAPGConfig | None, gail: GAILConfig | None,
               teacher_keys="observation"):  # fmt: skip
    """The distillation run's ``make_algorithm`` and its frames (DAPG's and GAIL's demonstrations are
    part of ``distill_frames``)."""
    if cfg.distiller in ("dagger", "bc"):
        d = dataclasses.replace(distill or DistillConfig(), act="student" if cfg.distiller == "dagger" else "teacher")

        def make(env, dev):
            return Distillation(student.to(dev), student_critic.to(dev), teachers, route, d, obs_key=teacher_keys,
                                device=dev, spec=spec)  # fmt: skip

        return make, CollectorConfig(cfg.distill_frames, cfg.distill_rollout_steps)
    d = (dapg or DAPGConfig()) if cfg.distiller == "dapg" else (gail or GAILConfig())
    if d.demo_frames >= cfg.distill_frames:
        raise ValueError(f"{cfg.distiller}.demo_frames={d.demo_frames} leaves none of igsl.distill_frames="
                         f"{cfg.distill_frames}")  # fmt: skip
    kind = DAPG if cfg.distiller == "dapg" else GAIL

    def make(env, dev):  # the demonstrations come from the run's env before training (again on resume)
        demos = collect_demos(env, teachers, route, d.demo_frames, actions=d.demo_actions, seed=cfg.run_seed + 7)
        return kind(student.to(dev), student_critic.to(dev), demos, loss, optim, d, device=dev, spec=spec)

    return make, CollectorConfig(cfg.distill_frames - d.demo_frames, cfg.rollout_steps)


def _generalist_record(actor: nn.Module, rates: Callable[[nn.Module], list[float]],
                       splits: Callable[[nn.Module], dict] | None) -> dict:  # fmt: skip
    per_cluster = rates(actor)
    out = {"per_cluster_held": per_cluster, "mean_held": float(np.mean(per_cluster))}
    if splits is not None:
        out["splits"] = splits(actor)
    return out


def _read_record(out_dir: Path) -> dict | None:
    path = out_dir / "igsl.json"
    return json.loads(path.read_text()) if path.exists() else None


def _write_record(out_dir: Path, record: dict) -> None:
    atomic_write_json(record, out_dir / "igsl.json")  # a kill mid-write leaves the last record, which resumes
