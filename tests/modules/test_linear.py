"""oneDNN's linear layers (optim.linear): the same layer to float rounding, switched in place, falling
back where oneDNN would not compute the same thing, and chosen by optim.linear=auto as documented."""

from __future__ import annotations

import copy

import pytest
import torch
from torch import nn
from torch.nn import functional as F

from torchrl_dexgrasp.algorithms.ppo import PPO
from torchrl_dexgrasp.configs.algorithms import PPOLossConfig, PPOOptimConfig
from torchrl_dexgrasp.modules.linear import (
    MIN_ROWS,
    MIN_WIDTH,
    OneDNNLinear,
    auto_linear_backend,
    onednn_linear,
    onednn_missing,
    resolve_linear_backend,
    use_linear_backend,
)
from torchrl_dexgrasp.modules.mlp import make_actor_critic

needs_onednn = pytest.mark.skipif(onednn_missing() is not None, reason=str(onednn_missing()))


def _pair(bias: bool = True):
    torch.manual_seed(0)
    ref = nn.Sequential(nn.Linear(20, 32, bias=bias), nn.ELU(), nn.Linear(32, 5, bias=bias))
    fast = copy.deepcopy(ref)
    assert use_linear_backend(fast, "onednn", min_width=1) == 2
    return ref, fast


def _grads(net, x):
    x = x.detach().clone().requires_grad_()
    out = net(x)
    out.square().sum().backward()
    return out.detach(), x.grad, [p.grad for p in net.parameters()]


@needs_onednn
@pytest.mark.parametrize("bias", [True, False])
def test_onednn_layers_compute_the_same_forward_and_gradients_to_rounding(bias):
    ref, fast = _pair(bias)
    assert all(type(m) is OneDNNLinear for m in fast if isinstance(m, nn.Linear))
    x = torch.randn(MIN_ROWS // 4, 4, 20)  # leading dims are flattened into the product's rows and restored
    (y0, gx0, gp0), (y1, gx1, gp1) = _grads(ref, x), _grads(fast, x)
    assert y1.shape == (MIN_ROWS // 4, 4, 5) and y1.dtype == torch.float32
    torch.testing.assert_close(y1, y0, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(gx1, gx0, rtol=1e-5, atol=1e-5)
    for a, b in zip(gp1, gp0):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)


@needs_onednn
def test_the_op_passes_torch_library_checks():
    args = (torch.randn(4, 3), torch.randn(5, 3, requires_grad=True), torch.randn(5, requires_grad=True))
    torch.library.opcheck(onednn_linear, args)
    torch.library.opcheck(onednn_linear, (torch.randn(3, 4).t(), torch.randn(5, 3), None))  # a transposed view


def test_switching_keeps_parameters_and_state_dict_and_switches_back():
    ref, fast = _pair()
    assert list(fast.state_dict()) == list(ref.state_dict())
    assert all(torch.equal(a, b) for a, b in zip(fast.state_dict().values(), ref.state_dict().values()))
    assert use_linear_backend([fast], "aten") == 0
    assert all(type(m) is nn.Linear for m in fast if isinstance(m, nn.Linear))
    with pytest.raises(ValueError, match="backend must be 'aten' or 'onednn', got 'auto'"):
        use_linear_backend(fast, "auto")


def test_only_layers_at_least_min_width_wide_in_and_out_go_to_onednn():
    actor, critic = make_actor_critic(218, 24, hidden=(256, 256, 128))
    assert use_linear_backend((actor, critic), "onednn") == 6  # 3 hidden layers each; the heads stay torch's
    heads = [m for m in (*actor.modules(), *critic.modules()) if type(m) is nn.Linear]
    assert sorted(m.out_features for m in heads) == [1, 24]  # the value and the action's mean
    assert all(min(m.in_features, m.out_features) < MIN_WIDTH for m in heads)


@needs_onednn
def test_a_batch_of_fewer_than_min_rows_runs_torchs_product(monkeypatch):
    import torchrl_dexgrasp.modules.linear as linear

    calls = []
    monkeypatch.setattr(linear, "onednn_linear", lambda *args: calls.append(args[0].shape) or F.linear(*args))
    _, fast = _pair()
    fast(torch.randn(MIN_ROWS - 1, 20))
    assert calls == []
    fast(torch.randn(MIN_ROWS // 2, 2, 20))
    assert calls == [(MIN_ROWS, 20), (MIN_ROWS, 32)]


@needs_onednn
def test_falls_back_to_torch_where_onednn_would_differ(monkeypatch):
    import torchrl_dexgrasp.modules.linear as linear

    calls = []
    monkeypatch.setattr(linear, "onednn_linear", lambda *args: calls.append(1) or F.linear(*args))
    ref, fast = _pair()
    x = torch.randn(MIN_ROWS, 20)  # enough rows for oneDNN
    fast(x)
    assert len(calls) == 2  # the control: both layers through oneDNN
    calls.clear()
    with torch.autocast("cpu", dtype=torch.bfloat16):  # bf16 is autocast's: the layer is nn.Linear's
        assert fast(x).dtype == torch.bfloat16
    assert fast.double()(x.double()).dtype == torch.float64
    fast.float()
    xs = torch.randn(3, MIN_ROWS, 20)
    torch.testing.assert_close(torch.func.vmap(fast)(xs), ref(xs))  # inside a functorch transform
    assert calls == []


@needs_onednn
def test_a_compiled_onednn_mlp_matches_eager_torch():
    ref, fast = _pair()
    x = torch.randn(MIN_ROWS, 20)
    (y0, gx0, gp0) = _grads(ref, x)
    (y1, gx1, gp1) = _grads(torch.compile(fast), x)
    torch.testing.assert_close(y1, y0, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(gx1, gx0, rtol=1e-5, atol=1e-5)
    for a, b in zip(gp1, gp0):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)


def test_auto_takes_onednn_only_on_amd_with_avx512():
    if onednn_missing() is None:
        assert auto_linear_backend("AuthenticAMD", ["avx2", "avx512f", "fma"]) == "onednn"
    assert auto_linear_backend("AuthenticAMD", ["avx2", "fma"]) == "aten"
    assert auto_linear_backend("GenuineIntel", ["amx_bf16", "avx2", "avx512f"]) == "aten"
    assert resolve_linear_backend("onednn", "cuda") == "aten" and resolve_linear_backend("auto", "cuda") == "aten"
    with pytest.raises(ValueError, match="optim.linear must be 'aten', 'onednn' or 'auto', got 'mkl'"):
        PPOOptimConfig(linear="mkl")


@needs_onednn
def test_ppo_with_onednn_switches_the_shared_actor_and_updates_as_aten_does():
    from tests.algorithms.test_ppo import _random_batch

    # one layer oneDNN takes in each net, and minibatches of MIN_ROWS samples
    actor, critic, data = _random_batch(n=MIN_ROWS // 4, t=8, d=MIN_WIDTH, hidden=(MIN_WIDTH,))
    algos = [PPO(*copy.deepcopy((actor, critic)), PPOLossConfig(epochs=2, minibatches=2), PPOOptimConfig(linear=k))
             for k in ("aten", "onednn")]  # fmt: skip
    assert [a.linear for a in algos] == ["aten", "onednn"]
    assert any(type(m) is OneDNNLinear for m in algos[1].actor.modules())  # the collector's policy too
    assert not any(type(m) is OneDNNLinear for m in algos[0].critic.modules())
    out = []
    for algo in algos:
        torch.manual_seed(1)
        out.append(algo.update(data.clone()))
    assert out[1]["train/onednn"] == 1.0 and out[0]["train/onednn"] == 0.0
    assert all(out[0][k] == pytest.approx(out[1][k], rel=1e-3, abs=1e-5) for k in out[0] if k != "train/onednn")
    for x, y in zip(*[[*a.actor.state_dict().values(), *a.critic.state_dict().values()] for a in algos]):
        torch.testing.assert_close(x, y, rtol=1e-4, atol=1e-5)


def test_make_actor_critic_is_unchanged_by_default():
    actor, critic = make_actor_critic(12, 3, hidden=(16,))
    algo = PPO(actor, critic)
    assert algo.linear == "aten" and not any(type(m) is OneDNNLinear for m in actor.modules())


@needs_onednn
def test_distillation_switches_the_student_not_its_teachers():
    from tests.algorithms.test_distillation import _teachers, route_by_task
    from torchrl_dexgrasp.algorithms.distillation import Distillation
    from torchrl_dexgrasp.configs.algorithms import DistillConfig

    actor, critic = make_actor_critic(218, 24, hidden=(MIN_WIDTH,))
    teachers, nets = _teachers()
    algo = Distillation(actor, critic, teachers, route_by_task, DistillConfig(linear="onednn"))
    assert algo.linear == "onednn"
    assert sum(type(m) is OneDNNLinear for m in (*actor.modules(), *critic.modules())) == 2  # 218 -> 128, not the heads
    assert not any(type(m) is OneDNNLinear for net in nets for m in net.modules())
    with pytest.raises(ValueError, match="distill.linear must be 'aten', 'onednn' or 'auto', got 'x'"):
        DistillConfig(linear="x")
