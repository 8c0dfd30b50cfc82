"""The training loop shared by every stage: collector, learner device, episode statistics, hooks,
logging, periodic evaluation, checkpoints and exact resume.

A :class:`Runner` drives any :class:`~torchrl_dexgrasp.algorithms.base.Algorithm` on any torchrl env
with a batch dimension: PPO now, distillation and the rest later, without copying this loop.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.collectors import Collector
from torchrl.envs import EnvBase, RewardSum, StepCounter, TransformedEnv
from tqdm import tqdm

from torchrl_dexgrasp.algorithms.base import Algorithm
from torchrl_dexgrasp.configs.runner import CheckpointConfig, CollectorConfig
from torchrl_dexgrasp.modules.modes import Modes
from torchrl_dexgrasp.modules.specs import CHECKPOINT_FILE, POLICY_FILE, policy_record
from torchrl_dexgrasp.runners import _torchrl
from torchrl_dexgrasp.runners.collectors import flatten_workers, make_workers_collector
from torchrl_dexgrasp.runners.envstate import base_env, get_env_state, restore_env_state, transforms_of
from torchrl_dexgrasp.utils.checkpoint import CheckpointError, atomic_save, safe_load
from torchrl_dexgrasp.utils.files import atomic_write_json, remove_stale_temps
from torchrl_dexgrasp.utils.stats import batch_stats

logger = logging.getLogger(__name__)


def config_changes(old: dict, new: dict, free: Sequence[str] = (), prefix: str = "") -> list[tuple[str, Any, Any]]:
    """``(dotted key, old value, new value)`` for every leaf where two nested config dicts differ
    (a key missing on one side reads as ``<absent>``); keys named in ``free`` are skipped at any depth."""
    changes = []
    for key in sorted(set(old) | set(new), key=str):
        if key in free:
            continue
        a, b = old.get(key, "<absent>"), new.get(key, "<absent>")
        name = f"{prefix}{key}"
        if isinstance(a, dict) and isinstance(b, dict):
            changes += config_changes(a, b, free, f"{name}.")
        elif a != b:
            changes.append((name, a, b))
    return changes


class EpisodeWindow:
    """The progress bar's episode statistics: means over the last ``size`` episodes that ended,
    across batches (a batch of 256 envs x 1 step ends one or two episodes, so its own rate reads
    0.00 or 1.00). Display only: the logged ``train/*`` metrics stay per batch.

    Example:
        >>> w = EpisodeWindow(size=4)
        >>> w.add({"train/episodes": 1, "train/episode_return": 10.0, "train/success_held": 0.0})
        >>> w.add({"train/episodes": 3, "train/episode_return": 30.0, "train/success_held": 1.0})
        >>> w.postfix()
        {'ret': '25.0', 'held': '0.75'}
    """

    def __init__(self, size: int = 256):
        if size < 1:
            raise ValueError(f"the episode window needs size >= 1, got {size}")
        self.size = size
        self._batches: deque[tuple[int, float, float | None]] = deque()  # (episodes, return sum, held sum)
        self._episodes = 0

    def add(self, stats: dict) -> None:
        """Take one batch's ``train/*`` statistics (a batch without ended episodes adds nothing)."""
        n = int(stats.get("train/episodes", 0))
        if n == 0:
            return
        held = stats.get("train/success_held")
        self._batches.append((n, n * stats["train/episode_return"], None if held is None else n * held))
        self._episodes += n
        while self._episodes - self._batches[0][0] >= self.size:  # the oldest batch is not needed
            self._episodes -= self._batches.popleft()[0]

    def postfix(self) -> dict[str, str]:
        """``{"ret": ..., "held": ...}`` over the window (``held`` where every batch in it has one)."""
        if not self._episodes:
            return {}
        out = {"ret": f"{sum(b[1] for b in self._batches) / self._episodes:.1f}"}
        if all(b[2] is not None for b in self._batches):
            out["held"] = f"{sum(b[2] for b in self._batches) / self._episodes:.2f}"
        return out


def learner_device(name: str | torch.device) -> torch.device:
    """``name`` as a torch device that this process can use; a clear error where it cannot."""
    try:
        device = torch.device(name)
    except (RuntimeError, TypeError) as err:
        raise ValueError(f"device {name!r}: {err}") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {str(name)!r}: this torch ({torch.__version__}) sees no CUDA device; install a CUDA "
                         f"build of torch on a GPU machine (README), or train with device='cpu'")  # fmt: skip
    if device.type not in ("cpu", "cuda"):
        raise ValueError(f"device {str(name)!r}: only 'cpu' and 'cuda' learners are supported")
    if device.type == "cpu":
        return torch.device("cpu")
    # with its index, as parameters report it: the collector copies a policy whose parameters'
    # device differs from policy_device ("cuda:0" != "cuda"), and a copy would act with stale weights
    index = torch.cuda.current_device() if device.index is None else device.index
    if index >= torch.cuda.device_count():
        raise ValueError(f"device {str(name)!r}: this machine has {torch.cuda.device_count()} CUDA device(s)")
    return torch.device("cuda", index)


def with_episode_stats(env: EnvBase) -> TransformedEnv:
    """``env`` with torchrl's :class:`~torchrl.envs.RewardSum` (``episode_reward``) and
    :class:`~torchrl.envs.StepCounter` (``step_count``) appended where its stack has none."""
    if not isinstance(env, TransformedEnv):
        env = TransformedEnv(env)
    present = {type(t) for t in transforms_of(env)}
    if RewardSum not in present:
        env.append_transform(RewardSum())
    if StepCounter not in present:
        env.append_transform(StepCounter())
    return env


@dataclasses.dataclass
class RunResult:
    algorithm: Algorithm
    metrics: dict
    evals: list


def _scene_dict(env: EnvBase) -> dict | None:
    """The scene constants of a DexGraspEnv (under any transforms; or of the DexGraspEnvs of a batched
    env, where they agree) as a dict; None for other envs."""
    scene = getattr(base_env(env), "scene", None)  # a SerialEnv answers with its sub-envs' list
    configs = [getattr(s, "config", None) for s in (scene if isinstance(scene, list) else [scene])]
    if any(not dataclasses.is_dataclass(c) for c in configs) or any(c != configs[0] for c in configs):
        return None
    return dataclasses.asdict(configs[0])


def read_checkpoint(path: str | Path, allow_pickle: bool = False) -> dict:
    """The contents of a runner checkpoint (a run directory or its ``checkpoint.pt``), on CPU.

    Read with ``weights_only=True`` (:func:`~torchrl_dexgrasp.utils.checkpoint.safe_load`): a
    corrupt file, or one holding pickled objects (``allow_pickle`` reads those: only files you
    wrote), raises a :class:`~torchrl_dexgrasp.utils.checkpoint.CheckpointError` naming it.
    """
    path = Path(path)
    if path.is_dir():
        path = path / CHECKPOINT_FILE
    ckpt = safe_load(path, allow_pickle=allow_pickle)  # on CPU: a GPU run's checkpoint loads anywhere
    if not isinstance(ckpt, dict) or "algorithm" not in ckpt or "policy" not in ckpt:
        raise CheckpointError(f"{path} is not a runner checkpoint (no algorithm or policy state in it)")
    return ckpt


class Runner:
    """Collect with the algorithm's policy, update, log, evaluate, checkpoint; resume exactly.

    Args:
        env_factory: builds the env (any torchrl env with a batch dimension; transforms included).
        make_algorithm: ``(env, device) -> Algorithm``, called once the env is built and seeded, so
            that new networks draw their initial weights after the env's seeding, on ``device``.
        out_dir: where ``checkpoint.pt``, ``policy.pt`` and ``metrics.json`` go.
        collector: frames to collect and steps per env per batch.
        checkpoint: how often to write the checkpoint (and ``policy.pt``, the policy alone).
        seed: torch seed and ``env.set_seed``.
        device: the learner's (networks, rollout storage, update); the env keeps its own.
        log: a torchrl logger, or None; ``log_every`` batches between logged rows.
        evaluator: ``policy -> {name: value}``, run every ``eval_every`` frames (0: never) and logged
            as ``eval/<name>``; it runs with the torch RNG forked, so it never changes training.
        hooks: called after every batch as ``hook.on_batch(data, metrics)`` (or ``hook(data,
            metrics)``): a task sampler or curriculum reads per-task outcomes from ``data`` here
            and changes what the env samples next. A hook with ``state_dict``/``load_state_dict`` is
            saved and restored with the checkpoint; one with ``bind(env, frames)`` is handed the
            built env (and the frames done, on resume) before the first reset.
        config: the run's configuration, recorded in the checkpoint; a resumed run that differs
            (beyond ``collector.total_frames`` and ``device``) logs a warning.
        progress: a tqdm bar; ``desc`` names it.

    The checkpoint holds the algorithm's state, the policy (spec and weights), counters and
    timers, the torch (and CUDA) RNG, the env's state through :mod:`~torchrl_dexgrasp.runners.envstate`
    and the collector's pending observation (episode statistics included), the hooks' states and
    the scene constants. A run killed and resumed gives the same result as one never killed,
    where the env has the state protocol (``tests/runners``).

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl_dexgrasp.algorithms import PPO
        >>> from torchrl_dexgrasp.envs import DexGraspEnv, state_observation
        >>> from torchrl_dexgrasp.modules.specs import mlp_policy_spec
        >>> def make_ppo(env, device):
        ...     spec = mlp_policy_spec(env.observation_spec["observation"].shape[-1], 24, hidden=(16,))
        ...     return PPO(**spec.build(), device=device, spec=spec)
        >>> import tempfile
        >>> env_factory = lambda: TransformedEnv(DexGraspEnv(num_envs=4, seed=0, episode_length=5), state_observation())
        >>> res = Runner(env_factory, make_ppo, tempfile.mkdtemp(), collector=CollectorConfig(64, 4),
        ...              progress=False).run()
        >>> res.metrics["frames"]
        64
    """

    def __init__(self, env_factory: Callable[[], EnvBase], make_algorithm: Callable[[EnvBase, torch.device], Algorithm],
                 out_dir: str | Path, *, collector: CollectorConfig | None = None,
                 checkpoint: CheckpointConfig | None = None, seed: int = 0, device: str | torch.device = "cpu",
                 log=None, log_every: int = 1, evaluator: Callable[[torch.nn.Module], dict] | None = None,
                 eval_every: int = 0, hooks: Sequence = (), config: dict | None = None, progress: bool = True,
                 desc: str = "train"):  # fmt: skip
        if log_every < 1 or eval_every < 0:
            raise ValueError(f"log_every must be >= 1 and eval_every >= 0, got {log_every}, {eval_every}")
        if eval_every and evaluator is None:
            raise ValueError("eval_every is set but no evaluator was given")
        self.env_factory, self.make_algorithm = env_factory, make_algorithm
        self.out_dir = Path(out_dir)
        self.collector_cfg = collector or CollectorConfig()
        self.checkpoint_cfg = checkpoint or CheckpointConfig()
        self.seed, self.device = int(seed), learner_device(device)
        self.log, self.log_every = log, int(log_every)
        self.evaluator, self.eval_every = evaluator, int(eval_every)
        self.hooks = list(hooks)
        self.config = dict(config or {})
        self.progress, self.desc = progress, desc

    # ------------------------------------------------------------------ helpers
    def _call_hooks(self, data: TensorDictBase, metrics: dict) -> None:
        for hook in self.hooks:
            (hook.on_batch if hasattr(hook, "on_batch") else hook)(data, metrics)

    def _evaluate(self, policy) -> dict:
        with torch.random.fork_rng(devices=[self.device] if self.device.type == "cuda" else []):
            result = self.evaluator(policy)
        return {f"eval/{k}": v for k, v in result.items()}

    def _check_config(self, ckpt: dict) -> None:
        if ckpt.get("config") is None:
            return
        changed = config_changes(ckpt["config"], self.config, free=("total_frames", "device"))
        if changed:
            shown = "; ".join(f"{key}: {old!r} -> {new!r}" for key, old, new in changed[:8])
            more = f" (and {len(changed) - 8} more)" if len(changed) > 8 else ""
            logger.warning("resuming with a config that differs from the checkpoint's: %s%s", shown, more)

    # ------------------------------------------------------------------ the loop
    def run(self, resume: bool = False) -> RunResult:
        """Train to ``collector.total_frames`` (from the checkpoint in ``out_dir`` with ``resume``)."""
        self.out_dir.mkdir(parents=True, exist_ok=True)
        ckpt_path = self.out_dir / CHECKPOINT_FILE
        device = self.device
        ckpt = None
        if resume:
            if not ckpt_path.exists():
                raise FileNotFoundError(f"resume: no checkpoint at {ckpt_path}")
            for tmp in remove_stale_temps(ckpt_path):
                logger.info("removed %s, left by a save that was killed", tmp.name)
            ckpt = read_checkpoint(ckpt_path, allow_pickle=self.checkpoint_cfg.allow_pickle)
            self._check_config(ckpt)
        torch.manual_seed(self.seed)
        env = self.env_factory()
        env.set_seed(self.seed)
        env = with_episode_stats(env)
        algo = self.make_algorithm(env, device)
        scene = _scene_dict(env)
        if ckpt is not None and ckpt.get("scene") is not None and scene is not None and ckpt["scene"] != scene:
            logger.warning("resuming in a scene whose constants differ from the checkpoint's: now %s",
                           {k: v for k, v in scene.items() if ckpt["scene"].get(k) != v})  # fmt: skip
        frames_per_batch = env.batch_size.numel() * self.collector_cfg.rollout_steps  # per worker
        total, workers = self.collector_cfg.total_frames, self.collector_cfg.workers
        if total < frames_per_batch * workers:
            per = f"{workers} workers x " if workers > 1 else ""
            raise ValueError(f"collector.total_frames={total} is less than one batch ({per}{env.batch_size.numel()} "
                             f"envs x {self.collector_cfg.rollout_steps} rollout_steps = {frames_per_batch * workers} "
                             f"frames)")  # fmt: skip
        frames, updates, metrics, evals = 0, 0, {}, []
        collect_time = update_time = 0.0
        if ckpt is not None:
            for name, state in ckpt["policy"]["modules"].items():
                algo.modules[name].load_state_dict(state)
            algo.load_state_dict(ckpt["algorithm"])
            frames, updates, metrics, evals = ckpt["frames"], ckpt["updates"], ckpt["metrics"], ckpt["evals"]
            collect_time, update_time = ckpt["collect_s"], ckpt["update_s"]
            for hook, state in zip(self.hooks, ckpt.get("hooks", [])):
                if state is not None:
                    hook.load_state_dict(state)
        for hook in self.hooks:  # before the collector's first reset: a curriculum sets its sampler here
            if hasattr(hook, "bind"):
                hook.bind(env, frames)
        # the policy acts (collects, is evaluated) in eval mode: no dropout; the update runs in the
        # algorithm's mode (Algorithm.update_in_train_mode); every submodule's own mode is restored after
        modes = Modes(algo.policy, *algo.modules.values())
        modes.eval()
        # torch's threads: collector.policy_threads while collecting, the learner's for the rest
        learner_threads = torch.get_num_threads()
        policy_threads = self.collector_cfg.policy_threads
        collect_threads = policy_threads if policy_threads and workers == 1 else learner_threads
        try:
            torch.set_num_threads(collect_threads)  # the collector's construction runs the policy too
            remaining = total - frames
            collector = None
            if remaining > 0 and workers > 1:
                collector = self._workers_collector(env, algo, frames, remaining, ckpt)
            elif remaining > 0:
                # the policy runs and the batch is stored on the learner's device (where it is not the
                # env's, the collector moves each step's data); named also where they are all the env's,
                # so that torchrl skips its per-step copy of the step's data to the env's device (about
                # 1 % of a collection step at the CPU preset in a profile; the same results bit for bit)
                extra = {"policy_device": device, "storing_device": device, "env_device": env.device}
                random_frames = max(0, getattr(algo, "init_random_frames", 0) - frames)  # what is left of them
                if random_frames:
                    extra["init_random_frames"] = random_frames
                collector = Collector(env, algo.policy, frames_per_batch=frames_per_batch, total_frames=remaining,
                                      track_traj_ids=False, auto_register_policy_transforms=False, **extra)  # fmt: skip
                if _torchrl.holds_policy_copy(collector):
                    raise RuntimeError(f"the collector copied the policy to {device}: it would collect with stale "
                                       f"weights")
                if ckpt is not None:  # the collector's construction reset the env and drew actions: undo both
                    if restore_env_state(env, ckpt["env_state"]):
                        _torchrl.restore_pending_observation(collector, ckpt["carrier"])
                    torch.set_rng_state(ckpt["torch_rng"])
                    if device.type == "cuda" and ckpt.get("cuda_rng") is not None:  # the policy samples there
                        torch.cuda.set_rng_state(ckpt["cuda_rng"], device)

            wall0 = time.perf_counter() - collect_time - update_time
            last_save = time.perf_counter()
            bar = tqdm(total=total, initial=frames, desc=self.desc, unit="frame", disable=not self.progress)
            window = EpisodeWindow()  # the bar's ret/held: the last 256 episodes, not one batch's
            t_collect = time.perf_counter()
            for data in collector if collector is not None else ():
                collect_time += time.perf_counter() - t_collect
                torch.set_num_threads(learner_threads)
                t_update = time.perf_counter()
                if workers > 1:
                    data = flatten_workers(data, env.batch_dims)
                stats = batch_stats(data)  # before the update, which writes advantages into data
                if algo.update_in_train_mode:  # dropout regularises a supervised update
                    modes.restore()
                algo_metrics = algo.update(data)
                if algo.update_in_train_mode:  # (about 0.4 ms for the CPU preset's 41 submodules: only if switched)
                    modes.eval()
                if workers > 1:  # the workers act with the new weights (and normaliser statistics) next
                    collector.update_policy_weights_()
                update_time += time.perf_counter() - t_update
                frames += data.numel()
                updates += 1
                bar.update(data.numel())
                wall = time.perf_counter() - wall0
                metrics = {**stats, **algo_metrics, "time/fps": frames / wall, "time/collect_s": collect_time,
                           "time/update_s": update_time, "time/wall_s": wall, "frames": frames,
                           "updates": updates}  # fmt: skip
                self._call_hooks(data, metrics)
                if self.eval_every and frames // self.eval_every > (frames - data.numel()) // self.eval_every:
                    t_eval = time.perf_counter()
                    eval_metrics = self._evaluate(getattr(algo, "eval_policy", algo.policy))  # duck-typed ones too
                    eval_metrics["time/eval_s"] = time.perf_counter() - t_eval  # in time/wall_s, not in collect/update
                    # the training seconds so far (collection + updates, across resumes): learning per wall-clock second
                    evals.append({"frames": frames, "time/train_s": collect_time + update_time, **eval_metrics})
                    metrics.update(eval_metrics)
                if "train/episode_return" in metrics:  # only batches in which episodes ended have these
                    window.add(metrics)
                    bar.set_postfix(window.postfix())
                logged = updates % self.log_every == 0 or any(k.startswith("eval/") for k in metrics)
                if self.log is not None and logged:
                    self.log.log_metrics({k: v for k, v in metrics.items() if k not in ("frames", "updates")}, frames)
                due = updates % self.checkpoint_cfg.every == 0
                if (due and time.perf_counter() - last_save >= self.checkpoint_cfg.min_seconds) or frames >= total:
                    self._save(algo, env, collector, frames, updates, metrics, evals, collect_time, update_time, scene)
                    last_save = time.perf_counter()
                torch.set_num_threads(collect_threads)
                t_collect = time.perf_counter()
            torch.set_num_threads(learner_threads)
            bar.close()
            if collector is not None:
                collector.shutdown()
        finally:
            modes.restore()
            torch.set_num_threads(learner_threads)
        atomic_write_json(metrics, self.out_dir / "metrics.json")
        return RunResult(algo, metrics, evals)

    def _workers_collector(self, env: EnvBase, algo: Algorithm, frames: int, remaining: int, ckpt: dict | None):
        """The multi-worker collector of ``collector.workers > 1`` (:mod:`~torchrl_dexgrasp.runners.collectors`)."""
        cfg = self.collector_cfg
        binding = [type(h).__name__ for h in self.hooks if hasattr(h, "bind")]
        if binding:
            raise ValueError(f"collector.workers={cfg.workers}: the hooks {', '.join(binding)} change what the env "
                             f"samples, and the workers hold their own envs; use collector.workers=1")  # fmt: skip
        if self.device.type != "cpu":
            raise ValueError(f"collector.workers={cfg.workers} needs a CPU learner (device={self.device} is not wired "
                             f"to CPU workers yet); use collector.workers=1 with a GPU learner")  # fmt: skip
        if ckpt is not None:
            logger.warning("collector.workers=%d: the workers restart from fresh resets (their env state is not in "
                           "the checkpoint); statistically equivalent, not bit for bit", cfg.workers)  # fmt: skip
            torch.set_rng_state(ckpt["torch_rng"])
        env_frames = env.batch_size.numel() * cfg.rollout_steps
        return make_workers_collector(self.env_factory, with_episode_stats, algo.policy, workers=cfg.workers,
                                      backend=cfg.backend, sync=cfg.sync, env_frames=env_frames,
                                      total_frames=remaining, seed=self.seed + frames,
                                      init_random_frames=max(0, getattr(algo, "init_random_frames", 0) - frames))

    def _save(self, algo: Algorithm, env: EnvBase, collector: Collector, frames: int, updates: int, metrics: dict,
              evals: list, collect_s: float, update_s: float, scene: dict | None) -> None:  # fmt: skip
        meta = {"frames": frames, "updates": updates, "config": self.config, "scene": scene}
        if "train/lr" in metrics:  # the lr it ended with: what a fine-tuning of this policy starts from
            meta["lr"] = float(metrics["train/lr"])
        workers_env = self.collector_cfg.workers > 1  # the env state lives in the workers
        if algo.spec is not None:
            record = policy_record(algo.spec, algo.modules, meta)
        else:
            record = {"spec": None, "modules": {n: m.state_dict() for n, m in algo.modules.items()}, "meta": meta}
        cuda = torch.cuda.get_rng_state(self.device) if self.device.type == "cuda" else None
        atomic_save({"format": "torchrl_dexgrasp.runner/1", "policy": record, "algorithm": algo.state_dict(),
                     "config": self.config, "frames": frames, "updates": updates, "metrics": metrics, "evals": evals,
                     "collect_s": collect_s, "update_s": update_s, "torch_rng": torch.get_rng_state(),
                     "cuda_rng": cuda, "env_state": None if workers_env else get_env_state(env),
                     "carrier": None if workers_env else _torchrl.pending_observation(collector),
                     "hooks": [h.state_dict() if hasattr(h, "state_dict") else None for h in self.hooks],
                     "scene": scene}, self.out_dir / CHECKPOINT_FILE)  # fmt: skip
        if algo.spec is not None:
            atomic_save(record, self.out_dir / POLICY_FILE)
