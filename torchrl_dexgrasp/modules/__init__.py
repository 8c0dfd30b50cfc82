"""Policies and networks."""

from torchrl_dexgrasp.modules.scripted import ScriptedGraspPolicy

__all__ = ["ScriptedGraspPolicy"]
