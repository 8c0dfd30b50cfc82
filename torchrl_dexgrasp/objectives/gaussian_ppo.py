"""PPO's clipped loss for a Gaussian actor, computed on its tensors (``optim.fused_loss``; issue 15).

:class:`GaussianPPOLoss` gives the terms torchrl's :class:`~torchrl.objectives.ClipPPOLoss` gives as
:class:`~torchrl_dexgrasp.algorithms.PPO` builds it (an ``IndependentNormal`` actor, l2 critic loss,
no advantage normalisation inside the loss, no value clipping, no target networks), equal to float
rounding (tests/objectives/test_gaussian_ppo.py), but as one function of the minibatch's tensors: it
calls the actor's and critic's ``nn.Module`` directly and writes the Gaussian's log-probability, so
a minibatch step builds no distribution object and no intermediate tensordicts (ClipPPOLoss clones
the batch, builds ``Independent(Normal)``, reads and writes its keys, and logs ESS and ratio
statistics). That function is what ``optim.compile`` compiles: whole, without graph breaks. With
``optim.compile`` and fused Adam the CPU preset's update is 1.24-1.35x the default's speed, and 1.59-1.67x
with the reference's KL timing as well (``optim=fast``; two runs, docs/results.md, "The update on tensors").
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn

_HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)


class GaussianPPOLoss(nn.Module):
    """``loss_objective``, ``loss_critic`` (and ``loss_entropy`` with ``entropy_coeff > 0``) of the
    clipped PPO loss, plus ``kl_approx`` (the mean of ``old log-prob - new``), as ClipPPOLoss names them.

    Args:
        actor: a ProbabilisticActor whose first module is one ``TensorDictModule`` writing
            ``("loc", "scale")`` of an ``IndependentNormal`` (``make_actor_critic``'s, a vision actor's).
        critic: a ``TensorDictModule`` writing ``state_value``.
        clip_epsilon, entropy_coeff, critic_coeff: as ClipPPOLoss's.
        compile: ``torch.compile`` the loss function (forward and, through AOTAutograd, backward).

    After each call :meth:`take` returns the actor's ``(loc, scale)`` of that forward pass, detached
    (what ``optim.kl_timing=before_step`` reads the KL from, without a second forward).
    """

    def __init__(self, actor: nn.Module, critic: nn.Module, clip_epsilon: float = 0.2, entropy_coeff: float = 0.0,
                 critic_coeff: float = 1.0, compile: bool = False):  # fmt: skip
        super().__init__()
        self.head, self.critic = _check_modules(actor, critic)
        self.actor_keys, self.critic_keys = list(self.head.in_keys), list(self.critic.in_keys)
        self.low, self.high = math.log1p(-clip_epsilon), math.log1p(clip_epsilon)
        self.entropy_coeff, self.critic_coeff = float(entropy_coeff), float(critic_coeff)
        self._fn = torch.compile(self._losses) if compile else self._losses
        self._last = None

    def _losses(self, actor_in: list[torch.Tensor], critic_in: list[torch.Tensor], action: torch.Tensor,
                old_log_prob: torch.Tensor, advantage: torch.Tensor, target: torch.Tensor):  # fmt: skip
        loc, scale = self.head.module(*actor_in)
        log_scale = scale.log()
        log_prob = (-((action - loc) ** 2) / (2 * scale**2) - log_scale - _HALF_LOG_2PI).sum(-1)
        log_weight = (log_prob - old_log_prob).unsqueeze(-1)
        gain1 = log_weight.exp() * advantage
        gain2 = log_weight.clamp(self.low, self.high).exp() * advantage
        loss_objective = -torch.minimum(gain1, gain2).mean()
        kl_approx = (old_log_prob - log_prob).detach().mean()
        value = self.critic.module(*critic_in)
        loss_critic = self.critic_coeff * (target - value).square().mean()
        entropy = (0.5 + _HALF_LOG_2PI + log_scale).sum(-1)
        loss_entropy = -self.entropy_coeff * entropy.mean()
        return loss_objective, loss_critic, loss_entropy, kl_approx, loc.detach(), scale.detach()

    def forward(self, batch: TensorDictBase) -> TensorDict:
        obj, critic, entropy, kl_approx, loc, scale = self._fn(
            [batch.get(k) for k in self.actor_keys], [batch.get(k) for k in self.critic_keys], batch.get("action"),
            batch.get("action_log_prob"), batch.get("advantage"), batch.get("value_target"))  # fmt: skip
        self._last = loc, scale
        out = {"loss_objective": obj, "loss_critic": critic, "kl_approx": kl_approx}
        if self.entropy_coeff > 0:
            out["loss_entropy"] = entropy
        return TensorDict(out, [])

    def take(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The actor's ``(loc, scale)`` of the last forward pass, detached (once)."""
        out, self._last = self._last, None
        if out is None:
            raise RuntimeError("the loss ran no forward pass of the actor's head")
        return out


def _check_modules(actor: nn.Module, critic: nn.Module) -> tuple[TensorDictModule, TensorDictModule]:
    """The actor's head and the critic, or a one-line error saying what the fused loss cannot read."""
    from torchrl.modules import IndependentNormal

    head = actor.module[0] if isinstance(actor, TensorDictSequential) and len(actor.module) == 2 else None
    dist = getattr(actor.module[1], "distribution_class", None) if head is not None else None
    tanh_loc = head is not None and getattr(actor.module[1], "distribution_kwargs", {}).get("tanh_loc", False)
    if (not isinstance(head, TensorDictModule) or isinstance(head, TensorDictSequential)
            or list(head.out_keys) != ["loc", "scale"] or dist is not IndependentNormal or tanh_loc):  # fmt: skip
        what = f"{dist.__name__ if dist else 'no'} distribution" + (" (tanh_loc)" if tanh_loc else "")
        raise ValueError("optim.fused_loss needs an actor of one TensorDictModule writing (loc, scale) and an "
                         f"IndependentNormal distribution (make_actor_critic's); got {type(actor).__name__} "
                         f"with {what}: use optim.fused_loss=false")  # fmt: skip
    if (not isinstance(critic, TensorDictModule) or isinstance(critic, TensorDictSequential)
            or list(critic.out_keys) != ["state_value"]):  # fmt: skip
        raise ValueError("optim.fused_loss needs a critic of one TensorDictModule writing state_value; got "
                         f"{type(critic).__name__}: use optim.fused_loss=false")  # fmt: skip
    return head, critic
