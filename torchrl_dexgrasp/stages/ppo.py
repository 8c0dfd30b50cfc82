"""Stage: PPO on a DexGraspEnv factory, with torchrl's Collector, ClipPPOLoss, GAE and KLAdaptiveLR.

A callable building block: curriculum and specialist stages call :func:`train_ppo` in a loop,
passing the policy and critic of the previous stage.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from collections.abc import Callable
from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.nn import AddStateIndependentNormalScale
from torchrl.collectors import Collector
from torchrl.envs import EnvBase
from torchrl.objectives import ClipPPOLoss, KLAdaptiveLR
from torchrl.objectives.value import GAE
from tqdm import tqdm

from torchrl_dexgrasp.modules.mlp import make_actor_critic
from torchrl_dexgrasp.utils.checkpoint import atomic_save

logger = logging.getLogger(__name__)


@dataclasses.dataclass
class PPOConfig:
    """PPO hyperparameters; defaults are UniDexGrasp++ Table B (method.md 5.1)."""

    total_frames: int = 10_000_000
    rollout_steps: int = 8  # per env per update
    epochs: int = 5
    minibatches: int = 4
    gamma: float = 0.96
    gae_lambda: float = 0.95
    clip_epsilon: float = 0.2
    entropy_coeff: float = 0.0
    value_coeff: float = 1.0
    lr: float = 3e-4
    desired_kl: float = 0.016  # the reference code's; the paper prints 0.16
    max_grad_norm: float = 1.0
    init_std: float = 0.8
    hidden: tuple[int, ...] = (1024, 1024, 512, 512)
    seed: int = 0
    checkpoint_every: int = 50  # updates
    log_every: int = 1
    kl: str = "analytic"  # what drives the adaptive lr: "analytic" Gaussian KL (the reference) or "approx"


@dataclasses.dataclass
class PPOResult:
    actor: torch.nn.Module
    critic: torch.nn.Module
    metrics: dict


def _episode_stats(data: TensorDictBase) -> dict:
    done = data["next", "done"].squeeze(-1)
    out = {"train/reward": data["next", "reward"].mean().item()}
    info = data["next", "info"]
    for key in info.keys():
        if key.startswith("r_"):
            out[f"train/{key}"] = info[key].mean().item()
    if done.any():
        out["train/success"] = info["success"].squeeze(-1)[done].float().mean().item()
        out["train/success_held"] = info["success_held"].squeeze(-1)[done].float().mean().item()
        out["train/episodes"] = int(done.sum())
    return out


def train_ppo(env_factory: Callable[[], EnvBase], cfg: PPOConfig, out_dir: str | Path, *, actor=None, critic=None,
              log=None, progress: bool = True) -> PPOResult:  # fmt: skip
    """Train a state policy with PPO.

    Args:
        env_factory: builds the (transformed) env; it must emit ``"observation"``.
        cfg: hyperparameters.
        out_dir: where ``checkpoint.pt`` (actor, critic, optimiser, lr, config, step) and
            ``metrics.json`` go.
        actor, critic: modules to start from (e.g. the previous curriculum stage's); new MLPs
            of ``cfg.hidden`` otherwise.
        log: a torchrl logger, or None.

    Returns:
        The trained actor and critic and the last metrics.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg.seed)
    env = env_factory()
    env.set_seed(cfg.seed)
    num_envs = env.batch_size[0]
    obs_dim = env.observation_spec["observation"].shape[-1]
    act_dim = env.action_spec.shape[-1]
    if actor is None or critic is None:
        actor, critic = make_actor_critic(obs_dim, act_dim, cfg.hidden, cfg.init_std)
    frames_per_batch = num_envs * cfg.rollout_steps
    collector = Collector(env, actor, frames_per_batch=frames_per_batch, total_frames=cfg.total_frames,
                          track_traj_ids=False, auto_register_policy_transforms=False)  # fmt: skip
    gae = GAE(gamma=cfg.gamma, lmbda=cfg.gae_lambda, value_network=critic, average_gae=True)
    loss_fn = ClipPPOLoss(actor, critic, clip_epsilon=cfg.clip_epsilon, entropy_coeff=cfg.entropy_coeff,
                          entropy_bonus=cfg.entropy_coeff > 0, critic_coeff=cfg.value_coeff,
                          loss_critic_type="l2", normalize_advantage=False)  # fmt: skip
    optim = torch.optim.Adam(loss_fn.parameters(), lr=cfg.lr)
    schedule = KLAdaptiveLR(optim, target_kl=cfg.desired_kl)
    minibatch = frames_per_batch // cfg.minibatches
    analytic_kl = cfg.kl == "analytic"

    frames, updates, metrics = 0, 0, {}
    start = time.perf_counter()
    collect_time = update_time = 0.0
    bar = tqdm(total=cfg.total_frames, desc="ppo", unit="frame", disable=not progress)
    t_collect = time.perf_counter()
    for data in collector:
        collect_time += time.perf_counter() - t_collect
        t_update = time.perf_counter()
        with torch.no_grad():  # data is [N, T] with its time dim named, as GAE expects
            gae(data)
        flat = data.reshape(-1)
        adv = flat["advantage"]
        flat["advantage"] = (adv - adv.mean()) / adv.std().clamp_min(1e-8)  # over the whole batch, as the reference
        for _ in range(cfg.epochs):
            for idx in torch.randperm(len(flat)).split(minibatch):
                loss = loss_fn(flat[idx])
                total = loss["loss_objective"] + loss["loss_critic"] + loss.get("loss_entropy", 0.0)
                optim.zero_grad()
                total.backward()
                torch.nn.utils.clip_grad_norm_(loss_fn.parameters(), cfg.max_grad_norm)
                optim.step()
                schedule.step(_gaussian_kl(actor, flat[idx]) if analytic_kl else loss["kl_approx"].detach())
        update_time += time.perf_counter() - t_update
        frames += data.numel()
        updates += 1
        bar.update(data.numel())
        metrics = {**_episode_stats(data), "train/loss_objective": loss["loss_objective"].item(),
                   "train/loss_critic": loss["loss_critic"].item(), "train/kl": loss["kl_approx"].item(),
                   "train/lr": optim.param_groups[0]["lr"], "train/std": _policy_std(actor),
                   "time/fps": frames / (time.perf_counter() - start), "time/collect_s": collect_time,
                   "time/update_s": update_time, "frames": frames}  # fmt: skip
        bar.set_postfix(reward=f"{metrics['train/reward']:.3f}", success=f"{metrics.get('train/success', 0):.2f}")
        if log is not None and updates % cfg.log_every == 0:
            log.log_metrics({k: v for k, v in metrics.items() if k != "frames"}, frames)
        if updates % cfg.checkpoint_every == 0:
            _save(out_dir, actor, critic, optim, cfg, frames, metrics)
        t_collect = time.perf_counter()
    bar.close()
    collector.shutdown()
    _save(out_dir, actor, critic, optim, cfg, frames, metrics)
    (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2))
    return PPOResult(actor, critic, metrics)


@torch.no_grad()
def _gaussian_kl(actor, batch: TensorDictBase) -> torch.Tensor:
    """Mean KL(old || new) between the diagonal Gaussians stored at collection (``loc``, ``scale``)
    and the current policy's on ``batch``: what the reference's adaptive lr reads."""
    new = actor.module[0](batch.select(*actor.module[0].in_keys).clone())
    loc0, scale0, loc1, scale1 = batch["loc"], batch["scale"], new["loc"], new["scale"]
    kl = torch.log(scale1 / scale0) + (scale0.square() + (loc0 - loc1).square()) / (2 * scale1.square()) - 0.5
    return kl.sum(-1).mean()


def _policy_std(actor) -> float:
    """Mean std of a state-independent-scale actor (nan for other actors)."""
    for module in actor.modules():
        if isinstance(module, AddStateIndependentNormalScale):
            return max(module.state_independent_scale.detach().exp().mean().item(), module.scale_lb)
    return float("nan")


def _save(out_dir: Path, actor, critic, optim, cfg: PPOConfig, frames: int, metrics: dict) -> None:
    atomic_save({"actor": actor.state_dict(), "critic": critic.state_dict(), "optim": optim.state_dict(),
                 "lr": optim.param_groups[0]["lr"], "config": dataclasses.asdict(cfg), "frames": frames,
                 "metrics": metrics}, out_dir / "checkpoint.pt")  # fmt: skip
