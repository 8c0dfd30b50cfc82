"""What every result file records: commit, versions, machine."""

from __future__ import annotations

import importlib.metadata
import os
import platform
import subprocess


def run_metadata(seed: int, preset: str) -> dict:
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
        dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                                    text=True, check=True).stdout.strip())  # fmt: skip
    except (OSError, subprocess.CalledProcessError):
        commit, dirty = "unknown", None
    versions = {}
    for pkg in ("torch", "torchrl", "tensordict", "mujoco", "gymnasium-robotics", "numpy"):
        try:
            versions[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            versions[pkg] = None
    return {
        "commit": commit,
        "dirty": dirty,
        "versions": versions,
        "python": platform.python_version(),
        "cpu_count": os.cpu_count(),
        "cpu": platform.processor() or platform.machine(),
        "seed": seed,
        "preset": preset,
    }
