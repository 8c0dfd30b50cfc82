"""N simulations of one :class:`GraspScene` on MuJoCo's C thread pool (``mujoco.batch``).

All N simulations live in one ``mujoco.batch.Batch``: each call runs on ``nthread`` C threads
and releases the GIL. Simulation ``i`` can show any object of the scene's catalogue; the
object slot's model fields are written per simulation (``Batch.expand``), which
``tests/sim/test_physics.py`` shows to be bit-identical to a model compiled for that object.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import mujoco
import mujoco.batch
import numpy as np

from torchrl_dexgrasp.sim.scene import GraspScene

logger = logging.getLogger(__name__)

_UNSTABLE_IDS = sorted(int(w) for w in (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
                                         mujoco.mjtWarning.mjWARN_BADQACC))  # fmt: skip
#: MuJoCo's bad qpos/qvel/qacc warnings: a contiguous run of mjtWarning (read as a view, no gather)
_UNSTABLE_WARNINGS = (slice(_UNSTABLE_IDS[0], _UNSTABLE_IDS[-1] + 1)
                      if _UNSTABLE_IDS == list(range(_UNSTABLE_IDS[0], _UNSTABLE_IDS[-1] + 1))
                      else np.array(_UNSTABLE_IDS))  # fmt: skip
#: Above this speed (m/s or rad/s on any dof) a simulation counts as diverged even when
#: MuJoCo did not flag it; nothing in this scene moves that fast.
MAX_QVEL = 1e3

_screen = None  # the compiled divergence screen: built on first use, False where numba does not import


def _screen_kernel():
    """The divergence screen of :meth:`BatchedPhysics.step` as one compiled pass over the simulations
    (numba), or None (then numpy screens the arrays one after another; the same flags)."""
    global _screen
    if _screen is None:
        try:
            import numba
        except ImportError:
            _screen = False
            return None

        @numba.njit(nogil=True, cache=True)
        def screen(warning, lo, hi, qpos, qvel, max_qvel, seen, failed):
            for i in range(qpos.shape[0]):
                count = 0
                for w in range(lo, hi):
                    count += warning[i, w, 1]
                bad = count != seen[i]
                seen[i] = count
                for j in range(qpos.shape[1]):
                    bad = bad or not np.isfinite(qpos[i, j])
                for j in range(qvel.shape[1]):
                    bad = bad or not abs(qvel[i, j]) < max_qvel  # NaN too
                failed[i] = failed[i] or bad

        _screen = screen
    return _screen or None


# Object-slot model fields written per simulation, and whether set_const overwrites them
# (those are written again after it).
_OBJECT_FIELDS = ("geom_dataid", "geom_size", "geom_aabb", "geom_pos", "geom_quat", "geom_sameframe",
                  "geom_contype", "geom_conaffinity", "geom_group", "geom_rgba",
                  "body_mass", "body_inertia", "body_ipos", "body_iquat", "body_simple",
                  "body_sameframe", "bvh_aabb")  # fmt: skip
_AFTER_SETCONST = ("geom_rbound", "dof_length")


def object_assignment(ids: Sequence[int], objects: Sequence[int], num_objects: int) -> tuple[np.ndarray, np.ndarray]:
    """``ids`` and ``objects`` of a ``set_objects`` call as int64 arrays, checked (same length, objects
    in ``[0, num_objects)``); shared by both physics backends."""
    ids = np.asarray(ids, np.int64).reshape(-1)
    objects = np.asarray(objects, np.int64).reshape(-1)
    if ids.shape != objects.shape:
        raise ValueError("ids and objects must have the same length")
    if len(objects) and (objects.min() < 0 or objects.max() >= num_objects):
        raise ValueError(f"object index out of range [0, {num_objects})")
    return ids, objects


class BatchedPhysics:
    """N persistent simulations of a scene, with per-simulation objects and fault detection.

    Args:
        scene: the compiled scene.
        nsim: number of simulations.
        nthread: C threads (0: all CPUs).

    Attributes:
        qpos, qvel, ctrl: live ``(nsim, ...)`` state arrays.
        xpos, xmat, site_xpos, site_xmat, sensordata, qfrc_actuator: derived arrays, current
            after every :meth:`step` for positions and velocities; force-type values
            describe the last substep.

    Examples:
        >>> from torchrl_dexgrasp.objects.builtin import builtin_tasks
        >>> from torchrl_dexgrasp.sim.scene import GraspScene, ObjectAsset
        >>> scene = GraspScene([ObjectAsset(t.name, t.parts) for t in builtin_tasks()[:2]])
        >>> phys = BatchedPhysics(scene, nsim=4, nthread=1)
        >>> phys.set_objects(np.arange(4), np.array([0, 1, 0, 1]))
        >>> phys.reset(); phys.forward()
        >>> phys.step(2).tolist()  # which simulations diverged
        [False, False, False, False]
    """

    def __init__(self, scene: GraspScene, nsim: int, nthread: int = 0):
        if nsim < 1:
            raise ValueError(f"nsim must be >= 1, got {nsim}")
        self.scene = scene
        self.nsim = int(nsim)
        # persistent: derived fields then reflect each simulation, and stage VEL is free
        self.batch = mujoco.batch.Batch(scene.model, self.nsim, nthread, persistent=True)
        b = self.batch
        for name in ("qpos", "qvel", "ctrl", "xpos", "xmat", "site_xpos", "site_xmat", "sensordata",
                     "qfrc_actuator"):  # fmt: skip
            setattr(self, name, b.bind(name))
        self._fields = {name: b.expand(name) for name in _OBJECT_FIELDS + _AFTER_SETCONST}
        self._warnings_seen = np.zeros(self.nsim, np.int64)
        self.object_of = np.zeros(self.nsim, np.int64)
        self._object_cache: dict[int, dict[str, np.ndarray]] = {}
        self.set_objects(np.arange(self.nsim), np.zeros(self.nsim, np.int64))

    @property
    def nthread(self) -> int:
        return self.batch.nthread

    # ---------------------------------------------------------------- objects
    def _object_values(self, obj: int) -> dict[str, np.ndarray]:
        if obj not in self._object_cache:
            self._object_cache[obj] = self.scene.object_fields(obj)
        return self._object_cache[obj]

    def set_objects(self, ids: Sequence[int], objects: Sequence[int]) -> None:
        """Show ``scene.objects[objects[k]]`` in simulation ``ids[k]`` (no recompilation)."""
        ids, objects = object_assignment(ids, objects, len(self.scene.objects))
        sc = self.scene
        geoms, body, dof = sc.object_geoms, sc.object_body, sc.object_dof
        bvh = slice(int(sc.model.body_bvhadr[body]), int(sc.model.body_bvhadr[body] + sc.model.body_bvhnum[body]))
        f = self._fields

        def write(sims: np.ndarray, values: dict[str, np.ndarray], names: Sequence[str]) -> None:
            for name in names:  # one assignment per field for all simulations showing this object
                if name.startswith("geom_"):
                    f[name][sims[:, None], geoms] = values[name]
                elif name.startswith("body_"):
                    f[name][sims, body] = values[name]
                elif name == "bvh_aabb":
                    f[name][sims, bvh] = values[name]
                else:  # dof_length
                    f[name][sims, dof : dof + 6] = values[name]

        groups = [(ids[objects == obj], self._object_values(int(obj))) for obj in np.unique(objects)]
        for sims, values in groups:
            write(sims, values, _OBJECT_FIELDS)
        if len(ids):
            self.batch.set_const(ids)
            for sims, values in groups:
                write(sims, values, _AFTER_SETCONST)
        self.object_of[ids] = objects

    # ---------------------------------------------------------------- stepping
    def reset(self, ids: Sequence[int] | None = None) -> None:
        """Reset simulations to the model's defaults (no forward pass: write state, then :meth:`forward`)."""
        self.batch.reset(ids, stage=int(mujoco.mjtStage.mjSTAGE_NONE))

    def forward(self, ids: Sequence[int] | None = None) -> None:
        """Recompute every derived field of ``ids`` from their state."""
        self.batch.forward(ids)

    def step(self, nstep: int) -> np.ndarray:
        """Advance all simulations by ``nstep`` substeps.

        Returns:
            A bool ``(nsim,)`` mask of simulations that diverged during the call: MuJoCo
            flagged NaN/Inf/huge qpos, qvel or qacc (it then resets them to the model's
            defaults by itself), raised an error, or left non-finite or absurd state.
            Their state is meaningless until they are reset.
        """
        failed = np.zeros(self.nsim, bool)
        try:
            self.batch.step(nstep=nstep, stage=int(mujoco.mjtStage.mjSTAGE_VEL))
        except mujoco.batch.SimulationError as err:
            logger.warning("%s", err)
            failed[err.ids] = True
        screen = _screen_kernel() if isinstance(_UNSTABLE_WARNINGS, slice) else None
        if screen is not None:  # updates the counters seen in place
            w = _UNSTABLE_WARNINGS
            screen(self.batch.warning, w.start, w.stop, self.qpos, self.qvel, MAX_QVEL, self._warnings_seen, failed)
            return failed
        counts = self._unstable_counts()
        failed |= counts != self._warnings_seen
        self._warnings_seen = counts
        # whole-array screens first (a max or min is NaN if any element is); the per-simulation
        # masks only when a screen fails
        qpos, qvel = self.qpos, self.qvel
        if not np.isfinite(qpos).all():
            failed |= ~np.isfinite(qpos).all(axis=1)
        if not (qvel.max() < MAX_QVEL and qvel.min() > -MAX_QVEL):
            failed |= ~(np.abs(qvel) < MAX_QVEL).all(axis=1)  # also catches NaN
        return failed

    # ---------------------------------------------------------------- state
    #: What determines every future step: MuJoCo's integration state, plus the solver's warm
    #: start (a precaution: the restore test also passes without it).
    STATE_FIELDS = ("qpos", "qvel", "act", "ctrl", "qacc_warmstart", "time", "mocap_pos", "mocap_quat")

    def get_state(self) -> dict[str, np.ndarray]:
        """A copy of every simulation's state and object."""
        state = {name: self.batch.bind(name).copy() for name in self.STATE_FIELDS}
        state["object_of"] = self.object_of.copy()
        return state

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        """Restore :meth:`get_state`'s output (objects included), then recompute derived fields."""
        self.set_objects(np.arange(self.nsim), state["object_of"])
        for name in self.STATE_FIELDS:
            self.batch.bind(name)[...] = state[name]
        self.forward()
        # divergence is read as a change of this batch's own warning counters from here on
        self._warnings_seen = self._unstable_counts()

    def _unstable_counts(self) -> np.ndarray:
        """``[nsim]``: how often MuJoCo has flagged each simulation's state as bad (a fresh array)."""
        return self.batch.warning[:, _UNSTABLE_WARNINGS, 1].sum(axis=1, dtype=np.int64)

    # ---------------------------------------------------------------- views
    def get_model(self, sim: int) -> mujoco.MjModel:
        """Simulation ``sim``'s model (with its object), e.g. for rendering."""
        return self.batch.get_model(sim)

    def get_data(self, sim: int) -> mujoco.MjData:
        """Simulation ``sim``'s full ``MjData``."""
        return self.batch.get_data(sim)
