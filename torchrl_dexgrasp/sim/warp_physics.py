"""N simulations of one :class:`GraspScene` on MuJoCo Warp (``mujoco-warp``): the optional GPU
physics backend, behind :class:`~torchrl_dexgrasp.sim.physics.BatchedPhysics`'s interface.

``DexGraspEnv(..., physics="warp", warp_device="cuda")`` steps its envs as MuJoCo Warp worlds on a
GPU (``"cpu"`` runs Warp's CPU kernels: for checks, not speed). Install with
``pip install "torchrl-dexgrasp[warp]"``. The env keeps reading and writing numpy arrays (``qpos``,
``ctrl``, ...): on a GPU they are host mirrors, copied to the device before each call that reads
them and back after each step, which is the price of one interface for both backends.

What differs from ``mujoco.batch`` and why (``tests/sim/test_warp_physics.py`` checks trajectories
against it):

- Per-world objects: MuJoCo Warp batches the object slot's model fields along worlds
  (``put_model(batch_sizes=...)``: mesh ids, sizes, bounds, poses, masses, inertias and what
  ``set_const`` derives from them), but its contact filter (``geom_contype``/``conaffinity``) and
  the ``*_sameframe``/``body_simple`` shortcuts are one per model. So every part of the slot
  collides, a world whose object has fewer parts parks the unused parts 100 m above the object
  (where nothing touches them; their mass is in the body's inertia, not in the geoms), and the
  shortcuts are off (the general code path, the same numbers).
- Divergence: MuJoCo Warp raises no warnings; a world counts as diverged when its state is not
  finite or faster than :data:`~torchrl_dexgrasp.sim.physics.MAX_QVEL`, as in ``BatchedPhysics``.
- ``get_model(sim)``/``get_data(sim)`` (rendering, point clouds) are rebuilt on the host from the
  world's object and state; the ray-cast point clouds (``physics.batch.ray``) need the
  ``mujoco.batch`` backend.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import mujoco
import numpy as np

from torchrl_dexgrasp.sim.physics import _AFTER_SETCONST, _OBJECT_FIELDS, MAX_QVEL, object_assignment
from torchrl_dexgrasp.sim.scene import GraspScene
from torchrl_dexgrasp.utils.optional import missing

#: Object-slot fields Warp holds per world (the rest of _OBJECT_FIELDS are one per model).
_BATCHED_OBJECT = ("geom_dataid", "geom_size", "geom_aabb", "geom_pos", "geom_quat", "geom_rgba", "body_mass",
                   "body_inertia", "body_ipos", "body_iquat")  # fmt: skip
#: What set_const derives from them, per world too.
_BATCHED_DERIVED = ("geom_rbound", "body_subtreemass", "body_invweight0", "dof_invweight0", "actuator_acc0")
_PARK_HEIGHT = 100.0  # m above the object body: where unused parts of the slot wait
_STATE = ("qpos", "qvel", "act", "ctrl", "qacc_warmstart", "time", "mocap_pos", "mocap_quat")
_DERIVED = ("xpos", "xmat", "site_xpos", "site_xmat", "sensordata", "qfrc_actuator")


def warp_available() -> str | None:
    """None where ``mujoco_warp`` imports, else why not (one line)."""
    return missing(["mujoco_warp", "warp"], "mujoco-warp", "warp")


class WarpPhysics:
    """N simulations of a scene as MuJoCo Warp worlds (see the module's docs).

    Args:
        scene: the compiled scene.
        nsim: number of simulations (worlds).
        device: the Warp device (``"cuda"``, ``"cuda:1"``, ``"cpu"``).
        nconmax, njmax: contacts and constraints allocated per world (Warp's own defaults are too
            small for a hand grasping a multi-part object: it drops constraints, with a printed warning).

    Attributes: as :class:`~torchrl_dexgrasp.sim.physics.BatchedPhysics` (``qpos``, ``qvel``,
    ``ctrl``, ``xpos``, ``xmat``, ``site_xpos``, ``site_xmat``, ``sensordata``, ``qfrc_actuator``,
    ``object_of``), numpy arrays of the same shapes.
    """

    STATE_FIELDS = _STATE

    def __init__(self, scene: GraspScene, nsim: int, device: str = "cuda", nconmax: int = 256, njmax: int = 2048):
        why = warp_available()
        if why is not None:
            raise RuntimeError(f"physics='warp': {why}")
        import mujoco_warp as mjw
        import warp as wp

        if nsim < 1:
            raise ValueError(f"nsim must be >= 1, got {nsim}")
        self.wp, self.mjw = wp, mjw
        self.scene, self.nsim = scene, int(nsim)
        try:
            self.device = wp.get_device(device)
        except (RuntimeError, ValueError) as err:
            raise ValueError(f"warp_device={device!r}: {err}") from None
        host = copy.deepcopy(scene.model)
        geoms, body = scene.object_geoms, scene.object_body
        host.geom_sameframe[geoms] = 0  # one per model in Warp: the general path, always right
        host.body_sameframe[body] = 0
        host.body_simple[body] = 0
        cat = [scene.object_fields(o) for o in range(len(scene.objects))]
        host.geom_contype[geoms] = np.bitwise_or.reduce([c["geom_contype"] for c in cat])
        host.geom_conaffinity[geoms] = np.bitwise_or.reduce([c["geom_conaffinity"] for c in cat])
        self._host_model = host
        with wp.ScopedDevice(self.device):
            self.model = mjw.put_model(host, batch_sizes={f: self.nsim for f in _BATCHED_OBJECT + _BATCHED_DERIVED})
            data = mujoco.MjData(host)
            mujoco.mj_forward(host, data)
            self.data = mjw.put_data(host, data, nworld=self.nsim, nconmax=nconmax, njmax=njmax)
        self._host = self.device.is_cpu  # on the CPU the numpy arrays are the device arrays
        self._views: dict[str, np.ndarray] = {}
        for name in _STATE + _DERIVED:
            arr = getattr(self.data, name)
            view = arr.numpy()
            self._views[name] = view.reshape(self.nsim, -1, 9) if name in ("xmat", "site_xmat") else view
        for name in ("qpos", "qvel", "ctrl", "xpos", "xmat", "site_xpos", "site_xmat", "sensordata", "qfrc_actuator"):
            setattr(self, name, self._views[name])
        self._mfields = {name: getattr(self.model, name).numpy() for name in _BATCHED_OBJECT + _BATCHED_DERIVED}
        self._qpos0 = host.qpos0.copy()
        self.object_of = np.zeros(self.nsim, np.int64)
        self._object_cache: dict[int, dict[str, np.ndarray]] = {}
        self.set_objects(np.arange(self.nsim), np.zeros(self.nsim, np.int64))

    @property
    def nthread(self) -> int:
        return 0

    # ---------------------------------------------------------------- transfers
    def _upload(self, names: Sequence[str]) -> None:
        if self._host:
            return
        for name in names:  # the state fields' views have the device arrays' numpy shapes
            getattr(self.data, name).assign(self._views[name])

    def _download(self, names: Sequence[str]) -> None:
        if self._host:
            return
        for name in names:
            self._views[name][...] = getattr(self.data, name).numpy().reshape(self._views[name].shape)

    # ---------------------------------------------------------------- objects
    def _object_values(self, obj: int) -> dict[str, np.ndarray]:
        if obj not in self._object_cache:
            values = dict(self.scene.object_fields(obj))
            unused = values["geom_contype"] == 0  # parts this object does not have
            values["geom_pos"] = values["geom_pos"].copy()
            values["geom_pos"][unused] = (0.0, 0.0, _PARK_HEIGHT)
            self._object_cache[obj] = values
        return self._object_cache[obj]

    def set_objects(self, ids: Sequence[int], objects: Sequence[int]) -> None:
        """Show ``scene.objects[objects[k]]`` in world ``ids[k]``, then recompute the derived constants."""
        ids, objects = object_assignment(ids, objects, len(self.scene.objects))
        if not len(ids):
            return
        geoms, body, f = self.scene.object_geoms, self.scene.object_body, self._mfields
        for sim, obj in zip(ids, objects):
            values = self._object_values(int(obj))
            for name in _BATCHED_OBJECT:
                target = f[name][int(sim)]
                if name.startswith("geom_"):
                    target[geoms] = values[name].reshape(target[geoms].shape)
                else:
                    target[body] = values[name].reshape(target[body].shape)
        self._assign_model(_BATCHED_OBJECT)
        self._upload(_STATE)
        with self.wp.ScopedDevice(self.device):
            self.mjw.set_const(self.model, self.data)
        self._pull_model(_BATCHED_DERIVED)
        for sim, obj in zip(ids, objects):  # the catalogue's exact bounds, as BatchedPhysics writes them
            values = self._object_values(int(obj))
            f["geom_rbound"][int(sim), geoms] = values["geom_rbound"]
        self._assign_model(("geom_rbound",))
        self.object_of[ids] = objects

    def _assign_model(self, names) -> None:
        if not self._host:
            for name in names:
                getattr(self.model, name).assign(self._mfields[name])

    def _pull_model(self, names) -> None:
        if not self._host:
            for name in names:
                self._mfields[name][...] = getattr(self.model, name).numpy()

    # ---------------------------------------------------------------- stepping
    def reset(self, ids: Sequence[int] | None = None) -> None:
        """Reset worlds to the model's defaults (write state, then :meth:`forward`)."""
        ids = np.arange(self.nsim) if ids is None else np.asarray(ids, np.int64).reshape(-1)
        v, m = self._views, self._host_model
        v["qpos"][ids] = self._qpos0
        for name in ("qvel", "act", "ctrl", "qacc_warmstart", "time"):
            v[name][ids] = 0
        if m.nmocap:
            bodies = np.argsort(np.where(m.body_mocapid >= 0, m.body_mocapid, m.nbody))[: m.nmocap]
            v["mocap_pos"][ids] = m.body_pos[bodies]
            v["mocap_quat"][ids] = m.body_quat[bodies]

    def _stage_vel(self) -> None:
        """Positions, velocities and their sensors from the state, as ``mujoco.batch``'s ``mjSTAGE_VEL``
        (force-type values keep describing the last substep)."""
        mjw = self.mjw
        mjw.fwd_position(self.model, self.data)
        mjw.sensor_pos(self.model, self.data)
        mjw.fwd_velocity(self.model, self.data)
        mjw.sensor_vel(self.model, self.data)

    def forward(self, ids: Sequence[int] | None = None) -> None:
        """Recompute every derived field from the state (all worlds: unchanged ones get the same values)."""
        self._upload(_STATE)
        with self.wp.ScopedDevice(self.device):
            self.mjw.forward(self.model, self.data)
        self._download(("qacc_warmstart", *_DERIVED))

    def step(self, nstep: int) -> np.ndarray:
        """Advance all worlds by ``nstep`` substeps; returns the ``(nsim,)`` mask of diverged worlds."""
        self._upload(("ctrl",))
        with self.wp.ScopedDevice(self.device):
            for _ in range(nstep):
                self.mjw.step(self.model, self.data)
            self._stage_vel()
        self._download(_STATE + _DERIVED)
        failed = ~np.isfinite(self.qpos).all(axis=1)
        failed |= ~(np.abs(self.qvel) < MAX_QVEL).all(axis=1)
        return failed

    # ---------------------------------------------------------------- state
    def get_state(self) -> dict[str, np.ndarray]:
        state = {name: self._views[name].copy() for name in _STATE}
        state["object_of"] = self.object_of.copy()
        return state

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        self.set_objects(np.arange(self.nsim), state["object_of"])
        for name in _STATE:
            self._views[name][...] = state[name]
        self.forward()

    # ---------------------------------------------------------------- views
    def get_model(self, sim: int) -> mujoco.MjModel:
        """World ``sim``'s model (with its object) on the host, e.g. for rendering."""
        m = copy.deepcopy(self.scene.model)
        values = self.scene.object_fields(int(self.object_of[sim]))
        geoms, body = self.scene.object_geoms, self.scene.object_body
        for name in _OBJECT_FIELDS + _AFTER_SETCONST:
            if name in ("bvh_aabb", "dof_length"):  # a tree and a dof field: not needed to render
                continue
            target = getattr(m, name)
            if name.startswith("geom_"):
                target[geoms] = values[name].reshape(target[geoms].shape)
            else:
                target[body] = values[name].reshape(target[body].shape)
        return m

    def get_data(self, sim: int) -> mujoco.MjData:
        """World ``sim``'s state as a host ``MjData`` (derived fields recomputed)."""
        m = self.get_model(sim)
        d = mujoco.MjData(m)
        for name in ("qpos", "qvel", "act", "ctrl", "mocap_pos", "mocap_quat"):
            getattr(d, name)[...] = self._views[name][sim].reshape(getattr(d, name).shape)
        d.time = float(self._views["time"][sim])
        mujoco.mj_forward(m, d)
        return d
