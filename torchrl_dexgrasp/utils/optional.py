"""Optional dependencies (the ``distributed`` and ``warp`` extras): whether they import, in one line."""

from __future__ import annotations

import importlib
from collections.abc import Sequence


def missing(modules: Sequence[str], package: str, extra: str) -> str | None:
    """None where every module of ``modules`` imports, else why not and how to install it (one line)."""
    for name in modules:
        try:
            importlib.import_module(name)
        except ImportError as err:
            return f"{package} is not installed ({err}); pip install 'torchrl-dexgrasp[{extra}]'"
    return None
