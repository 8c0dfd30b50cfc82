"""Observation keys of :class:`~torchrl_dexgrasp.envs.grasp.DexGraspEnv` and their scales.

Every key is a flat ``[N, D]`` float32 tensor, clipped to +-``obs_clip`` (5, as the paper).
Positions are in the scene frame (origin at the table-top centre, metres); rotations are
row-major 3x3 matrices or (w, x, y, z) quaternions. The scales follow the reference code
(method.md 2.1) where its quantities exist here; see ``docs/env.md``.
"""

from __future__ import annotations

from collections.abc import Sequence

from torchrl.envs.transforms import CatTensors, Compose

#: key -> (dimension, scale). Order is the order of the concatenated state vector.
ROBOT_KEYS: dict[str, tuple[int, float]] = {
    "joint_pos": (22, 1.0),  # unscaled to [-1, 1] over each joint's range
    "joint_vel": (22, 0.2),
    "joint_force": (22, 2.0),  # actuator torque on each finger dof (N m)
    "fingertip_pos": (15, 1.0),
    "fingertip_quat": (20, 1.0),
    "fingertip_linvel": (15, 1.0),
    "fingertip_angvel": (15, 0.2),
    "fingertip_force": (15, 1.0),  # force sensor at the fingertip site (site frame, N)
    "fingertip_torque": (15, 10.0),  # torque sensor at the fingertip site (site frame, N m)
    "root_pos": (3, 1.0),  # palm centre
    "root_rot": (9, 1.0),
    "prev_action": (24, 1.0),
}
OBJECT_KEYS: dict[str, tuple[int, float]] = {
    "pos": (3, 1.0),
    "rot": (9, 1.0),
    "linvel": (3, 1.0),
    "angvel": (3, 0.2),
}
GOAL_KEY = "goal_rel_pos"  # target - object position, 3

#: The state observation of the paper's Table A, in the order it is concatenated.
STATE_KEYS: tuple = (
    *[("robot", k) for k in ROBOT_KEYS],
    *[("object", k) for k in OBJECT_KEYS],
    GOAL_KEY,
)
STATE_DIM = sum(d for d, _ in ROBOT_KEYS.values()) + sum(d for d, _ in OBJECT_KEYS.values()) + 3
#: What the vision policy may read besides its point cloud: the robot's own state R_t, nothing
#: derived from the simulator's object state (method.md 2.2; the reference leaks the object pose).
ROBOT_STATE_KEYS: tuple = tuple(("robot", k) for k in ROBOT_KEYS)
ROBOT_STATE_DIM = sum(d for d, _ in ROBOT_KEYS.values())


def state_observation(in_keys: Sequence = STATE_KEYS, out_key: str = "observation") -> Compose:
    """A transform concatenating the env's state keys into one ``out_key`` vector.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl_dexgrasp.envs import DexGraspEnv
        >>> env = TransformedEnv(DexGraspEnv(num_envs=2), state_observation())
        >>> env.reset()["observation"].shape
        torch.Size([2, 218])
    """
    # sort=False: CatTensors sorts its keys by default, which would scramble the documented order
    return Compose(CatTensors(in_keys=list(in_keys), out_key=out_key, del_keys=False, sort=False))


def robot_observation(out_key: str = "robot_state", leak_object_pose: bool = False) -> Compose:
    """The vision policy's honest state R_t: the robot keys concatenated into ``out_key``
    ``[N, 197]``. ``leak_object_pose`` appends the object's position and rotation (``[N, 209]``),
    the reference's leak, as a named ablation only.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl_dexgrasp.envs import DexGraspEnv
        >>> env = TransformedEnv(DexGraspEnv(num_envs=2), robot_observation())
        >>> env.reset()["robot_state"].shape
        torch.Size([2, 197])
    """
    keys = [*ROBOT_STATE_KEYS, *([("object", "pos"), ("object", "rot")] if leak_object_pose else [])]
    return state_observation(keys, out_key)
