"""Time the task bank's build (draw pose-level tasks, render P_0, encode with the frozen encoder) on a
benchmark's train split, from scratch (no bank cache).

    python benchmarks/bank_build.py --preset default --samples 32768     # results/bank_build_default.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
from _meta import run_metadata

from torchrl_dexgrasp.curriculum import build_bank
from torchrl_dexgrasp.modules.pointnet import load_encoder
from torchrl_dexgrasp.objects.tasks import procedural_benchmark

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--preset", default="default")
    parser.add_argument("--samples", type=int, default=32768)
    parser.add_argument("--encoder", default=str(ROOT / "benchmarks" / "results" / "ae_compare_encoder.pt"))
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    tasks = list(procedural_benchmark(args.preset, seed=0).split("train"))
    benchmark_s = time.perf_counter() - t0
    encoder = load_encoder(args.encoder)
    t0 = time.perf_counter()
    bank = build_bank(tasks, encoder, args.samples, seed=0, cache=False)
    build_s = time.perf_counter() - t0
    record = {"benchmark": "bank_build", **run_metadata(0, args.preset), "tasks": len(tasks), "entries": len(bank),
              "threads": args.threads, "encoder": Path(args.encoder).name,
              "encoder_config": {k: list(v) if isinstance(v, tuple) else v for k, v in vars(encoder.config).items()},
              "benchmark_load_s": round(benchmark_s, 1), "build_s": round(build_s, 1),
              "entries_per_s": round(len(bank) / build_s, 1)}  # fmt: skip
    out = ROOT / "benchmarks" / "results" / f"bank_build_{args.preset}.json"
    out.write_text(json.dumps(record, indent=2))
    print(json.dumps(record, indent=1)[-600:])


if __name__ == "__main__":
    main()
