"""Saving and restoring an env's full state through a small protocol, for exact resume.

An env (the innermost base env) with ``get_env_state()``/``set_env_state(state)`` is restored
exactly; so is every transform in its stack that has the same two methods (episode constants such
as P_0 and its latent, random generators of point-cloud sampling). An env without them resumes
statistically: it starts from fresh resets, and :func:`restore_env_state` says so.
"""

from __future__ import annotations

import logging

from torchrl.envs import EnvBase, TransformedEnv
from torchrl.envs.transforms import Compose, Transform

logger = logging.getLogger(__name__)


def base_env(env: EnvBase) -> EnvBase:
    """The innermost env under any TransformedEnv layers."""
    while isinstance(env, TransformedEnv):
        env = env.base_env
    return env


def transforms_of(env: EnvBase) -> list[Transform]:
    """Every transform of ``env``'s stack, innermost layer first, Composes flattened."""

    def flat(t: Transform) -> list[Transform]:
        return [x for child in t for x in flat(child)] if isinstance(t, Compose) else [t]

    layers = []
    while isinstance(env, TransformedEnv):
        layers.append(flat(env.transform))
        env = env.base_env
    return [t for layer in reversed(layers) for t in layer]


def _has_protocol(obj) -> bool:
    # looked up on the class: a batched env (SerialEnv, ParallelEnv) forwards unknown attributes to
    # its sub-envs, and one state applied to all of them would be wrong
    return callable(getattr(type(obj), "get_env_state", None)) and callable(getattr(type(obj), "set_env_state", None))


def get_env_state(env: EnvBase) -> dict | None:
    """The state of ``env`` and of its stateful transforms; None where the base env has no protocol."""
    base = base_env(env)
    if not _has_protocol(base):
        return None
    return {"env": base.get_env_state(),
            "transforms": [t.get_env_state() if _has_protocol(t) else None for t in transforms_of(env)]}


def restore_env_state(env: EnvBase, state: dict | None) -> bool:
    """Restore :func:`get_env_state`'s output; returns whether the env was restored exactly."""
    if state is None:
        logger.warning("%s has no get_env_state: the resumed run starts from fresh resets (statistically "
                       "equivalent, not bit for bit)", type(base_env(env)).__name__)  # fmt: skip
        return False
    base_env(env).set_env_state(state["env"])
    transforms = transforms_of(env)
    if len(transforms) != len(state["transforms"]):
        raise ValueError(f"the saved env had {len(state['transforms'])} transforms, this one {len(transforms)}")
    for t, s in zip(transforms, state["transforms"]):
        if s is not None:
            t.set_env_state(s)
    return True
