"""DAgger with a value function: many teachers distilled into one student (method.md 5.2(a)), through
the runner's algorithm interface, beside :class:`~torchrl_dexgrasp.algorithms.ppo.PPO`.

The student acts with its mean action (the reference: "dagger only use mean!"); every collected
transition is labelled with the mean action of the teacher its task is routed to (all teachers in
one vmapped forward, :class:`~torchrl_dexgrasp.modules.ensemble.StackedModules`) and goes into a
torchrl replay buffer holding the last ``buffer_steps`` steps of every env; each update runs
``epochs`` x ``minibatches`` of :class:`~torchrl_dexgrasp.objectives.DAggerValueLoss` over the
buffer for the actor, and over the fresh batch (GAE value targets of the student's own states) for
the critic, each with its own Adam, as the reference.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers import SamplerWithoutReplacement
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives.value import GAE

from torchrl_dexgrasp.algorithms.base import Algorithm
from torchrl_dexgrasp.algorithms.ppo import make_adam, update_autocast
from torchrl_dexgrasp.configs.algorithms import DistillConfig
from torchrl_dexgrasp.modules.ensemble import StackedModules
from torchrl_dexgrasp.modules.linear import resolve_linear_backend, use_linear_backend
from torchrl_dexgrasp.modules.mlp import find_norm, find_state_independent_scale, norm_key
from torchrl_dexgrasp.modules.specs import PolicySpec
from torchrl_dexgrasp.objectives import DAggerValueLoss


@torch.no_grad()
def set_state_independent_std(actor: nn.Module, std: torch.Tensor) -> None:
    """Set the std of ``actor``'s state-independent Gaussian (its ``AddStateIndependentNormalScale``,
    exp-mapped) to ``std`` (a scalar or one per action dimension); refused for other actors."""
    scale = find_state_independent_scale(actor)
    if scale is None or scale.scale_mapping != "exp":
        raise ValueError("distill.student_std='teachers' needs a student with a state-independent, exp-mapped std "
                         "(AddStateIndependentNormalScale)")  # fmt: skip
    param = scale.state_independent_scale
    param.copy_(torch.as_tensor(std, dtype=torch.float64).log().to(param).expand_as(param))


def routed_teacher_std(teachers: StackedModules, route: Callable[[TensorDictBase], torch.Tensor],
                       flat: TensorDictBase, obs_key="observation") -> torch.Tensor:  # fmt: skip
    """``[A]`` the root mean square over the samples of a flat batch of the std its routed teachers act
    with (what ``distill.student_std="teachers"`` gives a student, here from one batch)."""
    with torch.no_grad():
        _, scale = teachers.routed(teacher_inputs(flat, obs_key), route(flat))
    return scale.double().square().mean(0).sqrt()


class MeanActor(TensorDictModuleBase):
    """``actor`` acting with its mean (deterministic) action whatever exploration the caller sets."""

    def __init__(self, actor: TensorDictModuleBase):
        super().__init__()
        self.actor = actor
        self.in_keys, self.out_keys = list(actor.in_keys), list(actor.out_keys)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            return self.actor(tensordict)


def teacher_inputs(flat: TensorDictBase, obs_key):
    """The teachers' input(s) from a flat batch: one tensor, or a tuple for a list of keys."""
    return tuple(flat[k] for k in obs_key) if isinstance(obs_key, list) else flat[obs_key]


class TeacherActor(TensorDictModuleBase):
    """Acts with the routed teacher's mean action: behaviour cloning's data collection (the states
    are the teachers', not the student's). With ``generator`` it samples from the teacher's Gaussian
    instead (``loc + scale * noise``, the noise drawn from that generator only, so a rollout repeats
    exactly and the torch RNG is untouched)."""

    def __init__(self, teachers: StackedModules, route: Callable[[TensorDictBase], torch.Tensor], obs_key,
                 action_key: str = "action", generator: torch.Generator | None = None):  # fmt: skip
        super().__init__()
        self.teachers, self.route, self.obs_key, self.generator = teachers, route, obs_key, generator
        self.in_keys, self.out_keys = (list(obs_key) if isinstance(obs_key, list) else [obs_key]), [action_key]

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        flat = tensordict.reshape(-1)
        loc, scale = self.teachers.routed(teacher_inputs(flat, self.obs_key), self.route(flat))
        if self.generator is not None:
            loc = loc + scale * torch.randn(loc.shape, generator=self.generator).to(loc.device)
        tensordict.set(self.out_keys[0], loc.reshape(*tensordict.batch_size, -1))
        return tensordict


class Distillation(Algorithm):
    """Distil ``teachers`` into the student ``actor`` (and train its ``critic``), DAgger style; with
    ``config.act="teacher"`` the teachers act instead (behaviour cloning + value on their rollouts,
    the paper's Table D baseline), all else equal.

    Args:
        actor, critic: the student (e.g. cloned from the current generalist), as PPO's.
        teachers: the teachers' ``obs -> (loc, scale)`` networks, stacked.
        route: ``batch -> [*batch]`` teacher index of every sample (e.g. the GeoCluster of its z, or
            its task's cluster); read on the flattened batch.
        config: the distiller's settings.
        obs_key: the observation the teachers read, or a list of keys (a vision teacher's points,
            mask and robot state); the student reads its own in-keys.
        device, spec: as PPO's.
    """

    def __init__(self, actor: nn.Module, critic: nn.Module, teachers: StackedModules,
                 route: Callable[[TensorDictBase], torch.Tensor], config: DistillConfig | None = None,
                 obs_key: str = "observation", device: torch.device | str = "cpu",
                 spec: PolicySpec | None = None):  # fmt: skip
        self.cfg = config or DistillConfig()
        self.device = torch.device(device)
        self.actor, self.critic, self.teachers, self.route = actor, critic, teachers, route
        self.obs_key = obs_key
        self._student = MeanActor(actor)
        self.policy = self._student if self.cfg.act == "student" else TeacherActor(teachers, route, obs_key)
        self.modules = {"actor": actor, "critic": critic}
        self.spec = spec
        c = self.cfg
        #: the library of the student's linear layers, ``distill.linear`` resolved (modules/linear.py); the
        #: teachers are stacked (vmapped) and keep torch's
        self.linear = resolve_linear_backend(c.linear, self.device.type)
        use_linear_backend((actor, critic), self.linear)
        self.loss_fn = DAggerValueLoss(actor, critic, value_clip=c.value_clip, value_coeff=c.value_coeff)
        self.optim_actor = make_adam(actor.parameters(), c.lr, c.adam)
        self.optim_critic = make_adam(critic.parameters(), c.lr, c.adam)
        self.gae = GAE(gamma=c.gamma, lmbda=c.gae_lambda, value_network=critic, average_gae=False)
        self.norm = find_norm(actor)
        self.autocast = update_autocast(c.precision, self.device.type)
        self.buffer: ReplayBuffer | None = None  # sized at the first batch (buffer_steps x envs)
        self.capacity = 0
        # student_std="teachers": the mean variance of the routed teachers' actions over the samples labelled
        self.teacher_var, self.labelled = torch.zeros((), dtype=torch.float64), 0

    @property
    def eval_policy(self) -> TensorDictModuleBase:
        """The student, acting with its mean, also where the teachers collect (BC)."""
        return self._student

    @torch.no_grad()
    def _routed(self, flat: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """``([B, A], [B, A])`` the routed teacher's mean and std for every sample of a flat batch."""
        return self.teachers.routed(teacher_inputs(flat, self.obs_key), self.route(flat))

    def label(self, flat: TensorDictBase) -> torch.Tensor:
        """``[B, A]`` the routed teacher's mean action for every sample of a flat batch."""
        return self._routed(flat)[0]

    def update(self, data: TensorDictBase) -> dict[str, float]:
        c = self.cfg
        with torch.no_grad():
            self.gae(data)  # value targets of the student's own states (and the value at collection)
        flat = data.reshape(-1)
        flat["teacher_action"], scale = self._routed(flat)
        if c.student_std == "teachers":  # fold this batch's teacher variances into the running mean
            var, n = scale.double().square().sum(0), scale.shape[0]
            self.teacher_var = (self.teacher_var * self.labelled + var) / (self.labelled + n)
            self.labelled += n
        flat["old_state_value"] = flat["state_value"]
        if self.buffer is None:
            self._make_buffer(c.buffer_steps * data.batch_size[:-1].numel())
        keys = [*self.actor.in_keys, "teacher_action"]
        self.buffer.extend(flat.select(*keys).detach())
        stored = self.buffer[: len(self.buffer)]
        if c.replay_ratio is not None:  # one random subset of the buffer for this update's epochs
            n = min(len(stored), max(c.minibatches, round(c.replay_ratio * len(flat))))
            stored = stored[torch.randperm(len(stored))[:n].to(self.device)]
        actor_losses, critic_losses = [], []
        for _ in range(c.epochs):
            actor_losses += self._epoch(self.loss_fn.forward_actor, self.optim_actor, stored)
            critic_losses += self._epoch(self.loss_fn.forward_critic, self.optim_critic, flat)
        if self.norm is not None:  # after the epochs, as PPO: the losses saw the collecting normalisation
            self.norm.update(flat[norm_key(self.actor)])
        if c.student_std == "teachers":  # the student's std := the routed teachers' RMS std so far
            set_state_independent_std(self.actor, self.teacher_var.sqrt())
        return {"train/loss_actor": actor_losses[-1], "train/loss_actor_mean": sum(actor_losses) / len(actor_losses),
                "train/loss_critic": critic_losses[-1], "train/buffer": len(self.buffer),
                "train/actor_samples": len(stored), "train/onednn": float(self.linear == "onednn")}  # fmt: skip

    def _epoch(self, loss_of, optim: torch.optim.Optimizer, data: TensorDictBase) -> list[float]:
        """One shuffled pass of ``minibatches`` optimiser steps on ``loss_of(minibatch)``."""
        losses = []
        for idx in torch.randperm(len(data)).to(self.device).chunk(self.cfg.minibatches):
            with self.autocast:
                loss = loss_of(data[idx])
            optim.zero_grad()
            loss.backward()
            optim.step()
            losses.append(loss.item())
        return losses

    def state_dict(self) -> dict:
        return {"optim_actor": self.optim_actor.state_dict(), "optim_critic": self.optim_critic.state_dict(),
                "buffer": None if self.buffer is None else self.buffer.state_dict(), "capacity": self.capacity,
                "teacher_var": self.teacher_var.clone(), "labelled": self.labelled}  # fmt: skip

    def load_state_dict(self, state: dict) -> None:
        self.optim_actor.load_state_dict(state["optim_actor"])
        self.optim_critic.load_state_dict(state["optim_critic"])
        if state.get("buffer") is not None:
            self._make_buffer(state["capacity"])
            self.buffer.load_state_dict(state["buffer"])
        if "teacher_var" in state:  # checkpoints from before student_std have none (and used "own")
            self.teacher_var, self.labelled = state["teacher_var"].clone(), int(state["labelled"])

    def _make_buffer(self, capacity: int) -> None:
        self.capacity = int(capacity)
        self.buffer = ReplayBuffer(storage=LazyTensorStorage(self.capacity, device=self.device),
                                   sampler=SamplerWithoutReplacement(), batch_size=None)  # fmt: skip
