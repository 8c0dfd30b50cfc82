"""algorithms.SAC: torchrl's SACLoss on DexGraspEnv through the runner: the right target entropy, exact
resume with the replay buffer, a policy that rebuilds from its spec."""

import torch
from tensordict import TensorDict
from torchrl.envs import TransformedEnv
from torchrl.objectives import SACLoss

from torchrl_dexgrasp.algorithms.sac import SACConfig
from torchrl_dexgrasp.envs import DexGraspEnv, state_observation
from torchrl_dexgrasp.modules.mlp import make_sac_actor_qvalue
from torchrl_dexgrasp.modules.specs import load_policy
from torchrl_dexgrasp.objects.builtin import builtin_task
from torchrl_dexgrasp.runners import CheckpointConfig, CollectorConfig
from torchrl_dexgrasp.stages.sac import SACModelConfig, train_sac

CFG = SACConfig(batch_size=16, buffer_size=1000, updates_per_batch=2, init_random_frames=32)


def _env():
    return TransformedEnv(DexGraspEnv([builtin_task("box", 0.06)], num_envs=8, seed=0, nthread=1, episode_length=10),
                          state_observation())  # fmt: skip


def _run(out, frames, **kw):
    return train_sac(_env, out, collector=CollectorConfig(frames, 2), sac=CFG, model=SACModelConfig(hidden=(32,)),
                     checkpoint=CheckpointConfig(100), progress=False, **kw)  # fmt: skip


def test_target_entropy_is_minus_the_action_dimension():
    """A batched env's action_spec ([N, 24]) makes torchrl's SACLoss aim at -24 N; our actor carries the
    unbatched spec, so the stock loss gets -24 without being told."""
    env = _env()
    actor, qvalue = make_sac_actor_qvalue(218, 24, hidden=(8,))
    assert float(SACLoss(actor, qvalue).target_entropy) == -24.0
    assert float(SACLoss(actor, qvalue, action_spec=env.action_spec).target_entropy) == -24.0 * 8  # the pitfall
    assert float(SACLoss(actor, qvalue, action_spec=env.action_spec_unbatched).target_entropy) == -24.0


def test_sac_trains_resumes_exactly_and_loads(tmp_path):
    whole = _run(tmp_path / "whole", 8 * 2 * 6)
    assert whole.metrics["train/buffer"] == 96 and "train/loss_qvalue" in whole.metrics
    _run(tmp_path / "split", 8 * 2 * 3)
    torch.manual_seed(99)
    resumed = _run(tmp_path / "split", 8 * 2 * 6, resume=True)  # the buffer and the random warm-up resume
    for name in ("actor", "qvalue"):
        a, b = whole.algorithm.modules[name].state_dict(), resumed.algorithm.modules[name].state_dict()
        for k in a:
            assert torch.equal(a[k], b[k]), (name, k)
    loaded = load_policy(tmp_path / "whole")
    assert sorted(loaded.modules) == ["actor", "qvalue"]
    td = TensorDict({"observation": torch.zeros(2, 218)}, [2])
    assert loaded.actor(td)["action"].abs().max() <= 1.0
