import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import TransformedEnv
from torchrl.objectives import ClipPPOLoss

from torchrl_dexgrasp.envs import DexGraspEnv, state_observation
from torchrl_dexgrasp.modules.mlp import make_actor_critic
from torchrl_dexgrasp.objects.builtin import builtin_task
from torchrl_dexgrasp.sim.scene import SceneConfig
from torchrl_dexgrasp.stages.evaluate import evaluate
from torchrl_dexgrasp.stages.ppo import PPOConfig, checkpoint_scene, load_policy, train_ppo

ROOT = Path(__file__).resolve().parents[2]


def test_loss_keys_and_shapes():
    env = TransformedEnv(DexGraspEnv(num_envs=4, seed=0, nthread=1), state_observation())
    actor, critic = make_actor_critic(env.observation_spec["observation"].shape[-1], 24, hidden=(32, 32))
    with torch.no_grad():
        td = env.rollout(5, actor)
    assert td["action"].shape == (4, 5, 24) and td["action_log_prob"].shape == (4, 5)
    loss = ClipPPOLoss(actor, critic, entropy_bonus=False, critic_coeff=1.0)
    loss.make_value_estimator(gamma=0.96, lmbda=0.95)
    with torch.no_grad():
        loss.value_estimator(td)
    out = loss(td.reshape(-1))
    assert isinstance(out, TensorDict)
    for key in ("loss_objective", "loss_critic", "kl_approx"):
        assert out[key].shape == () and torch.isfinite(out[key])


def test_ppo_recipe_smoke(tmp_path):
    run = tmp_path / "run"
    env = {**os.environ, "WANDB_MODE": "offline"}
    cmd = [sys.executable, str(ROOT / "recipes" / "ppo.py"), f"hydra.run.dir={run}", "num_envs=8",
           "total_frames=256", "model.hidden=[32,32]", "logger.backend=csv", "eval.episodes_per_task=1"]  # fmt: skip
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads((run / "result.json").read_text())
    assert result["final"]["frames"] == 256 and result["preset"] == "cpu"
    assert result["eval"]["train"]["episodes"] == 1 and 0 <= result["eval"]["train"]["success_held"] <= 1
    state = torch.load(run / "checkpoint.pt", weights_only=False)
    keys = {"actor", "critic", "optim", "schedule", "config", "frames", "env_state", "carrier", "torch_rng", "scene"}
    assert keys <= set(state)
    assert state["actor"]["module.0.module.0.count"] == 256  # the observation statistics travel with the weights


def _tiny(total_frames: int) -> PPOConfig:
    return PPOConfig(total_frames=total_frames, rollout_steps=4, epochs=2, minibatches=2, hidden=(16, 16),
                     checkpoint_every=100)  # fmt: skip


def _env():
    return TransformedEnv(DexGraspEnv([builtin_task("box", 0.06)], num_envs=8, seed=0, nthread=1,
                                      episode_length=10), state_observation())  # fmt: skip


def test_resume_reaches_the_same_result(tmp_path):
    """Six updates in one go == three updates, a new process state, then three more resumed."""
    whole = train_ppo(_env, _tiny(8 * 4 * 6), tmp_path / "whole", progress=False)
    train_ppo(_env, _tiny(8 * 4 * 3), tmp_path / "split", progress=False)  # "killed" after its checkpoint
    torch.manual_seed(1234)  # whatever happened in between must not matter
    resumed = train_ppo(_env, _tiny(8 * 4 * 6), tmp_path / "split", progress=False, resume=True)
    for a, b in ((whole.actor, resumed.actor), (whole.critic, resumed.critic)):
        sa, sb = a.state_dict(), b.state_dict()
        assert sa.keys() == sb.keys()
        for k in sa:
            assert torch.equal(sa[k], sb[k]), k
    for key in ("frames", "updates", "train/reward", "train/kl", "train/lr"):
        assert whole.metrics[key] == resumed.metrics[key], key


def test_checkpoint_records_the_scene(tmp_path, caplog):
    """A policy trained with other scene constants is evaluated (and resumed) in that scene."""
    slow = SceneConfig(root_force=300.0)

    def env():
        return TransformedEnv(DexGraspEnv([builtin_task("box", 0.06)], num_envs=8, seed=0, nthread=1,
                                          episode_length=10, scene_config=slow), state_observation())  # fmt: skip

    train_ppo(env, _tiny(8 * 4), tmp_path / "slow", progress=False)
    assert checkpoint_scene(tmp_path / "slow") == slow
    assert checkpoint_scene(tmp_path / "slow" / "checkpoint.pt").root_force == 300.0
    with caplog.at_level("WARNING"):
        train_ppo(_env, _tiny(8 * 4 * 2), tmp_path / "slow", progress=False, resume=True)
    assert "root_force" in caplog.text  # resuming in the default scene says what differs


def test_recipe_rejects_unknown_scene_settings(tmp_path):
    cmd = [sys.executable, str(ROOT / "recipes" / "ppo.py"), f"hydra.run.dir={tmp_path}", "num_envs=8",
           "total_frames=256", "+env.scene.root_forc=300"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode != 0 and "unknown scene setting(s) ['root_forc']" in proc.stderr


def test_resume_without_checkpoint_says_so(tmp_path):
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        train_ppo(_env, _tiny(64), tmp_path / "none", progress=False, resume=True)


@pytest.mark.parametrize("field, value, match", [
    ("kl", "exact", "kl must be"), ("precision", "fp16", "precision must be"), ("minibatches", 0, "minibatches"),
    ("desired_kl", 0.0, "desired_kl"), ("gamma", 1.5, "gamma"), ("device", "gpu0", "device"),
])  # fmt: skip
def test_config_rejects_bad_values(field, value, match):
    with pytest.raises(ValueError, match=match):
        PPOConfig(**{field: value})


def _env_on(device: str):
    return lambda: TransformedEnv(DexGraspEnv([builtin_task("box", 0.06)], num_envs=8, seed=0, nthread=1,
                                              episode_length=10, device=device), state_observation())  # fmt: skip


def test_learner_on_another_device_than_the_env(tmp_path):
    """An env on "cpu:0" (a torch device distinct from the learner's "cpu", no GPU needed) takes the
    collector's cross-device path: policy and storage on the learner's device, actions cast back.
    It trains bit for bit as the same-device path, so the collector acts with the live weights."""
    same = train_ppo(_env_on("cpu"), _tiny(8 * 4 * 3), tmp_path / "same", progress=False)
    cross = train_ppo(_env_on("cpu:0"), _tiny(8 * 4 * 3), tmp_path / "cross", progress=False)
    for a, b in ((same.actor, cross.actor), (same.critic, cross.critic)):
        for (k, va), vb in zip(a.state_dict().items(), b.state_dict().values()):
            assert torch.equal(va, vb), k
    assert same.metrics["train/reward"] == cross.metrics["train/reward"]


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the message of a machine without CUDA")
def test_cuda_learner_without_cuda_says_so(tmp_path):
    with pytest.raises(ValueError, match="sees no CUDA device"):
        train_ppo(_env, PPOConfig(total_frames=64, device="cuda"), tmp_path / "a", progress=False)
    cmd = [sys.executable, str(ROOT / "recipes" / "ppo.py"), f"hydra.run.dir={tmp_path / 'b'}", "device=cuda"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode != 0 and "ppo: device 'cuda': this torch" in proc.stderr
    assert "Traceback" not in proc.stderr and not (tmp_path / "b" / "checkpoint.pt").exists()


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_learner_trains_resumes_and_loads_on_cpu(tmp_path):
    """GPU learner, CPU physics: the run trains on the GPU, resumes there, its checkpoint loads on
    CPU, and the GPU actor evaluates directly."""
    cfg = dataclasses.replace(_tiny(8 * 4 * 4), device="cuda")
    whole = train_ppo(_env, cfg, tmp_path / "whole", progress=False)
    assert next(whole.actor.parameters()).device.type == "cuda"
    train_ppo(_env, dataclasses.replace(cfg, total_frames=8 * 4 * 2), tmp_path / "split", progress=False)
    resumed = train_ppo(_env, cfg, tmp_path / "split", progress=False, resume=True)
    assert resumed.metrics["frames"] == whole.metrics["frames"]
    for (k, va), vb in zip(whole.actor.state_dict().items(), resumed.actor.state_dict().values()):
        assert torch.allclose(va, vb, atol=1e-5), k  # CUDA kernels need not be bitwise reproducible
    actor, _, loaded = load_policy(tmp_path / "whole")
    assert loaded.device == "cuda" and next(actor.parameters()).device.type == "cpu"
    res = evaluate(whole.actor, [builtin_task("box", 0.06)], episodes_per_task=2, progress=False)
    assert res.summary()["train"]["episodes"] == 2
