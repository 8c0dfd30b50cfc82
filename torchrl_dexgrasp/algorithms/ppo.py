"""PPO as an :class:`~torchrl_dexgrasp.algorithms.base.Algorithm`: torchrl's ClipPPOLoss, GAE and
KLAdaptiveLR, with the reference code's update (UniDexGrasp++ Table B; method.md 5.1)."""

from __future__ import annotations

import contextlib
import functools

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.objectives import ClipPPOLoss, KLAdaptiveLR
from torchrl.objectives.value import GAE

from torchrl_dexgrasp.algorithms.base import Algorithm
from torchrl_dexgrasp.configs.algorithms import PPOLossConfig, PPOOptimConfig, check_minibatches
from torchrl_dexgrasp.modules.linear import resolve_linear_backend, use_linear_backend
from torchrl_dexgrasp.modules.mlp import find_norm, find_state_independent_scale, norm_key
from torchrl_dexgrasp.modules.specs import PolicySpec
from torchrl_dexgrasp.modules.vision import FrozenFeatures
from torchrl_dexgrasp.objectives.gaussian_ppo import GaussianPPOLoss

#: The widest layer from which bf16 pays on a CPU with native bf16 matmul (AMX / AVX512-BF16):
#: measured 2.39x at the paper's 1024-wide MLPs and 0.95x at the CPU preset's 256 on a Xeon with AMX
#: (docs/results.md; benchmarks/train_throughput.py's bf16_speedup).
BF16_MIN_WIDTH = 512


def auto_precision(modules, device_type: str = "cpu", cpu_flags: list[str] | None = None) -> str:
    """``optim.precision=auto``: ``"bf16"`` where the learner has native bf16 matmul (a CUDA device
    that supports it, or a CPU with ``amx_bf16`` or ``avx512_bf16``) and the networks' widest linear
    layer has at least :data:`BF16_MIN_WIDTH` outputs; ``"fp32"`` elsewhere (bf16 is emulated, and
    slower, on CPUs without those instructions)."""
    widths = [m.out_features for mod in modules for m in mod.modules() if isinstance(m, nn.Linear)]
    if not widths or max(widths) < BF16_MIN_WIDTH:
        return "fp32"
    if device_type == "cuda":
        return "bf16" if torch.cuda.is_bf16_supported() else "fp32"
    if cpu_flags is None:
        from torchrl_dexgrasp.utils.logging import cpu_info

        cpu_flags = cpu_info()[1]
    return "bf16" if {"amx_bf16", "avx512_bf16"} & set(cpu_flags) else "fp32"


def update_precision(precision: str, modules, device_type: str = "cpu") -> str:
    """``optim.precision`` as the update runs it: ``"auto"`` resolved by :func:`auto_precision`."""
    return auto_precision(modules, device_type) if precision == "auto" else precision


def update_autocast(precision: str, device_type: str = "cpu") -> torch.autocast:
    """The autocast context of the update for ``precision`` ("fp32": disabled, "bf16": bfloat16)
    on ``device_type`` ("cpu" or "cuda")."""
    if precision not in ("fp32", "bf16"):
        raise ValueError(f"precision must be 'fp32' or 'bf16', got {precision!r}")
    return torch.autocast(device_type, dtype=torch.bfloat16, enabled=precision == "bf16")


def make_adam(params, lr: float, impl: str = "default") -> torch.optim.Adam:
    """torch's Adam with implementation ``impl``: ``"default"`` (torch's choice: the single-tensor
    loop on CPU), ``"foreach"`` or ``"fused"``; the last two are faster and round differently."""
    kwargs = {"default": {}, "foreach": {"foreach": True}, "fused": {"fused": True}}[impl]
    return torch.optim.Adam(params, lr=lr, **kwargs)


def minibatch_step(loss_fn: ClipPPOLoss, optim: torch.optim.Optimizer, batch: TensorDictBase, max_grad_norm: float,
                   autocast, extra=None, before_step=None) -> TensorDictBase:  # fmt: skip
    """One PPO minibatch step: loss (under ``autocast``) plus ``extra()`` if given (e.g. DAPG's
    behaviour-cloning term), backward, grad-norm clip, ``before_step()`` if given (the parameters
    still those of the forward pass: the reference's lr adaptation), optimiser step. Returns the
    loss tensordict."""
    with autocast:
        loss = loss_fn(batch)
        total = loss["loss_objective"] + loss["loss_critic"] + loss.get("loss_entropy", 0.0)
        if extra is not None:
            total = total + extra()
    optim.zero_grad()
    total.backward()
    torch.nn.utils.clip_grad_norm_(loss_fn.parameters(), max_grad_norm)
    if before_step is not None:
        before_step()
    optim.step()
    return loss


def gaussian_kl_per_sample(loc0: torch.Tensor, scale0: torch.Tensor, loc1: torch.Tensor,
                           scale1: torch.Tensor) -> torch.Tensor:  # fmt: skip
    """KL(N(loc0, scale0) || N(loc1, scale1)) of each sample, diagonal Gaussians summed over the last
    (action) dim."""
    kl = torch.log(scale1 / scale0) + (scale0.square() + (loc0 - loc1).square()) / (2 * scale1.square()) - 0.5
    return kl.sum(-1)


def gaussian_kl(loc0: torch.Tensor, scale0: torch.Tensor, loc1: torch.Tensor, scale1: torch.Tensor) -> torch.Tensor:
    """The mean over samples of :func:`gaussian_kl_per_sample`: what the adaptive lr reads."""
    return gaussian_kl_per_sample(loc0, scale0, loc1, scale1).mean()


class _HeadOutput:
    """The ``loc``/``scale`` the actor's head wrote first since the last :meth:`take` (a forward
    hook, while in a ``with``): the loss's own forward pass (an auxiliary term's later forward,
    as DAPG's on its demonstrations, is not kept), so that the KL before the step needs no second
    actor forward."""

    def __init__(self, head: nn.Module):
        self.head, self.first, self._handle = head, None, None

    def _hook(self, module, args, out):
        if self.first is None:
            self.first = out["loc"].detach(), out["scale"].detach()

    def take(self) -> tuple[torch.Tensor, torch.Tensor]:
        out, self.first = self.first, None
        if out is None:
            raise RuntimeError("the loss ran no forward pass of the actor's head")
        return out

    def __enter__(self):
        self._handle = self.head.register_forward_hook(self._hook)
        return self

    def __exit__(self, *exc):
        self._handle.remove()


class _ParamGroups:
    """The parameter groups KLAdaptiveLR rescales, as it sees an optimiser: with ``optim.critic_lr``
    the actor's group only."""

    def __init__(self, groups: list[dict]):
        self.param_groups = groups


class PPO(Algorithm):
    """Clipped PPO with GAE and a KL-adaptive learning rate, as the reference code updates.

    One :meth:`update` on a batch ``[*batch, T]``: GAE (advantages normalised over the whole
    batch), then ``loss.epochs`` x ``loss.minibatches`` shuffled minibatches of ClipPPOLoss with
    Adam and grad-norm clipping; after every minibatch :class:`~torchrl.objectives.KLAdaptiveLR`
    reads the KL between the collection-time Gaussian (``loc``, ``scale`` in the batch) and the
    current one. An actor with a :class:`~torchrl_dexgrasp.modules.mlp.RunningNorm` has its
    statistics folded in after the epochs, so the loss saw the collecting policy's normalisation.

    Args:
        actor: a ProbabilisticActor writing ``loc``, ``scale``, ``action`` and ``action_log_prob``.
        critic: a ValueOperator writing ``state_value``.
        loss: loss settings.
        optim: optimiser settings.
        device: the learner's device (the modules must already be there).
        spec: the modules' spec, saved with every checkpoint.
        generator: a torch generator for the minibatch shuffles (None: the global RNG).

    Examples:
        >>> from torchrl_dexgrasp.modules.specs import mlp_policy_spec
        >>> spec = mlp_policy_spec(218, 24, hidden=(32, 32))
        >>> algo = PPO(**spec.build(), spec=spec)
        >>> sorted(algo.modules), sorted(algo.state_dict())
        (['actor', 'critic'], ['frames', 'optim', 'schedule'])
    """

    update_in_train_mode = False  # the ratio's log-probs from the forward pass that acted (no dropout)

    def __init__(self, actor: nn.Module, critic: nn.Module, loss: PPOLossConfig | None = None,
                 optim: PPOOptimConfig | None = None, device: torch.device | str = "cpu",
                 spec: PolicySpec | None = None, generator: torch.Generator | None = None):  # fmt: skip
        self.cfg_loss = loss or PPOLossConfig()
        self.generator = generator
        self.cfg_optim = optim or PPOOptimConfig()
        self.device = torch.device(device)
        self.actor, self.critic = actor, critic
        self.policy = actor
        self.modules = {"actor": actor, "critic": critic}
        self.spec = spec
        lc, oc = self.cfg_loss, self.cfg_optim
        #: the library of the networks' linear layers, ``optim.linear`` resolved (modules/linear.py); the
        #: layers are switched in place, so the collector's policy (this actor) runs it too
        self.linear = resolve_linear_backend(oc.linear, self.device.type)
        use_linear_backend((actor, critic), self.linear)
        self.loss_fn = ClipPPOLoss(actor, critic, clip_epsilon=lc.clip_epsilon, entropy_coeff=lc.entropy_coeff,
                                   entropy_bonus=lc.entropy_coeff > 0, critic_coeff=lc.value_coeff,
                                   loss_critic_type="l2", normalize_advantage=False)  # fmt: skip
        if oc.critic_lr is None:
            self.optim = make_adam(self.loss_fn.parameters(), oc.lr, oc.adam)
        else:  # group 0 the actor's (adapted), group 1 the critic's (constant)
            self.optim = make_adam([{"params": list(actor.parameters())},
                                    {"params": list(critic.parameters()), "lr": oc.critic_lr}], oc.lr, oc.adam)
        # the loss each minibatch calls: the module, or with optim.compile its torch.compile'd
        # forward (AOTAutograd compiles the backward too); with optim.fused_loss the same terms on
        # tensors (GaussianPPOLoss, compiled whole with optim.compile); same parameters, same optimiser
        if oc.fused_loss:
            self.step_loss = GaussianPPOLoss(actor, critic, lc.clip_epsilon, lc.entropy_coeff, lc.value_coeff,
                                             compile=oc.compile)  # fmt: skip
        else:
            self.step_loss = torch.compile(self.loss_fn) if oc.compile else self.loss_fn
        adapted = self.optim if oc.critic_lr is None else _ParamGroups(self.optim.param_groups[:1])
        self.schedule = KLAdaptiveLR(adapted, target_kl=oc.desired_kl, min_lr=oc.min_lr, max_lr=oc.max_lr)
        self.gae = GAE(gamma=lc.gamma, lmbda=lc.gae_lambda, value_network=critic, average_gae=True)
        self.norm = find_norm(actor)
        self.frames = 0  #: frames this algorithm has updated on (the critic's warm-up counts them)
        #: the update's precision, ``optim.precision`` with "auto" resolved (:func:`auto_precision`)
        self.precision = update_precision(oc.precision, (actor, critic), self.device.type)
        self.autocast = update_autocast(self.precision, self.device.type)
        # what the minibatches need (the loss and the KL): gathering only these keys skips the
        # next-step observations and the rest of the batch, with the same values
        self.train_keys = list(dict.fromkeys([*actor.module[0].in_keys, *critic.in_keys, "action", "action_log_prob",
                                              "advantage", "value_target", "loc", "scale"]))  # fmt: skip

    def update(self, data: TensorDictBase) -> dict[str, float]:
        lc, oc = self.cfg_loss, self.cfg_optim
        with torch.no_grad():  # data is [*batch, T] with its time dim named, as GAE expects
            self.gae(data)
        flat = data.reshape(-1)
        check_minibatches(len(flat), lc.minibatches)
        warmup = self.frames < oc.critic_warmup_frames
        self.frames += len(flat)
        if warmup:
            return self._critic_update(flat)
        adv = flat["advantage"]
        flat["advantage"] = (adv - adv.mean()) / adv.std().clamp_min(1e-8)  # over the whole batch, as the reference
        minibatch = len(flat) // lc.minibatches
        train = flat.select(*self.train_keys) if self.train_keys is not None else flat
        kls, lrs = [], []
        before = oc.kl_timing == "before_step"
        # before the step, the KL of the loss's own forward pass (its head's output), as the reference
        # computes it; not through a compiled loss or bf16 autocast, where a second forward reads it
        # (the fused loss hands its forward's loc/scale over itself, compiled or not)
        head = self.step_loss if oc.fused_loss else _HeadOutput(self.actor.module[0])
        reuse = before and self.kl_from_loss_forward and self.precision == "fp32" and (oc.fused_loss or not oc.compile)

        def adapt(batch):  # the reference: adapt on this minibatch's KL, then step with the new lr
            kl = gaussian_kl(batch["loc"], batch["scale"], *head.take()) if reuse else self.gaussian_kl(batch)
            self.schedule.step(kl)
            kls.append(float(kl))

        # a vision actor with a frozen backbone: its features computed once (in the loss's precision),
        # not in every pass; not through a compiled loss, which would trace the cache's check
        with self.autocast:
            features = None if oc.compile else FrozenFeatures.of(self.actor, train, chunk=minibatch)
        with head if reuse and not oc.fused_loss else contextlib.nullcontext():
            for _ in range(lc.epochs):
                # CPU draws, the same on any device
                for idx in torch.randperm(len(flat), generator=self.generator).to(self.device).split(minibatch):
                    batch = train[idx]
                    lr = self.optim.param_groups[0]["lr"]
                    before_step = functools.partial(adapt, batch) if before else None
                    with features.minibatch(idx, batch) if features is not None else contextlib.nullcontext():
                        loss = minibatch_step(self.step_loss, self.optim, batch, oc.max_grad_norm, self.autocast,
                                              self.auxiliary_loss, before_step)  # fmt: skip
                        if before:
                            lr = self.optim.param_groups[0]["lr"]  # adapted before this step
                        else:
                            kl = self.gaussian_kl(batch) if oc.kl == "analytic" else loss["kl_approx"].detach()
                            self.schedule.step(kl)
                            kls.append(float(kl))
                    lrs.append(lr)  # the lr this minibatch's step used
        if self.norm is not None:  # after the epochs: the loss saw the collecting policy's normalisation
            self.norm.update(flat[norm_key(self.actor)])
        return {"train/loss_objective": loss["loss_objective"].item(), "train/loss_critic": loss["loss_critic"].item(),
                "train/kl": sum(kls) / len(kls), "train/kl_last": kls[-1], "train/lr": self.optim.param_groups[0]["lr"],
                "train/lr_mean": sum(lrs) / len(lrs), "train/std": policy_std(self.actor),
                "train/loc_abs": flat["loc"].abs().mean().item(),
                "train/critic_warmup": 0.0, "train/bf16": float(self.precision == "bf16"),
                "train/onednn": float(self.linear == "onednn")}  # fmt: skip

    def _critic_update(self, flat: TensorDictBase) -> dict[str, float]:
        """``optim.critic_warmup_frames``: the epochs and minibatches of an update with the critic's
        loss only; the actor, its observation statistics and the adaptive lr are not touched."""
        lc, oc = self.cfg_loss, self.cfg_optim
        train = flat.select(*dict.fromkeys([*self.critic.in_keys, "value_target"]))
        minibatch = len(flat) // lc.minibatches
        params = list(self.critic.parameters())
        for _ in range(lc.epochs):
            for idx in torch.randperm(len(flat), generator=self.generator).to(self.device).split(minibatch):
                with self.autocast:
                    loss = self.loss_fn.loss_critic(train[idx])[0].mean()
                self.optim.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(params, oc.max_grad_norm)
                self.optim.step()  # the actor's parameters have no gradient: Adam leaves them
        return {"train/loss_critic": loss.item(), "train/lr": self.optim.param_groups[0]["lr"],
                "train/std": policy_std(self.actor), "train/loc_abs": flat["loc"].abs().mean().item(),
                "train/critic_warmup": 1.0, "train/bf16": float(self.precision == "bf16"),
                "train/onednn": float(self.linear == "onednn")}  # fmt: skip

    #: a callable adding a term to every minibatch's loss (None for PPO; DAPG's behaviour cloning)
    auxiliary_loss = None
    #: ``optim.kl_timing=before_step``: the KL from the loss's own forward pass of the actor (True) or
    #: from a second forward with the same parameters (False: the same value, one forward more)
    kl_from_loss_forward = True

    @torch.no_grad()
    def gaussian_kl(self, batch: TensorDictBase) -> torch.Tensor:
        """Mean KL(old || new) between the diagonal Gaussians stored at collection (``loc``, ``scale``)
        and the current policy's on ``batch``: what the reference's adaptive lr reads."""
        head = self.actor.module[0]
        new = head(batch.select(*head.in_keys))  # a new tensordict of the same tensors: batch gets no keys
        return gaussian_kl(batch["loc"], batch["scale"], new["loc"], new["scale"])

    def state_dict(self) -> dict:
        out = {"optim": self.optim.state_dict(), "schedule": self.schedule.state_dict(), "frames": self.frames}
        if self.generator is not None:
            out["generator"] = self.generator.get_state()
        return out

    def load_state_dict(self, state: dict) -> None:
        self.optim.load_state_dict(state["optim"])
        self.schedule.load_state_dict(state["schedule"])
        self.frames = int(state.get("frames", 0))  # older checkpoints: the warm-up (if any) starts again
        if self.generator is not None and "generator" in state:
            self.generator.set_state(state["generator"])


def policy_std(actor: nn.Module) -> float:
    """Mean std of a state-independent-scale actor (nan for other actors)."""
    scale = find_state_independent_scale(actor)
    if scale is None:
        return float("nan")
    return max(scale.state_independent_scale.detach().exp().mean().item(), scale.scale_lb)
