"""K PPO learners in one process and one update: the K specialists of iGSL trained at once
(method.md 5.5; the issue's "all K at once" mode), beside the one-after-another mode.

The env batch is split into K contiguous groups (:func:`~torchrl_dexgrasp.curriculum.env_groups`):
group ``k`` runs cluster ``k``'s tasks (a :class:`~torchrl_dexgrasp.curriculum.Stage` with
``groups``) and acts with specialist ``k``. The K actor-critics are stacked
(:class:`~torchrl_dexgrasp.modules.ensemble.StackedModules`), so collection, GAE and every minibatch
are one vmapped forward and one backward for all of them. Each minibatch holds the same number of
samples of every member, drawn from that member's own shuffle; torchrl's ClipPPOLoss gives the
per-sample losses (``reduction="none"``) and each member's loss is the mean over its samples, so
each member's gradient is exactly the one its own PPO would compute. Grad-norm clipping is per
member; one Adam (elementwise, so K independent Adams) steps the stacked parameters with lr 1 and
each member's step is then scaled by its own KL-adaptive learning rate (Adam's step is linear in the
lr), one torchrl :class:`~torchrl.objectives.KLAdaptiveLR` per member. The result equals K separate
:class:`~torchrl_dexgrasp.algorithms.PPO` updates on the K groups' data, to float tolerance (tested).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictSequential
from torch import nn
from torchrl.objectives import ClipPPOLoss, KLAdaptiveLR
from torchrl.objectives.value import GAE

from torchrl_dexgrasp.algorithms.base import Algorithm
from torchrl_dexgrasp.algorithms.ppo import (
    PPOLossConfig,
    PPOOptimConfig,
    check_minibatches,
    gaussian_kl_per_sample,
    update_autocast,
    update_precision,
)
from torchrl_dexgrasp.modules.ensemble import MemberByPosition, stacked_actor_critic
from torchrl_dexgrasp.modules.mlp import RunningNorm
from torchrl_dexgrasp.modules.specs import PolicySpec, stacked_spec
from torchrl_dexgrasp.utils.stats import batch_stats


class _LearningRate:
    """A learning rate as KLAdaptiveLR sees an optimiser (one parameter group): one member's lr."""

    def __init__(self, lr: float):
        self.param_groups = [{"lr": float(lr)}]

    @property
    def lr(self) -> float:
        return self.param_groups[0]["lr"]


class StackedPPO(Algorithm):
    """K PPO learners (actor ``k`` acts in env group ``k``) updated in one vmapped step.

    Args:
        actors, critics: the K members, each as :func:`~torchrl_dexgrasp.modules.mlp.make_actor_critic`
            builds them (e.g. K copies of the generalist); the stacked parameters are new tensors,
            the members are not changed (:meth:`members` writes the trained weights back).
        loss, optim: as :class:`~torchrl_dexgrasp.algorithms.PPO`'s, for every member (``optim.kl``
            must be ``"analytic"``).
        device: the learner's device (the modules must already be there).
        spec: the spec of one member; checkpoints save the stack's (:func:`stacked_spec`).
        generators: K torch generators for the members' minibatch shuffles (None: the global RNG);
            with a member's own PPO given the same generator, both draw the same minibatches.

    Metrics: PPO's, with per-member ``train/lr_<k>``, ``train/kl_<k>`` and
    ``train/success_held_<k>`` (episodes of group ``k`` that ended in the batch).
    """

    update_in_train_mode = False  # the ratio's log-probs from the forward pass that acted (no dropout)

    def __init__(self, actors: Sequence[nn.Module], critics: Sequence[nn.Module], loss: PPOLossConfig | None = None,
                 optim: PPOOptimConfig | None = None, device: torch.device | str = "cpu",
                 spec: PolicySpec | None = None, generators: Sequence[torch.Generator] | None = None):  # fmt: skip
        self.cfg_loss = loss or PPOLossConfig()
        self.cfg_optim = optim or PPOOptimConfig()
        lc, oc = self.cfg_loss, self.cfg_optim
        if oc.kl != "analytic":
            raise ValueError("the stacked specialists adapt each lr on the analytic Gaussian KL: use optim.kl=analytic")
        if oc.kl_timing != "after_step":
            raise ValueError("the stacked specialists read the KL after each step: use optim.kl_timing=after_step "
                             "(or igsl.mode=sequential)")  # fmt: skip
        if oc.fused_loss:
            raise ValueError("the stacked specialists compute their own vmapped loss: use optim.fused_loss=false "
                             "(or igsl.mode=sequential)")  # fmt: skip
        if oc.critic_lr is not None:
            raise ValueError("the stacked specialists share one adaptive lr per member: use igsl.mode=sequential "
                             "with optim.critic_lr")  # fmt: skip
        if oc.critic_warmup_frames:
            raise ValueError("the stacked specialists have no critic warm-up: use igsl.mode=sequential with "
                             "optim.critic_warmup_frames")  # fmt: skip
        if len(actors) != len(critics) or not actors:
            raise ValueError(f"one critic per actor: got {len(actors)} actors and {len(critics)} critics")
        if generators is not None and len(generators) != len(actors):
            raise ValueError(f"one generator per member: got {len(generators)} for {len(actors)}")
        self.num, self.device = len(actors), torch.device(device)
        self.spec = None if spec is None else stacked_spec(spec, self.num)
        self.generators = list(generators) if generators is not None else None
        self.actor, self.critic = stacked_actor_critic(actors, critics)
        self.obs_key = self.critic.in_keys[0]
        self.actor_stack, self.critic_stack = self.actor.module[0].stacked, self.critic.stacked
        self.policy = TensorDictSequential(MemberByPosition(self.num), self.actor)
        self.modules = {"actor": self.actor, "critic": self.critic}
        self.loss_fn = ClipPPOLoss(self.actor, self.critic, clip_epsilon=lc.clip_epsilon,
                                   entropy_coeff=lc.entropy_coeff, entropy_bonus=lc.entropy_coeff > 0,
                                   critic_coeff=lc.value_coeff, loss_critic_type="l2", normalize_advantage=False,
                                   reduction="none")  # fmt: skip
        self.params = list(self.loss_fn.parameters())
        if any(p.shape[0] != self.num for p in self.params):
            raise ValueError("every trained parameter must be stacked over the members")
        self.optim = torch.optim.Adam(self.params, lr=1.0)  # each member's step is scaled by its own lr
        self.lrs = [_LearningRate(oc.lr) for _ in range(self.num)]
        self.schedules = [KLAdaptiveLR(lr, target_kl=oc.desired_kl, min_lr=oc.min_lr, max_lr=oc.max_lr)
                          for lr in self.lrs]  # fmt: skip
        self.gae = GAE(gamma=lc.gamma, lmbda=lc.gae_lambda, value_network=self.critic, average_gae=False,
                       deactivate_vmap=True)  # routing by member is data-dependent: no vmap over (s, s')
        self.precision = update_precision(oc.precision, [*actors, *critics], self.device.type)
        self.autocast = update_autocast(self.precision, self.device.type)

    def update(self, data: TensorDictBase) -> dict[str, float]:
        lc, oc = self.cfg_loss, self.cfg_optim
        if data.batch_dims != 2:
            raise ValueError(f"the stacked specialists need a [N, T] batch of a flat env, got {tuple(data.batch_size)}")
        data["next", "member"] = data["member"]  # GAE calls the critic on the next states too
        with torch.no_grad():
            self.gae(data)
        flat = data.reshape(-1)
        groups = [torch.nonzero(flat["member"] == k).squeeze(-1) for k in range(self.num)]
        size = len(groups[0])
        if any(len(g) != size for g in groups):
            raise ValueError(f"the members' groups differ in size ({[len(g) for g in groups]}); use num_envs "
                             f"divisible by {self.num}")  # fmt: skip
        check_minibatches(size, lc.minibatches)
        adv = flat["advantage"].clone()
        for g in groups:  # over each member's whole batch, as its own PPO does
            adv[g] = (adv[g] - adv[g].mean()) / adv[g].std().clamp_min(1e-8)
        flat["advantage"] = adv
        minibatch = size // lc.minibatches
        kls, losses = [], []
        for _ in range(lc.epochs):
            gens = self.generators or [None] * self.num
            perms = [groups[k][torch.randperm(size, generator=gens[k]).to(self.device)] for k in range(self.num)]
            for j in range(lc.minibatches):
                idx = torch.cat([p[j * minibatch:(j + 1) * minibatch] for p in perms])
                batch = flat[idx]
                losses.append(self._step(batch, minibatch, oc.max_grad_norm))
                kl = self.gaussian_kl(batch)
                for schedule, value in zip(self.schedules, kl.tolist(), strict=True):
                    schedule.step(value)
                kls.append(kl)
        self._update_norms(flat, groups)
        kl_mean = torch.stack(kls).mean(0)
        out = {"train/loss_objective": losses[-1][0], "train/loss_critic": losses[-1][1],
               "train/kl": kl_mean.mean().item(), "train/lr": sum(lr.lr for lr in self.lrs) / self.num,
               "train/std": self._std(), "train/loc_abs": flat["loc"].abs().mean().item()}  # fmt: skip
        rows = data["member"][:, 0]
        for k in range(self.num):
            out[f"train/lr_{k}"], out[f"train/kl_{k}"] = self.lrs[k].lr, kl_mean[k].item()
            stats = batch_stats(data[rows == k])
            if "train/success_held" in stats:
                out[f"train/success_held_{k}"] = stats["train/success_held"]
        return out

    def _step(self, batch: TensorDictBase, per_member: int, max_grad_norm: float) -> tuple[float, float]:
        """One minibatch: every member's mean loss over its samples, summed; backward; per-member
        grad-norm clip; Adam with lr 1, each member's step scaled by its lr."""
        with self.autocast:
            loss = self.loss_fn(batch)
            per_sample = loss["loss_objective"] + loss["loss_critic"]
            if "loss_entropy" in loss.keys():
                per_sample = per_sample + loss["loss_entropy"]
            total = per_sample.sum() / per_member
        self.optim.zero_grad()
        total.backward()
        with torch.no_grad():
            norms = torch.stack([p.grad.reshape(self.num, -1).square().sum(1) for p in self.params]).sum(0).sqrt()
            coef = (max_grad_norm / (norms + 1e-6)).clamp(max=1.0)  # as torch.nn.utils.clip_grad_norm_, per member
            for p in self.params:
                p.grad.mul_(coef.reshape(-1, *[1] * (p.dim() - 1)))
            before = [p.detach().clone() for p in self.params]
        self.optim.step()
        with torch.no_grad():
            lr = torch.tensor([r.lr for r in self.lrs], device=self.device)
            for p, b in zip(self.params, before, strict=True):
                p.copy_(b + lr.reshape(-1, *[1] * (p.dim() - 1)).to(p.dtype) * (p - b))
        return loss["loss_objective"].detach().mean().item(), loss["loss_critic"].detach().mean().item()

    def _std(self) -> float:
        """Mean std over the members (their state-independent scales)."""
        params = self.actor_stack.params.flatten_keys(".")
        scales = [v for k, v in params.items() if k.endswith("state_independent_scale")]
        return torch.cat([s.detach().exp().flatten() for s in scales]).mean().item() if scales else float("nan")

    @torch.no_grad()
    def gaussian_kl(self, batch: TensorDictBase) -> torch.Tensor:
        """``[K]`` each member's mean KL(old || new) over its samples of ``batch`` (PPO's analytic KL)."""
        new = self.actor.module[0](batch.select(*self.actor.module[0].in_keys).clone())
        kl = gaussian_kl_per_sample(batch["loc"], batch["scale"], new["loc"], new["scale"])
        member = batch["member"].long()
        counts = torch.bincount(member, minlength=self.num).clamp_min(1)
        return torch.zeros(self.num, device=kl.device).index_add_(0, member, kl) / counts

    @torch.no_grad()
    def _update_norms(self, flat: TensorDictBase, groups: list[torch.Tensor]) -> None:
        """Fold each member's observations into its running statistics (in both stacks), after the
        epochs, as PPO does."""
        for stack in (self.actor_stack, self.critic_stack):
            for k, g in enumerate(groups):
                stack.apply_member(k, lambda module, x=flat[self.obs_key][g]: _update_norm(module, x))

    def members(self, actors: Sequence[nn.Module], critics: Sequence[nn.Module]) -> None:
        """Write the trained weights of member ``k`` into ``actors[k]``/``critics[k]`` (same layout as
        the members the stack was made from)."""
        for k, (actor, critic) in enumerate(zip(actors, critics, strict=True)):
            self.actor_stack.write_member(k, actor.module[0].module)
            self.critic_stack.write_member(k, critic.module)

    def state_dict(self) -> dict:
        return {"optim": self.optim.state_dict(), "lrs": [lr.lr for lr in self.lrs],
                "schedules": [s.state_dict() for s in self.schedules],
                "generators": None if self.generators is None else [g.get_state() for g in self.generators]}

    def load_state_dict(self, state: dict) -> None:
        self.optim.load_state_dict(state["optim"])
        for lr, value, schedule, sstate in zip(self.lrs, state["lrs"], self.schedules, state["schedules"], strict=True):
            lr.param_groups[0]["lr"] = float(value)
            schedule.load_state_dict(sstate)
        if self.generators is not None and state.get("generators") is not None:
            for g, gstate in zip(self.generators, state["generators"], strict=True):
                g.set_state(gstate)


def _update_norm(module: nn.Module, x: torch.Tensor) -> None:
    for m in module.modules():
        if isinstance(m, RunningNorm):
            m.update(x)
            return
