import json
import os
import subprocess
import sys
from pathlib import Path

import torch
from tensordict import TensorDict
from torchrl.envs import TransformedEnv
from torchrl.objectives import ClipPPOLoss

from torchrl_dexgrasp.envs import DexGraspEnv, state_observation
from torchrl_dexgrasp.modules.mlp import make_actor_critic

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
           "total_frames=256", "model.hidden=[32,32]", "logger.backend=csv"]  # fmt: skip
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads((run / "result.json").read_text())
    assert result["final"]["frames"] == 256 and result["preset"] == "cpu"
    state = torch.load(run / "checkpoint.pt", weights_only=False)
    assert {"actor", "critic", "optim", "lr", "config", "frames"} <= set(state)
