"""The recipes' configs, composed from the dataclasses of the parts they configure.

Each recipe's schema is registered with hydra's ConfigStore (``ppo_schema``, ``sac_schema``,
``evaluate_schema``, ``autoencoder_schema``, ``curriculum_schema``);
its YAML file only picks a ``preset`` and sets the run directory. Every field of every part is a
command-line setting (``loss.epochs=3``, ``optim.kl=approx``, ``env.scene.root_force=300``), typed
and validated by the part's own dataclass.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any, ClassVar

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf

from torchrl_dexgrasp.configs.algorithms import (
    OPTIM_PRESETS,
    DAPGConfig,
    DistillConfig,
    GAILConfig,
    PPOLossConfig,
    PPOOptimConfig,
    SACConfig,
    check_minibatches,
)
from torchrl_dexgrasp.configs.models import (
    BACKBONE_CONFIGS,
    AutoencoderConfig,
    MLPConfig,
    PNConfig,
    SACModelConfig,
    TransPNConfig,
)
from torchrl_dexgrasp.configs.objects import SPLITS, MeshBuildConfig, objects_kind
from torchrl_dexgrasp.configs.runner import CheckpointConfig, CollectorConfig
from torchrl_dexgrasp.configs.scene import SceneConfig
from torchrl_dexgrasp.configs.stages import (
    AECheckpointConfig,
    AEDataConfig,
    AEEvalConfig,
    AEOptimConfig,
    CurriculumConfig,
    IGSLConfig,
)
from torchrl_dexgrasp.utils.logging import LoggerConfig

#: the env's reward presets (envs/rewards.py REWARDS; named here so that a recipe checks its config
#: before it imports torch; tests/envs/test_rewards.py keeps the two equal)
REWARD_PRESETS = ("paper", "reference", "reference_lifted", "reference_rest")

#: SceneConfig's fields as optional overrides (None: keep the default, or the policy's scene)
SceneOverrides = dataclasses.make_dataclass(
    "SceneOverrides", [(f.name, Any | None, None) for f in dataclasses.fields(SceneConfig)])


def scene_from(overrides, base: SceneConfig | None = None) -> SceneConfig:
    """``base`` (default constants if None) with the non-None fields of ``overrides`` applied."""
    given = {k: v for k, v in dataclasses.asdict(overrides).items() if v is not None} if overrides else {}
    merged = {**(dataclasses.asdict(base) if base is not None else {}), **given}
    return SceneConfig.from_overrides(merged)


#: The ``objects`` kinds (objects.loaders.objects_kind) -> the object settings each one reads.
OBJECT_SETTINGS: dict[str, tuple[str, ...]] = {
    "builtin": ("category", "scale"),
    "procedural": ("benchmark_preset", "benchmark_seed"),
    "folder": ("mesh_scales", "meshes"),
    "unidexgrasp": (),
}


@dataclasses.dataclass
class ObjectsConfig:
    """Which objects (shared by the ``env`` group of the training recipes and ``tasks`` of the
    evaluation): the built-in one, the procedural benchmark, or the user's meshes. A setting the
    chosen ``objects`` does not read, given on the command line, is refused (it would silently change
    nothing; :func:`to_object`)."""

    objects: str = "builtin"  # builtin | procedural | a folder of meshes (<category>/<file>) | a UniDexGrasp root
    category: str = "box"  # objects=builtin
    scale: float = 0.10  # objects=builtin
    benchmark_preset: str = "small"  # objects=procedural
    benchmark_seed: int = 0  # objects=procedural: which benchmark (not the training seed)
    mesh_scales: list = dataclasses.field(default_factory=lambda: [0.06, 0.08, 0.10])  # objects=<folder>
    meshes: MeshBuildConfig = dataclasses.field(default_factory=MeshBuildConfig)  # objects=<folder>

    #: the group's own settings that every kind but ``builtin`` reads (set by the subclasses)
    TASK_SETTINGS: ClassVar[tuple[str, ...]] = ()

    def check_objects(self, group: str) -> str:
        """The kind of ``objects`` (a ValueError naming ``group`` where it names nothing)."""
        if not isinstance(self.objects, str):
            raise TypeError(f"{group}.objects must be 'builtin', 'procedural' or a folder, got {self.objects!r}")
        try:
            kind = objects_kind(self.objects)
        except FileNotFoundError as err:
            raise ValueError(f"{group}.{err}") from None
        if not self.scale > 0 or not self.mesh_scales or any(not float(s) > 0 for s in self.mesh_scales):
            raise ValueError(f"{group}.scale and {group}.mesh_scales must be > 0")
        return kind

    def check_unread(self, group: str, given: set[str], names: dict[str, str] | None = None) -> None:
        """Refuse a setting the user gave (a key of ``given``, e.g. ``"env.benchmark_preset"``) that the
        chosen ``objects`` do not read: it would silently change nothing. A preset's values are not
        refused (they are defaults for the objects the preset names). ``names`` renames fields in the
        message (the autoencoder's ``preset`` is ``benchmark_preset`` here)."""
        names = names or {}
        kind = objects_kind(self.objects)
        used = set(OBJECT_SETTINGS[kind]) | (set() if kind == "builtin" else set(self.TASK_SETTINGS))
        for field in [*(n for group_names in OBJECT_SETTINGS.values() for n in group_names), *self.TASK_SETTINGS]:
            key = f"{group}.{names.get(field, field)}"
            if field not in used and any(g == key or g.startswith(key + ".") for g in given):
                value = getattr(self, field)
                shown = dataclasses.asdict(value) if dataclasses.is_dataclass(value) else value
                reads = ", ".join(sorted(names.get(u, u) for u in used)) or "no other setting"
                raise ValueError(f"{key}={shown!r} is not read with {group}.objects={self.objects} (it reads "
                                 f"{reads}); drop it")  # fmt: skip

    def load(self):
        """The task set (every kind but ``builtin``), through :func:`~torchrl_dexgrasp.objects.loaders.load_objects`."""
        from torchrl_dexgrasp.objects.loaders import load_objects  # trimesh and CoACD: not for checking a config

        return load_objects(self.objects, benchmark_preset=self.benchmark_preset, scales=self.mesh_scales,
                            seed=self.benchmark_seed, config=self.meshes)  # fmt: skip


@dataclasses.dataclass
class EnvConfig(ObjectsConfig):
    """Which tasks, how many envs, which reward and physics (recipe group ``env``)."""

    TASK_SETTINGS: ClassVar[tuple[str, ...]] = ("split", "num_tasks", "num_categories")
    split: str = "train"
    num_tasks: int | None = 30  # first tasks of the split (null: all); not objects=builtin
    num_categories: int | None = None  # num_tasks // num_categories of each first category
    # one of REWARD_PRESETS (docs/env.md#rewards); the results made before 2026-12-24 used "reference"
    reward: str = "reference_lifted"
    num_envs: int = 256
    episode_length: int = 200  # control steps per episode, in training and evaluations (envs.grasp.EPISODE_LENGTH)
    nthread: int = 0  # MuJoCo threads (0: all CPUs); 1 (and threads=1): two runs side by side, no oversubscription
    latent: str | None = None  # an encoder file (recipes/train_autoencoder.py's encoder.pt): z = E(P_0) in the state
    latent_size: bool = True  # with env.latent: append the object's size to z (a unit-sphere encoder drops it)
    scene: SceneOverrides = dataclasses.field(default_factory=SceneOverrides)

    def __post_init__(self):
        for name, optional in (("num_envs", False), ("episode_length", False), ("nthread", False), ("num_tasks", True),
                               ("num_categories", True)):  # fmt: skip
            value = getattr(self, name)
            if not (optional and value is None) and (isinstance(value, bool) or not isinstance(value, int)):
                raise TypeError(f"env.{name} must be an integer{' or null' if optional else ''}, got {value!r}")
        self.check_objects("env")
        if self.split not in SPLITS:
            raise ValueError(f"env.split must be one of {', '.join(SPLITS)}, got {self.split!r}")
        if self.reward not in REWARD_PRESETS:
            raise ValueError(f"env.reward must be one of {', '.join(REWARD_PRESETS)}, got {self.reward!r}")
        if self.nthread < 0:
            raise ValueError(f"env.nthread must be >= 0, got {self.nthread}")
        if int(self.num_envs) != self.num_envs or self.num_envs < 1:
            raise ValueError(f"env.num_envs must be an integer >= 1, got {self.num_envs}")
        if self.episode_length < 1:
            raise ValueError(f"env.episode_length must be >= 1, got {self.episode_length}")
        if (self.num_tasks is not None and self.num_tasks < 1) or (self.num_categories or 1) < 1:
            raise ValueError(f"env.num_tasks and env.num_categories must be >= 1 (or null), got {self.num_tasks}, "
                             f"{self.num_categories}")  # fmt: skip


@dataclasses.dataclass
class EvalConfig:
    """Deterministic evaluation during and after training (recipe group ``eval``)."""

    episodes_per_task: int = 10  # 0: no evaluation
    max_tasks: int = 30  # first tasks of each unseen split (not objects=builtin)
    every: int = 0  # frames between evaluations during training (0: only at the end)
    video: bool = False  # rollout.gif at the end (needs an offscreen GL context)

    def __post_init__(self):
        if self.episodes_per_task < 0 or self.every < 0 or self.max_tasks < 1:
            raise ValueError("eval.episodes_per_task and eval.every must be >= 0, eval.max_tasks >= 1")
        if self.every and not self.episodes_per_task:
            raise ValueError("eval.every needs eval.episodes_per_task >= 1")


@dataclasses.dataclass
class TrainRecipeConfig:
    """What every training recipe has: tasks and env, logging, evaluation, device, resume."""

    seed: int = 0
    preset_name: str = "cpu"
    env: EnvConfig = dataclasses.field(default_factory=EnvConfig)
    logger: LoggerConfig = dataclasses.field(default_factory=LoggerConfig)
    eval: EvalConfig = dataclasses.field(default_factory=EvalConfig)
    threads: int = 0  # torch threads (0: all CPUs); MuJoCo's are env.nthread
    device: str = "cpu"  # the learner's (networks, rollout, update): cpu | cuda | cuda:N; physics stays on CPU
    resume: bool = False  # continue the run in hydra.run.dir from its checkpoint.pt


@dataclasses.dataclass
class PPORecipeConfig(TrainRecipeConfig):
    """``recipes/ppo.py``: every setting of the PPO stage."""

    collector: CollectorConfig = dataclasses.field(default_factory=CollectorConfig)
    loss: PPOLossConfig = dataclasses.field(default_factory=PPOLossConfig)
    optim: PPOOptimConfig = dataclasses.field(default_factory=PPOOptimConfig)
    model: MLPConfig = dataclasses.field(default_factory=MLPConfig)
    checkpoint: CheckpointConfig = dataclasses.field(default_factory=CheckpointConfig)

    def __post_init__(self):  # the batch the settings make, checked before any work
        check_minibatches(_check_batch(self), self.loss.minibatches)


def _check_batch(cfg) -> int:
    """The frames of one batch (an update's), after checking that the run has at least one."""
    envs, steps, c = cfg.env.num_envs, cfg.collector.rollout_steps, cfg.collector
    workers = c.workers if c.sync else 1  # a sync batch holds every worker's rollout (runners/collectors.py)
    per = f"collector.workers={workers} x " if workers > 1 else ""
    if c.total_frames < envs * steps * workers:
        raise ValueError(f"collector.total_frames={c.total_frames} is less than one batch ({per}env.num_envs="
                         f"{envs} x collector.rollout_steps={steps} = {envs * steps * workers} frames)")
    return envs * steps * workers


@dataclasses.dataclass
class CurriculumRecipeConfig(PPORecipeConfig):
    """``recipes/curriculum.py``: the PPO recipe plus the ``curriculum`` group."""

    curriculum: CurriculumConfig = dataclasses.field(default_factory=CurriculumConfig)

    def __post_init__(self):
        super().__post_init__()
        if self.curriculum.kind != "none" and not self.env.latent:
            raise ValueError(f"curriculum.kind={self.curriculum.kind} orders tasks by their latent: set env.latent "
                             f"(an encoder file, recipes/train_autoencoder.py's encoder.pt)")  # fmt: skip
        if self.curriculum.frames_before_the_last_stage() >= self.collector.total_frames:
            raise ValueError(f"the curriculum's stages take {self.curriculum.frames_before_the_last_stage()} frames, "
                             f"collector.total_frames={self.collector.total_frames} leaves none for the final stage")
        if self.curriculum.kind != "none" and self.collector.workers > 1:
            raise ValueError(f"collector.workers={self.collector.workers}: a curriculum changes what the env samples, "
                             f"and workers hold their own envs; use collector.workers=1")  # fmt: skip


@dataclasses.dataclass
class IGSLRecipeConfig(TrainRecipeConfig):
    """``recipes/igsl.py``: the loop (``igsl``), the specialists' PPO (``loss``, ``optim``), the
    distiller (``distill``), from the generalist ``start`` (its networks and observation)."""

    start: str | None = None  # SG_1: a run directory or policy.pt (e.g. the curriculum recipe's)
    igsl: IGSLConfig = dataclasses.field(default_factory=IGSLConfig)
    loss: PPOLossConfig = dataclasses.field(default_factory=PPOLossConfig)
    optim: PPOOptimConfig = dataclasses.field(default_factory=PPOOptimConfig)
    distill: DistillConfig = dataclasses.field(default_factory=DistillConfig)
    dapg: DAPGConfig = dataclasses.field(default_factory=DAPGConfig)
    gail: GAILConfig = dataclasses.field(default_factory=GAILConfig)
    checkpoint: CheckpointConfig = dataclasses.field(default_factory=CheckpointConfig)

    def required(self) -> None:
        """Refuse a config without the settings the recipe cannot run without (``start``, ``env.latent``)."""
        if not self.start:
            raise ValueError("start=<the generalist to start from> is required: a run directory or policy.pt "
                             "(e.g. the curriculum recipe's run)")  # fmt: skip
        if not self.env.latent:
            raise ValueError("the clusters and the routing read the latent: set env.latent (the encoder the start "
                             "policy was trained with)")  # fmt: skip

    def __post_init__(self):
        k = self.igsl.clusters
        if self.igsl.mode == "stacked" and self.env.num_envs % k:
            raise ValueError(f"igsl.mode=stacked splits env.num_envs={self.env.num_envs} into igsl.clusters={k} "
                             f"equal groups: use a multiple of {k}")  # fmt: skip
        per = self.env.num_envs // (k if self.igsl.mode == "stacked" else 1)
        check_minibatches(per * self.igsl.rollout_steps, self.loss.minibatches)
        demos = {"dapg": self.dapg, "gail": self.gail}.get(self.igsl.distiller)
        if demos is not None and demos.demo_frames >= self.igsl.distill_frames:
            raise ValueError(f"{self.igsl.distiller}.demo_frames={demos.demo_frames} are part of igsl.distill_frames="
                             f"{self.igsl.distill_frames} and leave none for PPO")  # fmt: skip


@dataclasses.dataclass
class CloudConfig:
    """The vision student's scene point cloud (recipe group ``cloud``;
    :class:`~torchrl_dexgrasp.transforms.ScenePointCloud`'s arguments)."""

    num_points: int = 512
    resolution: int = 28
    fovy: float = 36.0
    geoms: str = "collision"
    sampling: str = "fps"
    noise_std: float = 0.0
    dropout: float = 0.0  # fraction of the seen points dropped at random every step (robustness; 0: off)
    pad: str = "zeros"  # fewer hits than num_points: zeros of zero mask ("repeat": the reference's repeats)

    def __post_init__(self):
        if self.pad not in ("zeros", "repeat"):
            raise ValueError(f"cloud.pad must be 'zeros' or 'repeat', got {self.pad!r}")
        if self.geoms not in ("collision", "visual") or self.sampling not in ("fps", "random"):
            raise ValueError(f"cloud.geoms must be 'collision' or 'visual' and cloud.sampling 'fps' or 'random', got "
                             f"{self.geoms!r}, {self.sampling!r}")  # fmt: skip
        if self.num_points < 1 or self.resolution < 1 or not 0 < self.fovy < 180 or self.noise_std < 0:
            raise ValueError("cloud.num_points and cloud.resolution must be >= 1, cloud.fovy in (0, 180), "
                             "cloud.noise_std >= 0")  # fmt: skip
        if not 0 <= self.dropout < 1:
            raise ValueError(f"cloud.dropout must lie in [0, 1), got {self.dropout}")


@dataclasses.dataclass
class VisionModelConfig:
    """The vision student (recipe group ``model``; :func:`~torchrl_dexgrasp.modules.specs.vision_policy_spec`)."""

    backbone: str = "pn"  # pn | transpn
    # each backbone's widths (the chosen one's are used; a preset sets both, so that model.backbone=transpn
    # gets the preset's transpn and not its pn): model.transpn.embed=64
    pn: PNConfig = dataclasses.field(default_factory=PNConfig)
    transpn: TransPNConfig = dataclasses.field(default_factory=TransPNConfig)
    hidden: tuple[int, ...] = (256, 256, 128)
    init_std: float = 0.5
    critic_hidden: tuple[int, ...] = (256, 256, 128)
    leak_object_pose: bool = False  # the reference's leak (method.md 2.2), as an ablation only

    def __post_init__(self):
        if self.backbone not in BACKBONE_CONFIGS:
            raise ValueError(f"model.backbone must be 'pn' or 'transpn', got {self.backbone!r}")

    def chosen_kwargs(self) -> dict:
        """The chosen backbone's constructor arguments (``model.pn`` or ``model.transpn``)."""
        return dataclasses.asdict(getattr(self, self.backbone))


@dataclasses.dataclass
class VisionRecipeConfig(TrainRecipeConfig):
    """``recipes/vision.py``: distil state teachers into the vision student with DAgger + value."""

    teachers: str | None = None  # a state policy (run dir / policy.pt) or an iGSL run (its last specialists)
    # which iteration's specialists of an iGSL run: -1 the last, or an index (e.g. the best-scoring one
    # when the stop rule ended the loop on an iteration whose specialists did worse)
    teachers_iteration: int = -1
    cloud: CloudConfig = dataclasses.field(default_factory=CloudConfig)
    model: VisionModelConfig = dataclasses.field(default_factory=VisionModelConfig)
    collector: CollectorConfig = dataclasses.field(default_factory=lambda: CollectorConfig(2_000_000, 1))
    # the student takes its teachers' std (its mean actions, and so every evaluation, are unchanged): the
    # loop's vision specialists fine-tune it with PPO, and at its init std (0.5, teachers ~0.35) they collapsed
    distill: DistillConfig = dataclasses.field(default_factory=lambda: DistillConfig(student_std="teachers"))
    checkpoint: CheckpointConfig = dataclasses.field(default_factory=CheckpointConfig)
    loop: bool = False  # after VG_1, the vision loop (igsl group; the specialists' PPO: loss, optim)
    # VG_1 is this saved vision student (a run directory or policy.pt; loop=true): its distillation is
    # skipped and the loop starts from it, e.g. a committed one, benchmarks/results/policies/vision_pn_ss_2M.pt
    start: str | None = None
    igsl: IGSLConfig = dataclasses.field(default_factory=lambda: IGSLConfig(criterion="generalist"))
    loss: PPOLossConfig = dataclasses.field(default_factory=PPOLossConfig)
    # the vision specialists' critic comes from a distillation (never from PPO): at the shared KL-adapted
    # lr (1e-7..1e-5 at a small KL target) it cannot follow the sampled policy's returns and the
    # specialists collapse, as in the state loop (docs/distillation.md): it gets its own constant lr
    optim: PPOOptimConfig = dataclasses.field(default_factory=lambda: PPOOptimConfig(critic_lr=3e-4))

    def __post_init__(self):
        _check_batch(self)
        if self.collector.workers > 1:
            raise ValueError(f"collector.workers={self.collector.workers}: the vision distillation collects in one "
                             f"process for now (its teachers and point clouds are not wired to workers)")  # fmt: skip
        if self.start and not self.loop:
            raise ValueError(f"start={self.start!r} is VG_1 and skips its distillation: it starts the vision loop "
                             f"(loop=true)")  # fmt: skip
        if self.loop and (self.igsl.distiller != "dagger" or self.igsl.mode != "sequential"):
            raise ValueError("the vision loop distils with igsl.distiller=dagger and igsl.mode=sequential")


@dataclasses.dataclass
class SACRecipeConfig(TrainRecipeConfig):
    """``recipes/sac.py``: every setting of the SAC stage (torchrl's SACLoss on the same env and evaluation)."""

    collector: CollectorConfig = dataclasses.field(default_factory=lambda: CollectorConfig(2_000_000, 1))
    sac: SACConfig = dataclasses.field(default_factory=SACConfig)
    model: SACModelConfig = dataclasses.field(default_factory=SACModelConfig)
    checkpoint: CheckpointConfig = dataclasses.field(default_factory=lambda: CheckpointConfig(500))

    def __post_init__(self):
        _check_batch(self)


@dataclasses.dataclass
class BenchmarkConfig:
    """The tasks whose clouds the autoencoder learns (its train split) and is scored on (the others)."""

    objects: str = "procedural"  # procedural | a folder of meshes | a UniDexGrasp root
    preset: str = "small"  # objects=procedural
    seed: int = 0  # objects=procedural
    mesh_scales: list = dataclasses.field(default_factory=lambda: [0.06, 0.08, 0.10])  # objects=<folder>

    def __post_init__(self):
        if self._objects().check_objects("benchmark") == "builtin":
            raise ValueError("benchmark.objects=builtin is one object: the autoencoder needs a task set")

    def _objects(self) -> ObjectsConfig:
        return ObjectsConfig(objects=self.objects, benchmark_preset=self.preset, benchmark_seed=self.seed,
                             mesh_scales=self.mesh_scales)  # fmt: skip

    def check_unread(self, group: str, given: set[str]) -> None:
        self._objects().check_unread(group, given, {"benchmark_preset": "preset", "benchmark_seed": "seed"})

    def load(self):
        return self._objects().load()


@dataclasses.dataclass
class AutoencoderRecipeConfig:
    """``recipes/train_autoencoder.py``: the geometry autoencoder on P_0 clouds (supplementary B.2)."""

    seed: int = 0
    preset_name: str = "cpu"
    benchmark: BenchmarkConfig = dataclasses.field(default_factory=BenchmarkConfig)
    data: AEDataConfig = dataclasses.field(default_factory=AEDataConfig)
    model: AutoencoderConfig = dataclasses.field(default_factory=AutoencoderConfig)
    optim: AEOptimConfig = dataclasses.field(default_factory=AEOptimConfig)
    eval: AEEvalConfig = dataclasses.field(default_factory=AEEvalConfig)
    logger: LoggerConfig = dataclasses.field(default_factory=lambda: LoggerConfig(exp_name="autoencoder"))
    checkpoint: AECheckpointConfig = dataclasses.field(default_factory=AECheckpointConfig)
    threads: int = 2


@dataclasses.dataclass
class EvalTasksConfig(ObjectsConfig):
    """The tasks an evaluation runs (``tasks`` of ``recipes/evaluate.py``)."""

    TASK_SETTINGS: ClassVar[tuple[str, ...]] = ("splits", "max_tasks", "num_categories")
    splits: list = dataclasses.field(default_factory=lambda: list(SPLITS))  # those the objects have
    max_tasks: int | None = 30  # first tasks of each split (null: all)
    num_categories: int | None = None  # train split: max_tasks // num_categories of each first category

    def __post_init__(self):
        self.check_objects("tasks")
        if not self.splits or any(s not in SPLITS for s in self.splits):
            raise ValueError(f"tasks.splits must be a non-empty list of {', '.join(SPLITS)}, got {self.splits}")


@dataclasses.dataclass
class EvaluateRecipeConfig:
    """``recipes/evaluate.py``: a policy, the tasks, the episodes."""

    seed: int = 0
    policy: str = "scripted"  # scripted | a run directory, policy.pt, checkpoint.pt, or a committed policy's name
    tasks: EvalTasksConfig = dataclasses.field(default_factory=EvalTasksConfig)
    scene: SceneOverrides = dataclasses.field(default_factory=SceneOverrides)  # on top of the policy's own scene
    episodes_per_task: int = 10
    episode_length: int | None = None  # control steps per episode (null: the policy's own, 200 for the scripted grasp)
    num_envs: int = 256
    video: bool = True
    video_envs: int = 4
    threads: int = 0


def register() -> None:
    """Register the recipes' schemas with hydra's ConfigStore."""
    cs = ConfigStore.instance()
    cs.store(name="ppo_schema", node=PPORecipeConfig)
    cs.store(name="evaluate_schema", node=EvaluateRecipeConfig)
    cs.store(name="sac_schema", node=SACRecipeConfig)
    cs.store(name="autoencoder_schema", node=AutoencoderRecipeConfig)
    cs.store(name="curriculum_schema", node=CurriculumRecipeConfig)
    cs.store(name="igsl_schema", node=IGSLRecipeConfig)
    cs.store(name="vision_schema", node=VisionRecipeConfig)
    # the optim presets of the PPO and curriculum recipes (their defaults lists pick `optim: default`):
    # `optim=fast` sets FAST_OPTIM's fields over the recipe's own (a field on the command line still wins)
    for name, fields in OPTIM_PRESETS.items():
        cs.store(group="optim", name=name, node=dict(fields), package="optim")


def to_object(cfg: DictConfig, prog: str, overrides: Sequence[str] | None = None):
    """The dataclass instance of a composed config; a bad value ends the recipe in one line, and so
    does an object setting of ``overrides`` (the command line; hydra's when None) that the chosen
    objects do not read."""
    try:
        obj = OmegaConf.to_object(cfg)
    except (ValueError, TypeError) as err:
        raise SystemExit(f"{prog}: {err}") from None
    except Exception as err:  # omegaconf's validation errors carry the full key in their first line
        raise SystemExit(f"{prog}: {str(err).splitlines()[0]}") from None
    if overrides is None:
        from hydra.core.hydra_config import HydraConfig

        overrides = HydraConfig.get().overrides.task if HydraConfig.initialized() else []
    given = {o.split("=", 1)[0].lstrip("+~") for o in overrides if "=" in o}
    for group in ("env", "tasks", "benchmark"):
        part = getattr(obj, group, None)
        if hasattr(part, "check_unread"):
            try:
                part.check_unread(group, given)
            except ValueError as err:
                raise SystemExit(f"{prog}: {err}") from None
    return obj
