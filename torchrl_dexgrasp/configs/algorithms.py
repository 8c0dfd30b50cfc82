"""The algorithms' settings: PPO's loss and optimiser, the DAgger + value distiller, DAPG, GAIL and SAC
(recipe groups ``loss``, ``optim``, ``distill``, ``dapg``, ``gail``; :mod:`torchrl_dexgrasp.algorithms`
trains with them)."""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass
class PPOLossConfig:
    """The PPO loss and its epochs (recipe group ``loss``); defaults are Table B."""

    gamma: float = 0.96
    gae_lambda: float = 0.95
    clip_epsilon: float = 0.2
    entropy_coeff: float = 0.0
    value_coeff: float = 1.0  # the reference code's is 2
    epochs: int = 5
    minibatches: int = 4

    def __post_init__(self):
        for name in ("epochs", "minibatches"):
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 1:
                raise ValueError(f"loss.{name} must be an integer >= 1, got {getattr(self, name)}")
        if not (0.0 <= self.gamma <= 1.0 and 0.0 <= self.gae_lambda <= 1.0):
            raise ValueError(f"loss.gamma and loss.gae_lambda must lie in [0, 1], got {self.gamma}, {self.gae_lambda}")
        if not self.clip_epsilon > 0:
            raise ValueError(f"loss.clip_epsilon must be > 0, got {self.clip_epsilon}")
        if self.entropy_coeff < 0 or self.value_coeff < 0:
            raise ValueError("loss.entropy_coeff and loss.value_coeff must be >= 0")


#: torch's Adam implementations ``algorithms.ppo.make_adam`` builds (``optim.adam``, ``distill.adam``)
ADAM_IMPLS = ("default", "foreach", "fused")


@dataclasses.dataclass
class PPOOptimConfig:
    """Adam, its KL-adaptive learning rate and the update's precision (recipe group ``optim``)."""

    lr: float = 3e-4
    desired_kl: float = 0.016  # the reference code's; the paper prints 0.16
    # the adaptive lr's bounds (the reference's 1e-5 and 1e-2): a fine-tuning run that starts below
    # 1e-5 needs a lower min_lr, or the first KL above target raises its lr to the floor
    min_lr: float = 1e-5
    max_lr: float = 1e-2
    kl: str = "analytic"  # what drives the adaptive lr: the "analytic" Gaussian KL (the reference) or "approx"
    # when the analytic KL is read: "after_step" (ours so far: after each minibatch's optimiser step,
    # the lr applies from the next one) or "before_step" (the reference: this minibatch, current
    # parameters, and the adapted lr applies to this minibatch's step)
    kl_timing: str = "after_step"
    max_grad_norm: float = 1.0
    precision: str = "fp32"  # "bf16": autocast the update's forward passes; "auto": bf16 where it pays (auto_precision)
    adam: str = "default"  # torch's Adam implementation: "default" (single-tensor on CPU), "foreach" or "fused"
    # the library of the actor's and critic's fp32 linear layers on a CPU, in collection and update:
    # "aten" (torch's: MKL), "onednn" or "auto" (oneDNN on AMD CPUs with AVX-512; modules/linear.py)
    linear: str = "aten"
    compile: bool = False  # torch.compile the loss (forward and backward); the first update compiles (about a minute)
    # ClipPPOLoss's terms computed on the actor's and critic's tensors in one function (objectives/gaussian_ppo.py:
    # no distribution objects or tensordicts per minibatch; equal to float rounding); with compile, that is compiled
    fused_loss: bool = False
    # the critic's own constant lr (its own Adam parameter group, not adapted by the KL); None: the
    # reference's one adaptive lr for actor and critic, which at a small KL target leaves a warm-started
    # critic (a distilled generalist's) almost frozen (docs/distillation.md)
    critic_lr: float | None = None
    # the run's first frames in which only the critic learns (the actor, its observation statistics
    # and the adaptive lr left as they are): a warm-started actor's critic fitted to the returns of
    # the actor's own sampled actions before the actor moves (with critic_lr, the critic's own lr)
    critic_warmup_frames: int = 0

    def __post_init__(self):
        if int(self.critic_warmup_frames) != self.critic_warmup_frames or self.critic_warmup_frames < 0:
            raise ValueError(f"optim.critic_warmup_frames must be an integer >= 0, got {self.critic_warmup_frames}")
        for name in ("lr", "desired_kl", "max_grad_norm", "min_lr", "max_lr"):
            if not getattr(self, name) > 0:
                raise ValueError(f"optim.{name} must be > 0, got {getattr(self, name)}")
        if self.critic_lr is not None and not self.critic_lr > 0:
            raise ValueError(f"optim.critic_lr must be > 0 (or null: the actor's adaptive lr), got {self.critic_lr}")
        if self.min_lr > self.max_lr:
            raise ValueError(f"optim.min_lr ({self.min_lr}) must not exceed optim.max_lr ({self.max_lr})")
        if self.kl not in ("analytic", "approx"):
            raise ValueError(f"optim.kl must be 'analytic' or 'approx', got {self.kl!r}")
        if self.kl_timing not in ("after_step", "before_step"):
            raise ValueError(f"optim.kl_timing must be 'after_step' or 'before_step', got {self.kl_timing!r}")
        if self.kl_timing == "before_step" and self.kl != "analytic":
            raise ValueError("optim.kl_timing=before_step reads the analytic KL: use optim.kl=analytic")
        if self.precision not in ("fp32", "bf16", "auto"):
            raise ValueError(f"optim.precision must be 'fp32', 'bf16' or 'auto', got {self.precision!r}")
        if self.linear not in ("aten", "onednn", "auto"):
            raise ValueError(f"optim.linear must be 'aten', 'onednn' or 'auto', got {self.linear!r}")
        if self.adam not in ADAM_IMPLS:
            raise ValueError(f"optim.adam must be 'default', 'foreach' or 'fused', got {self.adam!r}")


#: ``optim=fast`` in the PPO recipes (recipe group ``optim``): the fastest update of the same schedule on
#: a CPU (1.6x the default update at the CPU preset; docs/ppo.md): ClipPPOLoss's terms on tensors, compiled
#: (a C++ compiler at run time, about a minute's compilation in the first update), fused Adam, the KL
#: read before the step as the reference does, and oneDNN's linear layers where MKL lags (AMD with
#: AVX-512); ``optim=default`` is the dataclass's own
FAST_OPTIM = {"fused_loss": True, "compile": True, "adam": "fused", "kl_timing": "before_step", "linear": "auto"}
#: the options of the recipe group ``optim`` (the PPO and curriculum recipes): the fields each sets
OPTIM_PRESETS = {"default": {}, "fast": FAST_OPTIM}


def check_minibatches(frames: int, minibatches: int) -> None:
    """Refuse a batch of ``frames`` that does not split into ``minibatches`` equal minibatches."""
    if frames % minibatches or frames < minibatches:
        divisors = [d for d in range(1, min(frames, 64) + 1) if frames % d == 0]
        raise ValueError(f"a batch of {frames} frames does not split into loss.minibatches={minibatches} equal "
                         f"minibatches; use a divisor of {frames} ({', '.join(map(str, divisors[-6:]))}, ...) or "
                         f"change num_envs x rollout_steps")  # fmt: skip


@dataclasses.dataclass
class DistillConfig:
    """DAgger + value settings (the reference's ``cfg/dagger_value/config.yaml`` by default)."""

    buffer_steps: int = 2000  # steps per env kept as labels (a ring: the oldest are dropped)
    epochs: int = 5
    minibatches: int = 4
    lr: float = 3e-4  # the actor's and the critic's Adam
    value_clip: float | None = 0.2
    value_coeff: float = 1.0
    gamma: float = 0.96
    gae_lambda: float = 0.95
    act: str = "student"  # who acts: "student" (DAgger, the paper's) or "teacher" (BC + value on teacher rollouts)
    # data reuse: None trains every epoch over the whole buffer (the reference: 5 x 2000 gradient
    # samples per collected frame once full); a number r trains each update's epochs on a random
    # subset of r x (frames collected) buffered samples: epochs x r gradient samples per frame
    replay_ratio: float | None = None
    # "bf16": autocast the update's forward passes to bfloat16 (the labels and the collection stay
    # fp32); no faster at the vision CPU preset on an AMX Xeon (docs/vision.md), for wider students
    precision: str = "fp32"
    adam: str = "default"  # the actor's and critic's Adam: "foreach" / "fused" are faster and round differently
    # the library of the student's fp32 linear layers on a CPU (collection and update), as PPO's optim.linear:
    # "aten" (torch's: MKL), "onednn" or "auto" (oneDNN on AMD CPUs with AVX-512; modules/linear.py)
    linear: str = "aten"
    # the student's (state-independent) std, which the DAgger loss (on means) never trains: "own" keeps
    # the one it was built or cloned with; "teachers" sets it after every update to the root mean square
    # of the routed teachers' std over every sample labelled so far, so that a PPO fine-tuning of the
    # student (the loop's next specialists) explores as its teachers did
    student_std: str = "own"

    def __post_init__(self):
        if self.student_std not in ("own", "teachers"):
            raise ValueError(f"distill.student_std must be 'own' or 'teachers', got {self.student_std!r}")
        if self.linear not in ("aten", "onednn", "auto"):
            raise ValueError(f"distill.linear must be 'aten', 'onednn' or 'auto', got {self.linear!r}")
        if self.adam not in ADAM_IMPLS:
            raise ValueError(f"distill.adam must be 'default', 'foreach' or 'fused', got {self.adam!r}")
        if self.precision not in ("fp32", "bf16"):
            raise ValueError(f"distill.precision must be 'fp32' or 'bf16', got {self.precision!r}")
        if self.replay_ratio is not None and not self.replay_ratio > 0:
            raise ValueError(f"distill.replay_ratio must be > 0 (or null: the whole buffer), got {self.replay_ratio}")
        if self.act not in ("student", "teacher"):
            raise ValueError(f"distill.act must be 'student' (DAgger) or 'teacher' (BC), got {self.act!r}")
        for name in ("buffer_steps", "epochs", "minibatches"):
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 1:
                raise ValueError(f"distill.{name} must be an integer >= 1, got {getattr(self, name)}")
        if not self.lr > 0:
            raise ValueError(f"distill.lr must be > 0, got {self.lr}")


#: How the teachers act in their demonstrations (``dapg.demo_actions``, ``gail.demo_actions``).
DEMO_ACTIONS = ("mean", "sample")


@dataclasses.dataclass
class DAPGConfig:
    """The behaviour-cloning term of DAPG (recipe group ``dapg``)."""

    demo_frames: int = 200_000  # teacher transitions gathered before training (part of the frame budget)
    bc_coeff: float = 0.1  # lambda_0
    bc_decay: float = 0.99  # lambda_1, per update
    demo_minibatch: int = 512  # demonstrations per PPO minibatch
    demo_actions: str = "mean"  # the teachers' mean actions | sample: drawn from their Gaussians

    def __post_init__(self):
        if self.demo_frames < 1 or self.demo_minibatch < 1:
            raise ValueError("dapg.demo_frames and dapg.demo_minibatch must be >= 1")
        check_demo_actions(self.demo_actions, "dapg")
        if self.bc_coeff < 0 or not 0 < self.bc_decay <= 1:
            raise ValueError(f"dapg.bc_coeff must be >= 0 and dapg.bc_decay in (0, 1], got {self.bc_coeff}, "
                             f"{self.bc_decay}")  # fmt: skip


def check_demo_actions(value: str, group: str) -> None:
    if value not in DEMO_ACTIONS:
        raise ValueError(f"{group}.demo_actions must be one of {', '.join(DEMO_ACTIONS)}, got {value!r}")


@dataclasses.dataclass
class GAILConfig:
    """The discriminator and the reward (recipe group ``gail``)."""

    demo_frames: int = 200_000  # teacher transitions gathered before training (part of the frame budget)
    hidden: tuple[int, ...] = (256, 256)
    lr: float = 3e-4
    steps: int = 4  # discriminator steps per collected batch
    minibatch: int = 1024  # demonstrations (and as many student transitions) per discriminator step
    env_reward_coeff: float = 0.0  # the env's reward added to the discriminator's (0: pure imitation)
    grad_penalty: float = 0.0  # GAILLoss's gradient penalty lambda (0: off)
    # the teachers' mean actions | sample: drawn from their Gaussians (then the discriminator cannot tell
    # a sampling student from the teachers by the action noise alone)
    demo_actions: str = "mean"

    def __post_init__(self):
        self.hidden = tuple(int(h) for h in self.hidden)
        if self.steps < 1 or self.minibatch < 1 or self.demo_frames < 1 or not self.lr > 0:
            raise ValueError("gail.steps, gail.minibatch and gail.demo_frames must be >= 1 and gail.lr > 0")
        if self.env_reward_coeff < 0 or self.grad_penalty < 0:
            raise ValueError("gail.env_reward_coeff and gail.grad_penalty must be >= 0")
        check_demo_actions(self.demo_actions, "gail")


@dataclasses.dataclass
class SACConfig:
    """SAC's loss, replay and optimiser (recipe groups ``loss`` and ``replay`` of ``recipes/sac.py``)."""

    gamma: float = 0.99
    tau: float = 0.005  # target networks' soft-update rate
    alpha_init: float = 1.0
    lr: float = 3e-4
    batch_size: int = 256
    buffer_size: int = 200_000  # transitions (about 0.4 GB of float32 at 218-d observations)
    updates_per_batch: int = 64  # gradient steps per collected batch
    init_random_frames: int = 10_000  # uniformly random actions first
    save_buffer: bool = True  # the buffer in every checkpoint: exact resume (large files) or a fresh buffer

    def __post_init__(self):
        for name in ("batch_size", "buffer_size", "updates_per_batch"):
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 1:
                raise ValueError(f"sac.{name} must be an integer >= 1, got {getattr(self, name)}")
        if not (0.0 <= self.gamma <= 1.0 and 0.0 < self.tau <= 1.0) or self.lr <= 0 or self.alpha_init <= 0:
            raise ValueError("sac: gamma must lie in [0, 1], tau in (0, 1], lr and alpha_init > 0")
        if self.init_random_frames < 0:
            raise ValueError(f"sac.init_random_frames must be >= 0, got {self.init_random_frames}")

