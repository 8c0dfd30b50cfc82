"""Stage: iterative generalist-specialist learning (iGSL; method.md 5.5, supplementary Algorithm A),
state policies: from a generalist, K specialists (one per GeoCluster) fine-tuned with PPO, distilled
back into the next generalist with DAgger + value, repeated until the gain is under ``min_gain``.

Each iteration lives in ``out_dir/iter_<i>/`` (``specialists/specialist_<k>/``, ``distill/``); with
``resume`` every run that has a checkpoint continues from it (a finished one is read back), so a
killed loop picks up in the run it stopped in. Routing is online, by the latent in each sample's observation
(:func:`~torchrl_dexgrasp.curriculum.latent_router`), so the policies' observation must end with z
(``env.latent``).
"""

from __future__ import annotations

import copy
import dataclasses
import json
import logging
from collections.abc import Callable
from pathlib import Path

from torch import nn
from torchrl.envs import EnvBase

from torchrl_dexgrasp.algorithms.distillation import Distillation, DistillConfig
from torchrl_dexgrasp.algorithms.ppo import PPOLossConfig, PPOOptimConfig
from torchrl_dexgrasp.curriculum import Clustering, TaskBank, latent_router
from torchrl_dexgrasp.modules.ensemble import StackedModules
from torchrl_dexgrasp.modules.specs import CHECKPOINT_FILE, PolicySpec
from torchrl_dexgrasp.runners.runner import CheckpointConfig, CollectorConfig, Runner
from torchrl_dexgrasp.stages.specialists import train_specialists

logger = logging.getLogger(__name__)


@dataclasses.dataclass
class IGSLConfig:
    """The loop's settings (the paper: 20 clusters; stop when the gain is under 0.5%)."""

    clusters: int = 4
    specialist_frames: int = 2_000_000  # per specialist and iteration
    distill_frames: int = 2_000_000  # per iteration
    rollout_steps: int = 8  # the specialists' PPO
    distill_rollout_steps: int = 1  # env steps per distillation update (the reference: 1)
    max_iterations: int = 5
    min_gain: float = 0.005
    seed: int = 0

    def __post_init__(self):
        if self.clusters < 1 or self.max_iterations < 1 or self.specialist_frames < 1 or self.distill_frames < 1:
            raise ValueError("igsl: clusters, max_iterations, specialist_frames and distill_frames must be >= 1")


def igsl_loop(env_factory: Callable[[], EnvBase], out_dir: str | Path, *, actor: nn.Module, critic: nn.Module,
              spec: PolicySpec, bank: TaskBank, score: Callable[[nn.Module], float], config: IGSLConfig | None = None,
              loss: PPOLossConfig | None = None, optim: PPOOptimConfig | None = None,
              distill: DistillConfig | None = None, checkpoint: CheckpointConfig | None = None,
              device: str = "cpu", resume: bool = False, progress: bool = True) -> dict:  # fmt: skip
    """Run the loop from the generalist ``actor``/``critic`` (e.g. the curriculum's SG_1).

    Args:
        env_factory: the env on all training tasks (its observation ending with z).
        out_dir: the loop's directory; ``igsl.json`` there records every iteration.
        actor, critic, spec: the first generalist (copied, never changed).
        bank: the task bank the GeoClusters are fitted on.
        score: ``policy -> success rate`` of a generalist (e.g. a deterministic evaluation on the
            training tasks); the loop stops when an iteration gains less than ``min_gain``.
        config, loss, optim, distill, checkpoint: the settings of the loop and of its runs.

    Returns:
        The record written to ``igsl.json``: the clustering, and per iteration the specialists'
        frames, the generalist's score and the gain.
    """
    cfg = config or IGSLConfig()
    out_dir = Path(out_dir)
    clustering = Clustering("geo", n=cfg.clusters, seed=cfg.seed)
    labels = clustering.fit(bank.z, bank.category, bank.object_id)
    route = latent_router(clustering)
    actor, critic = copy.deepcopy(actor), copy.deepcopy(critic)
    record = {"clusters": cfg.clusters, "cluster_sizes": [int((labels == k).sum()) for k in range(cfg.clusters)],
              "initial_score": score(actor), "iterations": [], "config": dataclasses.asdict(cfg)}  # fmt: skip
    previous = record["initial_score"]
    for i in range(cfg.max_iterations):
        it_dir = out_dir / f"iter_{i}"
        specialists = train_specialists(env_factory, it_dir / "specialists", actor=actor, critic=critic, spec=spec,
                                        bank=bank, labels=labels,
                                        collector=CollectorConfig(cfg.specialist_frames, cfg.rollout_steps),
                                        loss=loss, optim=optim, checkpoint=checkpoint, seed=cfg.seed + 100 * i,
                                        device=device, resume=resume, progress=progress)  # fmt: skip
        teachers = StackedModules([specialists[k].algorithm.actor.module[0].module.eval()
                                   for k in range(cfg.clusters)])  # fmt: skip
        student, student_critic = copy.deepcopy(actor), copy.deepcopy(critic)

        def make(env, dev, student=student, student_critic=student_critic, teachers=teachers):
            return Distillation(student.to(dev), student_critic.to(dev), teachers, route, distill, device=dev,
                                spec=spec)  # fmt: skip

        distill_dir = it_dir / "distill"
        frames = CollectorConfig(cfg.distill_frames, cfg.distill_rollout_steps)
        runner = Runner(env_factory, make, distill_dir, collector=frames, checkpoint=checkpoint,
                        seed=cfg.seed + 100 * i + 99, device=device, progress=progress, desc=f"distil {i}")
        result = runner.run(resume=resume and (distill_dir / CHECKPOINT_FILE).exists())
        actor, critic = result.algorithm.actor, result.algorithm.critic
        value = score(actor)
        gain = value - previous
        record["iterations"].append({"iteration": i, "score": value, "gain": gain,
                                     "specialist_frames": cfg.specialist_frames * cfg.clusters,
                                     "distill_frames": cfg.distill_frames,
                                     "distill_loss_actor": result.metrics.get("train/loss_actor")})  # fmt: skip
        logger.info("igsl iteration %d: score %.4f (gain %+.4f)", i, value, gain)
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "igsl.json").write_text(json.dumps(record, indent=2))
        if gain < cfg.min_gain:
            break
        previous = value
    record["final"] = {"actor": actor, "critic": critic}
    return record
