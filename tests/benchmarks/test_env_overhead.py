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
    envs = {"a": env_overhead.make_env(DexGraspEnv, 3, 0), "b": env_overhead.make_env(DexGraspEnv, 3, 0)}
    m = env_overhead.measure(envs, steps=3, blocks=2, seed=0)
    assert m["mismatched_blocks"] == 0
    for row in m["rows"].values():
        assert len(row["total_ms"]) == 2
        for total, own in zip(row["total_ms"], row["overhead_ms"]):
            assert 0 < own < total  # the physics took some of the step, not all of it


def test_envs_that_step_differently_are_reported():
    envs = {"a": env_overhead.make_env(DexGraspEnv, 3, 0), "b": env_overhead.make_env(DexGraspEnv, 3, 1)}
    assert env_overhead.measure(envs, steps=2, blocks=3, seed=0)["mismatched_blocks"] == 3


def test_an_env_of_another_commit_loads_from_git():
    try:
        subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    grasp = env_overhead._module_at("HEAD", "torchrl_dexgrasp/envs/grasp.py", "_grasp_at_head_test")
    physics = env_overhead._module_at("HEAD", "torchrl_dexgrasp/sim/physics.py", "_physics_at_head_test")
    env = env_overhead.make_env(grasp.DexGraspEnv, 2, 0, physics.BatchedPhysics.step)
    assert env.reset()["robot", "joint_pos"].shape == (2, 22)
