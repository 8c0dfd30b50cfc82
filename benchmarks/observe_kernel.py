"""The env's observation, reward and success right after a physics step, on its two paths: the compiled
step kernel (``DexGraspEnv(kernel="numba")``, :mod:`torchrl_dexgrasp.envs.kernels`) and numpy.

    python benchmarks/observe_kernel.py [--num-envs 256] [--reward paper] [--rounds 30] -> results/observe_kernel.json

Timed, alternating, each right after a physics step (the env's own operations run several times slower
then than warm: results/cold_after_step.json): the env's whole ``_observe`` (observation, reward, success
and the output tensordict), and its array part alone (``_kernel`` or ``_observe_numpy``, without the
tensordict). Microseconds, median of ``rounds``; both paths' outputs are checked to agree bit for bit.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch
from _meta import run_metadata, write_result

from torchrl_dexgrasp.envs import DexGraspEnv
from torchrl_dexgrasp.envs.rewards import REWARDS


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--num-envs", type=int, default=256)
    parser.add_argument("--reward", default="paper", choices=sorted(REWARDS))
    parser.add_argument("--rounds", type=int, default=30)
    parser.add_argument("--name", default="observe_kernel")
    args = parser.parse_args()
    torch.set_num_threads(1)
    n = args.num_envs
    env = DexGraspEnv(num_envs=n, seed=0, reward=args.reward, kernel="numba")
    td = env.reset()
    for _ in range(20):
        td["action"] = torch.rand(n, 24) * 2 - 1
        _, td = env.step_and_maybe_reset(td)
    zeros, a_z = np.zeros(n, bool), env.prev_action[:, 2]
    kernel = env._kernel

    def observe(path):
        def run():
            env._kernel = path
            try:
                return env._observe(a_z, zeros, zeros)
            finally:
                env._kernel = kernel
        return run

    fns = {"numpy_observe": observe(None), "kernel_observe": observe(kernel),
           "numpy_arrays": lambda: env._observe_numpy(a_z, zeros, zeros, False),
           "kernel_arrays": lambda: kernel(a_z, zeros, zeros, False)}  # fmt: skip
    ref, new = fns["numpy_observe"](), fns["kernel_observe"]()
    identical = all(ref[k].numpy().tobytes() == new[k].numpy().tobytes() for k in ref.keys(True, True))
    times = {name: [] for name in fns}
    rng = np.random.default_rng(0)
    ph = env.physics
    for r in range(args.rounds):
        for name in list(fns) if r % 2 == 0 else list(fns)[::-1]:
            ph.ctrl[:] = rng.uniform(-0.1, 0.1, ph.ctrl.shape)
            ph.step(env.substeps)
            start = time.perf_counter()
            fns[name]()
            times[name].append((time.perf_counter() - start) * 1e6)
    med = {name: statistics.median(t) for name, t in times.items()}
    print(f"N={n}, {args.reward}, right after a physics step, median of {args.rounds} (us): "
          + ", ".join(f"{name} {t:.0f}" for name, t in med.items()) + f"; outputs identical: {identical}")
    write_result(args.name, {**run_metadata(0, "default"), "num_envs": n, "reward": args.reward,
                             "rounds": args.rounds, "outputs_identical": identical, "median_us": med,
                             "us": times})  # fmt: skip


if __name__ == "__main__":
    main()
