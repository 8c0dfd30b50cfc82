"""Build a folder of ~50 real-world meshes (pybullet's bundled objects, plus three broken files) with
a cold and a warm cache: how long it takes on this machine, what loads, what is repaired, what is
skipped and why.

    pip download pybullet==3.2.7 --no-deps -d /tmp/pb          # the meshes ship inside its wheel (~100 MB)
    python benchmarks/mesh_folder_build.py --wheel /tmp/pb/pybullet-3.2.7-*.whl   # results/mesh_folder_build.json

The folder is written to ``--out`` (``outputs/pybullet_meshes``) as ``<category>/<file>``; train on it with
``python recipes/ppo.py env.objects=outputs/pybullet_meshes``.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
import zipfile
from pathlib import Path

from _meta import run_metadata

RESULTS = Path(__file__).parent / "results"
#: named objects of pybullet_data: category -> file in the wheel
NAMED = {
    "bunny": "bunny.obj", "duck": "duck.obj", "domino": "domino/domino.obj", "jenga": "jenga/jenga.obj",
    "lego": "lego/lego.obj", "mug": "objects/mug.obj", "teddy": "teddy2_VHACD_CHs.obj",
    "torus": "torus/torus_textured.obj", "stone": "stone.obj", "ball": "soccerball.obj",
    "sphere": "sphere_smooth.obj", "cube": "cube.obj",
}  # fmt: skip


def write_folder(wheel: Path, out: Path, random_objects: int) -> int:
    """Extract the named objects and the first ``random_objects`` of ``random_urdfs`` into ``out``."""
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        picks = {f"{cat}/{Path(f).name}": f"pybullet_data/{f}" for cat, f in NAMED.items()}
        shapes = sorted(n for n in names if n.startswith("pybullet_data/random_urdfs/") and n.endswith(".obj")
                        and not n.endswith("_coll.obj"))  # fmt: skip
        picks.update({f"random/{Path(n).name}": n for n in shapes[:random_objects]})
        for dest, src in picks.items():
            if src not in names:
                raise SystemExit(f"{src} is not in {wheel.name}")
            (out / dest).parent.mkdir(parents=True, exist_ok=True)
            (out / dest).write_bytes(z.read(src))
    (out / "broken").mkdir(exist_ok=True)
    (out / "broken" / "notes.stl").write_text("a text file renamed .stl\n" * 20)
    (out / "broken" / "empty.obj").write_bytes(b"")
    nan = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv nan 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n"
    (out / "broken" / "nan.obj").write_text(nan)
    return len(picks) + 3


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--wheel", type=Path, required=True, help="a pybullet wheel (pip download pybullet --no-deps)")
    parser.add_argument("--out", type=Path, default=Path("outputs/pybullet_meshes"))
    parser.add_argument("--random", type=int, default=36, help="objects of pybullet_data/random_urdfs to add")
    parser.add_argument("--workers", type=int, default=0, help="processes (0: all CPUs)")
    parser.add_argument("--timeout", type=float, default=300.0, help="per-mesh cap, s")
    args = parser.parse_args()
    from torchrl_dexgrasp.objects.loaders import MeshBuildConfig, load_mesh_folder

    files = write_folder(args.wheel, args.out, args.random)
    config = MeshBuildConfig(timeout_s=args.timeout, workers=args.workers)
    runs, metas = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["TORCHRL_DEXGRASP_CACHE"] = tmp  # a cold CoACD cache, then the same one warm
        for name in ("cold", "warm"):
            t0 = time.perf_counter()
            ts = load_mesh_folder(args.out, config=config)
            runs[name] = round(time.perf_counter() - t0, 2)
            metas[name] = ts.meta
    meta = metas["cold"]  # per-file times of the build from scratch
    times = sorted(meta["file_s"].values())
    record = {
        "benchmark": "mesh_folder_build", **run_metadata(0, "pybullet_data"),
        "source": f"{args.wheel.name} (pybullet_data: {len(NAMED)} named objects, {args.random} of random_urdfs) "
                  "and 3 broken files",
        "files": files, "loaded": len(ts.objects), "tasks": len(ts), "workers": meta["workers"],
        "timeout_s": args.timeout, "build_s": runs, "per_mesh_s": {"mean": round(sum(times) / len(times), 2),
                                                                    "median": times[len(times) // 2],
                                                                    "max": times[-1]},
        "slowest": meta["slowest"], "skipped": meta["skipped"], "repaired": meta["repaired"],
        "parts": {o.name: len(o.parts) for o in ts.objects}, "file_s": meta["file_s"],
        "warm_file_s_max": max(metas["warm"]["file_s"].values()),
    }  # fmt: skip
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "mesh_folder_build.json").write_text(json.dumps(record, indent=2))
    print(json.dumps({k: record[k] for k in ("files", "loaded", "build_s", "per_mesh_s", "slowest", "skipped",
                                             "repaired")}, indent=2))  # fmt: skip


if __name__ == "__main__":
    main()
