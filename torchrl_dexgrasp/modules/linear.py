"""Which library computes the networks' fp32 linear layers on a CPU: torch's default (``aten``: MKL's
sgemm in the x86 wheels) or oneDNN (``onednn``), the other GEMM library those wheels ship.

MKL picks its kernels by CPU vendor: on an AMD CPU with AVX-512 it runs its AVX2 path, and a
``[512, 256] x [256, 256]`` product there (the CPU preset's minibatch through a hidden layer) ran at
about half oneDNN's speed (docs/results.md, "oneDNN for the linear layers"). :func:`use_linear_backend`
switches the wide ``nn.Linear`` layers of a module to :class:`OneDNNLinear` (the same parameters and
state dict; forward and backward through oneDNN) or back, in place. The two round differently (float32
sums in another order, about 1e-7 relative), so the default stays ``aten``; ``optim.linear=auto``
(part of ``optim=fast``) takes oneDNN only where it was measured faster, see :func:`auto_linear_backend`,
and only for layers at least :data:`MIN_WIDTH` wide.

oneDNN runs on torch's OpenMP threads (``torch.set_num_threads`` applies). A layer falls back to
``nn.Linear``'s own forward where oneDNN would not be the same computation or cannot run: a non-CPU
or non-float32 tensor, under autocast (bf16 is autocast's job), inside a functorch transform (vmap,
grad: the stacked specialists and torchrl's vectorised value estimates); and for a batch of fewer
than :data:`MIN_ROWS` rows, where MKL's product is faster.
"""

from __future__ import annotations

import torch
from torch import nn

#: the values of ``optim.linear``
LINEAR_BACKENDS = ("aten", "onednn", "auto")
#: the narrowest layer (fewer inputs or outputs) that :func:`use_linear_backend` gives oneDNN: narrower
#: products ran slower through it (0.4-0.9x at widths 32-64, 1.6x at 128, 2x from 256, for 512 rows on
#: an AMD EPYC with AVX-512; docs/results.md), so the output heads (24 actions, 1 value) stay torch's
MIN_WIDTH = 128
#: the fewest rows (samples) a product needs to go through oneDNN; fewer run torch's (MKL's) product: at
#: 64 rows even a 128-wide layer ran 0.58x through oneDNN (the vision student's 16-sample minibatches)
MIN_ROWS = 256


def onednn_missing() -> str | None:
    """None where torch can run oneDNN's linear on this machine, else why not (one line)."""
    if not torch.backends.mkldnn.is_available():
        return "this torch build has no oneDNN (torch.backends.mkldnn.is_available() is False)"
    if not hasattr(torch.ops.mkldnn, "_linear_pointwise"):
        return "this torch build lacks torch.ops.mkldnn._linear_pointwise"
    return None


@torch.library.custom_op("torchrl_dexgrasp::onednn_linear", mutates_args=())
def onednn_linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
    """``x @ weight.T + bias`` through oneDNN: ``x [M, K]`` (any strides), ``weight [N, K]``, ``bias [N]``
    or None; ``[M, N]``. An opaque op to torch.compile (inductor runs it as an external call)."""
    return torch.ops.mkldnn._linear_pointwise(x, weight, bias, "none", [], "")


@onednn_linear.register_fake
def _(x, weight, bias):
    return x.new_empty(x.shape[0], weight.shape[0])


def _setup_context(ctx, inputs, output):
    x, weight, bias = inputs
    ctx.save_for_backward(x, weight)
    ctx.has_bias = bias is not None


def _backward(ctx, grad):
    x, weight = ctx.saved_tensors
    # both gradients are products of the same kind: transposed views, no copies (faster here than
    # making them contiguous)
    grad_x = onednn_linear(grad, weight.t(), None) if ctx.needs_input_grad[0] else None
    grad_w = onednn_linear(grad.t(), x.t(), None) if ctx.needs_input_grad[1] else None
    grad_b = grad.sum(0) if ctx.has_bias and ctx.needs_input_grad[2] else None
    return grad_x, grad_w, grad_b


onednn_linear.register_autograd(_backward, setup_context=_setup_context)


class OneDNNLinear(nn.Linear):
    """An ``nn.Linear`` whose float32 CPU forward and backward run through oneDNN (:func:`onednn_linear`);
    elsewhere (see the module's docstring) ``nn.Linear``'s own. Made by :func:`use_linear_backend`."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        w = self.weight
        if (x.dtype != torch.float32 or w.dtype != torch.float32 or x.device.type != "cpu"
                or w.device.type != "cpu" or torch.is_autocast_enabled("cpu")
                or torch._C._are_functorch_transforms_active()):  # fmt: skip
            return super().forward(x)
        rows = x.reshape(-1, x.shape[-1])
        if rows.shape[0] < MIN_ROWS:  # a small batch: MKL's product is the faster one
            return super().forward(x)
        return onednn_linear(rows, w, self.bias).reshape(*x.shape[:-1], w.shape[0])


def auto_linear_backend(vendor: str | None = None, cpu_flags: list[str] | None = None) -> str:
    """``optim.linear=auto``: ``"onednn"`` on an AMD CPU with AVX-512 (MKL's AVX2 path there; training
    measured 1.58x faster at the paper's sizes, 1.11x with the fast update at the CPU preset), ``"aten"``
    elsewhere (Intel: MKL's own CPUs; AMD without AVX-512: not measured) and where oneDNN cannot run."""
    if onednn_missing() is not None:
        return "aten"
    from torchrl_dexgrasp.utils.logging import cpu_info, cpu_vendor

    vendor = cpu_vendor() if vendor is None else vendor
    cpu_flags = cpu_info()[1] if cpu_flags is None else cpu_flags
    return "onednn" if vendor == "AuthenticAMD" and "avx512f" in cpu_flags else "aten"


def resolve_linear_backend(backend: str, device_type: str = "cpu") -> str:
    """``backend`` as the networks on ``device_type`` run it: ``"auto"`` resolved; ``"aten"`` off the CPU
    (oneDNN's layers would fall back there); ``"onednn"`` refused in one line where it cannot run."""
    if backend not in LINEAR_BACKENDS:
        raise ValueError(f"optim.linear must be one of {', '.join(LINEAR_BACKENDS)}, got {backend!r}")
    if device_type != "cpu":
        return "aten"
    if backend == "auto":
        return auto_linear_backend()
    if backend == "onednn" and (why := onednn_missing()) is not None:
        raise ValueError(f"linear=onednn (optim.linear, distill.linear): {why}; use linear=aten")
    return backend


def use_linear_backend(modules, backend: str, min_width: int = MIN_WIDTH) -> int:
    """Switch the ``nn.Linear`` layers inside ``modules`` (a module or an iterable of them) to ``backend``
    ("aten" or "onednn"; resolve "auto" first) in place: to oneDNN those at least ``min_width`` wide in
    and out (:data:`MIN_WIDTH`), the others to torch's; the number of layers oneDNN runs. Parameters,
    buffers and state-dict keys are unchanged."""
    if backend not in ("aten", "onednn"):
        raise ValueError(f"use_linear_backend: backend must be 'aten' or 'onednn', got {backend!r}")
    modules = [modules] if isinstance(modules, nn.Module) else list(modules)
    count = 0
    for module in modules:
        for layer in module.modules():
            if type(layer) in (nn.Linear, OneDNNLinear):
                wide = min(layer.in_features, layer.out_features) >= min_width
                layer.__class__ = OneDNNLinear if backend == "onednn" and wide else nn.Linear
                count += layer.__class__ is OneDNNLinear
    return count
