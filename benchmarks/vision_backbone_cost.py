"""Parameters and cost per frame of the vision backbones (modules/vision.py), at the paper's widths and
the CPU preset's, for 512- and 1024-point clouds.

    python benchmarks/vision_backbone_cost.py        # results/vision_backbone_cost.json

Per row: parameter count; the acting forward (a batch of ``--act-batch`` frames, no grad: what the
collector pays per env step) in ms per frame; a training step (forward + backward of a
``--train-batch`` minibatch) in ms per sample. Median of ``--repeats``; run on an idle machine.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from _meta import median_seconds, run_metadata

from torchrl_dexgrasp.modules.vision import PointNetBackbone, TransPNBackbone

RESULTS = Path(__file__).parent / "results"
STATE = 197
CONFIGS = {
    "pn (paper)": lambda: PointNetBackbone(),
    "pn (cpu preset)": lambda: PointNetBackbone((64, 128), (128,), 64),
    "transpn (paper)": lambda: TransPNBackbone(STATE),
    "transpn (narrow)": lambda: TransPNBackbone(STATE, embed=64, heads=4, blocks=2, point_widths=(64, 64), out_dim=64),
}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--points", type=int, nargs="+", default=[512, 1024])
    parser.add_argument("--act-batch", type=int, default=64)
    parser.add_argument("--train-batch", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rows = []
    for name, make in CONFIGS.items():
        torch.manual_seed(0)
        net = make()
        params = sum(p.numel() for p in net.parameters())
        for p in args.points:
            def inputs(n, p=p):
                mask = torch.zeros(n, p, 2)
                mask[:, : p // 2, 0] = 1
                mask[:, p // 2:, 1] = 1
                return torch.randn(n, p, 3), mask, torch.randn(n, STATE)

            act = inputs(args.act_batch)
            train = inputs(args.train_batch)
            net.eval()
            with torch.no_grad():
                t_act = median_seconds(lambda: net(*act), args.repeats)  # noqa: B023
            net.train()

            def step(train=train, net=net):
                net.zero_grad()
                net(*train).square().mean().backward()

            t_train = median_seconds(step, args.repeats)
            rows.append({"backbone": name, "points": p, "parameters": params,
                         "act_ms_per_frame": round(1e3 * t_act / args.act_batch, 4),
                         "train_ms_per_sample": round(1e3 * t_train / args.train_batch, 4)})  # fmt: skip
            print(rows[-1], flush=True)
    record = {"benchmark": "vision_backbone_cost", **run_metadata(0, "cpu"), "threads": args.threads,
              "act_batch": args.act_batch, "train_batch": args.train_batch, "repeats": args.repeats,
              "rows": rows}  # fmt: skip
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "vision_backbone_cost.json").write_text(json.dumps(record, indent=2))


if __name__ == "__main__":
    main()
