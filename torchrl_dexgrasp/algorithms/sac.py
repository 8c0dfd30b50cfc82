"""SAC as an :class:`~torchrl_dexgrasp.algorithms.base.Algorithm`: torchrl's SACLoss, a replay buffer
(LazyTensorStorage) and SoftUpdate target networks: the first stock torchrl algorithm on our env."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.objectives import SACLoss, SoftUpdate

from torchrl_dexgrasp.algorithms.base import Algorithm
from torchrl_dexgrasp.configs.algorithms import SACConfig
from torchrl_dexgrasp.modules.specs import PolicySpec


class SAC(Algorithm):
    """Soft actor-critic with two Q networks, learned temperature and Polyak-averaged targets.

    :meth:`update` adds the batch to the replay buffer and takes ``updates_per_batch`` gradient
    steps on samples of ``batch_size`` (none until the buffer holds one batch). The target entropy
    is ``-action_dim``, read from the actor's *unbatched* action spec: a batched env's
    ``env.action_spec`` (``[N, 24]``) would give ``-24 N`` (docs/env.md, "stock torchrl losses").

    Args:
        actor: a ProbabilisticActor (TanhNormal) whose ``spec`` is the unbatched action spec.
        qvalue: a module writing ``state_action_value`` from the observation and ``action``.
        cfg: settings.
        device: the learner's device.
        spec: the modules' spec.
    """

    def __init__(self, actor: nn.Module, qvalue: nn.Module, cfg: SACConfig | None = None,
                 device: torch.device | str = "cpu", spec: PolicySpec | None = None):  # fmt: skip
        self.cfg = cfg = cfg or SACConfig()
        self.device = torch.device(device)
        self.policy, self.actor, self.qvalue = actor, actor, qvalue
        self.modules = {"actor": actor, "qvalue": qvalue}
        self.spec = spec
        self.init_random_frames = cfg.init_random_frames
        self.loss_fn = SACLoss(actor, qvalue, num_qvalue_nets=2, loss_function="l2", alpha_init=cfg.alpha_init)
        self.loss_fn.make_value_estimator(gamma=cfg.gamma)
        self.target = SoftUpdate(self.loss_fn, tau=cfg.tau)
        self.optim = torch.optim.Adam(self.loss_fn.parameters(), lr=cfg.lr)
        self.buffer = ReplayBuffer(storage=LazyTensorStorage(cfg.buffer_size, device=self.device),
                                   batch_size=cfg.batch_size)  # fmt: skip

    @property
    def target_entropy(self) -> float:
        return float(self.loss_fn.target_entropy)

    def update(self, data: TensorDictBase) -> dict[str, float]:
        flat = data.reshape(-1)
        self.buffer.extend(flat.exclude("collector", *(k for k in ("loc", "scale") if k in flat.keys())))
        if len(self.buffer) < self.cfg.batch_size:
            return {"train/buffer": len(self.buffer)}
        sums: dict[str, float] = {}
        for _ in range(self.cfg.updates_per_batch):
            loss = self.loss_fn(self.buffer.sample().to(self.device))
            total = loss["loss_actor"] + loss["loss_qvalue"] + loss["loss_alpha"]
            self.optim.zero_grad()
            total.backward()
            self.optim.step()
            self.target.step()
            for key in ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy"):
                sums[key] = sums.get(key, 0.0) + float(loss[key].detach())
        out = {f"train/{k}": v / self.cfg.updates_per_batch for k, v in sums.items()}
        out["train/buffer"] = len(self.buffer)
        return out

    def state_dict(self) -> dict:
        state = {"loss": self.loss_fn.state_dict(), "optim": self.optim.state_dict()}
        if self.cfg.save_buffer:
            state["buffer"] = self.buffer.state_dict()
        return state

    def load_state_dict(self, state: dict) -> None:
        self.loss_fn.load_state_dict(state["loss"])
        self.optim.load_state_dict(state["optim"])
        if "buffer" in state:
            self.buffer.load_state_dict(state["buffer"])
