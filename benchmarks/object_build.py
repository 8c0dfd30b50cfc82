"""Time the build of the procedural benchmark (no cache) and its load from the cache.

    python benchmarks/object_build.py                 # default preset, writes results/object_build.json
    python benchmarks/object_build.py --preset small
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
from _meta import run_metadata

from torchrl_dexgrasp.objects.tasks import PRESETS, procedural_benchmark

RESULTS = Path(__file__).parent / "results"


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--preset", choices=sorted(PRESETS), default="default")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["TORCHRL_DEXGRASP_CACHE"] = tmp  # a cold cache
        start = time.perf_counter()
        ts = procedural_benchmark(args.preset, seed=args.seed)
        build = time.perf_counter() - start
        start = time.perf_counter()
        procedural_benchmark(args.preset, seed=args.seed)
        load = time.perf_counter() - start
        size = sum(f.stat().st_size for f in Path(tmp).glob("*.npz"))
    result = {
        "benchmark": "object_build", **run_metadata(args.seed, args.preset),
        "build_s": build, "cached_load_s": load, "cache_bytes": size, "tasks": len(ts),
        "objects": len(ts.objects), "splits": ts.split_sizes(), "categories": len(set(o.category for o in ts.objects)),
        "parts_per_object_mean": float(np.mean([len(o.parts) for o in ts.objects])),
        "parts_per_object_max": max(len(o.parts) for o in ts.objects),
        "poses_per_object_mean": float(np.mean([len(o.rest_quats) for o in ts.objects])),
    }  # fmt: skip
    print(f"{args.preset}: {len(ts.objects)} objects, {len(ts)} tasks {ts.split_sizes()}; "
          f"build {build:.1f} s on {os.cpu_count()} CPUs, cached load {load:.2f} s, "
          f"cache {size / 2**20:.1f} MiB")  # fmt: skip
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"object_build_{args.preset}.json").write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
