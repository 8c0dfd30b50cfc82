"""The iGSL loop: specialists per GeoCluster, distilled into the next generalist, repeated until the gain
is under min_gain; every iteration recorded; a killed loop resumes to the same generalist."""

import json

import numpy as np
import torch
from torchrl.envs import TransformedEnv

from torchrl_dexgrasp.algorithms import DistillConfig
from torchrl_dexgrasp.curriculum import build_bank
from torchrl_dexgrasp.envs import DexGraspEnv
from torchrl_dexgrasp.modules.pointnet import PointNetEncoder
from torchrl_dexgrasp.modules.specs import build_observation, latent_state_observation, mlp_policy_spec
from torchrl_dexgrasp.objects.builtin import builtin_task
from torchrl_dexgrasp.runners import CheckpointConfig
from torchrl_dexgrasp.stages.igsl import IGSLConfig, igsl_loop

TASKS = [builtin_task("box", 0.06), builtin_task("sphere", 0.08)]


def _setup(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCHRL_DEXGRASP_CACHE", str(tmp_path / "cache"))
    torch.manual_seed(0)
    encoder = PointNetEncoder()
    stack = latent_state_observation(encoder)

    def env():
        return TransformedEnv(DexGraspEnv(TASKS, num_envs=4, seed=0, nthread=1, episode_length=5),
                              build_observation(stack))  # fmt: skip

    bank = build_bank(TASKS, encoder, 8, seed=0, progress=False)
    spec = mlp_policy_spec(218 + 65, 24, hidden=(16,), observation=stack)
    return env, bank, spec


def _loop(tmp_path, env, bank, spec, resume=False):
    torch.manual_seed(1)
    m = spec.build()
    scores = iter([0.0, 0.1, 0.101])
    cfg = IGSLConfig(clusters=2, specialist_frames=16, distill_frames=8, rollout_steps=2, max_iterations=4,
                     min_gain=0.005)  # fmt: skip
    return igsl_loop(env, tmp_path / "loop", actor=m["actor"], critic=m["critic"], spec=spec, bank=bank,
                     score=lambda policy: next(scores), config=cfg, distill=DistillConfig(buffer_steps=4, epochs=1),
                     checkpoint=CheckpointConfig(1), resume=resume, progress=False)  # fmt: skip


def test_the_loop_stops_when_the_gain_is_small_and_records_every_iteration(tmp_path, monkeypatch):
    env, bank, spec = _setup(tmp_path, monkeypatch)
    record = _loop(tmp_path, env, bank, spec)
    assert [it["iteration"] for it in record["iterations"]] == [0, 1]  # +0.1, then +0.001 < 0.005: stop
    assert np.isclose(record["iterations"][1]["gain"], 0.001) and sum(record["cluster_sizes"]) == len(bank)
    for i in (0, 1):
        for k in (0, 1):
            assert (tmp_path / "loop" / f"iter_{i}" / "specialists" / f"specialist_{k}" / "policy.pt").exists()
        assert (tmp_path / "loop" / f"iter_{i}" / "distill" / "policy.pt").exists()
    saved = json.loads((tmp_path / "loop" / "igsl.json").read_text())
    assert [it["score"] for it in saved["iterations"]] == [0.1, 0.101]
    again = _loop(tmp_path, env, bank, spec, resume=True)  # every run finished: all read back
    for (k, a), b in zip(record["final"]["actor"].state_dict().items(), again["final"]["actor"].state_dict().values()):
        assert torch.equal(a, b), k
