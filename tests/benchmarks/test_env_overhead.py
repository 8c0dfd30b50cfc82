"""benchmarks/env_overhead.py: the paired measurement compares like with like and notices when not."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))
import env_overhead  # noqa: E402

from torchrl_dexgrasp.envs import DexGraspEnv  # noqa: E402


def test_paired_envs_match_and_their_time_splits_into_physics_and_overhead():
    envs = {name: env_overhead.make_env(DexGraspEnv, 3, 0, "paper") for name in "ab"}
    m = env_overhead.measure(envs, steps=3, blocks=2, seed=0)
    assert m["mismatched_blocks"] == 0
    for row in m["rows"].values():
        assert len(row["total_ms"]) == 2
        for total, own in zip(row["total_ms"], row["overhead_ms"]):
            assert 0 < own < total  # the physics took some of the step, not all of it


def test_envs_that_step_differently_are_reported():
    envs = {name: env_overhead.make_env(DexGraspEnv, 3, seed, "paper") for name, seed in (("a", 0), ("b", 1))}
    assert env_overhead.measure(envs, steps=2, blocks=3, seed=0)["mismatched_blocks"] == 3


def test_an_env_of_another_commit_loads_from_git():
    try:
        subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    import torchrl_dexgrasp.sim.physics as tree_physics

    cls = env_overhead.env_class_at("HEAD")
    assert cls is not DexGraspEnv and sys.modules["torchrl_dexgrasp.sim.physics"] is tree_physics  # the tree's kept
    env = env_overhead.make_env(cls, 2, 0, "reference_lifted")
    assert type(env.physics).__module__ == "torchrl_dexgrasp.sim.physics@HEAD"  # that commit's physics too
    assert env.reset()["robot", "joint_pos"].shape == (2, 22)
