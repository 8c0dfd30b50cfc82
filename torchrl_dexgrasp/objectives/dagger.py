"""The DAgger-with-value distillation loss of UniDexGrasp++ (method.md 5.2(a); P2 section 4.2).

The student acts (with its mean action, in the reference); every transition carries the mean action
of the teacher its task is routed to. The actor is regressed onto the teacher's mean (MSE), and the
critic is trained jointly on the value targets (GAE returns) of the student's own transitions, so that
PPO can fine-tune the distilled generalist with both networks warm. The reference's critic buffer
pairs s_{t+1} with V(s_t) (its observation is stored after ``current_obs.copy_(next_obs)``); here the
value is always evaluated at the state it is the value of: the loss reads ``value_target`` computed
for the tensordict's own observation (e.g. by torchrl's ``GAE`` on the collected batch).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule


class DAggerValueLoss(LossModule):
    """``loss_actor = MSE(student mean, teacher mean)``; ``loss_critic = value_coeff x`` the clipped value
    loss of PPO (clip ``value_clip`` about the value stored at collection; unclipped where that is absent).

    Args:
        actor_network: the student, a probabilistic actor (its distribution's deterministic sample is its
            mean action) or any module writing the ``action_mean`` key.
        critic_network: a value operator writing ``value``.
        value_clip: clip range of the value loss (the reference: 0.2); None: unclipped.
        value_coeff: weight of the critic loss (the reference: 1.0).

    Keys (``set_keys``): ``teacher_action`` (the label), ``action_mean`` (where a plain module writes the
    student's mean), ``value``, ``old_value`` (the value at collection, for clipping),
    ``value_target``.

    Examples:
        >>> from torchrl_dexgrasp.modules.mlp import make_actor_critic
        >>> actor, critic = make_actor_critic(8, 3, hidden=(16,), obs_norm=False)
        >>> td = TensorDict({"observation": torch.randn(5, 8), "teacher_action": torch.zeros(5, 3),
        ...                  "value_target": torch.zeros(5, 1)}, [5])
        >>> sorted(DAggerValueLoss(actor, critic)(td).keys())
        ['loss_actor', 'loss_critic']
    """

    @dataclass
    class _AcceptedKeys:
        teacher_action: NestedKey = "teacher_action"
        action_mean: NestedKey = "loc"
        value: NestedKey = "state_value"
        old_value: NestedKey = "old_state_value"
        value_target: NestedKey = "value_target"

    default_keys = _AcceptedKeys

    def __init__(self, actor_network: TensorDictModule, critic_network: TensorDictModule,
                 value_clip: float | None = 0.2, value_coeff: float = 1.0):  # fmt: skip
        super().__init__()
        if value_clip is not None and not value_clip > 0:
            raise ValueError(f"value_clip must be > 0 or None, got {value_clip}")
        self.actor_network = actor_network
        self.critic_network = critic_network
        self.value_clip = value_clip
        self.value_coeff = float(value_coeff)

    def _forward_value_estimator_keys(self, **kwargs) -> None:  # no value estimator of its own
        pass

    def student_mean(self, tensordict: TensorDictBase) -> torch.Tensor:
        """The student's mean action on ``tensordict``'s observations (with gradients)."""
        net = self.actor_network
        td = tensordict.select(*net.in_keys, strict=False).copy()
        if hasattr(net, "get_dist"):
            dist = net.get_dist(td)
            return dist.deterministic_sample if hasattr(dist, "deterministic_sample") else dist.mean
        return net(td).get(self.tensor_keys.action_mean)

    def forward_actor(self, tensordict: TensorDictBase) -> torch.Tensor:
        """MSE between the student's mean and the teacher's (what trains the actor)."""
        teacher = tensordict.get(self.tensor_keys.teacher_action)
        return torch.nn.functional.mse_loss(self.student_mean(tensordict), teacher.detach())

    def forward_critic(self, tensordict: TensorDictBase) -> torch.Tensor:
        """``value_coeff x`` the (clipped) value loss on the tensordict's own states."""
        keys = self.tensor_keys
        td = tensordict.select(*self.critic_network.in_keys, strict=False).copy()
        value = self.critic_network(td).get(keys.value)
        target = tensordict.get(keys.value_target).detach()
        loss = (value - target).pow(2)
        old = tensordict.get(keys.old_value, None)
        if self.value_clip is not None and old is not None:
            clipped = old + (value - old).clamp(-self.value_clip, self.value_clip)
            loss = torch.max(loss, (clipped - target).pow(2))
        return self.value_coeff * loss.mean()

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        return TensorDict({"loss_actor": self.forward_actor(tensordict),
                           "loss_critic": self.forward_critic(tensordict)}, [])  # fmt: skip
