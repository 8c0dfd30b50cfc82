"""The cost of labelling a batch with K stacked teachers (one vmapped forward, each sample routed to
its own) against one teacher, and against a Python loop over the K teachers.

    python benchmarks/teacher_stack_cost.py          # results/teacher_stack_cost.json

Teachers are the CPU preset's actor MLPs (218 -> 256-256-128 -> 24, with observation statistics) or,
with ``--paper``, Table B's (1024-1024-512-512). Median of ``--repeats`` timings per cell.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from _meta import median_seconds, run_metadata

from torchrl_dexgrasp.modules.ensemble import StackedModules
from torchrl_dexgrasp.modules.mlp import make_actor_critic

RESULTS = Path(__file__).parent / "results"


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--paper", action="store_true")
    parser.add_argument("--batch", type=int, nargs="+", default=[256, 1024])
    parser.add_argument("--teachers", type=int, nargs="+", default=[1, 4, 8, 20])
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    hidden = (1024, 1024, 512, 512) if args.paper else (256, 256, 128)
    rows = []
    with torch.no_grad():
        for k in args.teachers:
            nets = [make_actor_critic(218, 24, hidden=hidden)[0].module[0].module.eval() for _ in range(k)]
            stacked = StackedModules(nets)
            for n in args.batch:
                x = torch.randn(n, 218)
                member = torch.randint(0, k, (n,))
                one = median_seconds(lambda: nets[0](x), args.repeats)  # noqa: B023
                routed = median_seconds(lambda: stacked.routed(x, member), args.repeats)  # noqa: B023

                def loop(n=n, k=k, x=x, member=member, nets=nets):
                    out = torch.empty(n, 24)
                    for j in range(k):
                        sel = member == j
                        if sel.any():
                            out[sel] = nets[j](x[sel])[0]
                    return out

                looped = median_seconds(loop, args.repeats)
                rows.append({"teachers": k, "batch": n, "one_ms": round(one * 1e3, 3),
                             "stacked_routed_ms": round(routed * 1e3, 3), "python_loop_ms": round(looped * 1e3, 3),
                             "stacked_over_one": round(routed / one, 2),
                             "loop_over_one": round(looped / one, 2)})  # fmt: skip
                print(rows[-1])
    record = {"benchmark": "teacher_stack_cost", **run_metadata(0, "paper" if args.paper else "cpu"),
              "hidden": list(hidden), "threads": args.threads, "repeats": args.repeats, "rows": rows}  # fmt: skip
    name = "teacher_stack_cost_paper.json" if args.paper else "teacher_stack_cost.json"
    (RESULTS / name).write_text(json.dumps(record, indent=2))


if __name__ == "__main__":
    main()
