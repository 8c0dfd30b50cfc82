"""What every result file records: commit, versions, machine (see torchrl_dexgrasp.utils.logging); and
the benchmarks' timing helpers and their ``LABEL=PATH`` arguments."""

import json
import statistics
import time
from pathlib import Path

from torchrl_dexgrasp.utils.logging import run_metadata

__all__ = ["RESULTS", "BatchClock", "TimedBatch", "label_and_path", "median_seconds", "repo_path", "run_metadata",
           "write_result"]

RESULTS = Path(__file__).parent / "results"
ROOT = Path(__file__).resolve().parents[1]


class TimedBatch:
    """A ``mujoco.batch.Batch`` whose ``step`` calls are timed (``seconds``, summed); everything else
    passes through. Installed as ``env.physics.batch`` it separates the physics from the rest of a step."""

    def __init__(self, batch):
        self._batch, self.seconds = batch, 0.0

    def step(self, **kwargs):
        start = time.perf_counter()
        self._batch.step(**kwargs)
        self.seconds += time.perf_counter() - start

    def __getattr__(self, name):
        return getattr(self._batch, name)


def label_and_path(item: str, tool: str, what: str = "RUN") -> tuple[str, str]:
    """A ``LABEL=PATH`` argument split at its last ``=`` (a label may hold one, ``optim=fast``; a path
    seldom does); without a label, a one-line error that names ``tool``."""
    label, sep, path = item.rpartition("=")
    if not sep or not label or not path:
        raise SystemExit(f"{tool}: {item!r} is not LABEL={what}")
    return label, path


def repo_path(path: Path) -> str:
    """``path`` relative to the repository where it lies inside it (no absolute paths in results)."""
    try:
        return path.resolve().relative_to(ROOT).as_posix()
    except ValueError:
        return path.as_posix()


def write_result(name: str, out: dict) -> Path:
    """Write ``out`` to ``results/<name>.json`` and say so."""
    path = RESULTS / f"{name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2))
    print(f"wrote {path}")
    return path


class BatchClock:
    """A runner hook: ``times`` holds ``(wall time, frames)`` at the end of each batch."""

    def __init__(self):
        self.times = []

    def __call__(self, data, metrics):
        self.times.append((time.perf_counter(), data.numel()))


def median_seconds(fn, repeats: int) -> float:
    """The median wall time of ``repeats`` calls of ``fn``, after one warm-up call."""
    fn()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return statistics.median(out)
