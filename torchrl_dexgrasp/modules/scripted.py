"""A scripted top-down grasp: approach, descend, close, lift. A baseline and a sanity check."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase


class ScriptedGraspPolicy(TensorDictModuleBase):
    """Open-loop phases with proportional root control, batched over envs.

    Phases in control steps (60 Hz): hover over the object's initial position (palm centre
    ``offset`` from it, 0.25 m high) until ``descend_at``; push down at ``push`` until
    ``lift_at`` (fingers open until ``close_at``, then fully closed); then carry the object
    to the target at most ``lift_speed`` (action units) per axis.

    It reads ``("robot", "root_pos")``, ``("object", "pos")``, ``"goal_rel_pos"`` and a
    per-env ``"step_count"`` (add :class:`torchrl.envs.StepCounter` to the env).

    Examples:
        >>> from torchrl.envs import StepCounter, TransformedEnv
        >>> from torchrl_dexgrasp.envs import DexGraspEnv
        >>> from torchrl_dexgrasp.objects.builtin import builtin_task
        >>> env = TransformedEnv(DexGraspEnv([builtin_task("box", 0.06)], num_envs=2, seed=0), StepCounter())
        >>> td = env.rollout(200, ScriptedGraspPolicy())
        >>> td["next", "info", "success"][:, -1].all()
        tensor(True)
    """

    in_keys = [("robot", "root_pos"), ("object", "pos"), "goal_rel_pos", "step_count"]
    out_keys = ["action"]

    def __init__(self, offset=(-0.015, 0.0), hover_height=0.25, descend_at=30, close_at=70, lift_at=120,
                 push=-0.2, lift_speed=0.3, gain=10.0):  # fmt: skip
        super().__init__()
        self.offset = torch.tensor(offset, dtype=torch.float32)
        self.hover_height = hover_height
        self.descend_at, self.close_at, self.lift_at = descend_at, close_at, lift_at
        self.push, self.lift_speed, self.gain = push, lift_speed, gain
        self._start: torch.Tensor | None = None
        self._carry: torch.Tensor | None = None

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        root = tensordict.get(("robot", "root_pos"))
        obj = tensordict.get(("object", "pos"))
        target = obj + tensordict.get("goal_rel_pos")
        t = tensordict.get("step_count").reshape(-1)
        if self._start is None or self._start.shape != obj.shape:
            self._start = obj.clone()
            self._carry = torch.zeros_like(obj)
        first = t == 0
        self._start[first] = obj[first]
        closing_end = t == self.lift_at - 1
        self._carry[closing_end] = (root - obj)[closing_end]

        des = self._start.clone()
        des[:, :2] += self.offset
        des[:, 2] = self.hover_height
        root_action = (self.gain * (des - root)).clamp(-1, 1)
        pushing = (t >= self.descend_at) & (t < self.lift_at)
        root_action[pushing, 2] = self.push
        lifting = t >= self.lift_at
        carry = (self.gain * (target + self._carry - root)).clamp(-self.lift_speed, self.lift_speed)
        root_action = torch.where(lifting[:, None], carry, root_action)

        fingers = torch.where(t >= self.close_at, 1.0, -1.0)[:, None].expand(-1, 18)
        action = torch.cat([root_action, torch.zeros_like(root_action), fingers], dim=-1)
        tensordict.set("action", action)
        return tensordict
