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
        cull: cast only the rays that can hit the hand or the object (:meth:`cast_culled`: each geom's
            box bounds the pixels it can cover); the same cloud bit for bit as casting every ray
            (``False``), about a fifth less ray-casting time (docs/pointcloud.md).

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
                 pad: Literal["zeros", "repeat"] = "zeros", dropout: float = 0.0, cull: bool = True):  # fmt: skip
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
        self.pad, self.dropout, self.cull = pad, float(dropout), bool(cull)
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
        # the culling's constants: each camera's pose, its pixels' slopes, the geoms a point can come from
        half = np.tan(np.deg2rad(self.fovy) / 2)
        u = (np.arange(self.resolution) + 0.5) / self.resolution * 2 - 1
        rot = np.stack([d.cam_xmat[c].reshape(3, 3) for c in cams])  # [C, 3, 3], columns: the camera's axes
        self._cull_consts = {
            "cam_pos": np.stack([d.cam_xpos[c] for c in cams]), "rot_t": rot.transpose(0, 2, 1).reshape(-1, 3),
            "cam_local": np.einsum("cji,cj->ci", rot, np.stack([d.cam_xpos[c] for c in cams])),
            "slope_x": u * half, "slope_y": -u * half, "geoms": np.flatnonzero(label[:-1] > 0),
            "origins": origins, "dirs": dirs}  # fmt: skip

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

    def _cull(self) -> np.ndarray:
        """``[N, R]`` bool: the rays that can hit a hand or object geom, a superset of those that do.

        Each such geom's box (its local AABB, ``geom_aabb``, in its current pose, 0.1 % + 0.1 mm
        larger) bounds the slopes x/depth and y/depth of its points in each camera's frame (interval
        arithmetic over the box's centre and extents); a pixel's ray can hit the geom only if its own
        slopes lie inside both ranges. A box that reaches the camera's plane keeps the whole image.
        """
        physics, k = _base_env(self).physics, self._cull_consts
        geoms = k["geoms"]
        group = physics.batch.expanded("geom_group")[:, geoms]
        aabb = physics.batch.expanded("geom_aabb")[:, geoms]  # [N, G, 6]: centre, half sizes, geom frame
        n, g = group.shape
        selectable = self._rays[2][group] > 0  # [N, G]: this env's geom is in a group the rays see
        xmat = physics.batch.bind("geom_xmat")[:, geoms].reshape(n, g, 3, 3)
        centre = physics.batch.bind("geom_xpos")[:, geoms] + np.einsum("ngij,ngj->ngi", xmat, aabb[..., :3])
        axes = xmat * (aabb[..., None, 3:] * 1.001 + 1e-4)  # [N, G, 3, 3]: the box's half axes, world frame
        cams = len(k["cam_pos"])
        # into every camera's frame at once: [C * 3, 3] @ [3, ...]
        c = (k["rot_t"] @ centre.reshape(-1, 3).T).reshape(cams, 3, n, g)
        c -= k["cam_local"][..., None, None]
        e = np.abs(k["rot_t"] @ axes.transpose(2, 0, 1, 3).reshape(3, -1)).reshape(cams, 3, n, g, 3).sum(-1)
        depth_lo, depth_hi = -c[:, 2] - e[:, 2], -c[:, 2] + e[:, 2]  # cameras look along -z
        front = depth_lo > 1e-6
        lo_d, hi_d = np.where(front, depth_lo, 1.0), np.where(front, depth_hi, 1.0)
        keep = []
        for axis, slopes in ((0, k["slope_x"]), (1, k["slope_y"])):
            a_lo, a_hi = c[:, axis] - e[:, axis], c[:, axis] + e[:, axis]
            lo = np.minimum(a_lo / lo_d, a_lo / hi_d)[..., None]
            hi = np.maximum(a_hi / lo_d, a_hi / hi_d)[..., None]
            keep.append(((slopes >= lo) & (slopes <= hi)) | ~front[..., None])  # [C, N, G, W]
        cols = keep[0] & selectable[None, :, :, None]
        rows = keep[1].astype(np.float32).transpose(0, 1, 3, 2)  # [C, N, H, G]
        hit = np.matmul(rows, cols.astype(np.float32)) > 0  # [C, N, H, W]: inside some geom's range
        return hit.transpose(1, 0, 2, 3).reshape(n, -1)

    def cast_culled(self, groups: int = 4) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`cast` of only the rays that can hit the hand or the object (:meth:`_cull`): hit
        points ``[N, R', 3]`` and labels ``[N, R']``, each env's rays in :meth:`cast`'s order, then
        padding (label 0, point 0). The hits are :meth:`cast`'s, bit for bit, in the same order.

        Envs are cast in ``groups`` calls of similar ray counts (sorted), each padded to its own most.
        """
        physics = _base_env(self).physics
        if self._rays is None or self._rays[0].shape[0] != physics.nsim:
            self.cast()  # builds the rays and the culling's constants
        k, label, ray_groups = self._cull_consts, self._rays[3], self._rays[2]
        mask = self._cull()
        counts = mask.sum(1)
        most = int(counts.max(initial=0))
        points = np.zeros((len(mask), most, 3))
        labels = np.zeros((len(mask), most), np.int8)
        for ids in np.array_split(np.argsort(-counts, kind="stable"), min(groups, len(mask))):
            width = int(counts[ids].max(initial=0))
            if width == 0:
                continue
            ids = np.sort(ids)
            # each env's candidate rays first, in ray order (a stable sort of "not a candidate")
            rays = np.argsort(~mask[ids], axis=1, kind="stable")[:, :width]
            valid = np.arange(width) < counts[ids, None]
            origins, dirs = np.take(k["origins"], rays, axis=0), np.take(k["dirs"], rays, axis=0)
            dist, geom = physics.batch.ray(origins, dirs, geomgroup=ray_groups, flg_static=False, ids=ids)
            lab = np.where(valid, label[geom], 0).astype(np.int8)
            pts = dirs * dist[..., None]
            pts += origins
            np.copyto(pts, 0.0, where=(lab == 0)[..., None])
            points[ids, :width], labels[ids, :width] = pts, lab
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
        points, labels = self.cast_culled() if self.cull else self.cast()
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
