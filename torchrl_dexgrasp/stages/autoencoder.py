"""Stage: train the geometry autoencoder on P_0 clouds of sampled tasks (UniDexGrasp++ 4.3).

Each training sample is a task's object cloud in one of its resting poses with a random yaw,
as the env would spawn it: the autoencoder sees the distribution of initial object clouds.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from torchrl_dexgrasp.configs.stages import AECheckpointConfig, AEDataConfig, AEEvalConfig, AEOptimConfig
from torchrl_dexgrasp.modules.pointnet import AutoencoderConfig, PointCloudAutoencoder, chamfer_distance, save_encoder
from torchrl_dexgrasp.objects.tasks import TaskSet
from torchrl_dexgrasp.utils.checkpoint import atomic_save, safe_load
from torchrl_dexgrasp.utils.files import atomic_write_json

logger = logging.getLogger(__name__)


@dataclasses.dataclass
class AutoencoderTrainConfig:
    """The knobs of :func:`train_autoencoder`, grouped as the recipe's config (``stages/configs.py``)."""

    seed: int = 0
    data: AEDataConfig = dataclasses.field(default_factory=AEDataConfig)
    optim: AEOptimConfig = dataclasses.field(default_factory=AEOptimConfig)
    model: AutoencoderConfig = dataclasses.field(default_factory=AutoencoderConfig)
    eval: AEEvalConfig = dataclasses.field(default_factory=AEEvalConfig)
    checkpoint: AECheckpointConfig = dataclasses.field(default_factory=AECheckpointConfig)

    def __post_init__(self):
        if self.model.num_points not in (AutoencoderConfig.num_points, self.data.points):
            raise ValueError(f"model.num_points is set by data.points ({self.data.points}); leave it out")


def _quat_to_mat(q: torch.Tensor) -> torch.Tensor:
    w, x, y, z = q.unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], dim=-1).reshape(*q.shape[:-1], 3, 3)  # fmt: skip


def _yaw(angle: torch.Tensor) -> torch.Tensor:
    c, s = torch.cos(angle), torch.sin(angle)
    zero, one = torch.zeros_like(c), torch.ones_like(c)
    return torch.stack([c, -s, zero, s, c, zero, zero, zero, one], -1).reshape(*angle.shape, 3, 3)


class PoseSampler:
    """Object-frame clouds of a task set and a fixed pool of ``(task, resting pose, yaw)`` samples."""

    def __init__(self, tasks: TaskSet, num_samples: int, seed: int):
        self.tasks = tasks
        clouds = []
        for i in range(len(tasks)):
            obj = tasks.objects[int(tasks.task_object[i])]
            clouds.append(obj.cloud * np.float32(tasks.task_scale[i]))
        self.clouds = torch.from_numpy(np.stack(clouds))  # [T, 1024, 3], object frame, metres
        rng = np.random.default_rng(seed)
        self.task = rng.integers(len(tasks), size=num_samples)
        pose_quats = np.empty((num_samples, 4))
        for k, t in enumerate(self.task):
            obj = tasks.objects[int(tasks.task_object[t])]
            pose_quats[k] = obj.rest_quats[rng.choice(len(obj.rest_quats), p=obj.rest_probs)]
        self.rest = _quat_to_mat(torch.from_numpy(pose_quats).float())
        self.yaw = torch.from_numpy(rng.uniform(-np.pi, np.pi, num_samples)).float()

    def clouds_of(self, idx: torch.Tensor) -> torch.Tensor:
        """P_0 of samples ``idx``: ``[B, 1024, 3]``."""
        rot = _yaw(self.yaw[idx]) @ self.rest[idx]
        return self.clouds[torch.as_tensor(self.task[idx.numpy()])] @ rot.transpose(1, 2)


def initial_clouds(tasks: TaskSet) -> torch.Tensor:
    """Each task's P_0 in its first (most probable) resting pose, yaw 0: ``[T, 1024, 3]``."""
    return torch.from_numpy(tasks.point_clouds())


@torch.no_grad()
def encode(encoder, clouds: torch.Tensor, batch: int = 64) -> torch.Tensor:
    return torch.cat([encoder(clouds[i : i + batch]) for i in range(0, len(clouds), batch)])


@torch.no_grad()
def mean_chamfer(model: PointCloudAutoencoder, clouds: torch.Tensor, points: int, batch: int = 32) -> float:
    """Mean Chamfer distance of reconstructions of ``points``-point subsets of ``clouds``, in the
    autoencoder's normalised frame (unit sphere by default)."""
    gen = torch.Generator().manual_seed(0)
    total = 0.0
    for i in range(0, len(clouds), batch):
        x = clouds[i : i + batch]
        idx = torch.stack([torch.randperm(x.shape[1], generator=gen)[:points] for _ in range(len(x))])
        x = torch.gather(x, 1, idx[..., None].expand(-1, -1, 3))
        recon, _ = model(x)
        total += chamfer_distance(recon, model.target(x)).sum().item()
    return total / len(clouds)


def nearest_neighbour_accuracy(train_z, train_cat, test_z, test_cat) -> float:
    """Fraction of test latents whose nearest train latent has the same category."""
    nearest = torch.cdist(test_z, train_z).argmin(dim=1)
    return float(np.mean(np.asarray(train_cat)[nearest.numpy()] == np.asarray(test_cat)))


def leave_one_object_out_accuracy(z, cats, objects) -> float:
    """Within one set: the nearest latent of another object has the same category (for categories
    never seen in training, where a train-set neighbour cannot share the category)."""
    objects = np.asarray(objects)
    d = torch.cdist(z, z)
    d[torch.from_numpy(objects[:, None] == objects[None, :])] = float("inf")
    nearest = d.argmin(dim=1).numpy()
    return float(np.mean(np.asarray(cats)[nearest] == np.asarray(cats)))


def latent_accuracy(encoder, train: TaskSet, train_z, tasks: TaskSet) -> float:
    """Nearest-neighbour category accuracy of ``tasks``: against ``train`` if their categories were
    seen in training, else leave-one-object-out within ``tasks``."""
    z = encode(encoder, initial_clouds(tasks))
    cats = tasks.task_categories()
    if set(cats) & set(train.task_categories()):
        return nearest_neighbour_accuracy(train_z, train.task_categories(), z, cats)
    objects = [tasks.objects[o].name for o in tasks.task_object]
    return leave_one_object_out_accuracy(z, cats, objects)


def train_autoencoder(train: TaskSet, evals: dict[str, TaskSet], cfg: AutoencoderTrainConfig, out_dir: str | Path,
                      log=None, progress: bool = True) -> tuple[PointCloudAutoencoder, dict]:  # fmt: skip
    """Train the autoencoder; write ``checkpoint.pt``, ``encoder.pt`` and ``metrics.json`` to ``out_dir``.

    Args:
        train: tasks whose P_0 clouds are sampled for training.
        evals: named held-out task sets (e.g. ``unseen_object``, ``unseen_category``) on which the
            Chamfer distance and the latent's nearest-neighbour category accuracy are reported.
        cfg: the training configuration.
        out_dir: where the checkpoint and results go.
        log: a torchrl logger (or None).

    Returns:
        The trained autoencoder and the final metrics.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg.seed)
    data, opt = cfg.data, cfg.optim
    model_cfg = dataclasses.replace(cfg.model, num_points=data.points)
    model = PointCloudAutoencoder(model_cfg)
    optim = torch.optim.Adam(model.parameters(), lr=opt.lr, weight_decay=opt.weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(optim, T_max=opt.steps, eta_min=opt.lr_min)
    sampler = PoseSampler(train, data.num_samples, cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed + 1)
    step, history = 0, []
    ckpt = out_dir / "checkpoint.pt"
    if cfg.checkpoint.resume and ckpt.is_file():
        state = safe_load(ckpt)
        model.load_state_dict(state["model"])
        optim.load_state_dict(state["optim"])
        sched.load_state_dict(state["sched"])
        gen.set_state(state["generator"])
        step, history = state["step"], state["history"]
        logger.info("resumed from %s at step %d", ckpt, step)

    eval_clouds = {name: initial_clouds(ts) for name, ts in evals.items()}
    train_clouds = initial_clouds(train)

    def evaluate() -> dict:
        model.eval()
        out = {"train/chamfer": mean_chamfer(model, train_clouds[:256], data.points)}
        train_z = encode(model.encoder, train_clouds)
        for name, clouds in eval_clouds.items():
            out[f"{name}/chamfer"] = mean_chamfer(model, clouds, data.points)
            out[f"{name}/nn_category_acc"] = latent_accuracy(model.encoder, train, train_z, evals[name])
        model.train()
        return out

    start = time.perf_counter()
    bar = tqdm(total=opt.steps, initial=step, desc="autoencoder", unit="step", disable=not progress)
    model.train()
    while step < opt.steps:
        idx = torch.randint(data.num_samples, (opt.batch_size,), generator=gen)
        x = sampler.clouds_of(idx)
        sub = torch.argsort(torch.rand(x.shape[:2], generator=gen), dim=1)[:, : data.points]
        x = torch.gather(x, 1, sub[..., None].expand(-1, -1, 3))
        if data.rotation == "so3":
            q = torch.nn.functional.normalize(torch.randn(len(x), 4, generator=gen), dim=-1)
            x = x @ _quat_to_mat(q).transpose(1, 2)
        elif data.rotation == "yaw":
            x = x @ _yaw(torch.rand(len(x), generator=gen) * 2 * math.pi - math.pi).transpose(1, 2)
        noisy = x + torch.randn(x.shape, generator=gen) * data.jitter * x.norm(dim=-1).amax(dim=-1)[:, None, None]
        recon, _ = model(noisy)
        loss = chamfer_distance(recon, model.target(x)).mean()
        optim.zero_grad()
        loss.backward()
        optim.step()
        sched.step()
        step += 1
        bar.update()
        bar.set_postfix(chamfer=f"{loss.item():.2e}")
        if log is not None:
            log.log_metrics({"train/loss": loss.item(), "train/lr": sched.get_last_lr()[0]}, step)
        if step % cfg.eval.every == 0 or step == opt.steps:
            metrics = {**evaluate(), "step": step, "wall_s": time.perf_counter() - start}
            history.append(metrics)
            if log is not None:
                log.log_metrics({k: v for k, v in metrics.items() if "/" in k}, step)
        if step % cfg.checkpoint.every == 0 or step == opt.steps:
            atomic_save({"model": model.state_dict(), "optim": optim.state_dict(), "sched": sched.state_dict(),
                         "generator": gen.get_state(), "step": step, "history": history,
                         "config": dataclasses.asdict(model_cfg)}, ckpt)  # fmt: skip
    bar.close()
    final = history[-1] if history else evaluate()
    save_encoder(model.encoder, out_dir / "encoder.pt", metrics=final)
    atomic_write_json({"final": final, "history": history}, out_dir / "metrics.json")
    return model, final
