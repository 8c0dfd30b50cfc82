import json
import os
import subprocess
import sys
from pathlib import Path

import torch

from torchrl_dexgrasp.modules.pointnet import load_encoder

ROOT = Path(__file__).resolve().parents[2]


def test_train_autoencoder_recipe_smoke(tmp_path):
    run = tmp_path / "run"
    env = {**os.environ, "TORCHRL_DEXGRASP_CACHE": str(tmp_path / "cache"), "WANDB_MODE": "offline"}
    cmd = [sys.executable, str(ROOT / "recipes" / "train_autoencoder.py"), f"hydra.run.dir={run}",
           "benchmark.preset=tiny", "data.num_samples=64", "data.points=128", "optim.steps=3", "optim.batch_size=4",
           "eval.every=3", "checkpoint.every=3", "logger.backend=csv"]  # fmt: skip
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads((run / "result.json").read_text())
    assert result["final"]["step"] == 3 and result["preset"] == "cpu"
    assert {"commit", "versions", "seed", "cpu_count"} <= set(result)
    for key in ("unseen_object/chamfer", "unseen_object/nn_category_acc", "unseen_category/chamfer"):
        assert key in result["final"]
    encoder = load_encoder(run / "encoder.pt")
    assert encoder(torch.zeros(1, 1024, 3)).shape == (1, 64)
    assert (run / "checkpoint.pt").is_file()
