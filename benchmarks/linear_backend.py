"""Training frames/s with the networks' linear layers through torch's default (MKL) and through oneDNN
(``optim.linear=aten|onednn``, modules/linear.py), paired: the two train in alternating order, round
after round, on the same machine, and the speed-up is the median of the rounds' ratios (issue 15).

    python benchmarks/linear_backend.py       # writes results/linear_backend.json (--name: another)
    python benchmarks/linear_backend.py --quick   # a smoke run, not saved

Each round trains ``train_ppo`` (collection + GAE + 5 epochs x 4 minibatches) for ``--updates`` timed
updates after the warm-up ones (a compiled loss compiles there), once per backend, for each setting:
the CPU preset's default update (``cpu``), its ``optim=fast`` update without ``optim.linear`` (``cpu_fast``),
and the paper's sizes with the default update (``paper``), where bf16 autocast (``optim.precision=bf16``)
trains beside them for comparison. Beside the training, one minibatch's product through the widest
hidden layer in GFLOP/s by each library. The machines we share drift by tens of percent within
minutes: only the paired ratios compare.
"""

from __future__ import annotations

import argparse
import statistics

import torch
from _meta import run_metadata, write_result
from train_throughput import SIZES, bench_env, bench_matmul, bench_train, make_env

from torchrl_dexgrasp.configs.algorithms import FAST_OPTIM, PPOOptimConfig
from torchrl_dexgrasp.modules.linear import onednn_missing

#: the settings, each: (size, the optim fields besides optim.linear, the extra arm's fields or None)
SETTINGS = {"cpu": ("cpu", {}, None),
            "cpu_fast": ("cpu", {k: v for k, v in FAST_OPTIM.items() if k != "linear"}, None),
            "paper": ("paper", {}, {"precision": "bf16"})}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--settings", nargs="+", choices=list(SETTINGS), default=list(SETTINGS))
    parser.add_argument("--rounds", type=int, default=None,
                        help="paired rounds (6 at the CPU preset, 3 at paper sizes)")
    parser.add_argument("--name", default="linear_backend", help="results/<name>.json")
    args = parser.parse_args()
    if (why := onednn_missing()) is not None:
        raise SystemExit(f"linear_backend: {why}")
    cores = torch.get_num_threads()
    out = {"settings": {}}
    for name in args.settings:
        size, fields, extra = SETTINGS[name]
        num_envs, hidden = (32, (64, 64)) if args.quick else SIZES[size]
        updates, warmup = (2, 1) if args.quick else ((12, 2) if size == "cpu" else (2, 1))
        rounds = 1 if args.quick else args.rounds or (6 if size == "cpu" else 3)
        arms = {"aten": {**fields, "linear": "aten"}, "onednn": {**fields, "linear": "onednn"}}
        if extra is not None:
            arms["aten+" + "+".join(f"{k}={v}" for k, v in extra.items())] = {**fields, **extra, "linear": "aten"}
        layer = (num_envs * 8 // 4, hidden[0], hidden[1])  # one minibatch through the widest hidden layer
        fps = {arm: [] for arm in arms}
        for r in range(rounds):
            for arm in list(arms) if r % 2 == 0 else list(arms)[::-1]:
                res = bench_train(num_envs, hidden, updates, "cpu", PPOOptimConfig(**arms[arm]), warmup=warmup)
                fps[arm].append(res["fps"])
                print(name, f"round {r}", arm, round(res["fps"]), flush=True)
        env = make_env(num_envs)
        torch.set_num_threads(1)  # as the ratios' denominator elsewhere (train_throughput.py's env_fps)
        env_fps = bench_env(env, 20 if args.quick else 100)
        torch.set_num_threads(cores)
        env.close()
        ratios = {arm: statistics.median(b / a for a, b in zip(fps["aten"], fps[arm])) for arm in arms if arm != "aten"}
        out["settings"][name] = {
            "num_envs": num_envs, "hidden": list(hidden), "optim": fields, "updates": updates, "rounds": rounds,
            "train_fps": fps, "train_fps_median": {arm: statistics.median(v) for arm, v in fps.items()},
            "paired_speedup_over_aten": ratios, "env_fps": env_fps,
            "ratio_train_env_median": {arm: statistics.median(v) / env_fps for arm, v in fps.items()},
            "layer": list(layer), "layer_gflops": {b: bench_matmul(torch.float32, cores, 2 if args.quick else 10, layer,
                                                                  backend=b) for b in ("aten", "onednn")},
        }  # fmt: skip
        print(name, {k: round(v, 3) for k, v in ratios.items()}, out["settings"][name]["layer_gflops"], flush=True)
    out["meta"] = run_metadata(0, "quick" if args.quick else "+".join(args.settings))
    out["note"] = ("train_ppo frames/s per backend of optim.linear, in paired rounds of alternating order; the "
                   "speed-up is the median over rounds of each round's ratio to aten's")
    if not args.quick:
        write_result(args.name, out)


if __name__ == "__main__":
    main()
