"""Point-cloud observations of :class:`~torchrl_dexgrasp.envs.grasp.DexGraspEnv` as TorchRL transforms.

* :class:`ObjectPointCloud`: P_0, the task's object cloud in its initial pose, written on reset.
* :class:`ScenePointCloud`: the five cameras of the scene as ray-cast depth images
  (``mujoco.batch`` rays on the physics threads; no OpenGL), fused in the table frame, table
  and floor removed, each point labelled hand or object from the geom it hit, then
  down-sampled to a fixed number of points by farthest-point sampling.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import fpsample
import mujoco
import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Binary, Composite, Unbounded
from torchrl.envs.transforms import Transform

from torchrl_dexgrasp.sim.scene import GROUP_OBJECT
from torchrl_dexgrasp.transforms._episode import EpisodeConstant

#: Geom groups the rays see: the hand's visual meshes (1) as a camera would, or its collision
#: primitives (4), which are 3-4x cheaper to intersect; the object (2) either way.
_GEOM_GROUPS = {"visual": (1, GROUP_OBJECT), "collision": (4, GROUP_OBJECT)}


def _base_env(transform: Transform):
    env = transform.parent
    if env is None:
        raise RuntimeError(f"{type(transform).__name__} must be appended to a TransformedEnv over DexGraspEnv")
    base = env.base_env
    if not hasattr(base, "physics"):
        raise TypeError(f"{type(transform).__name__} needs a DexGraspEnv, got {type(base).__name__}")
    return base


def camera_rays(model: mujoco.MjModel, data: mujoco.MjData, camera_ids: Sequence[int], resolution: int,
                fovy: float) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Origins and unit directions ``[C * R * R, 3]`` of a pinhole camera's pixel centres, world frame."""
    half = np.tan(np.deg2rad(fovy) / 2)
    u = (np.arange(resolution) + 0.5) / resolution * 2 - 1
    x, y = np.meshgrid(u * half, -u * half)
    local = np.stack([x.ravel(), y.ravel(), -np.ones(x.size)], axis=1)  # cameras look along -z
    local /= np.linalg.norm(local, axis=1, keepdims=True)
    origins, dirs = [], []
    for cam in camera_ids:
        rot = data.cam_xmat[cam].reshape(3, 3)
        dirs.append(local @ rot.T)
        origins.append(np.broadcast_to(data.cam_xpos[cam], local.shape))
    return np.concatenate(origins), np.concatenate(dirs)


class ScenePointCloud(Transform):
    """A fused, segmented, down-sampled scene point cloud from the scene's five cameras.

    Writes ``out_keys[0]`` (default ``("pointcloud", "points")``), ``[N, num_points, 3]`` in the
    table frame, and ``out_keys[1]`` (``("pointcloud", "mask")``), ``[N, num_points, 2]`` float
    {0, 1}: (hand, object). Rays that hit the table, the floor or nothing are dropped; the
    remaining hand and object points are reduced to ``num_points`` by farthest-point sampling
    (fpsample), or uniformly at random with ``sampling="random"``. An env with fewer hits keeps
    them all and fills the rest with zeros of zero mask (``pad="zeros"``: every masked point is a
    distinct ray hit; the backbones of :mod:`~torchrl_dexgrasp.modules.vision` ignore unmasked
    points), or repeats random hits (``pad="repeat"``, the reference's behaviour). One with no hit
    (everything out of view) returns zeros with a zero mask.

    Args:
        num_points: points per cloud (1024, as the paper).
        resolution: pixels per side of each camera's square image.
        fovy: vertical field of view, degrees.
        geoms: ``"collision"`` (the hand's capsules and boxes; fast) or ``"visual"`` (its STL
            meshes, as a camera would see them).
        sampling: ``"fps"`` or ``"random"``.
        noise_std: standard deviation of Gaussian noise added to every point, metres (0: off).
        dropout: fraction of the seen points dropped at random at every step (point and mask set to
            zero, as padding), for robustness to missing returns (0: off).
        pad: ``"zeros"`` or ``"repeat"``: how a cloud with fewer hits than ``num_points`` is filled.
        cameras: names of the scene cameras to use (default the five of the paper).
        seed: seed of the random sub-sampling, the noise and the dropout.

    The defaults, 5 x 28 x 28 rays at fovy 36 deg, give a typical object of the benchmark a
    median of about 280 points before sampling at the start of an episode (mujoco.md section 3
    saw about 35 for a 4 cm rock at fovy 45, 32 x 32). See ``docs/pointcloud.md``.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl_dexgrasp.envs import DexGraspEnv
        >>> env = TransformedEnv(DexGraspEnv(num_envs=2, seed=0), ScenePointCloud(resolution=32))
        >>> td = env.reset()
        >>> td["pointcloud", "points"].shape, td["pointcloud", "mask"].shape
        (torch.Size([2, 1024, 3]), torch.Size([2, 1024, 2]))
    """

    def __init__(self, num_points: int = 1024, resolution: int = 28, fovy: float = 36.0,
                 geoms: Literal["collision", "visual"] = "collision", sampling: Literal["fps", "random"] = "fps",
                 noise_std: float = 0.0, cameras: Sequence[str] = ("cam0", "cam1", "cam2", "cam3", "cam4"),
                 seed: int = 0, out_keys: Sequence = (("pointcloud", "points"), ("pointcloud", "mask")),
                 pad: Literal["zeros", "repeat"] = "zeros", dropout: float = 0.0):  # fmt: skip
        if pad not in ("zeros", "repeat"):
            raise ValueError(f"pad must be 'zeros' or 'repeat', got {pad!r}")
        if geoms not in _GEOM_GROUPS:
            raise ValueError(f"geoms must be 'collision' or 'visual', got {geoms!r}")
        if sampling not in ("fps", "random"):
            raise ValueError(f"sampling must be 'fps' or 'random', got {sampling!r}")
        if num_points < 1 or resolution < 1 or not 0 < fovy < 180 or noise_std < 0:
            raise ValueError("num_points and resolution must be >= 1, fovy in (0, 180), noise_std >= 0")
        if not 0 <= dropout < 1:
            raise ValueError(f"dropout must lie in [0, 1), got {dropout}")
        super().__init__(in_keys=[], out_keys=list(out_keys))
        self.num_points, self.resolution, self.fovy = int(num_points), int(resolution), float(fovy)
        self.geoms, self.sampling, self.noise_std, self.cameras = geoms, sampling, float(noise_std), tuple(cameras)
        self.pad, self.dropout = pad, float(dropout)
        self._rng = np.random.default_rng(seed)
        self._rays = None

    # ------------------------------------------------------------------ setup
    def _setup(self):
        base = _base_env(self)
        scene = base.scene
        m = scene.model
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        cams = [m.camera(c).id for c in self.cameras]
        origins, dirs = camera_rays(m, d, cams, self.resolution, self.fovy)
        groups = np.zeros(mujoco.mjNGROUP, np.uint8)
        groups[list(_GEOM_GROUPS[self.geoms])] = 1
        label = np.zeros(m.ngeom + 1, np.int8)  # index -1 (a miss) reads the last entry: 0
        label[scene.hand_geoms] = 1
        label[scene.object_geoms] = 2
        self._rays = (origins, dirs, groups, label)

    def cast(self) -> tuple[np.ndarray, np.ndarray]:
        """Every ray of every env: hit points ``[N, R, 3]`` (0 where nothing was hit) and labels
        ``[N, R]`` (0 none, 1 hand, 2 object)."""
        physics = _base_env(self).physics
        if not hasattr(physics, "batch"):
            raise TypeError(f"{type(self).__name__} casts its rays with mujoco.batch: build the env with "
                            f"physics='mujoco' (the Warp backend has no ray casting here)")  # fmt: skip
        if self._rays is None or self._rays[0].shape[0] != physics.nsim:
            self._setup()
            origins, dirs, groups, label = self._rays
            # the batch wants [N, R, 3] contiguous arrays: built once, not at every call
            shape = (physics.nsim, *origins.shape)
            self._rays = (np.ascontiguousarray(np.broadcast_to(origins, shape)),
                          np.ascontiguousarray(np.broadcast_to(dirs, shape)), groups, label)  # fmt: skip
        origins, dirs, groups, label = self._rays
        # static geoms (table, floor) are left out: their points would be removed anyway
        dist, geom = physics.batch.ray(origins, dirs, geomgroup=groups, flg_static=False)
        labels = label[geom]
        # whole-array passes (3x faster than masked gathers and a masked scatter; the same values)
        points = dirs * dist[..., None]
        points += origins
        np.copyto(points, 0.0, where=(labels == 0)[..., None])
        return points, labels

    def get_env_state(self) -> dict:
        """The generator of the random sub-sampling, noise and dropout, for exact resume."""
        return {"rng": self._rng.bit_generator.state}

    def set_env_state(self, state: dict) -> None:
        self._rng.bit_generator.state = state["rng"]

    # ------------------------------------------------------------------ sampling
    def _sample(self, points: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n, k = points.shape[0], self.num_points
        out = np.zeros((n, k, 3), np.float32)
        mask = np.zeros((n, k, 2), np.float32)
        for i in range(n):
            keep = np.flatnonzero(labels[i])
            if keep.size == 0:
                continue
            pts = points[i, keep].astype(np.float32)
            if keep.size > k:
                if self.sampling == "fps":
                    idx = fpsample.bucket_fps_kdline_sampling(pts, k, h=3, start_idx=0)
                else:
                    idx = self._rng.choice(keep.size, k, replace=False)
            elif self.pad == "repeat":  # too few: all of them, then random repeats
                idx = np.concatenate([np.arange(keep.size), self._rng.integers(keep.size, size=k - keep.size)])
            else:  # too few: all of them, then zeros with a zero mask
                idx = np.arange(keep.size)
            m = len(idx)
            out[i, :m] = pts[idx]
            lab = labels[i, keep[idx]]
            mask[i, :m, 0] = lab == 1
            mask[i, :m, 1] = lab == 2
        if self.noise_std > 0:
            seen = mask.sum(-1, keepdims=True) > 0
            out += self._rng.normal(0.0, self.noise_std, out.shape).astype(np.float32) * seen
        if self.dropout > 0:
            keep = (self._rng.random((n, k, 1)) >= self.dropout).astype(np.float32)
            out *= keep
            mask *= keep
        return out, mask

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        points, labels = self.cast()
        pts, mask = self._sample(points, labels)
        device = next_tensordict.device
        next_tensordict.set(self.out_keys[0], torch.from_numpy(pts).to(device))
        next_tensordict.set(self.out_keys[1], torch.from_numpy(mask).to(device))
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        shape = observation_spec.shape
        device = observation_spec.device
        observation_spec[self.out_keys[0]] = Unbounded((*shape, self.num_points, 3), dtype=torch.float32, device=device)
        # float {0, 1}: the backbones multiply by it
        observation_spec[self.out_keys[1]] = Binary(shape=(*shape, self.num_points, 2), dtype=torch.float32,
                                                    device=device)  # fmt: skip
        return observation_spec


class ObjectPointCloud(EpisodeConstant):
    """P_0: the object's surface cloud in its initial pose, written on every reset.

    ``out_key`` (default ``("pointcloud", "object_initial")``), ``[N, 1024, 3]`` float32: the
    task's cached 1024-point cloud, scaled and rotated by the object's spawn orientation
    (resting pose and yaw), centred on the object origin. It is constant through an episode:
    steps carry the value of the last reset.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl_dexgrasp.envs import DexGraspEnv
        >>> env = TransformedEnv(DexGraspEnv(num_envs=2, seed=0), ObjectPointCloud())
        >>> env.reset()["pointcloud", "object_initial"].shape
        torch.Size([2, 1024, 3])
    """

    value_shape = (1024, 3)

    def __init__(self, out_key=("pointcloud", "object_initial")):
        super().__init__(in_keys=[], out_key=out_key)
        self._clouds: dict[int, np.ndarray] = {}

    def _cloud(self, base, task: int) -> np.ndarray:
        """Task ``task``'s cloud in the object frame (cached)."""
        if task not in self._clouds:
            t = base.tasks[task]
            if t.point_cloud is None:
                raise ValueError(f"task {t.name!r} has no point cloud; build tasks from a TaskSet")
            rot = np.zeros(9)
            mujoco.mju_quat2Mat(rot, np.asarray(t.rest_quats[0], np.float64))
            # back to the object frame: the TaskSet stores P_0 in the first resting pose
            self._clouds[task] = (t.point_cloud.astype(np.float64) @ rot.reshape(3, 3)).astype(np.float32)
        return self._clouds[task]

    def _compute(self, ids: torch.Tensor, tensordict_reset: TensorDictBase) -> torch.Tensor:
        base = _base_env(self)
        out = np.empty((len(ids), *self.value_shape), np.float32)
        for j, i in enumerate(ids.tolist()):
            rot = np.zeros(9)
            mujoco.mju_quat2Mat(rot, base.initial_object_quat[i])
            out[j] = self._cloud(base, int(base.task_of[i])) @ rot.reshape(3, 3).T.astype(np.float32)
        return torch.from_numpy(out)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec[self.out_keys[0]] = Unbounded((*observation_spec.shape, *self.value_shape),
                                                       dtype=torch.float32, device=observation_spec.device)  # fmt: skip
        return observation_spec
