"""What DexGraspEnv adds to its physics, per step: the time of ``env.step_and_maybe_reset`` outside
``mujoco.batch``'s step call (action mapping, divergence checks, observation, reward, success,
tensors, torchrl's step machinery), measured directly rather than as a ratio of two loops.

    python benchmarks/env_overhead.py                      # N in {256, 1024}, writes results/env_overhead.json
    python benchmarks/env_overhead.py --against HEAD~1     # also the env of another commit, paired
    python benchmarks/env_overhead.py --against-kernel numpy   # the tree's env on its numpy path, paired

With ``--against REV`` the env, physics and scene modules of commit ``REV`` (``git show``) run beside
the tree's in alternating blocks of the same actions from the same reset; each block checks that both
envs returned the same tensordicts bit for bit (``mismatched_blocks``), and the savings are the medians
of the paired differences: outside physics (``saved_ms``) and in all (``saved_total_ms``; it also
counts what a change of the scene, e.g. its sensors, costs inside the physics step). A block's physics
time is what the batch's own ``step`` took (a thin proxy around it), so the machine's speed drifting
between blocks moves both numbers of a block alike. ``--against-kernel K`` pairs the same way the tree's
env (on ``--kernel``, its default) with the tree's env built with ``kernel=K``.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
import types
from pathlib import Path

import torch
from _meta import ROOT, TimedBatch, run_metadata, write_result

from torchrl_dexgrasp.envs import DexGraspEnv

#: the modules whose commit ``--against`` swaps in, in import order (each may import the ones before it)
MODULES = ("torchrl_dexgrasp.sim.scene", "torchrl_dexgrasp.sim.physics", "torchrl_dexgrasp.envs.kernels",
           "torchrl_dexgrasp.envs.grasp")


def env_class_at(rev: str) -> type:
    """``DexGraspEnv`` as it is at commit ``rev``, with that commit's physics and scene modules (the
    rest of the package is the tree's)."""
    saved = {name: sys.modules[name] for name in MODULES}
    # each source is written to a file of its own: numba's on-disk cache (cache=True) needs one to locate
    folder = Path(tempfile.mkdtemp(prefix=f"env_at_{rev.replace('/', '_')}_"))
    try:
        for name in MODULES:
            path = name.replace(".", "/") + ".py"
            source = subprocess.run(["git", "show", f"{rev}:{path}"], capture_output=True, text=True, check=True,
                                    cwd=ROOT).stdout  # fmt: skip
            file = folder / path
            file.parent.mkdir(parents=True, exist_ok=True)
            file.write_text(source)
            module = types.ModuleType(f"{name}@{rev}")
            module.__file__ = str(file)
            sys.modules[name] = sys.modules[module.__name__] = module  # the next module imports this one
            exec(compile(source, str(file), "exec"), module.__dict__)
        return module.DexGraspEnv
    finally:
        sys.modules.update(saved)


def make_env(cls, num_envs: int, seed: int, reward: str, **kwargs) -> DexGraspEnv:
    env = cls(num_envs=num_envs, seed=seed, reward=reward, **kwargs)
    env.physics.batch = TimedBatch(env.physics.batch)
    return env


def measure(envs: dict, steps: int, blocks: int, seed: int) -> dict:
    """Per env: the step's total ms and its ms outside ``mujoco.batch``, per block, over ``blocks``
    blocks of ``steps`` steps (the envs' order alternating); and how many blocks' outputs differed."""
    gen = torch.Generator().manual_seed(seed)
    n = next(iter(envs.values())).num_envs
    tds = {name: env.reset() for name, env in envs.items()}
    rows = {name: {"total_ms": [], "overhead_ms": []} for name in envs}
    mismatched = 0
    for b in range(blocks):
        actions = [torch.rand(n, 24, generator=gen) * 2 - 1 for _ in range(steps)]
        order = list(envs) if b % 2 == 0 else list(envs)[::-1]
        for name in order:
            env, td = envs[name], tds[name]
            env.physics.batch.seconds = 0.0
            start = time.perf_counter()
            for action in actions:
                td["action"] = action
                _, td = env.step_and_maybe_reset(td)
            total = (time.perf_counter() - start) / steps * 1e3
            rows[name]["total_ms"].append(total)
            rows[name]["overhead_ms"].append(total - env.physics.batch.seconds / steps * 1e3)
            tds[name] = td
        first, *others = tds.values()
        mismatched += int(any(not (first == other).all() for other in others))
    return {"rows": rows, "mismatched_blocks": mismatched}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--sizes", type=int, nargs="+", default=[256, 1024])
    parser.add_argument("--steps", type=int, default=40, help="env steps per block")
    parser.add_argument("--blocks", type=int, default=21)
    parser.add_argument("--against", default=None, help="a git revision whose env runs beside the tree's")
    parser.add_argument("--kernel", default="auto", choices=["auto", "numba", "numpy"], help="the tree env's")
    parser.add_argument("--against-kernel", default=None, choices=["numba", "numpy"],
                        help="the tree's env on this kernel runs beside the tree's")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--reward", default="paper", help="the env's reward preset (the recipes': reference_lifted)")
    parser.add_argument("--name", default="env_overhead", help="results/<name>.json")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.against and args.against_kernel:
        parser.error("--against and --against-kernel: one of them")
    old = env_class_at(args.against) if args.against else None
    other = args.against or (f"kernel={args.against_kernel}" if args.against_kernel else None)
    results = []
    for n in args.sizes:
        envs = {"tree": make_env(DexGraspEnv, n, args.seed, args.reward, kernel=args.kernel)}
        if old:
            envs[other] = make_env(old, n, args.seed, args.reward)
        elif other:
            envs[other] = make_env(DexGraspEnv, n, args.seed, args.reward, kernel=args.against_kernel)
        m = measure(envs, args.steps, args.blocks, args.seed)
        row = {"N": n, "mismatched_blocks": m["mismatched_blocks"]}
        for name, r in m["rows"].items():
            row[name] = {"total_ms": statistics.median(r["total_ms"]),
                         "overhead_ms": statistics.median(r["overhead_ms"]),
                         "physics_ms": statistics.median(t - o for t, o in zip(r["total_ms"], r["overhead_ms"])),
                         "overhead_ms_blocks": r["overhead_ms"]}  # fmt: skip
        if other:
            new, prev = m["rows"]["tree"]["overhead_ms"], m["rows"][other]["overhead_ms"]
            row["saved_ms"] = statistics.median(p - q for p, q in zip(prev, new))
            new, prev = m["rows"]["tree"]["total_ms"], m["rows"][other]["total_ms"]
            row["saved_total_ms"] = statistics.median(p - q for p, q in zip(prev, new))
        results.append(row)
        line = "  ".join(f"{name}: {row[name]['overhead_ms']:.2f} ms outside physics of {row[name]['total_ms']:.2f}"
                         for name in envs)  # fmt: skip
        if other:
            line += f"  saved {row['saved_ms']:.3f} ms outside physics, {row['saved_total_ms']:.3f} in all (medians)"
        print(f"N={n}: {line}  mismatched blocks {row['mismatched_blocks']}")
    out = {"benchmark": "env_overhead", **run_metadata(args.seed, "default"), "against": other,
           "kernel": envs["tree"].kernel, "reward": args.reward, "steps_per_block": args.steps, "blocks": args.blocks,
           "policy": "uniform random actions in [-1, 1]", "results": results}  # fmt: skip
    write_result(args.name, out)


if __name__ == "__main__":
    main()
