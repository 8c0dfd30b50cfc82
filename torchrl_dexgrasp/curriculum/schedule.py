"""A curriculum as a runner hook: it sets the env's task sampler for each stage and advances when a
stage's frame budget is spent or its success saturates. The policy, critic and optimiser carry on
from stage to stage (each stage fine-tunes the previous one) and the scene is never rebuilt.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Sequence

import numpy as np

from torchrl_dexgrasp.curriculum.bank import TaskBank

logger = logging.getLogger(__name__)


@dataclasses.dataclass
class Stage:
    """One curriculum stage: bank ``entries`` (None: every task of the env, poses and yaws drawn per
    reset) for at most ``frames`` frames; or, with ``groups``, env group ``g``
    (:func:`~torchrl_dexgrasp.curriculum.env_groups`) on the entries ``groups[g]`` (``entries`` unused)."""

    name: str
    entries: np.ndarray | None
    frames: int
    groups: Sequence[np.ndarray] | None = None

    def __post_init__(self):
        if self.frames < 1:
            raise ValueError(f"stage {self.name!r}: frames must be >= 1, got {self.frames}")


class Curriculum:
    """Runner hook (``hooks=[curriculum]``) that walks through ``stages``.

    A stage ends when its ``frames`` are spent, or, with ``saturation``, when the mean
    ``train/success_held`` of its last ``window`` batches reaches it (after at least ``window``
    batches). The last stage runs until training ends. Every batch's metrics get
    ``curriculum/stage`` (the stage it was collected in); each advance is logged and kept in
    ``history``. Episodes running when a stage ends finish on their task.

    Args:
        bank: the task bank the stages' entries index.
        stages: the stages, in order.
        saturation: success rate that ends a stage early (None: frame budgets only).
        window: batches averaged for ``saturation``.
    """

    def __init__(self, bank: TaskBank, stages: Sequence[Stage], saturation: float | None = None, window: int = 20):
        if not stages:
            raise ValueError("a curriculum needs at least one stage")
        if saturation is not None and not 0 < saturation <= 1:
            raise ValueError(f"saturation must be in (0, 1], got {saturation}")
        self.bank, self.stages = bank, list(stages)
        self.saturation, self.window = saturation, int(window)
        self.stage, self.stage_frames, self.recent, self.history = 0, 0, [], []
        self.env = None

    def _apply(self) -> None:
        env = self.env
        while hasattr(env, "base_env"):  # under any TransformedEnv layers
            env = env.base_env
        if not hasattr(env, "task_sampler"):
            raise TypeError(f"{type(env).__name__} has no task_sampler: a curriculum needs a DexGraspEnv")
        stage = self.stages[self.stage]
        if stage.groups is not None:
            env.task_sampler = self.bank.grouped_sampler(stage.groups, env.num_envs)
        elif stage.entries is None:
            env.set_tasks(range(len(env.tasks)))
        else:
            env.task_sampler = self.bank.sampler(stage.entries)

    def bind(self, env, frames: int = 0) -> None:
        """Called by the runner with the built env, before its first reset."""
        self.env = env
        self._apply()

    def on_batch(self, data, metrics: dict) -> None:
        metrics["curriculum/stage"] = self.stage  # the stage this batch was collected in
        self.stage_frames += data.numel()
        if "train/success_held" in metrics:
            self.recent = (self.recent + [metrics["train/success_held"]])[-self.window:]
        stage = self.stages[self.stage]
        saturated = (self.saturation is not None and len(self.recent) >= self.window
                     and float(np.mean(self.recent)) >= self.saturation)  # fmt: skip
        if self.stage + 1 < len(self.stages) and (self.stage_frames >= stage.frames or saturated):
            reason = "saturated" if saturated and self.stage_frames < stage.frames else "budget"
            self.history.append({"stage": stage.name, "frames": metrics.get("frames"),
                                 "stage_frames": self.stage_frames, "reason": reason})  # fmt: skip
            logger.info("curriculum: stage %s ends (%s) after %d frames; next: %s", stage.name, reason,
                        self.stage_frames, self.stages[self.stage + 1].name)  # fmt: skip
            self.stage, self.stage_frames, self.recent = self.stage + 1, 0, []
            self._apply()

    def summary(self) -> dict:
        """The stages (name, tasks, frame budget; ``"all"``/``"rest"`` for the final one) and the advances so far."""
        def tasks(s: Stage):
            if s.groups is not None:
                return [len(g) for g in s.groups]
            return "all" if s.entries is None else len(s.entries)

        return {"stages": [{"name": s.name, "tasks": tasks(s),
                            "frames": s.frames if i + 1 < len(self.stages) else "rest"}
                           for i, s in enumerate(self.stages)], "history": list(self.history)}  # fmt: skip

    def state_dict(self) -> dict:
        return {"stage": self.stage, "stage_frames": self.stage_frames, "recent": list(self.recent),
                "history": list(self.history)}  # fmt: skip

    def load_state_dict(self, state: dict) -> None:
        self.stage, self.stage_frames = int(state["stage"]), int(state["stage_frames"])
        self.recent, self.history = list(state["recent"]), list(state["history"])


def level_stages(levels: Sequence[np.ndarray], frames: Sequence[int],
                 names: Sequence[str] | None = None) -> list[Stage]:  # fmt: skip
    """Stages from curriculum levels (:func:`~torchrl_dexgrasp.curriculum.geo.geo_levels`, ...) plus the
    final all-task stage: ``len(frames) == len(levels) + 1``."""
    if len(frames) != len(levels) + 1:
        raise ValueError(f"{len(levels)} levels and the final stage need {len(levels) + 1} frame budgets, "
                         f"got {len(frames)}")  # fmt: skip
    names = list(names) if names is not None else [f"level{i}:{len(lv)}" for i, lv in enumerate(levels)] + ["all"]
    return [Stage(n, None if i == len(levels) else np.asarray(levels[i]), int(f))
            for i, (n, f) in enumerate(zip(names, frames))]  # fmt: skip
