"""Files written so that a kill never leaves half of one: a temporary file beside the target, renamed
over it. No torch here: the pipeline recipe, which imports nothing heavy, writes its record this way."""

from __future__ import annotations

import json
import os
from pathlib import Path


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_temps(path: str | Path) -> list[Path]:
    """Delete the ``<path>.<pid>.tmp`` files that saves killed mid-write left (those of live
    processes are kept); returns what was removed."""
    path = Path(path)
    removed = []
    for tmp in path.parent.glob(f"{path.name}.*.tmp"):
        pid = tmp.name[len(path.name) + 1:-len(".tmp")]
        if pid.isdigit() and int(pid) != os.getpid() and not _alive(int(pid)):
            tmp.unlink(missing_ok=True)
            removed.append(tmp)
    return removed


def write_atomically(path: str | Path, write) -> None:
    """``write(tmp)`` to a temporary file beside ``path``, then rename it over ``path`` (a kill leaves
    the old file or the new one, never half of one); temporary files of earlier killed writes are removed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temps(path)
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    try:
        write(tmp)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, path)


def atomic_write_json(obj, path: str | Path) -> None:
    """``obj`` as indented JSON at ``path``, written as :func:`write_atomically` does: for the records a
    resumed run or a later stage reads back (``igsl.json``, ``metrics.json``, ``result.json``)."""
    text = json.dumps(obj, indent=2)  # before the file is touched: an unserialisable record changes nothing
    write_atomically(path, lambda tmp: Path(tmp).write_text(text))


def atomic_savez(path: str | Path, **arrays) -> None:
    """``np.savez(path, **arrays)`` written as :func:`write_atomically` does: for the caches (task sets,
    task banks, convex decompositions) that a later run loads instead of rebuilding."""
    import numpy as np

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:  # a file handle: np.savez would append ".npz" to a path
            np.savez(f, **arrays)

    write_atomically(path, write)
