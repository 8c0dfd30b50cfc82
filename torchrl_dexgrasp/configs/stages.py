"""The paper stages' settings: the autoencoder's training, the curriculum and the iGSL loop (recipe groups
``data``, ``optim``, ``eval``, ``checkpoint`` of the autoencoder, ``curriculum``, ``igsl``)."""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass
class AEDataConfig:
    """The training clouds (recipe group ``data``)."""

    num_samples: int = 20_000  # distinct (task, resting pose, yaw) samples (paper: 270,000)
    points: int = 512  # points of each training cloud (a random subset of the 1024 of P_0)
    jitter: float = 0.01  # Gaussian jitter, as a fraction of each cloud's radius
    rotation: str = "yaw"  # random rotation augmentation: yaw (about z, like initial poses), so3, none

    def __post_init__(self):
        if self.rotation not in ("yaw", "so3", "none"):
            raise ValueError(f"data.rotation must be 'yaw', 'so3' or 'none', got {self.rotation!r}")
        if self.num_samples < 1 or self.points < 1 or self.jitter < 0:
            raise ValueError("data.num_samples and data.points must be >= 1, data.jitter >= 0")


@dataclasses.dataclass
class AEOptimConfig:
    """Adam with a cosine schedule (recipe group ``optim``; the reference's values)."""

    steps: int = 600
    batch_size: int = 32
    lr: float = 5e-4
    weight_decay: float = 1e-5
    lr_min: float = 1e-7

    def __post_init__(self):
        if self.steps < 1 or self.batch_size < 1 or not self.lr > 0:
            raise ValueError("optim.steps and optim.batch_size must be >= 1, optim.lr > 0")


@dataclasses.dataclass
class AEEvalConfig:
    every: int = 200  # steps between evaluations


@dataclasses.dataclass
class AECheckpointConfig:
    every: int = 200  # steps between checkpoints
    resume: bool = False  # continue from the run directory's checkpoint.pt


@dataclasses.dataclass
class CurriculumConfig:
    """Which curriculum, its levels and stage budgets (recipe group ``curriculum``).

    ``kind``: ``geo`` (GeoCurriculum: ``levels`` sizes, each level split from the last by k-means on
    z), ``ocl`` (UniDexGrasp's object curriculum: one object, its category, ``representative``
    categories) or ``none``. Each level is a stage of ``stage_frames`` frames (one entry per level);
    the stage after the last level trains on every task until ``collector.total_frames``.
    """

    kind: str = "none"  # geo | ocl | none (the recipe's presets choose geo)
    levels: list = dataclasses.field(default_factory=lambda: [1, 16, 64])  # geo (the paper: [1, 300, 900])
    stage_frames: list = dataclasses.field(default_factory=lambda: [2_000_000, 3_000_000, 5_000_000])
    representative: int = 3  # ocl: representative categories of the third stage
    bank_samples: int = 4096  # tasks at pose level drawn for the bank (the paper: ~270k over 3,200 objects)
    bank_seed: int = 0
    saturation: float | None = None  # a stage also ends when its mean train/success_held reaches this
    window: int = 20  # batches averaged for saturation

    def __post_init__(self):
        if self.kind not in ("geo", "ocl", "none"):
            raise ValueError(f"curriculum.kind must be 'geo', 'ocl' or 'none', got {self.kind!r}")
        levels = 3 if self.kind == "ocl" else len(self.levels) if self.kind == "geo" else 0
        if self.kind != "none" and len(self.stage_frames) != levels:
            raise ValueError(f"curriculum.stage_frames needs one budget per level ({levels} for kind={self.kind}"
                             f"{'' if self.kind == 'ocl' else f', levels={list(self.levels)}'}), got "
                             f"{list(self.stage_frames)}")  # fmt: skip
        if any(int(f) < 1 for f in self.stage_frames) or self.bank_samples < 1 or self.representative < 1:
            raise ValueError("curriculum.stage_frames, bank_samples and representative must be >= 1")

    def frames_before_the_last_stage(self) -> int:
        return 0 if self.kind == "none" else sum(int(f) for f in self.stage_frames)


#: the clusterings: GeoClustering (k-means on z) and the paper's Table F ablations (named groups)
KINDS = ("geo", "random", "category")
#: how the specialists train: one after another, all K in one vmapped update, or as K Ray tasks
MODES = ("sequential", "stacked", "ray")
#: what the loop's gain compares: the specialists (the paper's state stage) or the generalists (its vision stage)
CRITERIA = ("specialists", "generalist")
#: the distillers of the paper's Table D: DAgger + value (the paper's), BC + value on the teachers'
#: rollouts, DAPG (PPO with a decaying BC term on the teachers' demonstrations), GAIL (PPO on a
#: discriminator's reward)
DISTILLERS = ("dagger", "bc", "dapg", "gail")


@dataclasses.dataclass
class IGSLConfig:
    """The loop's settings (recipe group ``igsl``; the paper: 20 clusters, stop under a 0.5% gain)."""

    clusters: int = 4
    # how the tasks are split: "geo" (GeoClustering: k-means on z, routed by the z in the
    # observation), "random" (objects at random) or "category" (categories split evenly), both
    # routed by the sample's task (the paper's Table F)
    clustering: str = "geo"
    mode: str = "sequential"  # the specialists: sequential | stacked (one vmapped update) | ray (K Ray tasks)
    specialist_frames: int = 2_000_000  # per specialist and iteration
    distill_frames: int = 2_000_000  # per iteration
    rollout_steps: int = 8  # the specialists' PPO
    # the specialists' first PPO lr (then KL-adaptive). None: recipes/igsl.py takes the start run's
    # last lr (its checkpoint), else optim.lr. A trained policy's lr sits near the floor (1e-5);
    # fresh Adam at optim.lr (3e-4) takes sign-like steps 30x larger and wrecks it (docs/distillation.md)
    specialist_lr: float | None = None
    distill_rollout_steps: int = 1  # env steps per distillation update (the reference: 1)
    max_iterations: int = 5
    min_gain: float = 0.005
    criterion: str = "specialists"  # what the gain compares: "specialists" (the paper's state stage) or "generalist"
    distiller: str = "dagger"  # specialists -> generalist: "dagger" (the paper's), "bc", "dapg", "gail" (Table D)
    # iteration 0's specialists from another loop's run directory (same start, bank, clusters, seed
    # and specialist settings; finished there), or from the one file export_specialists wrote of them:
    # copied and read back, so that the arms of Table D and the other distillers' runs share their
    # teachers without training them again
    teachers_from: str | None = None
    eval_entries: int = 128  # bank entries per cluster each evaluation runs (one episode each)
    bank_samples: int = 4096  # the task bank the clusters are fitted on (as the curriculum's: the same cache)
    bank_seed: int = 0
    seed: int = 0  # the clusters' k-means and the evaluation probe; the training runs' too unless train_seed
    # the loop's training runs (the specialists' PPO, the distillation, DAPG's and GAIL's demonstrations);
    # None: seed. Another value is another seed of the same arm: the same clusters, probe and shared teachers
    train_seed: int | None = None

    @property
    def run_seed(self) -> int:
        """The training runs' seed: ``train_seed``, or ``seed`` where it is None."""
        return self.seed if self.train_seed is None else int(self.train_seed)

    def __post_init__(self):
        if self.clusters < 1 or self.max_iterations < 1 or self.specialist_frames < 1 or self.distill_frames < 1:
            raise ValueError("igsl: clusters, max_iterations, specialist_frames and distill_frames must be >= 1")
        if self.clustering not in KINDS:
            raise ValueError(f"igsl.clustering must be one of {KINDS}, got {self.clustering!r}")
        if self.mode not in MODES:
            raise ValueError(f"igsl.mode must be one of {MODES}, got {self.mode!r}")
        if self.specialist_lr is not None and not self.specialist_lr > 0:
            raise ValueError(f"igsl.specialist_lr must be > 0 (or null), got {self.specialist_lr}")
        if self.distiller not in DISTILLERS:
            raise ValueError(f"igsl.distiller must be one of {DISTILLERS}, got {self.distiller!r}")
        if self.criterion not in CRITERIA:
            raise ValueError(f"igsl.criterion must be one of {CRITERIA}, got {self.criterion!r}")
        if self.eval_entries < 1 or self.bank_samples < 1:
            raise ValueError("igsl.eval_entries and igsl.bank_samples must be >= 1")

