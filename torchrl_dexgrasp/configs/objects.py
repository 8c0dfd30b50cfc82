"""The objects' settings without trimesh, CoACD or MuJoCo: the splits, what an ``objects`` setting names, and how
real meshes become objects. :mod:`torchrl_dexgrasp.objects` re-exports them."""

from __future__ import annotations

import dataclasses
from pathlib import Path

#: The task splits of every benchmark.
SPLITS: tuple[str, ...] = ("train", "unseen_object", "unseen_category")


@dataclasses.dataclass
class MeshBuildConfig:
    """How real meshes become objects (recipe setting ``env.meshes``)."""

    coacd_threshold: float = 0.08  # CoACD concavity threshold (the reference's decomposition log)
    max_parts: int = 16  # at most this many convex parts per object (merged by CoACD)
    timeout_s: float = 300.0  # per mesh; a mesh that takes longer is skipped with that reason
    workers: int = 0  # processes (0: all CPUs)

    def __post_init__(self):
        if not self.coacd_threshold > 0 or self.max_parts < 1 or not self.timeout_s > 0 or self.workers < 0:
            raise ValueError("coacd_threshold and timeout_s must be > 0, max_parts >= 1, workers >= 0")


def is_unidexgrasp_root(root: str | Path) -> bool:
    """Whether ``root`` has the UniDexGrasp layout (a ``meshdatav3_scaled`` folder)."""
    return (Path(root) / "meshdatav3_scaled").is_dir()


def objects_kind(objects: str) -> str:
    """What an ``objects`` setting names: ``"builtin"``, ``"procedural"``, ``"unidexgrasp"`` (a root
    with ``meshdatav3_scaled``) or ``"folder"`` (a folder of mesh files).

    Raises:
        FileNotFoundError: ``objects`` is neither keyword nor an existing folder.
    """
    if objects in ("builtin", "procedural"):
        return objects
    path = Path(objects).expanduser()
    if not path.is_dir():
        raise FileNotFoundError(f"objects={objects!r} is not 'builtin', 'procedural', or an existing folder (of "
                                f"mesh files, or a UniDexGrasp root)")  # fmt: skip
    return "unidexgrasp" if is_unidexgrasp_root(path) else "folder"
