"""A probe for another design of the env's step: the state observation, the `paper` reward and the held
test as one numba kernel, timed right after a physics step against the env's numpy ``_observe``.

    pip install numba   # not a dependency of the library: only this probe uses it
    python benchmarks/observe_kernel.py [--num-envs 256] [--rounds 30] -> results/observe_kernel.json

The kernel reads MuJoCo's arrays in place and writes the float32 observation (scaled, clipped, NaN to 0),
the reward's parts and sum and the held flags in one pass per env; the observation is checked against the
env's (``max_abs_diff_observation``). Timed, alternating, after a physics step each (the env's own operations
run several times slower then than warm: results/cold_after_step.json): the env's ``_observe`` (observation,
reward, success, and its output tensordict), the kernel alone, and the kernel plus the state part of the
tensordict (the 17 views of its observation; the info part, reward columns and flags, is not built).
Microseconds, median of ``rounds``. This is a measurement of the idea, not a code path of the env.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch
from _meta import run_metadata, write_result
from tensordict import TensorDict

from torchrl_dexgrasp.envs import DexGraspEnv
from torchrl_dexgrasp.envs.observations import OBJECT_KEYS, ROBOT_KEYS, STATE_KEYS

# sources of an observation column: MuJoCo's sensordata, qpos (joint positions, mapped to [-1, 1]),
# qvel, qfrc_actuator, xpos, xmat, site_xpos (flattened per env), the last action, the goal offset
SENSOR, QPOS, QVEL, QFRC, XPOS, XMAT, SITE_XPOS, PREV_ACTION, GOAL = range(9)


def _indices(index) -> np.ndarray:
    return np.arange(index.start, index.stop) if isinstance(index, slice) else np.asarray(index)


def column_table(env: DexGraspEnv) -> dict[str, np.ndarray]:
    """Per observation column, in the env's order: its source, column there, scale, and the joint map's
    (lower bound, 2 / span)."""
    sc, cols, rows = env.scene, env._sensor_cols, []

    def add(src, columns, scale=1.0):
        rows.extend((src, int(c), scale, 0.0, 1.0) for c in columns)

    for q, lo, span in zip(_indices(env._finger_qpos), env._jlo, env._jspan):
        rows.append((QPOS, int(q), 1.0, float(lo), 2.0 / float(span)))
    dof = _indices(env._finger_dof)
    add(QVEL, dof, ROBOT_KEYS["joint_vel"][1])
    add(QFRC, dof, ROBOT_KEYS["joint_force"][1])
    offset = 0
    for key in ("fingertip_pos", "fingertip_quat", "fingertip_linvel", "fingertip_angvel", "fingertip_force",
                "fingertip_torque"):  # fmt: skip
        dim, scale = ROBOT_KEYS[key]
        add(SENSOR, cols[offset : offset + dim], scale)
        offset += dim
    add(SITE_XPOS, sc.palm_site * 3 + np.arange(3))
    add(XMAT, sc.hand_root_body * 9 + np.arange(9))
    add(PREV_ACTION, np.arange(24))
    add(XPOS, sc.object_body * 3 + np.arange(3))
    add(XMAT, sc.object_body * 9 + np.arange(9))
    add(SENSOR, cols[95:98], OBJECT_KEYS["linvel"][1])
    add(SENSOR, cols[98:101], OBJECT_KEYS["angvel"][1])
    add(GOAL, np.arange(3))
    table = np.array(rows)
    return {"src": table[:, 0].astype(np.int64), "col": table[:, 1].astype(np.int64), "scale": table[:, 2],
            "lo": table[:, 3], "inv_half_span": table[:, 4]}  # fmt: skip


def make_kernel():
    import numba

    @numba.njit(nogil=True)
    def kernel(sd, qpos, qvel, qfrc, xpos, xmat, sxpos, prev, target, src, col, scale, lo, inv_half_span, clip,
               obj, tips, a_z, out, rew, held):  # fmt: skip
        n, dim = out.shape
        for i in range(n):
            ox, oy, oz = xpos[i, 3 * obj], xpos[i, 3 * obj + 1], xpos[i, 3 * obj + 2]
            for j in range(dim):
                s, c = src[j], col[j]
                if s == 0:
                    v = sd[i, c] * scale[j]
                elif s == 1:
                    v = (qpos[i, c] - lo[j]) * inv_half_span[j] - 1.0
                elif s == 2:
                    v = qvel[i, c] * scale[j]
                elif s == 3:
                    v = qfrc[i, c] * scale[j]
                elif s == 4:
                    v = xpos[i, c]
                elif s == 5:
                    v = xmat[i, c]
                elif s == 6:
                    v = sxpos[i, c]
                elif s == 7:
                    v = prev[i, c]
                else:
                    v = target[c] - (ox if c == 0 else (oy if c == 1 else oz))
                if v != v:
                    v = 0.0
                elif v > clip:
                    v = clip
                elif v < -clip:
                    v = -clip
                out[i, j] = v
            d_fing = 0.0
            for k in range(5):
                dx, dy, dz = sd[i, tips[3 * k]] - ox, sd[i, tips[3 * k + 1]] - oy, sd[i, tips[3 * k + 2]] - oz
                d_fing += np.sqrt(dx * dx + dy * dy + dz * dz)
            gx, gy, gz = target[0] - ox, target[1] - oy, target[2] - oz
            d_obj = np.sqrt(gx * gx + gy * gy + gz * gz)
            reach = -0.5 * d_fing  # PaperReward's constants
            lift = 0.1 * (1.0 + a_z[i]) if (d_fing < 0.6 and d_obj > 0.05) else 0.0
            move = -2.0 * d_obj + (1.0 / (1.0 + 10.0 * d_obj) if d_obj < 0.05 else 0.0)
            rew[i, 0], rew[i, 1], rew[i, 2], rew[i, 3] = reach, lift, move, reach + lift + move
            held[i] = d_obj <= 0.05

    return kernel


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--num-envs", type=int, default=256)
    parser.add_argument("--rounds", type=int, default=30)
    parser.add_argument("--name", default="observe_kernel")
    args = parser.parse_args()
    try:
        kernel = make_kernel()
    except ImportError:
        raise SystemExit("observe_kernel: this probe needs numba (pip install numba)") from None
    torch.set_num_threads(1)
    n = args.num_envs
    env = DexGraspEnv(num_envs=n, seed=0, reward="paper")
    td = env.reset()
    for _ in range(20):
        td["action"] = torch.rand(n, 24) * 2 - 1
        _, td = env.step_and_maybe_reset(td)
    sc, ph, table = env.scene, env.physics, column_table(env)
    xpos, xmat, site_xpos = (a.reshape(n, -1) for a in (ph.xpos, ph.xmat, ph.site_xpos))
    tips, a_z = env._sensor_cols[0:15], np.zeros(n)

    def run_kernel():
        out = np.empty((n, env._obs_dim), np.float32)
        rew, held = np.empty((n, 4), np.float32), np.empty(n, np.bool_)
        kernel(ph.sensordata, ph.qpos, ph.qvel, ph.qfrc_actuator, xpos, xmat, site_xpos, env.prev_action, sc.target,
               table["src"], table["col"], table["scale"], table["lo"], table["inv_half_span"], env.obs_clip,
               sc.object_body, tips, a_z, out, rew, held)  # fmt: skip
        return out

    def run_kernel_td():
        views = torch.from_numpy(run_kernel()).split(env._obs_dims, dim=1)
        robot, obj = {}, {}
        for (group, key), view in zip(STATE_KEYS[:-1], views):
            (robot if group == "robot" else obj)[key] = view
        return TensorDict._new_unsafe({"robot": robot, "object": obj, "goal": views[-1]}, batch_size=env.batch_size)

    zeros = np.zeros(n, bool)
    ref = env._observe(a_z, zeros, zeros)
    diff = float(np.abs(run_kernel() - torch.cat([ref[k] for k in STATE_KEYS], dim=1).numpy()).max())
    fns = {"numpy_observe": lambda: env._observe(a_z, zeros, zeros), "kernel": run_kernel,
           "kernel_state_td": run_kernel_td}
    times = {name: [] for name in fns}
    rng = np.random.default_rng(0)
    for r in range(args.rounds):
        for name in list(fns) if r % 2 == 0 else list(fns)[::-1]:
            ph.ctrl[:] = rng.uniform(-0.1, 0.1, ph.ctrl.shape)
            ph.step(env.substeps)
            start = time.perf_counter()
            fns[name]()
            times[name].append((time.perf_counter() - start) * 1e6)
    med = {name: statistics.median(t) for name, t in times.items()}
    print(f"N={n}, right after a physics step, median of {args.rounds}: numpy _observe {med['numpy_observe']:.0f} us, "
          f"kernel {med['kernel']:.0f} us, kernel + state tensordict {med['kernel_state_td']:.0f} us "
          f"(observation max |diff| {diff:.1e})")  # fmt: skip
    write_result(args.name, {**run_metadata(0, "default"), "num_envs": n, "rounds": args.rounds,
                             "max_abs_diff_observation": diff, "median_us": med, "us": times})  # fmt: skip


if __name__ == "__main__":
    main()
