"""Train and eval mode of the policies (``nn.Module.training``): whatever acts runs in eval mode."""

from __future__ import annotations

import contextlib

import torch


class Modes:
    """The modes of every submodule of ``policies`` (the modules among them; plain callables such as the
    scripted grasp have none), as found: :meth:`eval` switches them all to eval mode, :meth:`restore`
    back to those modes (a frozen encoder kept in eval mode stays so)."""

    def __init__(self, *policies):
        self.modules = [m for p in policies if isinstance(p, torch.nn.Module) for m in p.modules()]
        self.modes = [m.training for m in self.modules]

    def eval(self) -> None:
        for m in self.modules:
            m.training = False

    def restore(self) -> None:
        for m, mode in zip(self.modules, self.modes):
            m.training = mode


@contextlib.contextmanager
def eval_mode(*policies):
    """``policies`` in eval mode inside the block, each submodule's own mode restored after it: a policy
    acts (collects, is evaluated) without dropout (transpn's Transformer has some) or batch statistics."""
    modes = Modes(*policies)
    modes.eval()
    try:
        yield
    finally:
        modes.restore()
