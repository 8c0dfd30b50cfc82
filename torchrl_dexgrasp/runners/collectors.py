"""Collection beyond one process: torchrl's multi-process and Ray collectors behind the runner.

``collector.workers = 1`` (the default) collects in the training process with torchrl's
:class:`~torchrl.collectors.Collector`, as always. With ``workers = W > 1`` each of W workers builds
its own env with the run's ``env_factory`` (so ``env.num_envs`` is *per worker*: a batch holds
``W x num_envs x rollout_steps`` frames) and steps it with its own copy of the policy:

- ``backend="process"``: torchrl's :class:`~torchrl.collectors.MultiSyncCollector` (``sync=True``:
  every batch has every worker's rollout, all collected with the weights of the last update) or
  :class:`~torchrl.collectors.MultiAsyncCollector` (``sync=False``: a batch is one worker's rollout,
  collected while the learner updated, so it may mix the weights of the last few updates; PPO's
  stored log-probabilities are the acting policy's, so its ratio is taken against what acted);
- ``backend="ray"``: torchrl's :class:`~torchrl.collectors.distributed.RayCollector`, one Ray actor
  per worker, on the cluster that ``ray.init`` finds (``RAY_ADDRESS``, or a local one; docs/distributed.md).

The learner stays in the training process; after every update the runner pushes the new weights
(buffers included: the observation normaliser) to the workers with ``update_policy_weights_()``.
A sync batch of shape ``[W, num_envs, T]`` is flattened to ``[W * num_envs, T]``, the layout every
algorithm reads. What multi-worker collection gives up, documented where it is refused:

- hooks that change what the env samples (a curriculum, a router: ``bind(env, frames)``) act on the
  training process's env only, so they are refused; hooks that only read the batch work;
- the workers' env state stays in the workers: a resumed run restarts them from fresh resets
  (statistically the same, not bit for bit; logged);
- the learner must be on the CPU (a GPU learner with CPU workers is not wired yet).
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from tensordict import TensorDictBase
from torchrl.collectors import Collector, MultiAsyncCollector, MultiSyncCollector
from torchrl.envs import EnvBase

from torchrl_dexgrasp.utils.optional import missing

logger = logging.getLogger(__name__)


def ray_available() -> str | None:
    """None where Ray imports, else why not (one line)."""
    return missing(["ray"], "ray", "distributed")


class _WrappedFactory:
    """``wrap(env_factory())``, picklable when both callables are (workers build their env with it)."""

    def __init__(self, env_factory, wrap):
        self.env_factory, self.wrap = env_factory, wrap

    def __call__(self) -> EnvBase:
        return self.wrap(self.env_factory())


def make_workers_collector(env_factory: Callable[[], EnvBase], wrap: Callable[[EnvBase], EnvBase], policy, *,
                           workers: int, backend: str, sync: bool, env_frames: int, total_frames: int, seed: int,
                           init_random_frames: int = 0):  # fmt: skip
    """A torchrl collector over ``workers`` (> 1) workers, each stepping ``wrap(env_factory())``:
    ``env_frames`` frames per worker and batch, ``total_frames`` in all; the workers' envs are
    seeded from ``seed`` as torchrl's ``set_seed`` does (each its own seed)."""
    factory = _WrappedFactory(env_factory, wrap)
    # every device named (CPU workers, CPU learner): torchrl then skips its per-step copy of each
    # step's data to the env's device, as the runner's single collector does
    devices = {"env_device": "cpu", "policy_device": "cpu", "storing_device": "cpu"}
    common = dict(total_frames=total_frames)
    if init_random_frames:
        common["init_random_frames"] = init_random_frames
    if backend == "process":
        cls = MultiSyncCollector if sync else MultiAsyncCollector
        extra = {"auto_register_policy_transforms": False, **({"cat_results": "stack"} if sync else {})}
        collector = cls([factory] * workers, policy, frames_per_batch=env_frames * workers if sync else env_frames,
                        **devices, **extra, **common)  # fmt: skip
    else:
        why = ray_available()
        if why is not None:
            raise RuntimeError(f"collector.backend=ray: {why}")
        from torchrl.collectors.distributed import RayCollector

        collector = RayCollector([factory] * workers, policy, frames_per_batch=env_frames * workers, sync=True,
                                 collector_class=Collector, num_collectors=workers,
                                 collector_kwargs={"track_traj_ids": False, "auto_register_policy_transforms": False,
                                                   **devices},
                                 remote_configs={"num_cpus": 1, "num_gpus": None, "memory": 2 * 1024**3},
                                 ray_init_config=_ray_init_config(), **common)  # fmt: skip
    collector.set_seed(seed)
    return collector


def _ray_init_config() -> dict:
    """Join the cluster named by ``RAY_ADDRESS``, or start a local one (``ray.init`` defaults)."""
    from torchrl.collectors.distributed.ray import DEFAULT_RAY_INIT_CONFIG

    return {**DEFAULT_RAY_INIT_CONFIG, "ignore_reinit_error": True, "log_to_driver": False}


def ray_init() -> None:
    """Connect to Ray as :func:`make_workers_collector` does, unless this process already is."""
    import ray

    if not ray.is_initialized():
        ray.init(**_ray_init_config())


def flatten_workers(data: TensorDictBase, env_batch_dims: int) -> TensorDictBase:
    """A sync batch with the workers' dim in front, ``[W, N, ..., T]``, merged into the env batch:
    ``[W * N, ..., T]`` (``env_batch_dims``: the dims of one worker env's batch); others unchanged."""
    if data.batch_dims == env_batch_dims + 2:  # workers, env batch..., time
        return data.flatten(0, 1)
    return data
