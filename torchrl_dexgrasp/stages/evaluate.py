"""Stage: evaluate a policy on task splits with deterministic actions.

Every task runs ``episodes_per_task`` full episodes (envs are pinned to tasks, so each task gets
exactly that many); a result records, per task, both success definitions of the env:

* ``success``: the object reached the target at some step (the reference code's test);
* ``success_held``: the object is at the target at the episode's last step (the paper's test).

Rates are reported per split as the mean over tasks ("averaged over objects") and per category
(and the mean over categories). An optional rollout video of the first envs is rendered offscreen
with ``mujoco.Renderer``; set ``MUJOCO_GL=egl`` (or ``osmesa``) before mujoco is imported. Without
an offscreen GL context the video is skipped with a warning and the evaluation carries on.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
from torchrl.envs import EnvBase, Transform, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp
from tqdm import tqdm

from torchrl_dexgrasp.envs import DexGraspEnv, state_observation
from torchrl_dexgrasp.envs.grasp import EPISODE_LENGTH
from torchrl_dexgrasp.modules.modes import eval_mode
from torchrl_dexgrasp.objects.tasks import Task, TaskSet
from torchrl_dexgrasp.sim.scene import SceneConfig

logger = logging.getLogger(__name__)


@dataclasses.dataclass
class EvalResult:
    """Per-task success counts of one evaluation."""

    names: list[str]
    categories: list[str]
    splits: list[str]
    episodes: np.ndarray  # [T] episodes run per task
    success: np.ndarray  # [T] episodes that reached the target
    success_held: np.ndarray  # [T] episodes ending at the target
    video: str | None = None
    scales: list[float] | None = None  # [T] object scale of each task

    def summary(self) -> dict:
        """Rates per split: mean over tasks, per category, mean over categories, and per scale."""
        out = {}
        splits = np.array(self.splits, dtype=object)
        cats = np.array(self.categories, dtype=object)
        scales = np.array(self.scales if self.scales is not None else [np.nan] * len(self.names), dtype=float)
        for split in dict.fromkeys(self.splits):
            m = splits == split
            rate = self.success[m] / self.episodes[m]
            held = self.success_held[m] / self.episodes[m]

            per_cat = _groups(cats[m], rate, held)
            out[split] = {
                "tasks": int(m.sum()), "episodes": int(self.episodes[m].sum()),
                "success": float(rate.mean()), "success_held": float(held.mean()),
                "category_mean_success": float(np.mean([v["success"] for v in per_cat.values()])),
                "category_mean_success_held": float(np.mean([v["success_held"] for v in per_cat.values()])),
                "per_category": per_cat,
                "per_scale": {f"{k:.2f}": v for k, v in sorted(_groups(scales[m], rate, held).items())
                              if not np.isnan(k)},
            }  # fmt: skip
        return out

    def per_task(self) -> list[dict]:
        scales = self.scales if self.scales is not None else [None] * len(self.names)
        return [{"name": n, "category": c, "split": s, "scale": z, "episodes": int(e), "success": int(a),
                 "success_held": int(b)}
                for n, c, s, z, e, a, b in zip(self.names, self.categories, self.splits, scales, self.episodes,
                                               self.success, self.success_held)]  # fmt: skip


def _groups(labels: np.ndarray, rate: np.ndarray, held: np.ndarray) -> dict:
    """Task count and mean rates per distinct label, in order of first appearance."""
    return {g: {"tasks": int((labels == g).sum()), "success": float(rate[labels == g].mean()),
                "success_held": float(held[labels == g].mean())} for g in dict.fromkeys(labels.tolist())}  # fmt: skip


def split_tasks(benchmark: TaskSet, splits: Sequence[str], max_tasks: int | None = None,
                num_categories: int | None = None) -> list[Task]:  # fmt: skip
    """The first ``max_tasks`` tasks (all if None) of each of ``splits``, in that order; with
    ``num_categories``, the ``train`` split's tasks are chosen as the PPO recipe chooses its
    training set (:meth:`TaskSet.pick`: ``max_tasks // num_categories`` of each of the first
    ``num_categories`` categories) and the ``unseen_object`` tasks are drawn only from those
    categories (unseen objects of *trained* categories; an unseen category stays unseen)."""
    tasks: list[Task] = []
    trained = None
    for name in splits:
        split = benchmark.split(name)
        n = len(split) if max_tasks is None else min(max_tasks, len(split))
        if name == "train" and num_categories is not None:
            picked = split.pick(n, num_categories)
            trained = set(picked.categories)
            tasks += list(picked)
        else:
            if name == "unseen_object" and num_categories is not None:
                trained = trained or set(benchmark.split("train").categories[:num_categories])
                split = _of_categories(split, trained)
                n = min(n, len(split))
            tasks += list(split.subset(range(n)))
    return tasks


def _of_categories(tasks: TaskSet, categories) -> TaskSet:
    return tasks.subset(np.flatnonzero(np.isin(tasks.task_categories(), sorted(categories))))


def training_eval_sets(env_cfg, max_tasks: int) -> tuple[list[Task], dict[str, list[Task]], dict]:
    """The training tasks an ``env`` config names, the sets to evaluate it on, and where they came from.

    ``env_cfg`` is an :class:`~torchrl_dexgrasp.stages.configs.EnvConfig`: ``objects="builtin"`` is one
    object at ``category``/``scale``; any other ``objects`` (the procedural benchmark, a mesh folder,
    a UniDexGrasp root) is a task set whose ``split`` gives the first ``num_tasks`` tasks (all if None;
    ``num_categories`` of its categories). The sets: ``train`` (the training tasks), and where the
    objects have them ``unseen_object`` (the first ``max_tasks`` unseen objects *of the trained
    categories*) and ``unseen_category`` (the first ``max_tasks`` tasks of held-out categories). The
    third value describes the objects (their ``meta``: source, skipped files, ...) for result files.
    """
    from torchrl_dexgrasp.objects.builtin import builtin_task

    if env_cfg.objects == "builtin":
        tasks = [builtin_task(env_cfg.category, env_cfg.scale)]
        return tasks, {"train": tasks}, {"source": "builtin"}
    bench = env_cfg.load()
    have = bench.split_sizes()
    if env_cfg.split not in have:
        raise ValueError(f"env.split={env_cfg.split!r}: the objects {env_cfg.objects!r} have no such split ({have})")
    split = bench.split(env_cfg.split)
    train = split.pick(env_cfg.num_tasks or len(split), env_cfg.num_categories)
    sets = {"train": list(train)}
    if "unseen_object" in have:
        unseen = _of_categories(bench.split("unseen_object"), train.categories)
        if len(unseen):
            sets["unseen_object"] = list(unseen.subset(range(min(max_tasks, len(unseen)))))
    if "unseen_category" in have:
        sets["unseen_category"] = split_tasks(bench, ["unseen_category"], max_tasks)
    logger.info("training on %d of the %d %s tasks of %s; evaluating on %s", len(train), len(split), env_cfg.split,
                env_cfg.objects, {k: len(v) for k, v in sets.items()})  # fmt: skip
    return list(train), sets, dict(bench.meta)


def task_names(sets: dict[str, Sequence[Task]]) -> dict[str, list[str]]:
    """The names of the tasks of each set, as result files list them."""
    return {name: [t.name for t in tasks] for name, tasks in sets.items()}


def evaluate(
    policy: Callable,
    tasks: Sequence[Task],
    *,
    episodes_per_task: int = 4,
    num_envs: int = 256,
    env_transform: Callable[[], Transform] | None = None,
    reward: str = "paper",
    seed: int = 0,
    video: str | Path | None = None,
    video_envs: int = 4,
    progress: bool = True,
    scene_config: SceneConfig | None = None,
    nthread: int = 0,
    episode_length: int = EPISODE_LENGTH,
) -> EvalResult:
    """Run ``episodes_per_task`` deterministic episodes of every task and count successes.

    Args:
        policy: a TensorDict module writing ``"action"`` (e.g. a trained actor, run with
            ``ExplorationType.DETERMINISTIC``, i.e. its mean). The env hands its observations to
            the device of the policy's parameters (CPU for a policy without any).
        tasks: the tasks (a TaskSet, a split of one, or a list of tasks).
        episodes_per_task: episodes per task.
        num_envs: envs stepped together (at most tasks x episodes).
        env_transform: builds the transform between DexGraspEnv and the policy;
            ``state_observation()`` by default.
        reward: reward preset of the env (success does not depend on it).
        seed: seed of the env's generators (initial poses).
        video: path of an animated GIF of the first chunk's first ``video_envs`` envs, or None.
        progress: tqdm bar over chunks.
        scene_config: physical constants of the scene (evaluate with the ones the policy was
            trained with); the defaults if None.
        nthread: MuJoCo threads (0: all CPUs).
        episode_length: control steps per episode (the paper's 200; evaluate with the policy's own).

    Examples:
        >>> from torchrl.envs import StepCounter
        >>> from torchrl_dexgrasp.modules import ScriptedGraspPolicy
        >>> from torchrl_dexgrasp.objects.builtin import builtin_task
        >>> res = evaluate(ScriptedGraspPolicy(), [builtin_task("box", 0.06)], episodes_per_task=2,
        ...                env_transform=StepCounter, progress=False)
        >>> res.summary()["train"]["success"]
        1.0
    """
    if episodes_per_task < 1:
        raise ValueError(f"episodes_per_task must be >= 1, got {episodes_per_task}")
    tasks = list(tasks)
    if not tasks:
        raise ValueError("no tasks to evaluate")
    schedule = np.repeat(np.arange(len(tasks)), episodes_per_task)
    n = min(num_envs, len(schedule))
    base = DexGraspEnv(tasks, num_envs=n, reward=reward, seed=seed, scene_config=scene_config, nthread=nthread,
                       episode_length=episode_length, device=_policy_device(policy))  # fmt: skip
    env: EnvBase = TransformedEnv(base, (env_transform or state_observation)())
    success = np.zeros(len(tasks), np.int64)
    held = np.zeros(len(tasks), np.int64)
    chunks = [schedule[i : i + n] for i in range(0, len(schedule), n)]
    frames: list[np.ndarray] = []
    renderer = _Recorder(base, video_envs) if video else None
    for c, chunk in enumerate(tqdm(chunks, desc="evaluate", unit="chunk", disable=not progress)):
        ids = np.resize(chunk, n)  # a short last chunk repeats tasks; only the first len(chunk) count
        base.set_tasks(ids, mode="fixed")
        reached, at_end = _run_chunk(env, base, policy, renderer if c == 0 else None, frames)
        np.add.at(success, chunk, reached[: len(chunk)])
        np.add.at(held, chunk, at_end[: len(chunk)])
    base.close()
    path = None
    if renderer is not None:
        path = renderer.save(frames, Path(video))
    return EvalResult([t.name for t in tasks], [t.category for t in tasks], [t.split or "train" for t in tasks],
                      np.full(len(tasks), episodes_per_task), success, held, path,
                      [float(t.scale) for t in tasks])  # fmt: skip


def _entry_chunks(tasks: Sequence[Task], bank, entries: Sequence[int], what: str, num_envs: int,
                  env_transform: Callable[[], Transform] | None, **env_kwargs):  # fmt: skip
    """An env pinned to task-bank entries, chunk by chunk: yields ``(env, base, k)`` with env ``j``
    on the chunk's entry ``j`` (the first ``k`` count; a short last chunk repeats entries)."""
    entries = np.asarray(entries, np.int64)
    if not len(entries):
        raise ValueError(f"no bank entries to {what}")
    n = min(num_envs, len(entries))
    base = DexGraspEnv(list(tasks), num_envs=n, **env_kwargs)
    env: EnvBase = TransformedEnv(base, (env_transform or state_observation)())
    try:
        for i in range(0, len(entries), n):
            chunk = entries[i : i + n]
            base.task_sampler = bank.sampler(np.resize(chunk, n), mode="fixed")  # env j runs entry j
            yield env, base, len(chunk)
    finally:
        base.close()


def evaluate_entries(policy: Callable, tasks: Sequence[Task], bank, entries: Sequence[int], *, num_envs: int = 256,
                     env_transform: Callable[[], Transform] | None = None, reward: str = "paper", seed: int = 0,
                     scene_config: SceneConfig | None = None, nthread: int = 0, deterministic: bool = True,
                     episode_length: int = EPISODE_LENGTH) -> dict:  # fmt: skip
    """One episode of each task-bank entry (task, resting pose and yaw as the bank gives them), with
    the policy's mean action (``deterministic=False``: sampled actions, as it acts while training,
    drawn from the torch RNG): the rates of a policy on a cluster of pose-level tasks (the
    specialists' "own cluster"). ``tasks`` are the env's tasks the bank's task ids index.

    Returns:
        ``{"entries": M, "success": rate, "success_held": rate}``.
    """
    reached, held = [], []
    for env, base, k in _entry_chunks(tasks, bank, entries, "evaluate", num_envs, env_transform, reward=reward,
                                      seed=seed, scene_config=scene_config, nthread=nthread,
                                      episode_length=episode_length, device=_policy_device(policy)):  # fmt: skip
        r, h = _run_chunk(env, base, policy, None, [], deterministic)
        reached.append(r[:k])
        held.append(h[:k])
    return {"entries": len(np.concatenate(reached)), "success": float(np.concatenate(reached).mean()),
            "success_held": float(np.concatenate(held).mean())}  # fmt: skip


@torch.no_grad()
def entry_observations(tasks: Sequence[Task], bank, entries: Sequence[int], keys: Sequence, *, num_envs: int = 256,
                       env_transform: Callable[[], Transform] | None = None, seed: int = 0,
                       scene_config: SceneConfig | None = None, nthread: int = 0):  # fmt: skip
    """The first-frame observation of each task-bank entry (reset at its task, pose and yaw): a
    ``[M]`` tensordict of ``keys`` (e.g. the scene cloud and the robot state whose backbone feature
    f = B(P_0) the vision stage clusters on)."""
    from tensordict import TensorDict

    parts = [env.reset().select(*keys)[:k]
             for env, _, k in _entry_chunks(tasks, bank, entries, "observe", num_envs, env_transform, seed=seed,
                                            scene_config=scene_config, nthread=nthread)]  # fmt: skip
    return TensorDict.cat(parts) if len(parts) > 1 else parts[0]


def policy_scene(source) -> SceneConfig:
    """The scene constants a policy was trained in: evaluate it in the same physics. ``source`` is a
    :class:`~torchrl_dexgrasp.modules.specs.LoadedPolicy` (its file is not read again) or the path of
    a ``policy.pt``, run directory or checkpoint. ``max_parts`` (a capacity that the env sizes to its
    tasks) is left at its default; a policy saved without its scene gets the default scene."""
    from torchrl_dexgrasp.modules.specs import LoadedPolicy

    meta = _policy_meta(source)
    if meta.get("scene") is None:
        name = "the policy" if isinstance(source, LoadedPolicy) else str(source)  # its repr holds every weight
        logger.warning("%s records no scene: evaluating in the default scene, which may not be the one it was "
                       "trained in", name)  # fmt: skip
    scene = dict(meta.get("scene") or {})
    scene.pop("max_parts", None)
    return SceneConfig.from_overrides(scene)


def policy_episode_length(source) -> int:
    """The episode length a policy was trained with, as :func:`policy_scene` reads its scene: its recipe
    config's ``env.episode_length``, or the paper's 200 for a policy saved without one (before the setting
    existed, or by a recipe without an ``env`` group)."""
    env = (_policy_meta(source).get("config") or {}).get("env") or {}
    return int(env.get("episode_length", EPISODE_LENGTH))


def _policy_meta(source) -> dict:
    """The ``meta`` record of a :class:`~torchrl_dexgrasp.modules.specs.LoadedPolicy` (its file is not read
    again) or of the ``policy.pt``, run directory or checkpoint at a path."""
    from torchrl_dexgrasp.modules.specs import LoadedPolicy, read_policy_record

    return source.meta if isinstance(source, LoadedPolicy) else read_policy_record(source).get("meta", {})


def _policy_device(policy) -> torch.device:
    """Where ``policy``'s parameters live (CPU for a policy without parameters)."""
    params = policy.parameters() if isinstance(policy, torch.nn.Module) else iter(())
    return next(params, torch.empty(0)).device


@torch.no_grad()
def _run_chunk(env: EnvBase, base: DexGraspEnv, policy, recorder, frames,
               deterministic: bool = True) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """One episode in every env (the policy's mean action, or sampled ones); each env's outcome is
    frozen at its first done."""
    n = base.num_envs
    reached = np.zeros(n, bool)
    at_end = np.zeros(n, bool)
    finished = np.zeros(n, bool)
    td = env.reset()
    if hasattr(policy, "reset"):
        policy.reset()
    with set_exploration_type(ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM), \
            eval_mode(policy):
        for t in range(base.episode_length):
            td = policy(td)
            td = env.step(td)
            if recorder is not None and t % 2 == 0:  # 30 frames/s of the 60 Hz control
                frames.append(recorder.frame(td["next"]))
            nxt = td["next"]
            done = nxt["done"].reshape(n).cpu().numpy() & ~finished
            reached[done] = nxt["info", "success"].reshape(n).cpu().numpy()[done]
            at_end[done] = nxt["info", "success_held"].reshape(n).cpu().numpy()[done]
            finished |= done
            if finished.all():
                break
            td = step_mdp(td)
    return reached, at_end


#: The cloud panel's window in the table frame (metres): x from -0.25 to 0.25, z from -0.05 to 0.45.
_CLOUD_WINDOW = (-0.25, 0.25, -0.05, 0.45)
_HAND_RGB, _OBJECT_RGB = np.array([70, 110, 240], np.uint8), np.array([235, 80, 50], np.uint8)


def draw_cloud(points: np.ndarray, mask: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """A side view (x right, z up, table frame) of a cloud ``[P, 3]`` with its ``[P, 2]`` hand/object
    mask: hand points blue, object points red, unmasked (padding) points not drawn; ``[H, W, 3]``."""
    w, h = size
    img = np.full((h, w, 3), 255, np.uint8)
    x0, x1, z0, z1 = _CLOUD_WINDOW
    u = ((points[:, 0] - x0) / (x1 - x0) * (w - 1)).round().astype(int)
    v = ((z1 - points[:, 2]) / (z1 - z0) * (h - 1)).round().astype(int)
    for label, rgb in ((0, _HAND_RGB), (1, _OBJECT_RGB)):
        sel = (mask[:, label] > 0) & (u >= 0) & (u < w - 1) & (v >= 0) & (v < h - 1)
        for du in (0, 1):  # 2 x 2 pixel dots
            for dv in (0, 1):
                img[v[sel] + dv, u[sel] + du] = rgb
    img[int((z1 - 0.0) / (z1 - z0) * (h - 1)), :] = 160  # the table top
    return img


class _Recorder:
    """Renders the overview camera of the first envs into one tiled frame per step; where the
    observation holds a scene cloud (``("pointcloud", "points")``), each env's cloud is drawn beside
    its camera view (:func:`draw_cloud`)."""

    def __init__(self, env: DexGraspEnv, num: int, size: tuple[int, int] = (240, 180)):
        import mujoco

        self.env, self.num, self.size = env, min(num, env.num_envs), size
        self.mujoco = mujoco
        self.ok = True
        try:
            self.renderer = mujoco.Renderer(env.physics.get_model(0), size[1], size[0])
        except Exception as exc:  # no offscreen GL: say so, carry on
            logger.warning("no offscreen OpenGL context (%s); set MUJOCO_GL=egl or osmesa before importing "
                           "mujoco to record videos. Carrying on without a video.", exc)  # fmt: skip
            self.ok = False

    def frame(self, obs=None) -> np.ndarray | None:
        if not self.ok:
            return None
        cloud = None
        if obs is not None and ("pointcloud", "points") in obs.keys(include_nested=True):
            cloud = obs["pointcloud", "points"].cpu().numpy(), obs["pointcloud", "mask"].cpu().numpy()
        tiles = []
        for i in range(self.num):
            model, data = self.env.physics.get_model(i), self.env.physics.get_data(i)
            self.mujoco.mj_forward(model, data)
            # each sim shows its own object; the models share one structure (every mesh is in the
            # catalogue), so one GL context serves all. `_model` is mujoco.Renderer's private field.
            self.renderer._model = model
            self.renderer.update_scene(data, camera="overview")
            tiles.append(self.renderer.render())
            if cloud is not None:
                tiles.append(draw_cloud(cloud[0][i], cloud[1][i], self.size))
        return np.concatenate(tiles, axis=1)

    def save(self, frames: list, path: Path) -> str | None:
        frames = [f for f in frames if f is not None]
        if not self.ok or not frames:
            return None
        from PIL import Image

        path.parent.mkdir(parents=True, exist_ok=True)
        images = [Image.fromarray(f) for f in frames]
        images[0].save(path, save_all=True, append_images=images[1:], duration=33, loop=0)
        self.renderer.close()
        return str(path)
