"""DAPG (Rajeswaran et al., 2018) as a distiller for the paper's Table D: PPO whose every minibatch
also maximises the likelihood of demonstrations, weighted ``bc_coeff * bc_decay ** k`` at update k
(the demonstrations' pull fades as the policy improves on its own reward).

The demonstrations are the teachers' own rollouts (their mean actions, each env's state routed to
its teacher, :func:`collect_demos`), gathered before training from the run's env.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.envs import EnvBase
from tqdm import tqdm

from torchrl_dexgrasp.algorithms.distillation import TeacherActor
from torchrl_dexgrasp.algorithms.ppo import PPO, PPOLossConfig, PPOOptimConfig
from torchrl_dexgrasp.configs.algorithms import DAPGConfig, check_demo_actions
from torchrl_dexgrasp.modules.ensemble import StackedModules
from torchrl_dexgrasp.modules.specs import PolicySpec


@torch.no_grad()
def collect_demos(env: EnvBase, teachers: StackedModules, route: Callable[[TensorDictBase], torch.Tensor],
                  frames: int, obs_key="observation", progress: bool = True, actions: str = "mean",
                  seed: int = 0) -> TensorDictBase:  # fmt: skip
    """``frames`` (rounded up to whole env steps) transitions of the routed teachers acting on ``env``:
    a flat tensordict of ``obs_key`` and ``"action"`` (a progress bar unless ``progress=False``: 200k
    frames take minutes on a laptop CPU). ``actions="mean"``: the teachers' mean actions;
    ``"sample"``: drawn from their Gaussians with a generator seeded by ``seed`` (the same
    demonstrations on every call, as a resumed run needs)."""
    check_demo_actions(actions, "collect_demos")
    generator = torch.Generator().manual_seed(int(seed)) if actions == "sample" else None
    n = env.batch_size.numel()
    steps = -(-int(frames) // n)
    with tqdm(total=steps * n, desc="teacher demonstrations", unit="frame", disable=not progress) as bar:
        data = env.rollout(steps, TeacherActor(teachers, route, obs_key, generator=generator),
                           break_when_any_done=False, callback=lambda *_: bar.update(n))  # fmt: skip
        bar.update(n)  # the rollout calls back after every step but its last
    return data.reshape(-1).select(obs_key, "action").clone()


class DAPG(PPO):
    """PPO plus DAPG's decaying behaviour-cloning term on ``demos`` (``obs_key`` and ``"action"``).

    Args:
        actor, critic, loss, optim, device, spec: as :class:`~torchrl_dexgrasp.algorithms.PPO`.
        demos: the demonstrations (:func:`collect_demos`).
        config: the term's weight, decay and minibatch.
    """

    def __init__(self, actor: nn.Module, critic: nn.Module, demos: TensorDictBase, loss: PPOLossConfig | None = None,
                 optim: PPOOptimConfig | None = None, config: DAPGConfig | None = None,
                 device: torch.device | str = "cpu", spec: PolicySpec | None = None):  # fmt: skip
        super().__init__(actor, critic, loss, optim, device=device, spec=spec)
        self.cfg_dapg = config or DAPGConfig()
        self.demos = demos.to(self.device)
        self.obs_key = actor.module[0].in_keys[0]
        self.updates = 0
        self.bc_losses: list[float] = []

    def coefficient(self) -> float:
        c = self.cfg_dapg
        return c.bc_coeff * c.bc_decay**self.updates

    def auxiliary_loss(self) -> torch.Tensor:
        """``coefficient * mean(-log pi(a_demo | s_demo))`` over a random minibatch of demonstrations."""
        idx = torch.randint(len(self.demos), (self.cfg_dapg.demo_minibatch,)).to(self.device)
        demo = self.demos[idx]
        dist = self.actor.get_dist(demo.select(self.obs_key).clone())
        nll = -dist.log_prob(demo["action"]).mean()
        self.bc_losses.append(nll.item())
        return self.coefficient() * nll

    def update(self, data: TensorDictBase) -> dict[str, float]:
        self.bc_losses = []
        metrics = super().update(data)
        nll = sum(self.bc_losses) / len(self.bc_losses) if self.bc_losses else float("nan")  # none in a critic warm-up
        metrics.update({"train/bc_coeff": self.coefficient(), "train/bc_nll": nll, "train/demos": len(self.demos)})
        self.updates += bool(self.bc_losses)  # the coefficient decays over the actor's updates
        return metrics

    def state_dict(self) -> dict:
        return {**super().state_dict(), "updates": self.updates}

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self.updates = int(state["updates"])
