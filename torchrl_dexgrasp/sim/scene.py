"""The grasping scene: floating Shadow Hand, table, one object slot, target and cameras.

Frame: the origin is the centre of the table top, z up, metres. The table is a 1 x 1 m box
whose top is at z = 0; the floor is 0.6 m below. The hand hangs from a floating 6-DoF root
(3 slides + 3 hinges through the palm centre), gravity-compensated, driven by force/torque
motors and heavily damped so that it behaves like the reference code's damped force control.

All objects a batch may show are mesh assets of one model. The object body holds
``max_parts`` mesh geoms; which meshes they show in simulation ``i`` is set per simulation by
:class:`~torchrl_dexgrasp.sim.physics.BatchedPhysics` (the per-simulation field method of
``shared/reference/mujoco.md`` section 4), so re-assigning objects never recompiles.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Sequence

import mujoco
import numpy as np

from torchrl_dexgrasp.configs.scene import SceneConfig
from torchrl_dexgrasp.sim.hand import (
    FINGER_ACTUATORS,
    FINGER_JOINTS,
    FINGERTIP_BODIES,
    PREFIX,
    load_hand_spec,
)

logger = logging.getLogger(__name__)

#: Palm centre in the palm frame (reference code: palm pos + R_palm (0, -0.02, 0.08)).
PALM_CENTRE_LOCAL = (0.0, -0.02, 0.08)
#: Fingertip point in each distal body's frame (reference code: R_i (0, 0, 0.02)).
FINGERTIP_LOCAL = (0.0, 0.0, 0.02)
#: Hand orientation at the start: palm down, fingers along +x (palm frame y -> world z).
HAND_QUAT = (0.5, 0.5, 0.5, 0.5)
#: Prefix of the hand's names in the scene (``rh_robot0:FFJ3``).
HAND_PREFIX = "rh_"
ROOT_JOINTS: tuple[str, ...] = ("root_x", "root_y", "root_z", "root_rx", "root_ry", "root_rz")

#: Camera positions relative to the table-top centre (supplementary Fig. A / reference code).
CAMERA_POSITIONS: tuple[tuple[float, float, float], ...] = (
    (0.5, 0.0, 0.05),
    (-0.5, 0.0, 0.05),
    (0.0, 0.5, 0.05),
    (0.0, -0.5, 0.05),
    (0.0, 0.0, 0.55),
)
CAMERA_TARGET = (0.0, 0.0, 0.05)
#: The top camera looks at a point 1 cm off the axis, as the reference does, so that its
#: look-at frame is defined.
TOP_CAMERA_TARGET = (0.01, 0.0, 0.05)

#: Geom groups: 0 scene, 1 hand visual meshes, 2 object, 4 hand collision, 5 unused object slots.
GROUP_OBJECT = 2
GROUP_UNUSED = 5


@dataclasses.dataclass(frozen=True)
class ObjectAsset:
    """An object as the simulator needs it: convex collision parts, in metres.

    Args:
        name: unique name of the asset.
        parts: convex parts, each ``(vertices [V, 3] float, faces [F, 3] int)``, in the
            object frame (whose origin is what the env reports as the object position).
    """

    name: str
    parts: tuple[tuple[np.ndarray, np.ndarray], ...]

    def __post_init__(self):
        if not self.parts:
            raise ValueError(f"object {self.name!r} has no collision parts")
        for verts, faces in self.parts:
            verts, faces = np.asarray(verts), np.asarray(faces)
            if verts.ndim != 2 or verts.shape[1] != 3 or len(verts) < 4:
                raise ValueError(f"object {self.name!r}: vertices must be [V>=4, 3]")
            if not np.isfinite(verts).all():
                raise ValueError(f"object {self.name!r}: non-finite vertices")
            if faces.ndim != 2 or faces.shape[1] != 3 or faces.min() < 0 or faces.max() >= len(verts):
                raise ValueError(f"object {self.name!r}: faces must be [F, 3] indices into vertices")


def look_at_quat(pos: Sequence[float], target: Sequence[float]) -> np.ndarray:
    """Quaternion (w, x, y, z) of a MuJoCo camera at ``pos`` looking at ``target``, z up."""
    forward = np.asarray(target, float) - np.asarray(pos, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, (0.0, 0.0, 1.0))
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    mat = np.stack([right, up, -forward], axis=1)  # camera looks along its -z, y up
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, mat.reshape(-1))
    return quat


def _add_object_body(spec: mujoco.MjSpec, cfg: SceneConfig, name: str, mesh_names: Sequence[str], nparts: int,
                     pos: Sequence[float]) -> mujoco.MjsBody:  # fmt: skip
    """The object body: ``max_parts`` mesh geoms, of which the first ``nparts`` are used.

    Unused slots repeat a used mesh but neither collide, nor weigh, nor show (group 5). They
    keep a collision type bit (2) that no geom accepts, so that every object's body has the
    same bounding-volume hierarchy size, which is structural in a ``mujoco.batch.Batch``.
    """
    body = spec.worldbody.add_body(name=name, pos=list(pos))
    body.add_freejoint(name=f"{name}_joint")
    for k, mesh in enumerate(mesh_names):
        used = k < nparts
        geom = body.add_geom(
            name=f"{name}_part{k}",
            type=mujoco.mjtGeom.mjGEOM_MESH,
            meshname=mesh,
            density=cfg.object_density,
            friction=[cfg.friction, 0.005, 0.0001],
            condim=4,
            group=GROUP_OBJECT if used else GROUP_UNUSED,
            rgba=[1.0, 0.2, 0.2, 1.0 if used else 0.0],
            contype=1 if used else 2,
            conaffinity=1 if used else 0,
        )
        if not used:
            geom.mass = 0.0
    return body


class GraspScene:
    """Builds and compiles the grasping scene for a fixed catalogue of objects.

    Args:
        objects: every object the batch may show; simulation ``i`` shows one of them.
        config: physical constants.

    Attributes:
        model: the compiled scene (object slot showing ``objects[0]``).
        catalogue: a model holding one body per object, compiled with the same options,
            from which the per-object model fields are read.

    Examples:
        >>> from torchrl_dexgrasp.objects.builtin import builtin_task
        >>> box = builtin_task("box", 0.06)
        >>> scene = GraspScene([ObjectAsset(box.name, box.parts)])
        >>> scene.model.nu
        24
    """

    def __init__(self, objects: Sequence[ObjectAsset], config: SceneConfig | None = None):
        self.config = cfg = config or SceneConfig()
        if not objects:
            raise ValueError("GraspScene needs at least one object")
        names = [o.name for o in objects]
        if len(set(names)) != len(names):
            raise ValueError("object names must be unique")
        too_many = [o.name for o in objects if len(o.parts) > cfg.max_parts]
        if too_many:
            raise ValueError(
                f"objects {too_many[:5]} have more than max_parts={cfg.max_parts} parts; "
                "raise SceneConfig.max_parts"
            )
        self.objects = tuple(objects)
        self.spec = self._build_spec()
        self.model = self.spec.compile()
        self.catalogue = self._build_catalogue().compile()
        self._index()
        self._set_root_damping()
        logger.debug("scene: nq=%d nv=%d nu=%d ngeom=%d objects=%d", self.model.nq, self.model.nv,
                     self.model.nu, self.model.ngeom, len(self.objects))  # fmt: skip

    # ------------------------------------------------------------------ building
    def _mesh_name(self, obj: int, part: int) -> str:
        return f"obj{obj}_part{part}"

    def _add_meshes(self, spec: mujoco.MjSpec) -> None:
        for i, obj in enumerate(self.objects):
            for k, (verts, faces) in enumerate(obj.parts):
                mesh = spec.add_mesh(
                    name=self._mesh_name(i, k),
                    uservert=np.asarray(verts, np.float64).reshape(-1).tolist(),
                    userface=np.asarray(faces, np.int32).reshape(-1).tolist(),
                )
                # Inertia from the convex hull (the parts are convex: the same body) makes the
                # compiler build every mesh's hull, also of meshes that no geom of the compiled
                # model references; collisions need it when a simulation shows that mesh.
                mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_CONVEX

    def _set_options(self, spec: mujoco.MjSpec) -> None:
        opt = spec.option
        opt.timestep = self.config.timestep
        opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
        opt.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
        opt.impratio = 10.0
        opt.solver = mujoco.mjtSolver.mjSOL_NEWTON
        spec.compiler.autolimits = True

    def _slot_meshes(self, obj: int) -> list[str]:
        """Mesh names the object slot shows for ``obj``; unused slots repeat its last part."""
        parts = len(self.objects[obj].parts)
        return [self._mesh_name(obj, min(k, parts - 1)) for k in range(self.config.max_parts)]

    def _build_spec(self) -> mujoco.MjSpec:
        cfg = self.config
        spec = mujoco.MjSpec()
        spec.modelname = "dexgrasp_scene"
        self._set_options(spec)
        spec.visual.global_.offwidth = 640
        spec.visual.global_.offheight = 480
        world = spec.worldbody
        world.add_light(pos=[0, 0, 1.5], dir=[0, 0, -1], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
        world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[2, 2, 0.05],
                       pos=[0, 0, -0.6], rgba=[0.3, 0.3, 0.35, 1])  # fmt: skip
        world.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.5, 0.5, 0.3],
                       pos=[0, 0, -0.3], friction=[cfg.friction, 0.005, 0.0001],
                       rgba=[0.6, 0.45, 0.3, 1])  # fmt: skip

        self._add_meshes(spec)
        # Floating root at the palm centre.
        root = world.add_body(name="hand_root", pos=list(cfg.hand_start), gravcomp=1.0)
        root.add_site(name="palm_centre", size=[0.005, 0, 0], group=3)
        ws = cfg.workspace
        for axis, name in zip(np.eye(3), ROOT_JOINTS[:3]):
            lo = -ws - float(axis @ np.asarray(cfg.hand_start))
            root.add_joint(name=name, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=axis.tolist(),
                           range=[lo, lo + 2 * ws], limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                           armature=0.01)  # fmt: skip
        for axis, name in zip(np.eye(3), ROOT_JOINTS[3:]):
            root.add_joint(name=name, type=mujoco.mjtJoint.mjJNT_HINGE, axis=axis.tolist(),
                           armature=0.001)  # fmt: skip
        for k, name in enumerate(ROOT_JOINTS):
            gear = cfg.root_force if k < 3 else cfg.root_torque
            act = spec.add_actuator(name=f"A_{name}", target=name,
                                    trntype=mujoco.mjtTrn.mjTRN_JOINT, gear=[gear, 0, 0, 0, 0, 0],
                                    ctrlrange=[-1, 1], ctrllimited=mujoco.mjtLimited.mjLIMITED_TRUE)  # fmt: skip
            act.set_to_motor()

        hand = load_hand_spec(palm_mass=cfg.palm_mass)
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, np.asarray(HAND_QUAT))
        offset = -rot.reshape(3, 3) @ np.asarray(PALM_CENTRE_LOCAL)
        frame = root.add_frame(pos=offset.tolist(), quat=list(HAND_QUAT))
        frame.attach_body(hand.body(PREFIX + "palm"), HAND_PREFIX, "")
        for act in spec.actuators:
            if act.name.startswith(HAND_PREFIX):
                gain = np.array(act.gainprm)
                bias = np.array(act.biasprm)
                gain[0] *= cfg.finger_gain
                bias[1] *= cfg.finger_gain
                act.gainprm, act.biasprm = gain.tolist(), bias.tolist()
                act.forcerange = (np.array(act.forcerange) * cfg.finger_force).tolist()
        for body in spec.bodies:
            if body.name.startswith(HAND_PREFIX):
                body.gravcomp = 1.0
        for name in FINGERTIP_BODIES:
            spec.body(HAND_PREFIX + PREFIX + name).add_site(name=f"tip_{name}", pos=list(FINGERTIP_LOCAL),
                                              size=[0.004, 0, 0], group=3)  # fmt: skip

        _add_object_body(spec, cfg, "object", self._slot_meshes(0), len(self.objects[0].parts),
                         (0.0, 0.0, cfg.object_spawn_height))  # fmt: skip
        spec.body("object").simple = 0  # its inertia frame differs per simulation

        world.add_site(name="target", pos=list(cfg.target), size=[0.01, 0, 0], rgba=[0, 1, 0, 0.5],
                       group=2)  # fmt: skip
        for k, pos in enumerate(CAMERA_POSITIONS):
            tgt = TOP_CAMERA_TARGET if k == len(CAMERA_POSITIONS) - 1 else CAMERA_TARGET
            world.add_camera(name=f"cam{k}", pos=list(pos), quat=look_at_quat(pos, tgt).tolist(),
                             fovy=45.0)  # fmt: skip
        world.add_camera(name="overview", pos=[0.5, -0.5, 0.45],
                         quat=look_at_quat((0.5, -0.5, 0.45), (0, 0, 0.15)).tolist(), fovy=45.0)  # fmt: skip

        # Sensors, in the order the observation reads them.
        for name in FINGERTIP_BODIES:
            site = f"tip_{name}"
            for stype in ("FRAMEPOS", "FRAMEQUAT", "FRAMELINVEL", "FRAMEANGVEL"):
                spec.add_sensor(name=f"{site}_{stype.lower()}", type=getattr(mujoco.mjtSensor, f"mjSENS_{stype}"),
                                objtype=mujoco.mjtObj.mjOBJ_SITE, objname=site)  # fmt: skip
        for name in FINGERTIP_BODIES:
            site = f"tip_{name}"
            for stype in ("FORCE", "TORQUE"):
                spec.add_sensor(name=f"{site}_{stype.lower()}", type=getattr(mujoco.mjtSensor, f"mjSENS_{stype}"),
                                objtype=mujoco.mjtObj.mjOBJ_SITE, objname=site)  # fmt: skip
        for stype in ("FRAMELINVEL", "FRAMEANGVEL"):
            spec.add_sensor(name=f"object_{stype.lower()}", type=getattr(mujoco.mjtSensor, f"mjSENS_{stype}"),
                            objtype=mujoco.mjtObj.mjOBJ_XBODY, objname="object")  # fmt: skip
        return spec

    def _build_catalogue(self) -> mujoco.MjSpec:
        """One free body per object, same options: the source of per-object model fields."""
        spec = mujoco.MjSpec()
        self._set_options(spec)
        self._add_meshes(spec)
        for i in range(len(self.objects)):
            body = _add_object_body(spec, self.config, f"cat{i}", self._slot_meshes(i), len(self.objects[i].parts),
                                    (2.0 * i, 0.0, 1.0))  # fmt: skip
            body.simple = 0
        return spec

    # ------------------------------------------------------------------ indices
    def _index(self) -> None:
        m = self.model
        jnt = lambda name: m.joint(name)  # noqa: E731
        self.root_qpos = np.array([m.jnt_qposadr[jnt(n).id] for n in ROOT_JOINTS])
        self.root_dof = np.array([m.jnt_dofadr[jnt(n).id] for n in ROOT_JOINTS])
        self.finger_qpos = np.array([m.jnt_qposadr[jnt(HAND_PREFIX + PREFIX + n).id] for n in FINGER_JOINTS])
        self.finger_dof = np.array([m.jnt_dofadr[jnt(HAND_PREFIX + PREFIX + n).id] for n in FINGER_JOINTS])
        self.finger_range = np.array([m.jnt_range[jnt(HAND_PREFIX + PREFIX + n).id] for n in FINGER_JOINTS])
        self.root_actuators = np.array([m.actuator(f"A_{n}").id for n in ROOT_JOINTS])
        self.finger_actuators = np.array([m.actuator(HAND_PREFIX + PREFIX + "A_" + n).id for n in FINGER_ACTUATORS])
        self.finger_ctrlrange = m.actuator_ctrlrange[self.finger_actuators].copy()
        obj_joint = m.joint("object_joint")
        self.object_qpos = int(m.jnt_qposadr[obj_joint.id])
        self.object_dof = int(m.jnt_dofadr[obj_joint.id])
        self.object_body = m.body("object").id
        self.object_geoms = np.array([m.geom(f"object_part{k}").id for k in range(self.config.max_parts)])
        self.hand_root_body = m.body("hand_root").id
        self.palm_site = m.site("palm_centre").id
        self.tip_sites = np.array([m.site(f"tip_{n}").id for n in FINGERTIP_BODIES])
        self.hand_bodies = np.array(
            [i for i in range(m.nbody) if m.body(i).name.startswith(HAND_PREFIX) or i == self.hand_root_body]
        )
        self.hand_geoms = np.flatnonzero(np.isin(m.geom_bodyid, self.hand_bodies))
        self.table_geom = m.geom("table").id
        self.floor_geom = m.geom("floor").id
        adr = lambda name: int(m.sensor_adr[m.sensor(name).id])  # noqa: E731
        self.sensor_tip_kinematics = adr(f"tip_{FINGERTIP_BODIES[0]}_framepos")  # 5 x 13 values
        self.sensor_tip_wrench = adr(f"tip_{FINGERTIP_BODIES[0]}_force")  # 5 x 6 values
        self.sensor_object_vel = adr("object_framelinvel")  # 6 values
        self.target = np.asarray(self.config.target, np.float64)
        self.camera_ids = np.array([m.camera(f"cam{k}").id for k in range(len(CAMERA_POSITIONS))])

    def _set_root_damping(self) -> None:
        """Joint damping = rate x effective mass/inertia of the root at the start pose.

        The reference applies PhysX damping 100/s to the hand bodies, which makes the root a
        damped velocity command with terminal speed F / (m * 100); the same damping on the
        root joints gives the same terminal speed and time constant.
        """
        m = self.model
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        full = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, full)
        diag = np.diag(full)[self.root_dof] - m.dof_armature[self.root_dof]
        m.dof_damping[self.root_dof] = self.config.root_damping_rate * diag
        self.root_effective_inertia = diag

    # ------------------------------------------------------------------ per object
    def object_fields(self, obj: int) -> dict[str, np.ndarray]:
        """Model fields of the object slot when it shows ``objects[obj]``, read from the catalogue."""
        c = self.catalogue
        body = c.body(f"cat{obj}").id
        geoms = np.array([c.geom(f"cat{obj}_part{k}").id for k in range(self.config.max_parts)])
        dof = int(c.jnt_dofadr[c.body_jntadr[body]])
        # mesh ids differ between the models (the scene also holds the hand's meshes)
        dataid = np.array([self.model.mesh(c.mesh(int(i)).name).id for i in c.geom_dataid[geoms]])
        # The tree of the object's bounding volumes is structural (shared by all simulations);
        # only the boxes are per simulation. Leaves get their part's box from the catalogue,
        # inner nodes the whole object's box: conservative, so no contact is ever culled.
        cat_nodes = np.arange(c.body_bvhadr[body], c.body_bvhadr[body] + c.body_bvhnum[body])
        leaf_of_geom = {int(c.bvh_nodeid[n]): n for n in cat_nodes if c.bvh_nodeid[n] >= 0}
        m = self.model
        first, count = m.body_bvhadr[self.object_body], m.body_bvhnum[self.object_body]
        nodes = np.arange(first, first + count)
        bvh = np.empty((len(nodes), 6))
        slot_of = {int(g): k for k, g in enumerate(self.object_geoms)}
        for j, n in enumerate(nodes):
            g = int(m.bvh_nodeid[n])
            bvh[j] = c.bvh_aabb[leaf_of_geom[int(geoms[slot_of[g]])]] if g >= 0 else c.bvh_aabb[cat_nodes[0]]
        return {
            "geom_dataid": dataid.astype(self.model.geom_dataid.dtype),
            "geom_size": c.geom_size[geoms],
            "geom_aabb": c.geom_aabb[geoms],
            "geom_rbound": c.geom_rbound[geoms],
            "geom_pos": c.geom_pos[geoms],
            "geom_quat": c.geom_quat[geoms],
            "geom_sameframe": c.geom_sameframe[geoms],
            "geom_contype": c.geom_contype[geoms],
            "geom_conaffinity": c.geom_conaffinity[geoms],
            "geom_group": c.geom_group[geoms],
            "geom_rgba": c.geom_rgba[geoms],
            "body_mass": c.body_mass[body],
            "body_inertia": c.body_inertia[body],
            "body_ipos": c.body_ipos[body],
            "body_iquat": c.body_iquat[body],
            "body_simple": c.body_simple[body],
            "body_sameframe": c.body_sameframe[body],
            "bvh_aabb": bvh,
            "dof_length": c.dof_length[dof : dof + 6],
        }

    def object_lowest_point(self, obj: int, quat: np.ndarray) -> float:
        """Lowest z of ``objects[obj]`` rotated by ``quat`` (w, x, y, z), in its frame."""
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, np.asarray(quat, np.float64))
        verts = np.concatenate([np.asarray(v) for v, _ in self.objects[obj].parts])
        return float((verts @ mat.reshape(3, 3).T)[:, 2].min())
