"""Stage: K specialists cloned from a generalist, each fine-tuned with PPO on the tasks of its cluster
(method.md 5.5; supplementary Algorithm A), in one of two modes:

* ``"sequential"``: one after another, each a PPO run on the whole env batch with a
  :class:`~torchrl_dexgrasp.curriculum.Curriculum` of one stage that hands the env its cluster's
  bank entries (``out_dir/specialist_<k>``);
* ``"stacked"``: all K at once in one run (``out_dir/stacked``): the env batch split into K groups,
  group ``k`` on cluster ``k``'s entries, and the K actor-critics updated in one vmapped step
  (:class:`~torchrl_dexgrasp.algorithms.stacked_ppo.StackedPPO`). Each specialist then learns from
  ``num_envs / K`` envs; give the env K times the envs for the sequential mode's batches;
* ``"ray"``: the sequential mode's K runs as K Ray tasks at once (``ray.init`` finds the cluster, or
  starts a local one; docs/distributed.md), each with ``cpus_per_specialist`` CPUs; the same runs
  as the sequential mode's (same seeds, same directories), so on a machine with K x that many cores
  the stage should take the time of one specialist. Hooks run inside the tasks (their state stays there);
  a result brings back the trained actor and critic, the metrics and evaluations, not the
  optimiser (the run's checkpoint has it).

Each specialist starts as a copy of the generalist's actor and critic (observation statistics
included); ``collector.total_frames`` is each specialist's budget in every mode. A killed stage
resumes in the run it stopped in (finished sequential specialists are read back).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torchrl.envs import EnvBase

from torchrl_dexgrasp.algorithms.ppo import PPOLossConfig, PPOOptimConfig, check_minibatches
from torchrl_dexgrasp.algorithms.stacked_ppo import StackedPPO
from torchrl_dexgrasp.configs.stages import MODES
from torchrl_dexgrasp.curriculum import Curriculum, Stage, TaskBank
from torchrl_dexgrasp.modules.mlp import clone_actor_critic
from torchrl_dexgrasp.modules.specs import CHECKPOINT_FILE, PolicySpec
from torchrl_dexgrasp.runners.runner import CheckpointConfig, CollectorConfig, Runner, RunResult
from torchrl_dexgrasp.stages.ppo import train_ppo
from torchrl_dexgrasp.utils.logging import RunLogs, run_log


@dataclasses.dataclass
class Specialists:
    """The trained specialists: ``actors[i]``/``critics[i]`` for cluster ``clusters[i]``; the runs'
    results (``"specialist_<k>"`` or ``"stacked"``) and the stage's wall-clock seconds."""

    clusters: list[int]
    actors: list[nn.Module]
    critics: list[nn.Module]
    results: dict[str, RunResult]
    mode: str
    seconds: float

    @property
    def train_seconds(self) -> float | None:
        """The runs' collection + update seconds, summed over the specialists and across resumes
        (each run's ``time/collect_s`` + ``time/update_s``): what training them cost, however many
        processes it took (``seconds`` is this call's wall clock). None where no run is known
        (specialists read from an exported file)."""
        if not self.results:
            return None
        return float(sum(r.metrics.get("time/collect_s", 0.0) + r.metrics.get("time/update_s", 0.0)
                         for r in self.results.values()))  # fmt: skip


def train_specialists(env_factory: Callable[[], EnvBase], out_dir: str | Path, *, actor: nn.Module, critic: nn.Module,
                      spec: PolicySpec, bank: TaskBank, labels: np.ndarray, clusters: Sequence[int] | None = None,
                      mode: str = "sequential", collector: CollectorConfig | None = None,
                      loss: PPOLossConfig | None = None, optim: PPOOptimConfig | None = None,
                      checkpoint: CheckpointConfig | None = None, seed: int = 0, device: str = "cpu",
                      resume: bool = False, prepare: Callable[[nn.Module, nn.Module], object] | None = None,
                      cpus_per_specialist: int = 1, logs: RunLogs | None = None,
                      **runner_kwargs) -> Specialists:  # fmt: skip
    """Fine-tune one specialist per cluster.

    Args:
        env_factory: builds the env (its tasks are the bank's task ids).
        out_dir: the stage's directory.
        actor, critic, spec: the generalist (copied, never changed).
        bank: the task bank; ``labels`` ``[M]`` the cluster of each bank entry
            (:meth:`~torchrl_dexgrasp.curriculum.Clustering.fit`).
        clusters: which clusters get a specialist (all, in order, by default).
        mode: ``"sequential"`` or ``"stacked"`` (see the module's docs).
        collector: each specialist's frames (``total_frames`` per specialist) and rollout steps.
        loss, optim, checkpoint, seed, device: as :func:`~torchrl_dexgrasp.stages.ppo.train_ppo`.
        resume: continue a killed stage: a run with a checkpoint resumes (or, finished, is read back).
        prepare: ``prepare(actor, critic)`` on every specialist's copy before it trains (e.g.
            :func:`~torchrl_dexgrasp.modules.vision.freeze_backbone` for the vision specialists;
            ``mode="sequential"`` or ``"ray"``).
        cpus_per_specialist: the CPUs Ray reserves for each specialist's task (``mode="ray"``).
        logs: a logger for each specialist's run (:class:`~torchrl_dexgrasp.utils.logging.RunLogs`;
            ``mode="stacked"``: one for the stacked run), or None.
        runner_kwargs: ``progress``, ``hooks``, ... of the runner(s).
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    labels = np.asarray(labels)
    if len(labels) != len(bank):
        raise ValueError(f"labels has {len(labels)} entries, the bank {len(bank)}")
    clusters = sorted(set(labels.tolist())) if clusters is None else list(clusters)
    entries = {k: np.flatnonzero(labels == k) for k in clusters}
    empty = [k for k, e in entries.items() if not len(e)]
    if empty:
        raise ValueError(f"cluster {empty[0]} has no task in the bank")
    if "log" in runner_kwargs:
        raise ValueError("train_specialists takes logs=RunLogs(...) (one logger per specialist's run), not log=")
    collector = collector or CollectorConfig()
    hooks = list(runner_kwargs.pop("hooks", []))
    start = time.perf_counter()
    if mode in ("sequential", "ray"):
        jobs = [dict(env_factory=env_factory, run_dir=Path(out_dir) / f"specialist_{k}", cluster=k,
                     entries=entries[k], bank=bank, actor=actor, critic=critic, spec=spec, prepare=prepare,
                     collector=collector, loss=loss, optim=optim, checkpoint=checkpoint, seed=seed + k, device=device,
                     resume=resume, hooks=hooks, logs=logs, runner_kwargs=runner_kwargs) for k in clusters]  # fmt: skip
        if mode == "sequential":
            results = [_one_specialist(**job) for job in jobs]
        else:
            results = _ray_specialists(jobs, cpus_per_specialist)
        actors, critics = [r.algorithm.actor for r in results], [r.algorithm.critic for r in results]
        return Specialists(clusters, actors, critics, {f"specialist_{k}": r for k, r in zip(clusters, results)}, mode,
                           time.perf_counter() - start)  # fmt: skip

    loss, optim = loss or PPOLossConfig(), optim or PPOOptimConfig()
    if prepare is not None:  # StackedPPO stacks new parameters: what prepare sets would not carry over
        raise ValueError("prepare (e.g. a frozen vision backbone) is supported with mode='sequential' only")
    pairs = [clone_actor_critic(actor, critic) for _ in clusters]
    hook = Curriculum(bank, [Stage("clusters", None, 1 << 62, groups=[entries[k] for k in clusters])])

    def make(env: EnvBase, dev: torch.device) -> StackedPPO:
        n = env.batch_size.numel()
        if n % len(clusters):
            raise ValueError(f"the stacked specialists split the {n} envs into {len(clusters)} equal groups: "
                             f"use a multiple of {len(clusters)} envs")  # fmt: skip
        check_minibatches(n // len(clusters) * collector.rollout_steps, loss.minibatches)
        return StackedPPO([a.to(dev) for a, _ in pairs], [c.to(dev) for _, c in pairs], loss, optim, device=dev,
                          spec=spec)  # fmt: skip

    run_dir = Path(out_dir) / "stacked"
    frames = dataclasses.replace(collector, total_frames=collector.total_frames * len(clusters))
    runner_kwargs.setdefault("desc", f"{len(clusters)} specialists")
    with run_log(logs, run_dir) as log:
        runner = Runner(env_factory, make, run_dir, collector=frames, checkpoint=checkpoint, seed=seed, device=device,
                        hooks=[hook, *hooks], **log, **runner_kwargs)  # fmt: skip
        res = runner.run(resume=resume and (run_dir / CHECKPOINT_FILE).exists())
    actors, critics = [a for a, _ in pairs], [c for _, c in pairs]
    res.algorithm.members(actors, critics)
    return Specialists(clusters, actors, critics, {"stacked": res}, mode, time.perf_counter() - start)


def _one_specialist(*, env_factory, run_dir: Path, cluster: int, entries, bank, actor, critic, spec, prepare,
                    collector, loss, optim, checkpoint, seed, device, resume, hooks, logs,
                    runner_kwargs) -> RunResult:  # fmt: skip
    """One specialist: a copy of the generalist, PPO on its cluster's bank entries (a one-stage curriculum)."""
    hook = Curriculum(bank, [Stage(f"cluster{cluster}", entries, 1 << 62)])
    a, c = clone_actor_critic(actor, critic)
    if prepare is not None:
        prepare(a, c)
    with run_log(logs, run_dir) as log:
        return train_ppo(env_factory, run_dir, collector=collector, loss=loss, optim=optim, checkpoint=checkpoint,
                         seed=seed, device=device, actor=a, critic=c, spec=spec, hooks=[hook, *hooks],
                         resume=resume and (run_dir / CHECKPOINT_FILE).exists(), desc=f"specialist {cluster}",
                         **log, **runner_kwargs)  # fmt: skip


@dataclasses.dataclass
class _Trained:
    """What a Ray task sends back of a specialist: its actor and critic (the algorithm stays there)."""

    actor: nn.Module
    critic: nn.Module


def _remote_specialist(job: dict, threads: int):
    torch.set_num_threads(threads)  # the task's reserved CPUs (Ray's OMP_NUM_THREADS, made explicit)
    res = _one_specialist(**job)
    return res.algorithm.actor.cpu(), res.algorithm.critic.cpu(), res.metrics, res.evals


def _ray_specialists(jobs: list[dict], cpus: int) -> list[RunResult]:
    from torchrl_dexgrasp.runners.collectors import ray_available, ray_init

    why = ray_available()
    if why is not None:
        raise RuntimeError(f"specialists mode='ray': {why}")
    import ray

    ray_init()
    task = ray.remote(num_cpus=cpus)(_remote_specialist)
    refs = [task.remote({**job, "runner_kwargs": {**job["runner_kwargs"], "progress": False}}, cpus) for job in jobs]
    out = []
    for actor, critic, metrics, evals in ray.get(refs):
        out.append(RunResult(_Trained(actor, critic), metrics, evals))
    return out
