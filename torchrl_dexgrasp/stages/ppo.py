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

from torchrl_dexgrasp.modules.mlp import find_norm, make_actor_critic
from torchrl_dexgrasp.sim.scene import SceneConfig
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
    obs_norm: bool = True  # running observation normalisation (the reference has none)
    precision: str = "fp32"  # "bf16": autocast the update's forward passes (pays only where bf16 matmul is fast)
    device: str = "cpu"  # the learner's: networks, rollout storage, GAE and update ("cuda"); physics stays on CPU

    def __post_init__(self):
        for name in ("total_frames", "rollout_steps", "epochs", "minibatches", "checkpoint_every", "log_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"PPOConfig.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("lr", "desired_kl", "init_std", "max_grad_norm", "clip_epsilon"):
            if not getattr(self, name) > 0:
                raise ValueError(f"PPOConfig.{name} must be > 0, got {getattr(self, name)}")
        if not (0.0 <= self.gamma <= 1.0 and 0.0 <= self.gae_lambda <= 1.0):
            raise ValueError(f"gamma and gae_lambda must lie in [0, 1], got {self.gamma}, {self.gae_lambda}")
        if self.kl not in ("analytic", "approx"):
            raise ValueError(f"PPOConfig.kl must be 'analytic' or 'approx', got {self.kl!r}")
        if self.precision not in ("fp32", "bf16"):
            raise ValueError(f"PPOConfig.precision must be 'fp32' or 'bf16', got {self.precision!r}")
        try:
            torch.device(self.device)
        except (RuntimeError, TypeError) as err:
            raise ValueError(f"PPOConfig.device: {err}") from None


def learner_device(name: str) -> torch.device:
    """``name`` as a torch device that this process can use; a clear error where it cannot."""
    device = torch.device(name)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {name!r}: this torch ({torch.__version__}) sees no CUDA device; install a CUDA "
                         f"build of torch on a GPU machine (README), or train with device='cpu'")  # fmt: skip
    if device.type not in ("cpu", "cuda"):
        raise ValueError(f"device {name!r}: only 'cpu' and 'cuda' learners are supported")
    if device.type == "cpu":
        return torch.device("cpu")
    # with its index, as parameters report it: the collector copies a policy whose parameters'
    # device differs from policy_device ("cuda:0" != "cuda"), and a copy would act with stale weights
    index = torch.cuda.current_device() if device.index is None else device.index
    if index >= torch.cuda.device_count():
        raise ValueError(f"device {name!r}: this machine has {torch.cuda.device_count()} CUDA device(s)")
    return torch.device("cuda", index)


@dataclasses.dataclass
class PPOResult:
    actor: torch.nn.Module
    critic: torch.nn.Module
    metrics: dict


class _EpisodeTracker:
    """Per-env running return and length; reports the mean over episodes that ended in a batch."""

    def __init__(self, num_envs: int, device: torch.device | str = "cpu"):
        self.ret = torch.zeros(num_envs, device=device)
        self.len = torch.zeros(num_envs, device=device)

    def __call__(self, data: TensorDictBase) -> dict:
        reward = data["next", "reward"].squeeze(-1)
        done = data["next", "done"].squeeze(-1)
        info = data["next", "info"]
        out = {"train/reward": reward.mean().item()}
        for key in info.keys():
            if key.startswith("r_"):
                out[f"train/{key}"] = info[key].mean().item()
        returns, lengths = [], []
        for t in range(reward.shape[1]):
            self.ret += reward[:, t]
            self.len += 1
            d = done[:, t]
            if d.any():
                returns.append(self.ret[d].clone())
                lengths.append(self.len[d].clone())
                self.ret[d] = 0.0
                self.len[d] = 0.0
        if returns:
            out["train/episode_return"] = torch.cat(returns).mean().item()
            out["train/episode_length"] = torch.cat(lengths).mean().item()
            out["train/success"] = info["success"].squeeze(-1)[done].float().mean().item()
            out["train/success_held"] = info["success_held"].squeeze(-1)[done].float().mean().item()
            out["train/episodes"] = int(done.sum())
        return out


def _base_env(env: EnvBase):
    while hasattr(env, "base_env"):
        env = env.base_env
    return env


def _scene_dict(env: EnvBase) -> dict | None:
    """The scene constants of a DexGraspEnv (under any transforms) as a dict; None for other envs."""
    scene = getattr(_base_env(env), "scene", None)
    return dataclasses.asdict(scene.config) if scene is not None else None


def train_ppo(env_factory: Callable[[], EnvBase], cfg: PPOConfig, out_dir: str | Path, *, actor=None, critic=None,
              log=None, progress: bool = True, resume: bool = False) -> PPOResult:  # fmt: skip
    """Train a state policy with PPO.

    Args:
        env_factory: builds the (transformed) env; it must emit ``"observation"``.
        cfg: hyperparameters.
        out_dir: where ``checkpoint.pt`` and ``metrics.json`` go.
        actor, critic: modules to start from (e.g. the previous curriculum stage's); new MLPs
            of ``cfg.hidden`` otherwise.
        log: a torchrl logger, or None.
        resume: continue from ``out_dir/checkpoint.pt``. The checkpoint holds the networks
            (observation statistics included), optimiser, lr schedule, frame and update
            counters, the torch RNG, the env's full state (simulations, counters, generators)
            and the collector's pending observation, so a resumed run continues exactly where
            the checkpoint was written: killed and resumed gives the same result as never
            killed (``tests/recipes/test_ppo.py``). A checkpoint loads on any device: a run may
            resume on another learner device (then not bit for bit).

    The learner runs on ``cfg.device``: actor and critic are moved there, the collector runs the
    policy there and stores the rollout there, and GAE and the update follow. The env stays where
    ``env_factory`` builds it (DexGraspEnv's physics is on CPU either way); the collector moves
    observations to the policy and actions back.

    Returns:
        The trained actor and critic and the last metrics.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    ckpt_path = out_dir / "checkpoint.pt"
    device = learner_device(cfg.device)
    ckpt = None
    if resume:
        if not ckpt_path.exists():
            raise FileNotFoundError(f"resume: no checkpoint at {ckpt_path}")
        ckpt = _read_checkpoint(ckpt_path)
        free = ("total_frames", "device")  # what a resumed run may change
        if {k: v for k, v in ckpt["config"].items() if k not in free} != {
                k: v for k, v in dataclasses.asdict(cfg).items() if k not in free}:  # fmt: skip
            logger.warning("resuming with a config that differs from the checkpoint's (beyond total_frames, device)")
    torch.manual_seed(cfg.seed)
    env = env_factory()
    env.set_seed(cfg.seed)
    num_envs = env.batch_size[0]
    obs_dim = env.observation_spec["observation"].shape[-1]
    act_dim = env.action_spec.shape[-1]
    if actor is None or critic is None:
        actor, critic = make_actor_critic(obs_dim, act_dim, cfg.hidden, cfg.init_std, obs_norm=cfg.obs_norm)
    actor, critic = actor.to(device), critic.to(device)
    scene = _scene_dict(env)
    if ckpt is not None and ckpt.get("scene") is not None and scene is not None and ckpt["scene"] != scene:
        logger.warning("resuming in a scene whose constants differ from the checkpoint's: now %s",
                       {k: v for k, v in scene.items() if ckpt["scene"].get(k) != v})  # fmt: skip
    norm = find_norm(actor)
    frames_per_batch = num_envs * cfg.rollout_steps
    if frames_per_batch < cfg.minibatches:
        raise ValueError(f"{frames_per_batch} frames per update cannot make {cfg.minibatches} minibatches")
    loss_fn = ClipPPOLoss(actor, critic, clip_epsilon=cfg.clip_epsilon, entropy_coeff=cfg.entropy_coeff,
                          entropy_bonus=cfg.entropy_coeff > 0, critic_coeff=cfg.value_coeff,
                          loss_critic_type="l2", normalize_advantage=False)  # fmt: skip
    optim = torch.optim.Adam(loss_fn.parameters(), lr=cfg.lr)
    schedule = KLAdaptiveLR(optim, target_kl=cfg.desired_kl)
    tracker = _EpisodeTracker(num_envs, device)
    frames, updates, metrics = 0, 0, {}
    collect_time = update_time = 0.0
    if ckpt is not None:
        actor.load_state_dict(ckpt["actor"])
        critic.load_state_dict(ckpt["critic"])
        optim.load_state_dict(ckpt["optim"])
        schedule.load_state_dict(ckpt["schedule"])
        frames, updates, metrics = ckpt["frames"], ckpt["updates"], ckpt["metrics"]
        collect_time, update_time = ckpt["collect_s"], ckpt["update_s"]
        tracker.ret, tracker.len = ckpt["episode_return"].to(device), ckpt["episode_length"].to(device)
    remaining = cfg.total_frames - frames
    collector = None
    if remaining > 0:
        # a learner on another device than the env: the collector runs the policy and stores there
        devices = {} if env.device == device else {"policy_device": device, "storing_device": device,
                                                   "env_device": env.device}  # fmt: skip
        collector = Collector(env, actor, frames_per_batch=frames_per_batch, total_frames=remaining,
                              track_traj_ids=False, auto_register_policy_transforms=False, **devices)  # fmt: skip
        if getattr(collector, "get_weights_fn", None) is not None:
            raise RuntimeError(f"the collector copied the policy to {device}: it would collect with stale weights")
        if ckpt is not None:  # the collector's construction reset the env and drew actions: undo both
            _base_env(env).set_env_state(ckpt["env_state"])
            collector._carrier.update(ckpt["carrier"], inplace=True)
            torch.set_rng_state(ckpt["torch_rng"])
            if device.type == "cuda" and ckpt.get("cuda_rng") is not None:  # the policy samples there
                torch.cuda.set_rng_state(ckpt["cuda_rng"], device)
    gae = GAE(gamma=cfg.gamma, lmbda=cfg.gae_lambda, value_network=critic, average_gae=True)
    minibatch = frames_per_batch // cfg.minibatches
    analytic_kl = cfg.kl == "analytic"
    autocast = update_autocast(cfg.precision, device.type)

    wall0 = time.perf_counter() - collect_time - update_time
    bar = tqdm(total=cfg.total_frames, initial=frames, desc="ppo", unit="frame", disable=not progress)
    t_collect = time.perf_counter()
    for data in collector if collector is not None else ():
        collect_time += time.perf_counter() - t_collect
        t_update = time.perf_counter()
        with torch.no_grad():  # data is [N, T] with its time dim named, as GAE expects
            gae(data)
        flat = data.reshape(-1)
        adv = flat["advantage"]
        flat["advantage"] = (adv - adv.mean()) / adv.std().clamp_min(1e-8)  # over the whole batch, as the reference
        kls, lrs = [], []
        for _ in range(cfg.epochs):
            for idx in torch.randperm(len(flat)).to(device).split(minibatch):  # CPU draws: the same on any device
                loss = minibatch_step(loss_fn, optim, flat[idx], cfg.max_grad_norm, autocast)
                kl = _gaussian_kl(actor, flat[idx]) if analytic_kl else loss["kl_approx"].detach()
                lrs.append(optim.param_groups[0]["lr"])
                schedule.step(kl)
                kls.append(float(kl))
        if norm is not None:  # after the epochs: the loss saw the collecting policy's normalisation
            norm.update(flat["observation"])
        update_time += time.perf_counter() - t_update
        frames += data.numel()
        updates += 1
        bar.update(data.numel())
        wall = time.perf_counter() - wall0
        metrics = {**tracker(data), "train/loss_objective": loss["loss_objective"].item(),
                   "train/loss_critic": loss["loss_critic"].item(), "train/kl": sum(kls) / len(kls),
                   "train/kl_last": kls[-1], "train/lr": optim.param_groups[0]["lr"],
                   "train/lr_mean": sum(lrs) / len(lrs),
                   "train/std": _policy_std(actor), "train/loc_abs": flat["loc"].abs().mean().item(),
                   "time/fps": frames / wall, "time/collect_s": collect_time, "time/update_s": update_time,
                   "time/wall_s": wall, "frames": frames, "updates": updates}  # fmt: skip
        if "train/episode_return" in metrics:  # only batches in which episodes ended have these
            bar.set_postfix(ret=f"{metrics['train/episode_return']:.1f}", held=f"{metrics['train/success_held']:.2f}")
        if log is not None and updates % cfg.log_every == 0:
            log.log_metrics({k: v for k, v in metrics.items() if k not in ("frames", "updates")}, frames)
        if updates % cfg.checkpoint_every == 0 or frames >= cfg.total_frames:
            _save(ckpt_path, actor, critic, optim, schedule, cfg, frames, updates, metrics, collect_time,
                  update_time, tracker, env, collector)  # fmt: skip
        t_collect = time.perf_counter()
    bar.close()
    if collector is not None:
        collector.shutdown()
    (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2))
    return PPOResult(actor, critic, metrics)


def update_autocast(precision: str, device_type: str = "cpu") -> torch.autocast:
    """The autocast context of the update for ``precision`` ("fp32": disabled, "bf16": bfloat16)
    on ``device_type`` ("cpu" or "cuda")."""
    if precision not in ("fp32", "bf16"):
        raise ValueError(f"precision must be 'fp32' or 'bf16', got {precision!r}")
    return torch.autocast(device_type, dtype=torch.bfloat16, enabled=precision == "bf16")


def minibatch_step(loss_fn: ClipPPOLoss, optim: torch.optim.Optimizer, batch: TensorDictBase, max_grad_norm: float,
                   autocast) -> TensorDictBase:  # fmt: skip
    """One PPO minibatch step: loss (under ``autocast``), backward, grad-norm clip, optimiser step.
    Returns the loss tensordict."""
    with autocast:
        loss = loss_fn(batch)
        total = loss["loss_objective"] + loss["loss_critic"] + loss.get("loss_entropy", 0.0)
    optim.zero_grad()
    total.backward()
    torch.nn.utils.clip_grad_norm_(loss_fn.parameters(), max_grad_norm)
    optim.step()
    return loss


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


def _save(path: Path, actor, critic, optim, schedule, cfg: PPOConfig, frames: int, updates: int, metrics: dict,
          collect_s: float, update_s: float, tracker: _EpisodeTracker, env: EnvBase, collector) -> None:  # fmt: skip
    atomic_save({"actor": actor.state_dict(), "critic": critic.state_dict(), "optim": optim.state_dict(),
                 "schedule": schedule.state_dict(), "config": dataclasses.asdict(cfg), "frames": frames,
                 "updates": updates, "metrics": metrics, "collect_s": collect_s, "update_s": update_s,
                 "episode_return": tracker.ret.clone(), "episode_length": tracker.len.clone(),
                 "torch_rng": torch.get_rng_state(), "cuda_rng": _cuda_rng(actor),
                 "env_state": _base_env(env).get_env_state(),
                 "carrier": collector._carrier.clone(),
                 "scene": _scene_dict(env)}, path)  # fmt: skip


def _cuda_rng(module: torch.nn.Module) -> torch.Tensor | None:
    """The CUDA RNG state of the device ``module`` lives on; None for a CPU module."""
    device = next(module.parameters()).device
    return torch.cuda.get_rng_state(device) if device.type == "cuda" else None


def _read_checkpoint(path: str | Path) -> dict:
    """The contents of a :func:`train_ppo` checkpoint: a run directory or its ``checkpoint.pt``."""
    path = Path(path)
    if path.is_dir():
        path = path / "checkpoint.pt"
    if not path.exists():
        raise FileNotFoundError(f"no PPO checkpoint at {path}")
    return torch.load(path, map_location="cpu", weights_only=False)  # a GPU run's checkpoint loads anywhere


def load_policy(path: str | Path, obs_dim: int = 218, action_dim: int = 24):
    """The actor and critic of a :func:`train_ppo` checkpoint (a run directory or its
    ``checkpoint.pt``), rebuilt on CPU from the config stored in it; also returns that config."""
    ckpt = _read_checkpoint(path)
    cfg = PPOConfig(**{**ckpt["config"], "hidden": tuple(ckpt["config"]["hidden"])})
    actor, critic = make_actor_critic(obs_dim, action_dim, cfg.hidden, cfg.init_std, obs_norm=cfg.obs_norm)
    actor.load_state_dict(ckpt["actor"])
    critic.load_state_dict(ckpt["critic"])
    return actor, critic, cfg


def checkpoint_scene(path: str | Path) -> SceneConfig:
    """The scene constants a :func:`train_ppo` checkpoint (a run directory or its ``checkpoint.pt``)
    was trained in: evaluate the policy in the same physics. ``max_parts`` (a capacity that the
    env sizes to its tasks) is left at its default. Checkpoints written before the scene was
    recorded were all trained in the default scene."""
    scene = dict(_read_checkpoint(path).get("scene") or {})
    scene.pop("max_parts", None)
    return SceneConfig.from_overrides(scene)
