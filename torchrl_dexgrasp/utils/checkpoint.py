"""Checkpoint files that are safe to write and safe to read.

Writes are atomic (a kill mid-save never leaves a corrupt file) and clean up what a killed save left
behind. Everything is stored as tensors and plain Python types, so that :func:`safe_load` reads
with ``torch.load(weights_only=True)``, which never runs pickled code: numpy arrays and
tensordicts are encoded as tensors on the way in and rebuilt on the way out. A file that is not a
torch file, truncated, empty, or that holds pickled objects is refused in one line naming it.
"""

from __future__ import annotations

import zipfile
from collections import OrderedDict
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase

from torchrl_dexgrasp.utils.files import write_atomically

_NUMPY, _TENSORDICT = "__numpy__", "__tensordict__"


class CheckpointError(ValueError):
    """A checkpoint file that cannot be read; the message names the file and says why."""


def to_plain(obj, where: str = "checkpoint"):
    """``obj`` with numpy arrays and tensordicts encoded as tensors (and nothing else but plain types).

    Raises:
        TypeError: for any other object, naming where it sits (give it a ``state_dict`` of plain types).
    """
    if isinstance(obj, (torch.Tensor, torch.device, torch.dtype, bool, int, float, str, bytes)) or obj is None:
        return obj
    if isinstance(obj, OrderedDict):  # a state_dict: its type and attributes (``_metadata``) carry meaning
        out = OrderedDict((k, to_plain(v, f"{where}.{k}")) for k, v in obj.items())
        vars(out).update({k: to_plain(v, f"{where}.{k}") for k, v in vars(obj).items()})
        return out
    if isinstance(obj, dict):
        return {k: to_plain(v, f"{where}.{k}") for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(to_plain(v, f"{where}[{i}]") for i, v in enumerate(obj))
    if isinstance(obj, np.ndarray):
        if obj.dtype == object:
            raise TypeError(f"{where}: object arrays cannot be stored safely")
        return {_NUMPY: torch.from_numpy(np.array(obj, copy=True, order="C"))}
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, TensorDictBase):
        return {_TENSORDICT: obj.to_dict(), "batch_size": list(obj.batch_size)}
    if isinstance(obj, torch.Size):
        return list(obj)
    raise TypeError(f"{where}: a {type(obj).__name__} cannot be stored in a safe checkpoint; store its state as "
                    f"tensors and plain types")  # fmt: skip


def from_plain(obj):
    """Undo :func:`to_plain`."""
    if isinstance(obj, dict):
        if _NUMPY in obj and len(obj) == 1:
            return obj[_NUMPY].numpy().copy()
        if _TENSORDICT in obj and len(obj) == 2:
            return TensorDict(obj[_TENSORDICT], batch_size=obj["batch_size"])
        if not isinstance(obj, OrderedDict):
            return {k: from_plain(v) for k, v in obj.items()}
        out = OrderedDict((k, from_plain(v)) for k, v in obj.items())
        vars(out).update({k: from_plain(v) for k, v in vars(obj).items()})
        return out
    if isinstance(obj, (list, tuple)):
        return type(obj)(from_plain(v) for v in obj)
    return obj


def atomic_save(obj, path: str | Path) -> None:
    """Save ``obj`` (tensors, numpy arrays, tensordicts and plain types) to a temporary file beside
    ``path``, then rename it over ``path``; temporary files of earlier killed saves are removed."""
    write_atomically(path, lambda tmp: torch.save(to_plain(obj), tmp))


def safe_load(path: str | Path, *, allow_pickle: bool = False, map_location="cpu"):
    """The contents of a file written by :func:`atomic_save` (or any weights-only torch file).

    Args:
        path: the file.
        allow_pickle: also read files that hold pickled Python objects (checkpoints written before
            the safe format). Loading such a file can run arbitrary code: only for files you wrote.

    Raises:
        FileNotFoundError: no file at ``path``.
        CheckpointError: the file is empty, truncated, not a torch file, or holds pickled objects
            (without ``allow_pickle``).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    if path.stat().st_size == 0:
        raise CheckpointError(f"{path} is empty: not a checkpoint (a save killed before it began?)")
    if not zipfile.is_zipfile(path):
        raise CheckpointError(f"{path} is corrupt: not a torch file, or truncated")
    try:
        data = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:  # noqa: BLE001 (torch raises many types for one bad file)
        first = str(err).splitlines()[0] if str(err) else type(err).__name__
        if "weights only load failed" not in first.lower() or "unsupported" not in str(err).lower():
            raise CheckpointError(f"{path} is corrupt ({type(err).__name__}: {first[:200]})") from None
        if not allow_pickle:
            raise CheckpointError(f"{path} holds pickled Python objects, which can run code when loaded (a file "
                                  f"from before the safe format, or not ours); load it only if you wrote it "
                                  f"yourself, with allow_pickle") from None  # fmt: skip
        data = torch.load(path, map_location=map_location, weights_only=False)
    return from_plain(data)
