"""The env's per-step work as compiled passes over the envs (numba): the action's clip and control
mapping before the physics step, and after it the observation, the reward's parts and sum, and the
episode flags.

:class:`~torchrl_dexgrasp.envs.grasp.DexGraspEnv` computes these with numpy (``kernel="numpy"``, the
reference) or, by default where numba imports, with :class:`StepKernel`: one loop over envs that reads
MuJoCo's arrays in place and writes the float32 observation (scaled, clipped, NaN to 0), the reward's
parts and sum, and the flags. Right after a physics step MuJoCo's arrays are out of cache and the
numpy path's two dozen array operations each run several times slower than warm (``benchmarks/
results/cold_after_step.json``); one pass touches each value once. The kernels mirror numpy's
arithmetic operation for operation (float64, numpy's summation order, one rounding to float32), so
both paths give the same bits (``tests/envs/test_kernels.py``). The one place they may differ is the
last bit of ``reference_lifted``'s lowest point of the object (a 3-term dot product that numpy's
matmul may fuse), which matters only for an object exactly at the gate's clearance.

The reward presets the kernel knows are the four of :data:`~torchrl_dexgrasp.envs.rewards.REWARDS`,
with their constants read from the env's reward object; a reward object of another type runs the
numpy path.
"""

from __future__ import annotations

import numpy as np

from torchrl_dexgrasp.envs.observations import OBJECT_KEYS, ROBOT_KEYS
from torchrl_dexgrasp.envs.rewards import (
    SUCCESS_TOLERANCE,
    PaperReward,
    ReferenceLiftedReward,
    ReferenceRestReward,
    ReferenceReward,
)

# where an observation column comes from: MuJoCo's sensordata, qpos (a finger joint mapped to [-1, 1]),
# qvel, qfrc_actuator, xpos, xmat, site_xpos (each flattened per env), the last action, the goal offset
SENSOR, QPOS, QVEL, QFRC, XPOS, XMAT, SITE_XPOS, PREV_ACTION, GOAL = range(9)
# the reward presets' codes in the kernel, and the gate of the reference family's lift term
PAPER, REFERENCE, REFERENCE_REST, REFERENCE_LIFTED = range(4)
_PRESETS = {PaperReward: PAPER, ReferenceReward: REFERENCE, ReferenceRestReward: REFERENCE_REST,
            ReferenceLiftedReward: REFERENCE_LIFTED}  # fmt: skip

_kernels = None  # (step, action) kernels, compiled on first use (cached on disk by numba)


def numba_missing() -> str | None:
    """None where numba imports, else why not (one line)."""
    try:
        import numba  # noqa: F401
    except ImportError as err:
        return f"numba does not import ({err})"
    return None


def supports(reward_fn) -> bool:
    """Whether the kernel computes this reward (one of the four presets, any constants)."""
    return type(reward_fn) in _PRESETS


def _indices(index) -> np.ndarray:
    return np.arange(index.start, index.stop) if isinstance(index, slice) else np.asarray(index)


def _reward_params(reward_fn) -> tuple[int, np.ndarray]:
    """The preset's code and its constants, in the order the kernel reads them."""
    code = _PRESETS[type(reward_fn)]
    if code == PAPER:
        names = ("w_reach", "w_lift", "w_move", "w_bonus", "lambda_f1", "lambda_0")
    else:
        names = ("w_fing", "w_palm", "fing_cap", "palm_cap", "fing_ready", "palm_ready", "lift_height",
                 "high_height", "move_offset", "w_move", "w_bonus", "bonus_dist",
                 {REFERENCE: "lift_height", REFERENCE_REST: "rest_margin", REFERENCE_LIFTED: "clearance"}[code])
    return code, np.array([float(getattr(reward_fn, name)) for name in names])


class StepKernel:
    """The observation, reward and flags of a :class:`~torchrl_dexgrasp.envs.grasp.DexGraspEnv` in one
    compiled pass; built from the env's layout (its observation columns, scales and reward constants).

    Calling it returns ``(observation [N, D] float32, reward columns [N, K + 1] float32, flags [N, 6]
    bool)``: the columns are the reward's K parts and their sum, the flags ``success, success_held,
    sim_unstable, done, truncated, terminated``; it updates ``env.success`` as the numpy path does.
    """

    def __init__(self, env):
        global _kernels
        if _kernels is None:
            _kernels = _compile()
        self.env = env
        sc, cols, rows = env.scene, env._sensor_cols, []

        def add(src, columns, scale=1.0):
            rows.extend((src, int(c), scale, 0.0, 1.0) for c in columns)

        for q, lo, span in zip(_indices(env._finger_qpos), env._jlo, env._jspan):
            rows.append((QPOS, int(q), 1.0, float(lo), float(span)))
        dof = _indices(env._finger_dof)
        add(QVEL, dof, ROBOT_KEYS["joint_vel"][1])
        add(QFRC, dof, ROBOT_KEYS["joint_force"][1])
        offset = 0  # env._sensor_cols holds the sensor columns in the observation's order
        for key in ("fingertip_pos", "fingertip_quat", "fingertip_linvel", "fingertip_angvel", "fingertip_force",
                    "fingertip_torque"):  # fmt: skip
            dim, scale = ROBOT_KEYS[key]
            add(SENSOR, cols[offset : offset + dim], scale)
            offset += dim
        add(SITE_XPOS, sc.palm_site * 3 + np.arange(3), ROBOT_KEYS["root_pos"][1])
        add(XMAT, sc.hand_root_body * 9 + np.arange(9), ROBOT_KEYS["root_rot"][1])
        add(PREV_ACTION, np.arange(ROBOT_KEYS["prev_action"][0]), ROBOT_KEYS["prev_action"][1])
        add(XPOS, sc.object_body * 3 + np.arange(3), OBJECT_KEYS["pos"][1])
        add(XMAT, sc.object_body * 9 + np.arange(9), OBJECT_KEYS["rot"][1])
        add(SENSOR, cols[offset : offset + 3], OBJECT_KEYS["linvel"][1])
        add(SENSOR, cols[offset + 3 : offset + 6], OBJECT_KEYS["angvel"][1])
        add(GOAL, np.arange(3))
        if len(rows) != env._obs_dim:
            raise RuntimeError(f"StepKernel: {len(rows)} observation columns for an observation of {env._obs_dim}")
        table = np.array(rows)
        self.src, self.col = table[:, 0].astype(np.int64), table[:, 1].astype(np.int64)
        # the observation's runs of columns from one source, [R, 3] (source, first, end): the kernel's
        # inner loops then branch per run, not per column
        starts = np.flatnonzero(np.r_[True, np.diff(self.src) != 0])
        self.runs = np.stack([self.src[starts], starts, np.r_[starts[1:], len(self.src)]], axis=1)
        self.scale, self.lo, self.span = table[:, 2].copy(), table[:, 3].copy(), table[:, 4].copy()
        self.tips = np.ascontiguousarray(cols[0:15], np.int64)  # the fingertip positions' sensor columns
        self.reward_fn = env.reward_fn  # the reward it computes (the env falls back to numpy if it changes)
        self.preset, self.params = _reward_params(env.reward_fn)
        self.num_columns = len(env.reward_fn.components) + 1
        self._no_hulls = np.zeros((1, 1, 3))
        self.root, self.finger = _indices(env._root_ctrl), _indices(env._finger_ctrl)

    def act(self, action: np.ndarray) -> bool:
        """Write a finite ``[N, 24]`` action, clipped, into ``env.prev_action`` and mapped into the
        controls, as the env's numpy path does; False, writing nothing, if any value is not finite."""
        env = self.env
        return _kernels[1](action, env.prev_action, env.physics.ctrl, self.root, self.finger, env._lo, env._span)

    def __call__(self, a_z: np.ndarray, truncated: np.ndarray, unstable: np.ndarray, reset: bool):
        env = self.env
        sc, ph, n = env.scene, env.physics, env.num_envs
        hulls = self._no_hulls
        if self.preset == REFERENCE_LIFTED and not reset:
            if env._hulls is None:
                env.object_low_z()  # builds the hulls (and their padded stack where tasks differ)
            hulls = env._hulls[0][None] if len(env._hulls) == 1 else env._padded_hulls
        obs = np.empty((n, env._obs_dim), np.float32)
        columns = np.empty((n, self.num_columns), np.float32)
        flags = np.empty((n, 6), np.bool_)
        _kernels[0](ph.sensordata, ph.qpos, ph.qvel, ph.qfrc_actuator, ph.xpos.reshape(n, -1), ph.xmat.reshape(n, -1),
                ph.site_xpos.reshape(n, -1), env.prev_action, sc.target, self.col, self.scale, self.lo, self.span,
                self.runs, env.obs_clip, sc.object_body, sc.palm_site, self.tips, np.ascontiguousarray(a_z, np.float64),
                self.preset, self.params, env.rest_height, hulls, env.task_of, SUCCESS_TOLERANCE,
                np.ascontiguousarray(unstable, np.bool_), np.ascontiguousarray(truncated, np.bool_), env.success,
                reset, obs, columns, flags)  # fmt: skip
        return obs, columns, flags


def _compile():
    import numba

    @numba.njit(nogil=True, cache=True)
    def norm3(x, y, z):  # numpy's np.sqrt(np.add.reduce(v * v)): squares summed left to right
        return np.sqrt(x * x + y * y + z * z)

    @numba.njit(nogil=True, cache=True)
    def low_z(xmat, obj, hull, oz, i):  # the object's lowest point: its origin + min over hull vertices of up . v
        ux, uy, uz = xmat[i, 9 * obj + 6], xmat[i, 9 * obj + 7], xmat[i, 9 * obj + 8]
        low = np.inf
        for v in range(hull.shape[0]):
            h = hull[v, 0] * ux + hull[v, 1] * uy + hull[v, 2] * uz
            low = h if h < low else low
        return oz + low

    @numba.njit(nogil=True, cache=True, inline="always")
    def bounded(v, clip):  # numpy casts to float32, clips to +-clip and zeroes NaN: the same values, as clip
        # is a float32 and rounding is monotonic
        if v != v:
            return 0.0
        if v > clip:
            return clip
        if v < -clip:
            return -clip
        return v

    @numba.njit(nogil=True, cache=True)
    def step_kernel(sd, qpos, qvel, qfrc, xpos, xmat, sxpos, prev, target, col, scale, lo, span, runs, clip,
                    obj, palm, tips, a_z, preset, p, rest_z, hulls, task_of, tol, unstable, truncated, success,
                    reset, out, columns, flags):  # fmt: skip
        n = out.shape[0]
        k = columns.shape[1]
        for i in range(n):
            ox, oy, oz = xpos[i, 3 * obj], xpos[i, 3 * obj + 1], xpos[i, 3 * obj + 2]
            gx, gy, gz = target[0] - ox, target[1] - oy, target[2] - oz
            for r in range(runs.shape[0]):  # one source per run: a branch per run, none per column
                s, first, end = runs[r, 0], runs[r, 1], runs[r, 2]
                if s == SENSOR:
                    for j in range(first, end):
                        out[i, j] = bounded(sd[i, col[j]] * scale[j], clip)
                elif s == QPOS:
                    for j in range(first, end):
                        out[i, j] = bounded((qpos[i, col[j]] - lo[j]) * 2.0 / span[j] - 1.0, clip)
                elif s == QVEL:
                    for j in range(first, end):
                        out[i, j] = bounded(qvel[i, col[j]] * scale[j], clip)
                elif s == QFRC:
                    for j in range(first, end):
                        out[i, j] = bounded(qfrc[i, col[j]] * scale[j], clip)
                elif s == XPOS:
                    for j in range(first, end):
                        out[i, j] = bounded(xpos[i, col[j]] * scale[j], clip)
                elif s == XMAT:
                    for j in range(first, end):
                        out[i, j] = bounded(xmat[i, col[j]] * scale[j], clip)
                elif s == SITE_XPOS:
                    for j in range(first, end):
                        out[i, j] = bounded(sxpos[i, col[j]] * scale[j], clip)
                elif s == PREV_ACTION:
                    for j in range(first, end):
                        out[i, j] = bounded(prev[i, col[j]] * scale[j], clip)
                else:
                    for j in range(first, end):
                        c = col[j]
                        out[i, j] = bounded((gx if c == 0 else (gy if c == 1 else gz)) * scale[j], clip)
            d_goal = norm3(gx, gy, gz)
            held = d_goal <= tol and not unstable[i]
            if reset or unstable[i]:  # no reward at a reset; a diverged simulation earns nothing
                for j in range(k):
                    columns[i, j] = 0.0
            else:
                d_fing = 0.0
                for t in range(5):
                    d_fing += norm3(sd[i, tips[3 * t]] - ox, sd[i, tips[3 * t + 1]] - oy, sd[i, tips[3 * t + 2]] - oz)
                if preset == PAPER:  # w_reach, w_lift, w_move, w_bonus, lambda_f1, lambda_0
                    reach = -p[0] * d_fing
                    lift = p[1] * (1.0 + a_z[i]) if (d_fing < p[4] and d_goal > p[5]) else 0.0
                    move = -p[2] * d_goal + (1.0 / (1.0 + p[3] * d_goal) if d_goal < p[5] else 0.0)
                    columns[i, 0], columns[i, 1], columns[i, 2] = reach, lift, move
                    columns[i, 3] = 0.0 + reach + lift + move
                else:  # w_fing, w_palm, fing_cap, palm_cap, fing_ready, palm_ready, lift_height, high_height,
                    # move_offset, w_move, w_bonus, bonus_dist, and the lift gate's constant
                    d_fing = p[2] if d_fing > p[2] else d_fing  # np.minimum: a NaN stays NaN
                    px, py, pz = sxpos[i, 3 * palm] - ox, sxpos[i, 3 * palm + 1] - oy, sxpos[i, 3 * palm + 2] - oz
                    d_palm = norm3(px, py, pz)
                    d_palm = p[3] if d_palm > p[3] else d_palm
                    ready = d_fing <= p[4] and d_palm <= p[5]
                    if preset == REFERENCE:
                        gate = oz >= p[12]
                    elif preset == REFERENCE_REST:
                        gate = oz >= rest_z[i] + p[12]
                    else:
                        gate = low_z(xmat, obj, hulls[task_of[i] if hulls.shape[0] > 1 else 0], oz, i) >= p[12]
                    lift = 0.1 + 0.1 * a_z[i] if (ready and gate) else 0.0
                    lift = 0.2 if (ready and oz >= p[7]) else lift
                    move = p[8] - p[9] * d_goal if ready else 0.0
                    bonus = 1.0 / (1.0 + p[10] * d_goal) if (ready and d_goal <= p[11]) else 0.0
                    reach, palm_term = -p[0] * d_fing, -p[1] * d_palm
                    columns[i, 0], columns[i, 1], columns[i, 2], columns[i, 3] = reach, palm_term, lift, move
                    columns[i, 4] = bonus
                    columns[i, 5] = 0.0 + reach + palm_term + lift + move + bonus
                success[i] = success[i] or held
            flags[i, 0] = success[i]
            flags[i, 1] = held
            flags[i, 2] = unstable[i]
            flags[i, 3] = truncated[i]
            flags[i, 4] = truncated[i]
            flags[i, 5] = False

    @numba.njit(nogil=True, cache=True)
    def action_kernel(action, prev, ctrl, root, finger, lo, span):
        n, dim = action.shape
        for i in range(n):
            for j in range(dim):
                if not np.isfinite(action[i, j]):
                    return False
        for i in range(n):
            for j in range(dim):
                v = np.float64(action[i, j])
                prev[i, j] = -1.0 if v < -1.0 else (1.0 if v > 1.0 else v)  # np.clip
            for j in range(len(root)):
                ctrl[i, root[j]] = prev[i, j]
            for j in range(len(finger)):  # the finger targets mapped linearly onto the actuators' ranges
                ctrl[i, finger[j]] = lo[j] + 0.5 * (prev[i, len(root) + j] + 1.0) * span[j]
        return True

    return step_kernel, action_kernel
