"""A transform whose output is fixed for an episode: computed at reset, carried by every step."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.envs.transforms import Transform


class EpisodeConstant(Transform):
    """Base of transforms that write one value per env per episode (P_0, its latent, ...).

    Subclasses implement :meth:`_compute` for the envs being reset and :attr:`value_shape`;
    this class keeps the values of the other envs across partial resets and copies them into
    every step.
    """

    value_shape: tuple[int, ...] = ()

    def __init__(self, in_keys, out_key):
        super().__init__(in_keys=list(in_keys), out_keys=[out_key])
        self._current: torch.Tensor | None = None

    def _compute(self, ids: torch.Tensor, tensordict_reset: TensorDictBase) -> torch.Tensor:
        """The values ``[len(ids), *value_shape]`` of envs ``ids`` after their reset."""
        raise NotImplementedError

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        n = tensordict_reset.batch_size[0]
        mask = tensordict.get("_reset", None) if tensordict is not None else None
        if self._current is None or self._current.shape[0] != n or mask is None:
            self._current = torch.zeros(n, *self.value_shape)
            ids = torch.arange(n)
        else:
            ids = mask.reshape(n).nonzero().squeeze(-1).cpu()
        if len(ids):
            self._current[ids] = self._compute(ids, tensordict_reset).to(self._current.dtype)
        tensordict_reset.set(self.out_keys[0], self._current.clone().to(tensordict_reset.device))
        return tensordict_reset

    def get_env_state(self) -> dict:
        """This transform's part of the env state (the current episodes' values), for exact resume
        (:mod:`torchrl_dexgrasp.runners.envstate`)."""
        return {"current": None if self._current is None else self._current.clone()}

    def set_env_state(self, state: dict) -> None:
        self._current = None if state["current"] is None else state["current"].clone()

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        if self._current is None:
            raise RuntimeError(f"{type(self).__name__}: reset the env before stepping it")
        next_tensordict.set(self.out_keys[0], self._current.clone().to(next_tensordict.device))
        return next_tensordict
