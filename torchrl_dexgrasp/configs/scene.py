"""The scene's physical constants (:class:`SceneConfig`, recipe setting ``env.scene``), without MuJoCo:
the recipes check them before the simulator is imported. :mod:`torchrl_dexgrasp.sim.scene` re-exports it."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    """Physical constants of the scene; defaults follow the reference code (method.md 1).

    Args:
        timestep: physics step in seconds (1/120: the reference's 1/60 with 2 substeps).
        substeps: physics steps per control step (60 Hz control).
        hand_start: palm-centre position at reset, metres (0.2 m above the table top).
        object_spawn_height: object origin height at reset above the table top, metres.
        target: target point for the object origin (0.3 m above the table top).
        root_force: root force per unit action, N (reference: 0.5 * 1e5 / 60 = 833.3).
        root_torque: root torque per unit action, N m (reference: 0.1 * 1e3 / 60 = 1.667).
        root_damping_rate: velocity damping rate of the root, 1/s (PhysX linear and angular
            damping 100 in the reference); joint damping is this times the root's
            effective mass or inertia, so the terminal speed is force / (mass * rate).
        palm_mass: palm mass in kg (reference: 4).
        object_density: kg/m^3 (reference: 500).
        friction: sliding friction of table and object (reference: 1.0).
        max_parts: collision geoms in the object slot (convex parts per object).
        finger_gain: factor on the finger actuators' position gain kp (1 in the hand model).
        finger_force: factor on the finger actuators' force limits.
        workspace: half extent of the box the root may move in, metres, beyond which the
            slides stop (a joint limit; the reference has none, a runaway hand is useless).
    """

    timestep: float = 1.0 / 120.0
    substeps: int = 2
    hand_start: tuple[float, float, float] = (0.0, 0.0, 0.2)
    object_spawn_height: float = 0.1
    target: tuple[float, float, float] = (0.0, 0.0, 0.3)
    root_force: float = 0.5 * 1e5 / 60.0
    root_torque: float = 0.1 * 1e3 / 60.0
    root_damping_rate: float = 100.0
    palm_mass: float = 4.0
    object_density: float = 500.0
    friction: float = 1.0
    max_parts: int = 1
    workspace: float = 0.6
    finger_gain: float = 1.0
    finger_force: float = 1.0

    def __post_init__(self):
        positive = ("timestep", "root_force", "root_torque", "palm_mass", "object_density", "workspace",
                    "finger_gain", "finger_force")  # fmt: skip
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"SceneConfig.{name} must be > 0, got {getattr(self, name)}")
        for name in ("root_damping_rate", "friction"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"SceneConfig.{name} must be >= 0, got {getattr(self, name)}")
        for name in ("substeps", "max_parts"):
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 1:
                raise ValueError(f"SceneConfig.{name} must be an integer >= 1, got {getattr(self, name)}")
        for name in ("hand_start", "target"):
            if len(getattr(self, name)) != 3:
                raise ValueError(f"SceneConfig.{name} must be 3 numbers (x, y, z), got {getattr(self, name)}")

    @classmethod
    def from_overrides(cls, overrides: Mapping | None) -> SceneConfig:
        """The default config with ``overrides`` (a mapping of field names, e.g. a recipe's
        ``env.scene`` block) applied; unknown names raise a ``ValueError`` that lists the fields.

        Examples:
            >>> SceneConfig.from_overrides({"root_force": 300.0}).root_force
            300.0
        """
        overrides = dict(overrides or {})
        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(overrides) - fields)
        if unknown:
            raise ValueError(f"unknown scene setting(s) {unknown}; SceneConfig has {sorted(fields)}")
        for name in ("hand_start", "target"):
            if name in overrides:
                overrides[name] = tuple(float(v) for v in overrides[name])
        return cls(**overrides)
