"""recipes/pipeline.py: the four stages chained (each feeding the next), a second call skips what is
done, a started stage resumes, and a later stage refuses to start without the earlier ones."""

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _pipeline(*args, cache):
    env = {**os.environ, "TORCHRL_DEXGRASP_CACHE": str(cache), "WANDB_MODE": "offline"}
    return subprocess.run([sys.executable, str(ROOT / "recipes" / "pipeline.py"), *args], env=env,
                          capture_output=True, text=True, timeout=600)  # fmt: skip


def test_the_pipeline_chains_every_stage_and_goes_on_where_it_stopped(tmp_path):
    out, cache = tmp_path / "pipe", tmp_path / "cache"
    proc = _pipeline("--out", str(out), "--smoke", "--set", "all:logger.backend=csv", cache=cache)
    assert proc.returncode == 0, proc.stderr[-3000:]
    for stage in ("autoencoder", "curriculum", "igsl", "vision"):
        assert (out / stage / "result.json").exists(), stage
    curriculum = json.loads((out / "curriculum" / "result.json").read_text())
    assert curriculum["config"]["env"]["latent"] == str(out / "autoencoder" / "encoder.pt")  # fed by stage 1
    igsl = json.loads((out / "igsl" / "result.json").read_text())
    assert igsl["start"] == str(out / "curriculum")
    vision = json.loads((out / "vision" / "result.json").read_text())
    assert vision["teachers"] == str(out / "igsl") and "specialists" in vision["teachers_are"]
    record = json.loads((out / "pipeline.json").read_text())
    assert all(r["returncode"] == 0 for s in record["stages"].values() for r in s["runs"])
    assert not any(str(ROOT) in arg for s in record["stages"].values() for r in s["runs"] for arg in r["command"])

    again = _pipeline("--out", str(out), "--smoke", "--dry-run", cache=cache)
    assert again.returncode == 0 and again.stdout.count("done") == 4, again.stdout
    (out / "vision" / "result.json").unlink()  # as if killed after a checkpoint
    again = _pipeline("--out", str(out), "--smoke", "--dry-run", cache=cache)
    line = [x for x in again.stdout.splitlines() if x.startswith("[pipeline] vision")][0]
    assert "resuming" in line and line.endswith("resume=true")

    proc = _pipeline("--out", str(tmp_path / "empty"), "--stages", "igsl", cache=cache)
    assert proc.returncode != 0 and "needs the autoencoder stage finished" in proc.stderr.strip().splitlines()[-1]
