"""``DexGraspEnv``: N floating Shadow Hands grasping and lifting objects, natively batched.

All N simulations run in one process on MuJoCo's C thread pool
(:class:`~torchrl_dexgrasp.sim.physics.BatchedPhysics`); each env can show a different task
(object, scale, resting-pose pool), re-assigned between episodes without rebuilding.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable, Sequence

import numpy as np
import torch
from scipy.spatial import ConvexHull
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Composite, Unbounded
from torchrl.envs import EnvBase

from torchrl_dexgrasp.envs import kernels
from torchrl_dexgrasp.envs.kernels import StepKernel
from torchrl_dexgrasp.envs.observations import GOAL_KEY, OBJECT_KEYS, ROBOT_KEYS, STATE_KEYS
from torchrl_dexgrasp.envs.rewards import SUCCESS_TOLERANCE, make_reward, object_at_target
from torchrl_dexgrasp.objects.builtin import builtin_tasks
from torchrl_dexgrasp.objects.tasks import Task
from torchrl_dexgrasp.sim.physics import BatchedPhysics
from torchrl_dexgrasp.sim.scene import GraspScene, ObjectAsset, SceneConfig

logger = logging.getLogger(__name__)

ACTION_DIM = 24
#: Control steps per episode, the paper's (and every evaluation's default).
EPISODE_LENGTH = 200
#: Clearance between the lowest point of a spawned object and the table top, metres.
SPAWN_CLEARANCE = 0.005

@dataclasses.dataclass(frozen=True)
class TaskDraw:
    """What a task sampler assigns to the envs being reset: the task (object + scale) and, at the
    paper's task level, the resting pose and yaw too, so that whoever assigns a task knows its
    initial object cloud P_0 (:func:`initial_quat`).

    Args:
        task: ``[k]`` task ids.
        pose: ``[k]`` resting-pose indices into the task's ``rest_quats``; -1 (or None for all):
            the env draws one by the poses' probabilities.
        yaw: ``[k]`` yaw angles about z, radians; NaN (or None for all): the env draws one uniformly.
    """

    task: np.ndarray
    pose: np.ndarray | None = None
    yaw: np.ndarray | None = None


#: A task sampler: (env ids [k], per-env generators) -> task ids [k], or a :class:`TaskDraw`.
TaskSampler = Callable[[np.ndarray, Sequence[np.random.Generator]], "np.ndarray | TaskDraw"]


def initial_quat(rest_quat: np.ndarray, yaw: float) -> np.ndarray:
    """The object's spawn orientation (w, x, y, z): resting pose ``rest_quat``, then ``yaw`` about z."""
    qyaw = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    return _quat_mul(qyaw, np.asarray(rest_quat, np.float64))


def default_tasks(scale: float = 0.10) -> list[Task]:
    """The built-in tasks: box, cube, cylinder, sphere, capsule and ellipsoid at ``scale``."""
    return builtin_tasks(scale=scale)


def scene_for_tasks(tasks: Sequence[Task], config: SceneConfig | None = None) -> GraspScene:
    """A scene whose object catalogue holds one asset per task. ``config.max_parts`` is raised to
    the tasks' largest number of convex parts where it is smaller (it is a capacity, not physics)."""
    need = max(len(t.parts) for t in tasks)
    config = config or SceneConfig()
    if config.max_parts < need:
        config = dataclasses.replace(config, max_parts=need)
    return GraspScene([ObjectAsset(t.name, t.parts) for t in tasks], config)


def task_id_array(task_ids, num_tasks: int) -> np.ndarray:
    """``task_ids`` as a non-empty int64 array of indices into ``num_tasks`` tasks; a clear error otherwise."""
    arr = np.asarray(task_ids.cpu() if isinstance(task_ids, torch.Tensor) else task_ids).reshape(-1)
    if arr.size == 0:
        raise ValueError("task ids: the list is empty")
    if arr.dtype == bool or not np.issubdtype(arr.dtype, np.integer):
        raise TypeError(f"task ids must be integers, got {arr[:5].tolist()} ({arr.dtype})")
    if arr.min() < 0 or arr.max() >= num_tasks:
        bad = arr[(arr < 0) | (arr >= num_tasks)]
        raise ValueError(f"task ids must lie in [0, {num_tasks}), got {bad[:5].tolist()}")
    return arr.astype(np.int64)


#: Task sampler classes whose state a checkpoint stores (:func:`register_task_sampler`).
TASK_SAMPLERS: dict[str, type] = {}


def register_task_sampler(cls: type) -> type:
    """Class decorator: let checkpoints store and rebuild samplers of ``cls``. Its instances'
    attributes (``vars``) must be numpy arrays and plain types; it is rebuilt without ``__init__``."""
    TASK_SAMPLERS[cls.__name__] = cls
    return cls


def task_sampler_state(sampler) -> dict | None:
    """A sampler as plain data (None, with a warning, for a class that is not registered)."""
    if TASK_SAMPLERS.get(type(sampler).__name__) is not type(sampler):
        logger.warning("task sampler %s is not registered (register_task_sampler): a resumed run restarts it "
                       "with the sampler the env is built with", type(sampler).__name__)  # fmt: skip
        return None
    return {"class": type(sampler).__name__, "attrs": dict(vars(sampler))}


def task_sampler_from_state(state: dict):
    """Rebuild :func:`task_sampler_state`'s output."""
    if state["class"] not in TASK_SAMPLERS:
        raise ValueError(f"unknown task sampler {state['class']!r}; registered: {sorted(TASK_SAMPLERS)}")
    sampler = object.__new__(TASK_SAMPLERS[state["class"]])
    vars(sampler).update(state["attrs"])
    return sampler


@register_task_sampler
class UniformTaskSampler:
    """Each reset draws a task uniformly from ``task_ids``, with the env's own generator."""

    def __init__(self, task_ids: Sequence[int]):
        self.task_ids = np.asarray(task_ids, np.int64)
        if self.task_ids.size == 0:
            raise ValueError("the task pool is empty")

    def __call__(self, env_ids: np.ndarray, generators: Sequence[np.random.Generator]) -> np.ndarray:
        return np.array([self.task_ids[generators[i].integers(len(self.task_ids))] for i in env_ids], np.int64)


@register_task_sampler
class FixedTaskSampler:
    """Env ``i`` always runs ``task_ids[i % len(task_ids)]`` (contiguous blocks if ``blocks``)."""

    def __init__(self, task_ids: Sequence[int], num_envs: int, blocks: bool = False):
        task_ids = np.asarray(task_ids, np.int64)
        if task_ids.size == 0:
            raise ValueError("the task list is empty")
        idx = np.arange(num_envs)
        self.assignment = task_ids[idx * len(task_ids) // num_envs] if blocks else task_ids[idx % len(task_ids)]

    def __call__(self, env_ids: np.ndarray, generators: Sequence[np.random.Generator]) -> np.ndarray:
        return self.assignment[env_ids]


@register_task_sampler
class PoseTaskSampler:
    """Tasks at the paper's level: ``(task, resting pose, yaw)`` triples, drawn uniformly per reset
    (``mode="uniform"``) or pinned to envs (``"fixed"``: env ``i`` runs triple ``i % M``).

    Examples:
        >>> env = DexGraspEnv(num_envs=2, seed=0)
        >>> env.task_sampler = PoseTaskSampler([0, 1], poses=[0, 0], yaws=[0.0, 1.5], mode="fixed")
        >>> _ = env.reset(); env.task_of.tolist()
        [0, 1]
    """

    def __init__(self, tasks: Sequence[int], poses: Sequence[int], yaws: Sequence[float], mode: str = "uniform"):
        self.tasks = np.asarray(tasks, np.int64).reshape(-1)
        self.poses = np.asarray(poses, np.int64).reshape(-1)
        self.yaws = np.asarray(yaws, np.float64).reshape(-1)
        if not (len(self.tasks) == len(self.poses) == len(self.yaws)) or not len(self.tasks):
            raise ValueError("tasks, poses and yaws must be non-empty and of one length")
        if mode not in ("uniform", "fixed"):
            raise ValueError(f"mode must be 'uniform' or 'fixed', got {mode!r}")
        self.mode = mode

    def __call__(self, env_ids: np.ndarray, generators: Sequence[np.random.Generator]) -> TaskDraw:
        if self.mode == "fixed":
            pick = env_ids % len(self.tasks)
        else:
            pick = np.array([generators[i].integers(len(self.tasks)) for i in env_ids], np.int64)
        return TaskDraw(self.tasks[pick], self.poses[pick], self.yaws[pick])


class DexGraspEnv(EnvBase):
    """Grasp an object on a table with a floating Shadow Hand and lift it to a target point.

    Action ``[N, 24]`` in [-1, 1]: ``a[:, 0:3]`` root force along world x, y, z, ``a[:, 3:6]``
    root torque about the root hinges, ``a[:, 6:24]`` the 18 finger position targets mapped
    linearly onto the actuators' ranges. Observation: separate keys under ``"robot"`` and
    ``"object"`` plus ``"goal_rel_pos"`` (see :mod:`~torchrl_dexgrasp.envs.observations`);
    :func:`~torchrl_dexgrasp.envs.observations.state_observation` concatenates them.
    Episodes end by truncation only, after ``episode_length`` control steps, or when a
    simulation diverges (``("info", "sim_unstable")``).

    Per-step info under ``"info"``: each reward component, ``success`` (the object reached
    the target at some step of this episode, the reference code's test), ``success_held``
    (the object is at the target now; read at the last step of an episode, this is the
    paper's test), ``sim_unstable``, ``task_id``.

    Args:
        tasks: the task catalogue (a list of tasks or a
            :class:`~torchrl_dexgrasp.objects.tasks.TaskSet`, e.g. one split or subset of the
            procedural benchmark); defaults to :func:`default_tasks`.
        num_envs: N.
        reward: reward preset, ``"paper"``, ``"reference"``, ``"reference_rest"`` or
            ``"reference_lifted"`` (:mod:`~torchrl_dexgrasp.envs.rewards`).
        episode_length: control steps per episode (200).
        scene_config: physical constants of the scene.
        nthread: MuJoCo threads (0: all CPUs).
        obs_clip: observations are clipped to +-this (5, as the paper).
        task_sampler: how each reset picks a task; uniform over all tasks by default.
        nan_action: ``"raise"`` (default) rejects NaN/Inf actions with a ``ValueError``;
            ``"zero"`` replaces them by 0 and counts them in ``num_bad_actions``.
        device: torch device of the outputs (the physics runs on CPU, or where ``warp_device`` says).
        seed: seed of the per-env generators (random if None).
        physics: ``"mujoco"`` (default: ``mujoco.batch`` on MuJoCo's C thread pool) or ``"warp"``
            (MuJoCo Warp, :class:`~torchrl_dexgrasp.sim.warp_physics.WarpPhysics`; optional,
            ``pip install "torchrl-dexgrasp[warp]"``).
        warp_device: the Warp device of ``physics="warp"`` (``"cuda"``; ``"cpu"`` for checks).
        kernel: how the step's own work (the action's mapping, observation, reward, success) is
            computed: ``"numba"`` (compiled passes over the envs, :mod:`~torchrl_dexgrasp.envs.kernels`),
            ``"numpy"`` (the reference, array by array) or ``"auto"`` (numba where it imports, else
            numpy). Both give the same outputs, bit for bit.

    Examples:
        >>> env = DexGraspEnv(num_envs=4, seed=0)
        >>> td = env.rollout(3)
        >>> td["next", "info", "success"].shape
        torch.Size([4, 3, 1])
    """

    batch_locked = True

    def __init__(
        self,
        tasks: Sequence[Task] | None = None,
        num_envs: int = 16,
        *,
        reward: str = "paper",
        episode_length: int = EPISODE_LENGTH,
        scene_config: SceneConfig | None = None,
        nthread: int = 0,
        obs_clip: float = 5.0,
        task_sampler: TaskSampler | None = None,
        nan_action: str = "raise",
        device: torch.device | str = "cpu",
        seed: int | None = None,
        physics: str = "mujoco",
        warp_device: str = "cuda",
        kernel: str = "auto",
    ):
        for name, value in (("num_envs", num_envs), ("episode_length", episode_length), ("nthread", nthread)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise TypeError(f"{name} must be an integer, got {value!r} ({type(value).__name__})")
        if num_envs < 1 or episode_length < 1 or nthread < 0:
            raise ValueError(f"num_envs and episode_length must be >= 1 and nthread >= 0, got num_envs={num_envs}, "
                             f"episode_length={episode_length}, nthread={nthread}")  # fmt: skip
        num_envs, episode_length, nthread = int(num_envs), int(episode_length), int(nthread)
        if nan_action not in ("raise", "zero"):
            raise ValueError(f"nan_action must be 'raise' or 'zero', got {nan_action!r}")
        if physics not in ("mujoco", "warp"):
            raise ValueError(f"physics must be 'mujoco' or 'warp', got {physics!r}")
        if kernel not in ("auto", "numba", "numpy"):
            raise ValueError(f"kernel must be 'auto', 'numba' or 'numpy', got {kernel!r}")
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.tasks = list(tasks) if tasks is not None else default_tasks()
        if not self.tasks:
            raise ValueError("tasks must not be empty")
        self.num_envs = num_envs
        self.episode_length = int(episode_length)
        self.obs_clip = float(obs_clip)
        self.nan_action = nan_action
        self.reward_fn = make_reward(reward)
        self.scene = scene_for_tasks(self.tasks, scene_config)
        if physics == "warp":
            from torchrl_dexgrasp.sim.warp_physics import WarpPhysics

            self.physics = WarpPhysics(self.scene, num_envs, device=warp_device)
        else:
            self.physics = BatchedPhysics(self.scene, num_envs, nthread)
        self.task_sampler: TaskSampler = task_sampler or UniformTaskSampler(np.arange(len(self.tasks)))
        self.substeps = self.scene.config.substeps

        sc = self.scene
        self._lo = sc.finger_ctrlrange[:, 0]
        self._span = sc.finger_ctrlrange[:, 1] - sc.finger_ctrlrange[:, 0]
        self._jlo = sc.finger_range[:, 0]
        self._jspan = sc.finger_range[:, 1] - sc.finger_range[:, 0]
        # index arrays as slices where they are contiguous runs (views and plain copies, no fancy indexing)
        self._root_ctrl, self._finger_ctrl = _as_slice(sc.root_actuators), _as_slice(sc.finger_actuators)
        self._finger_qpos, self._finger_dof = _as_slice(sc.finger_qpos), _as_slice(sc.finger_dof)
        self._lowest = {}  # (task, pose) -> lowest point of the posed object
        self._hulls = None  # per task, its convex-hull vertices [V, 3], built on first use (object_low_z)
        self._padded_hulls = self._env_hulls = None  # the same, padded; and each env's own (several tasks)
        specs = [*ROBOT_KEYS.values(), *OBJECT_KEYS.values(), (3, 1.0)]
        self._obs_dims = [d for d, _ in specs]
        self._obs_scales = [s for _, s in specs]  # applied in float64, before the one cast to float32
        self._obs_dim = int(sum(self._obs_dims))
        self._reward_keys = [f"r_{c}" for c in self.reward_fn.components]
        # the sensor columns the observation reads, gathered in one take, in the observation's
        # order: fingertip pos, quat, linvel, angvel (13 per tip), force, torque (6 per tip), object vel
        kin, wr, ov = sc.sensor_tip_kinematics, sc.sensor_tip_wrench, sc.sensor_object_vel
        blocks = [[kin + 13 * j + c for j in range(5) for c in range(lo, hi)] for lo, hi in ((0, 3), (3, 7), (7, 10),
                                                                                              (10, 13))]  # fmt: skip
        blocks += [[wr + 6 * j + c for j in range(5) for c in range(lo, hi)] for lo, hi in ((0, 3), (3, 6))]
        blocks += [[ov + c for c in range(6)]]
        self._sensor_cols = np.concatenate(blocks)

        self.task_of = np.zeros(num_envs, np.int64)
        self.step_count = np.zeros(num_envs, np.int64)
        self.prev_action = np.zeros((num_envs, ACTION_DIM), np.float64)
        self.success = np.zeros(num_envs, bool)
        self.initial_object_quat = np.tile([1.0, 0.0, 0.0, 0.0], (num_envs, 1))  # spawn orientation (w, x, y, z)
        self.initial_pose = np.zeros(num_envs, np.int64)  # resting-pose index of the episode
        self.rest_height = np.zeros(num_envs)  # object-origin height above the table top at rest, per episode
        self.num_unstable = 0
        self.num_bad_actions = 0
        self._generators: list[np.random.Generator] = []
        self._kernel = self._make_kernel(kernel)
        self._make_specs()
        self._set_seed(seed)

    def _make_kernel(self, kernel: str) -> StepKernel | None:
        """The compiled step kernel ``kernel`` asks for, or None for the numpy path."""
        if kernel == "numpy":
            return None
        why = kernels.numba_missing() or (None if kernels.supports(self.reward_fn) else
                                          f"it does not know the reward {type(self.reward_fn).__name__}")  # fmt: skip
        if why is None:
            return StepKernel(self)
        if kernel == "numba":
            raise RuntimeError(f"DexGraspEnv(kernel='numba'): {why}; pass kernel='numpy' or 'auto'")
        logger.info("DexGraspEnv: the numpy step path (%s)", why)
        return None

    @property
    def kernel(self) -> str:
        """``"numba"`` or ``"numpy"``: which path computes the step's action mapping, observation,
        reward and success."""
        return "numpy" if self._kernel is None else "numba"

    # ------------------------------------------------------------------ specs
    def _make_specs(self) -> None:
        n = self.batch_size
        f32 = torch.float32
        robot = Composite({k: Unbounded((*n, d), dtype=f32) for k, (d, _) in ROBOT_KEYS.items()}, shape=n)
        obj = Composite({k: Unbounded((*n, d), dtype=f32) for k, (d, _) in OBJECT_KEYS.items()}, shape=n)
        info = {f"r_{c}": Unbounded((*n, 1), dtype=f32) for c in self.reward_fn.components}
        for k in ("success", "success_held", "sim_unstable"):
            info[k] = Binary(n=1, shape=(*n, 1), dtype=torch.bool)
        info["task_id"] = Unbounded((*n, 1), dtype=torch.int64)
        self.observation_spec = Composite(
            robot=robot, object=obj, **{GOAL_KEY: Unbounded((*n, 3), dtype=f32)},
            info=Composite(info, shape=n), shape=n,
        )  # fmt: skip
        self.action_spec = Bounded(-1.0, 1.0, (*n, ACTION_DIM), dtype=f32)
        self.reward_spec = Unbounded((*n, 1), dtype=f32)
        self.full_done_spec = Composite(
            done=Binary(n=1, shape=(*n, 1), dtype=torch.bool),
            terminated=Binary(n=1, shape=(*n, 1), dtype=torch.bool),
            truncated=Binary(n=1, shape=(*n, 1), dtype=torch.bool),
            shape=n,
        )

    # ------------------------------------------------------------------ tasks
    def set_tasks(self, task_ids: Sequence[int], mode: str = "uniform") -> None:
        """Change which tasks the envs run from their next reset on (no rebuild).

        Args:
            task_ids: indices into ``self.tasks``.
            mode: ``"uniform"`` draws a task per reset from ``task_ids``; ``"fixed"`` pins
                env ``i`` to ``task_ids[i % len(task_ids)]``; ``"blocks"`` to contiguous
                blocks of envs per task, as the reference code assigns objects.
        """
        task_ids = task_id_array(task_ids, len(self.tasks))
        if mode == "uniform":
            self.task_sampler = UniformTaskSampler(task_ids)
        elif mode in ("fixed", "blocks"):
            self.task_sampler = FixedTaskSampler(task_ids, self.num_envs, blocks=mode == "blocks")
        else:
            raise ValueError(f"mode must be 'uniform', 'fixed' or 'blocks', got {mode!r}")

    # ------------------------------------------------------------------ seeding
    def _set_seed(self, seed: int | None) -> None:
        root = np.random.SeedSequence(seed)
        self._generators = [np.random.default_rng(s) for s in root.spawn(self.num_envs)]

    # ------------------------------------------------------------------ checkpointing
    def get_env_state(self) -> dict:
        """Everything that determines this env's future: simulation states, objects, step
        counters, episode flags, task sampler and the per-env generators (numpy arrays and plain
        types: a safe checkpoint stores it).

        With :meth:`set_env_state` on an env built with the same tasks and ``num_envs``, and
        the same actions, the restored env steps bit-identically (``tests/envs``). The last
        observation is not part of it: keep the tensordict the policy reads next (the PPO
        stage stores the collector's).
        """
        return {
            "physics": self.physics.get_state(), "task_of": self.task_of.copy(),
            "step_count": self.step_count.copy(), "prev_action": self.prev_action.copy(),
            "success": self.success.copy(), "initial_object_quat": self.initial_object_quat.copy(),
            "initial_pose": self.initial_pose.copy(),
            "num_unstable": self.num_unstable, "num_bad_actions": self.num_bad_actions,
            "task_sampler": task_sampler_state(self.task_sampler),
            "generators": [g.bit_generator.state for g in self._generators],
            "num_envs": self.num_envs, "num_tasks": len(self.tasks),
        }  # fmt: skip

    def set_env_state(self, state: dict) -> None:
        """Restore :meth:`get_env_state`'s output."""
        if state["num_envs"] != self.num_envs or state["num_tasks"] != len(self.tasks):
            raise ValueError(f"env state is for {state['num_envs']} envs and {state['num_tasks']} tasks; this env "
                             f"has {self.num_envs} envs and {len(self.tasks)} tasks")  # fmt: skip
        self.physics.set_state(state["physics"])
        for name in ("task_of", "step_count", "prev_action", "success", "initial_object_quat", "initial_pose"):
            if name in state:  # states saved before initial_pose existed lack it
                getattr(self, name)[...] = state[name]
        for i, (task, pose) in enumerate(zip(self.task_of, self.initial_pose)):  # derived, not stored
            self.rest_height[i] = -self._lowest_point(int(task), int(pose))
        self.num_unstable, self.num_bad_actions = state["num_unstable"], state["num_bad_actions"]
        sampler = state["task_sampler"]
        if isinstance(sampler, dict):
            self.task_sampler = task_sampler_from_state(sampler)
        elif sampler is not None:  # a checkpoint from before the safe format pickled the sampler itself
            self.task_sampler = sampler
        for gen, gstate in zip(self._generators, state["generators"]):
            gen.bit_generator.state = gstate

    # ------------------------------------------------------------------ reset
    def _lowest_point(self, task: int, pose: int) -> float:
        """The lowest point of task ``task``'s object in resting pose ``pose``, relative to its
        origin (a yaw about z leaves it where it is)."""
        key = (task, pose)
        if key not in self._lowest:
            self._lowest[key] = self.scene.object_lowest_point(task, self.tasks[task].rest_quats[pose])
        return self._lowest[key]

    def _spawn_height(self, task: int, pose: int) -> float:
        return max(self.scene.config.object_spawn_height, SPAWN_CLEARANCE - self._lowest_point(task, pose))

    def _reset_sims(self, ids: np.ndarray) -> None:
        draw = self.task_sampler(ids, self._generators)
        if not isinstance(draw, TaskDraw):
            draw = TaskDraw(np.asarray(draw))
        new_tasks = np.asarray(draw.task, np.int64).reshape(-1)
        if new_tasks.shape != ids.shape or (new_tasks.min() < 0 or new_tasks.max() >= len(self.tasks)):
            raise ValueError(f"the task sampler must return {len(ids)} task ids in [0, {len(self.tasks)}), "
                             f"got {new_tasks.tolist()[:10]}")  # fmt: skip
        poses = np.full(len(ids), -1) if draw.pose is None else np.asarray(draw.pose, np.int64).reshape(-1)
        yaws = np.full(len(ids), np.nan) if draw.yaw is None else np.asarray(draw.yaw, np.float64).reshape(-1)
        changed = self.physics.object_of[ids] != new_tasks
        if changed.any():
            self.physics.set_objects(ids[changed], new_tasks[changed])
        self.task_of[ids] = new_tasks
        self.physics.reset(ids)
        qpos = self.physics.qpos
        adr = self.scene.object_qpos
        for i, task, pose, yaw in zip(ids, new_tasks, poses, yaws):
            gen = self._generators[i]
            rest, probs = self.tasks[task].rest_quats, self.tasks[task].rest_probs
            if pose < 0:  # drawn here (the generator's draws are those of a plain task-level reset)
                pose = int(gen.choice(len(rest), p=probs)) if probs is not None else int(gen.integers(len(rest)))
            elif pose >= len(rest):
                raise ValueError(f"task {task} has {len(rest)} resting poses; pose {pose} was assigned")
            if np.isnan(yaw):
                yaw = gen.uniform(-np.pi, np.pi)
            quat = initial_quat(rest[pose], yaw)
            qpos[i, adr : adr + 3] = (0.0, 0.0, self._spawn_height(int(task), pose))
            qpos[i, adr + 3 : adr + 7] = quat
            self.initial_object_quat[i] = quat
            self.initial_pose[i] = pose
            self.rest_height[i] = -self._lowest_point(int(task), pose)
        self.physics.forward(ids)
        self.step_count[ids] = 0
        self.prev_action[ids] = 0.0
        self.success[ids] = False

    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict["_reset"].reshape(self.num_envs).cpu().numpy()
            ids = np.flatnonzero(mask)
        else:
            ids = np.arange(self.num_envs)
        if len(ids):
            self._reset_sims(ids)
        zeros = np.zeros(self.num_envs, bool)
        return self._observe(np.zeros(self.num_envs), zeros, zeros, reset=True)

    # ------------------------------------------------------------------ step
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action", None)
        if action is None:
            keys = sorted(map(str, tensordict.keys()))
            raise KeyError(f"DexGraspEnv.step: no 'action' in the tensordict (it has {keys})")
        if tuple(action.shape) != (self.num_envs, ACTION_DIM):
            raise ValueError(f"DexGraspEnv.step: action of shape {list(action.shape)}; expected "
                             f"[{self.num_envs}, {ACTION_DIM}] (num_envs, root force 3 + torque 3 + fingers 18)")
        if action.is_complex() or action.dtype == torch.bool:
            raise TypeError(f"DexGraspEnv.step: action of dtype {action.dtype}; expected a real (float) tensor")
        if action.dtype not in (torch.float32, torch.float64):
            action = action.to(torch.float64)
        action = action.detach().cpu().numpy()  # a view of a CPU float tensor
        if self._kernel is None or not self._kernel.act(action):  # the kernel writes only finite actions
            self._act_numpy(action)
        unstable = self.physics.step(self.substeps)
        np.add(self.step_count, 1, out=self.step_count)  # in place (`+=` would go through nn.Module.__setattr__)
        if unstable.any():
            self.num_unstable += int(unstable.sum())
            logger.warning("%d simulations diverged and are truncated", int(unstable.sum()))
        truncated = (self.step_count >= self.episode_length) | unstable
        return self._observe(self.prev_action[:, 2], truncated, unstable)

    def _step_proc_data(self, next_tensordict_out: TensorDictBase) -> TensorDictBase:
        """torchrl's completion of a step's output (missing done keys filled in, the reward reshaped to its
        spec) has nothing to do here: ``_step`` returns every done key and the ``[N, 1]`` reward by
        construction. Skipped unless ``run_type_checks`` is set (a TransformedEnv over this env never
        calls it: it completes its own output)."""
        if self.run_type_checks:
            return super()._step_proc_data(next_tensordict_out)
        return next_tensordict_out

    def _act_numpy(self, action: np.ndarray) -> None:
        """Clip ``action`` into ``prev_action`` and map it into the controls; non-finite values raise
        or become 0 (``nan_action``)."""
        if not np.isfinite(action).all():  # the per-env mask only when the whole-array test fails
            bad = ~np.isfinite(action).all(axis=1)
            if self.nan_action == "raise":
                raise ValueError(
                    f"non-finite action in envs {np.flatnonzero(bad)[:10].tolist()}; "
                    "pass nan_action='zero' to DexGraspEnv to replace them by 0 instead"
                )
            self.num_bad_actions += int(bad.sum())
            action = np.where(np.isfinite(action), action, 0.0)
        # clipped straight into the float64 prev_action (the physics step does not read it; exact:
        # +-1 is a float32 and widening is exact)
        action = np.clip(action, -1.0, 1.0, out=self.prev_action)
        ctrl = self.physics.ctrl
        ctrl[:, self._root_ctrl] = action[:, :6]
        ctrl[:, self._finger_ctrl] = self._lo + 0.5 * (action[:, 6:] + 1.0) * self._span

    # ------------------------------------------------------------------ observation
    def _observe(self, a_z: np.ndarray, truncated: np.ndarray, unstable: np.ndarray,
                 reset: bool = False) -> TensorDictBase:  # fmt: skip
        if self._kernel is not None and self._kernel.reward_fn is self.reward_fn:
            flat, columns, flags = self._kernel(a_z, truncated, unstable, reset)
        else:  # the numpy path, or a reward set after the kernel was built
            flat, columns, flags = self._observe_numpy(a_z, truncated, unstable, reset)
        return self._pack(flat, columns, flags, reset)

    def _observe_numpy(self, a_z: np.ndarray, truncated: np.ndarray, unstable: np.ndarray,
                       reset: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
        """The observation ``[N, D]`` float32, the reward's parts and sum ``[N, K + 1]`` float32 and the
        flags ``[N, 6]`` (success, success_held, sim_unstable, done, truncated, terminated), array by
        array; updates ``self.success``."""
        sc, ph, n = self.scene, self.physics, self.num_envs
        sensors = ph.sensordata[:, self._sensor_cols]  # one gather; its column blocks are 2-D views
        tips_flat = sensors[:, 0:15]
        obj_pos = ph.xpos[:, sc.object_body]
        palm = ph.site_xpos[:, sc.palm_site]
        joint_pos = ph.qpos[:, self._finger_qpos] - self._jlo  # a copy: to [-1, 1] over each joint's range
        joint_pos *= 2.0
        joint_pos /= self._jspan
        joint_pos -= 1.0
        robot = {
            "joint_pos": joint_pos,
            "joint_vel": ph.qvel[:, self._finger_dof],
            "joint_force": ph.qfrc_actuator[:, self._finger_dof],
            "fingertip_pos": tips_flat,
            "fingertip_quat": sensors[:, 15:35],
            "fingertip_linvel": sensors[:, 35:50],
            "fingertip_angvel": sensors[:, 50:65],
            "fingertip_force": sensors[:, 65:80],
            "fingertip_torque": sensors[:, 80:95],
            "root_pos": palm,
            "root_rot": ph.xmat[:, sc.hand_root_body],
            "prev_action": self.prev_action,
        }
        obj = {
            "pos": obj_pos,
            "rot": ph.xmat[:, sc.object_body],
            "linvel": sensors[:, 95:98],
            "angvel": sensors[:, 98:101],
        }
        tips = tips_flat.reshape(n, 5, 3)
        # scaled (new arrays: the reward reads the raw ones), gathered and cast to float32 in one
        # concatenation (each value rounded once, as a float64 scratch cast afterwards would be),
        # clipped and sanitised in place; the keys are views of this fresh array (the caller keeps
        # what it returns). Clipping after the cast is exact: +-clip is a float32, rounding is monotonic.
        pieces = [robot[k] for k in ROBOT_KEYS] + [obj[k] for k in OBJECT_KEYS] + [sc.target - obj_pos]  # [N, d]
        pieces = [p if s == 1.0 else p * s for p, s in zip(pieces, self._obs_scales)]
        flat = np.empty((n, self._obs_dim), np.float32)
        with np.errstate(over="ignore"):  # a diverged value beyond float32 becomes inf, then the clip
            np.concatenate(pieces, axis=1, out=flat, casting="same_kind")
        clip = self.obs_clip
        np.clip(flat, -clip, clip, out=flat)  # +-inf to +-clip, as nan_to_num then clip; NaN stays
        if np.isnan(np.add.reduce(flat, axis=None)):  # clipped, the sum is finite unless a NaN is left
            np.copyto(flat, 0.0, where=np.isnan(flat))
        held = object_at_target(obj_pos, sc.target, SUCCESS_TOLERANCE)
        # the reward's parts and their sum, float32 (each float64 value rounded once on assignment)
        columns = np.empty((n, len(self._reward_keys) + 1), np.float32)
        if reset:
            columns.fill(0.0)
        else:
            low_z = self.object_low_z() if self.reward_fn.needs_low_z else None
            parts = self.reward_fn(obj_pos, tips, palm, sc.target, a_z, self.rest_height, low_z)
            for j, component in enumerate(self.reward_fn.components):
                columns[:, j] = parts[component]
            columns[:, -1] = sum(parts.values())
        if unstable.any():  # a diverged simulation's state is the model default: it earns nothing
            columns[unstable] = 0.0
            held &= ~unstable
        if not reset:
            np.logical_or(self.success, held, out=self.success)
        flags = np.stack([self.success, held, unstable, truncated, truncated, np.zeros(n, bool)], axis=1)
        return flat, columns, flags

    def _pack(self, flat: np.ndarray, columns: np.ndarray, flags: np.ndarray, reset: bool) -> TensorDictBase:
        """The step's (or a reset's, without reward) output tensordict: views of the three arrays."""
        n = self.num_envs
        views = torch.from_numpy(flat).to(self.device).split(self._obs_dims, dim=1)
        robot_td, object_td = {}, {}
        out = {"robot": robot_td, "object": object_td}
        for (group, name), view in zip(STATE_KEYS[:-1], views):
            (robot_td if group == "robot" else object_td)[name] = view
        out[GOAL_KEY] = views[-1]
        # the [N, 1] columns from two buffers (one float32, one bool), split into disjoint views;
        # done and truncated are two columns of the same values, terminated a column of False
        floats = torch.from_numpy(columns).to(self.device).split(1, dim=1)
        info = dict(zip(self._reward_keys, floats))
        success, success_held, sim_unstable, done, trunc, term = torch.from_numpy(flags).to(self.device).split(1, dim=1)
        info.update(success=success, success_held=success_held, sim_unstable=sim_unstable)
        out.update(done=done, truncated=trunc, terminated=term)
        info["task_id"] = torch.from_numpy(self.task_of.reshape(n, 1).copy()).to(self.device)
        out["info"] = info
        if not reset:
            out["reward"] = floats[-1]
        # built without per-leaf validation, as torchrl's GymLikeEnv builds its step output: every leaf
        # above is [N, d] on self.device by construction (check_env_specs in tests/envs checks the result)
        return TensorDict._new_unsafe(out, batch_size=self.batch_size, device=self.device)

    def _object_hulls(self) -> list[np.ndarray]:
        """Each task's object's convex-hull vertices ``[V, 3]`` in its frame (the lowest point of
        the object is one of them)."""
        hulls = []
        for task in range(len(self.tasks)):
            verts = np.concatenate([np.asarray(v, np.float64) for v, _ in self.scene.objects[task].parts])
            hulls.append(verts[ConvexHull(verts).vertices])
        return hulls

    def object_low_z(self) -> np.ndarray:
        """``[N]``: the height of each object's lowest point above the table top, now."""
        if self._hulls is None:
            self._hulls = self._object_hulls()
            if len(self._hulls) > 1:  # [T, V_max, 3]: each task's hull padded with its first vertex
                width = max(len(h) for h in self._hulls)
                pad = [np.concatenate([h, np.repeat(h[:1], width - len(h), 0)]) for h in self._hulls]
                self._padded_hulls = np.stack(pad)
                self._env_hulls = (self.task_of.copy(), self._padded_hulls[self.task_of])  # [N, V_max, 3]
        ph, body = self.physics, self.scene.object_body
        up = ph.xmat[:, body, 6:9]  # the world z row of each object's rotation
        if len(self._hulls) == 1:
            low = (up @ self._hulls[0].T).min(axis=1)
        else:  # each env's own hull, padded to the largest (rows re-gathered only where a reset changed the task)
            tasks, hull = self._env_hulls
            changed = np.flatnonzero(tasks != self.task_of)
            if len(changed):
                tasks[changed] = self.task_of[changed]
                hull[changed] = self._padded_hulls[tasks[changed]]
            low = np.matmul(hull, up[:, :, None])[:, :, 0].min(axis=1)  # 9x faster than a product per task (64)
        return ph.xpos[:, body, 2] + low

    # ------------------------------------------------------------------ helpers
    def __repr__(self) -> str:
        return (f"DexGraspEnv(num_envs={self.num_envs}, tasks={len(self.tasks)}, "
                f"reward={self.reward_fn.name!r}, nthread={self.physics.nthread})")  # fmt: skip


def _as_slice(index: np.ndarray) -> slice | np.ndarray:
    """``index`` as the equivalent slice if it is a contiguous increasing run, else unchanged."""
    index = np.asarray(index)
    if index.ndim == 1 and len(index) and np.array_equal(index, np.arange(index[0], index[0] + len(index))):
        return slice(int(index[0]), int(index[0]) + len(index))
    return index


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of (w, x, y, z) quaternions."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ])  # fmt: skip
