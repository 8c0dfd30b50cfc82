"""The torchrl internals the runner relies on (runners/_torchrl.py): fails loudly if torchrl changes them."""

import torch
from torchrl.collectors import Collector
from torchrl.envs import TransformedEnv

from torchrl_dexgrasp.envs import DexGraspEnv, state_observation
from torchrl_dexgrasp.modules.mlp import make_actor_critic
from torchrl_dexgrasp.runners import _torchrl


def _collector(policy_device=None):
    env = TransformedEnv(DexGraspEnv(num_envs=2, seed=0, nthread=1), state_observation())
    actor, _ = make_actor_critic(218, 24, hidden=(8,))
    kw = {} if policy_device is None else {"policy_device": policy_device, "env_device": "cpu"}
    return Collector(env, actor, frames_per_batch=4, total_frames=8, auto_register_policy_transforms=False, **kw)


def test_collector_keeps_its_pending_observation_where_we_read_it():
    col = _collector()
    assert hasattr(col, "_carrier"), "torchrl.Collector no longer has _carrier: update runners/_torchrl.py"
    saved = _torchrl.pending_observation(col)
    assert saved["observation"].shape == (2, 218)
    changed = saved.clone()
    changed["observation"] += 1.0
    _torchrl.restore_pending_observation(col, changed)
    assert torch.equal(col._carrier["observation"], saved["observation"] + 1.0)
    col.shutdown()


def test_policy_copy_is_detected():
    col = _collector()
    assert not _torchrl.holds_policy_copy(col)
    col.shutdown()
    col = _collector(policy_device="cpu:0")  # parameters on "cpu" != "cpu:0": torchrl copies the policy
    assert _torchrl.holds_policy_copy(col), "torchrl no longer exposes get_weights_fn: update runners/_torchrl.py"
    col.shutdown()
