"""Policy specs: a policy described by its builder, arguments, keys and observation transforms, so
that any checkpoint rebuilds its policy without knowing how it was trained.

A :class:`PolicySpec` names a registered builder (``"mlp_actor_critic"``, ...), the builder's
arguments, the keys the actor reads and writes, and the stack of transforms between the env and
the policy (``"state_observation"``, ...). :func:`save_policy` writes the spec with the modules'
weights (buffers included: observation statistics travel with them) as plain tensors and
containers, so the file loads with ``torch.load(weights_only=True)``; :func:`load_policy` reads
such a file, a run directory or a training checkpoint, and rebuilds the modules on CPU.
New builders and transforms register with :func:`register_policy` and :func:`register_observation`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from pathlib import Path

from torch import nn
from torchrl.envs.transforms import Compose, Transform

from torchrl_dexgrasp.utils.checkpoint import atomic_save, safe_load

#: builder name -> function(**kwargs) -> {"actor": ..., other modules ...}
POLICY_BUILDERS: dict[str, Callable[..., dict[str, nn.Module]]] = {}
#: transform name -> function(**kwargs) -> Transform
OBSERVATION_BUILDERS: dict[str, Callable[..., Transform]] = {}

POLICY_FILE = "policy.pt"
CHECKPOINT_FILE = "checkpoint.pt"


def register_policy(name: str):
    """Register ``fn(**kwargs) -> dict[str, nn.Module]`` (with an ``"actor"``) as builder ``name``."""

    def deco(fn):
        POLICY_BUILDERS[name] = fn
        return fn

    return deco


def register_observation(name: str):
    """Register ``fn(**kwargs) -> Transform`` as observation transform ``name``."""

    def deco(fn):
        OBSERVATION_BUILDERS[name] = fn
        return fn

    return deco


def build_observation(entries: Sequence[dict]) -> Compose:
    """The transforms ``[{"name": ..., "kwargs": {...}}, ...]`` (registered with
    :func:`register_observation`) as one ``Compose``, in order."""
    stages = []
    for entry in entries:
        name = entry["name"]
        if name not in OBSERVATION_BUILDERS:
            raise ValueError(f"unknown observation transform {name!r}; registered: {sorted(OBSERVATION_BUILDERS)}")
        stages.append(OBSERVATION_BUILDERS[name](**entry.get("kwargs", {})))
    return Compose(*stages)


def state_observation_stack(out_key: str = "observation") -> list[dict]:
    """The observation stack of the state vector alone (:func:`~torchrl_dexgrasp.envs.state_observation`)."""
    return [{"name": "state_observation", "kwargs": {"out_key": out_key}}]


@dataclasses.dataclass
class PolicySpec:
    """How to rebuild a policy and what feeds it.

    Args:
        builder: a name registered with :func:`register_policy`.
        kwargs: the builder's arguments (plain values: numbers, strings, lists, dicts, tensors).
        in_keys: the keys the actor reads.
        out_keys: the keys the actor writes.
        observation: the transforms between the env and the policy, in order, each
            ``{"name": <registered with register_observation>, "kwargs": {...}}``.

    Examples:
        >>> spec = mlp_policy_spec(obs_dim=218, action_dim=24, hidden=(32, 32))
        >>> sorted(spec.build())
        ['actor', 'critic']
        >>> PolicySpec.from_dict(spec.to_dict()) == spec
        True
    """

    builder: str
    kwargs: dict
    in_keys: list
    out_keys: list
    observation: list = dataclasses.field(default_factory=list)

    def build(self) -> dict[str, nn.Module]:
        """New modules of this spec (weights freshly initialised)."""
        if self.builder not in POLICY_BUILDERS:
            raise ValueError(f"unknown policy builder {self.builder!r}; registered: {sorted(POLICY_BUILDERS)}")
        modules = POLICY_BUILDERS[self.builder](**self.kwargs)
        if "actor" not in modules:
            raise ValueError(f"policy builder {self.builder!r} returned no 'actor'")
        return modules

    def make_transform(self) -> Transform:
        """The observation transform stack (a ``Compose``) that feeds the policy from the raw env."""
        return build_observation(self.observation)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> PolicySpec:
        missing = {"builder", "kwargs", "in_keys", "out_keys"} - set(d)
        if missing:
            raise ValueError(f"not a policy spec: missing {sorted(missing)}")
        return cls(d["builder"], dict(d["kwargs"]), list(d["in_keys"]), list(d["out_keys"]),
                   list(d.get("observation", [])))  # fmt: skip


@dataclasses.dataclass
class LoadedPolicy:
    """A policy rebuilt from its spec: the modules (on CPU, weights loaded) and the spec."""

    spec: PolicySpec
    modules: dict[str, nn.Module]
    meta: dict

    @property
    def actor(self) -> nn.Module:
        return self.modules["actor"]

    def make_transform(self) -> Transform:
        return self.spec.make_transform()


def policy_record(spec: PolicySpec, modules: dict[str, nn.Module], meta: dict | None = None) -> dict:
    """The plain dict :func:`save_policy` writes: spec, every module's ``state_dict`` (on CPU), meta."""
    return {"format": "torchrl_dexgrasp.policy/1", "spec": spec.to_dict(), "meta": dict(meta or {}),
            "modules": {name: {k: v.detach().cpu().clone() for k, v in m.state_dict().items()}
                        for name, m in modules.items()}}  # fmt: skip


def save_policy(path: str | Path, spec: PolicySpec, modules: dict[str, nn.Module], meta: dict | None = None) -> None:
    """Write ``spec`` and the modules' weights to ``path`` atomically (loadable with ``weights_only=True``)."""
    atomic_save(policy_record(spec, modules, meta), path)


def _read(path: Path, allow_pickle: bool = False) -> dict:
    if path.is_dir():
        for name in (POLICY_FILE, CHECKPOINT_FILE):
            if (path / name).exists():
                return _read(path / name, allow_pickle)
        raise FileNotFoundError(f"no {POLICY_FILE} or {CHECKPOINT_FILE} in {path}")
    if not path.exists():
        raise FileNotFoundError(f"no policy at {path}")
    record = safe_load(path, allow_pickle=allow_pickle)  # tensors and plain types only, unless allowed
    if not isinstance(record, dict):
        raise ValueError(f"{path} is not a policy or checkpoint file")
    if "policy" in record:  # a runner checkpoint carries the policy record (and the scene, in older ones)
        return {**record["policy"], "meta": {"scene": record.get("scene"), **record["policy"].get("meta", {})}}
    if "actor" in record and "config" in record:  # a checkpoint of the PPO stage before the runner
        return _legacy_record(record)
    if "spec" not in record or "modules" not in record:
        raise ValueError(f"{path} holds no policy spec")
    return record


def _legacy_record(ckpt: dict) -> dict:
    """The policy record of a pre-runner PPO checkpoint (a 218-d state MLP, as all of them were)."""
    cfg = ckpt["config"]
    obs_dim = ckpt["actor"]["module.0.module.0.mean"].shape[0] if cfg.get("obs_norm", True) else 218
    spec = mlp_policy_spec(obs_dim, 24, cfg["hidden"], cfg["init_std"], obs_norm=cfg.get("obs_norm", True))
    return {"spec": spec.to_dict(), "modules": {"actor": ckpt["actor"], "critic": ckpt["critic"]},
            "meta": {"frames": ckpt.get("frames"), "scene": ckpt.get("scene")}}


def read_policy_record(path: str | Path, allow_pickle: bool = False) -> dict:
    """The policy record (spec, weights, meta) at ``path``: a ``policy.pt``, a run directory or a
    checkpoint (``allow_pickle``: also an old-format checkpoint holding pickled objects; only yours)."""
    return _read(Path(path), allow_pickle)


def export_policy(src: str | Path, dest: str | Path, allow_pickle: bool = False) -> None:
    """Write the policy of ``src`` (a run directory or checkpoint) alone to ``dest``: spec, weights
    (observation statistics included) and meta (frames, config, scene), loadable with
    ``weights_only=True`` and a few MB at most: what ships beside a result file."""
    record = read_policy_record(src, allow_pickle)
    atomic_save({"format": "torchrl_dexgrasp.policy/1", **record}, dest)
    safe_load(dest)  # refuse to ship a file that is not safe to load


def load_policy(path: str | Path) -> LoadedPolicy:
    """The policy saved at ``path`` (a ``policy.pt``, a run directory, or a training checkpoint),
    rebuilt on CPU from its spec with its weights: the modules the file holds, and only those (a
    module its builder makes but the file lacks, e.g. a critic, is not made up with fresh weights).

    Examples:
        >>> import tempfile, os
        >>> spec = mlp_policy_spec(obs_dim=218, action_dim=24, hidden=(32, 32))
        >>> path = os.path.join(tempfile.mkdtemp(), "policy.pt")
        >>> save_policy(path, spec, spec.build())
        >>> load_policy(path).actor.out_keys[:1]
        ['loc']
    """
    record = _read(Path(path))
    if record.get("spec") is None:
        raise ValueError(f"{path}: the policy was saved without a spec and cannot be rebuilt")
    spec = PolicySpec.from_dict(record["spec"])
    built, modules = spec.build(), {}
    for name, state in record["modules"].items():
        if name not in built:
            raise ValueError(f"{path}: the spec's builder makes no module {name!r}")
        built[name].load_state_dict(state)
        modules[name] = built[name]
    return LoadedPolicy(spec, modules, dict(record.get("meta", {})))


# --------------------------------------------------------------------------- built-in entries
@register_policy("mlp_actor_critic")
def _mlp_actor_critic(obs_dim: int, action_dim: int, hidden: Sequence[int], init_std: float,
                      obs_key="observation", obs_norm: bool = True) -> dict[str, nn.Module]:  # fmt: skip
    from torchrl_dexgrasp.modules.mlp import make_actor_critic

    key = tuple(obs_key) if isinstance(obs_key, list) else obs_key
    actor, critic = make_actor_critic(obs_dim, action_dim, tuple(hidden), init_std, obs_key=key, obs_norm=obs_norm)
    return {"actor": actor, "critic": critic}


@register_policy("stacked_actor_critic")
def _stacked_actor_critic(member: dict, num: int) -> dict[str, nn.Module]:
    from torchrl_dexgrasp.modules.ensemble import stacked_actor_critic

    spec = PolicySpec.from_dict(member)
    pairs = [spec.build() for _ in range(int(num))]
    actor, critic = stacked_actor_critic([p["actor"] for p in pairs], [p["critic"] for p in pairs])
    return {"actor": actor, "critic": critic}


def stacked_spec(member: PolicySpec, num: int) -> PolicySpec:
    """The spec of ``num`` members of spec ``member`` stacked
    (:func:`~torchrl_dexgrasp.modules.ensemble.stacked_actor_critic`): the actor also reads ``"member"``."""
    return PolicySpec("stacked_actor_critic", {"member": member.to_dict(), "num": int(num)},
                      in_keys=[*member.in_keys, "member"], out_keys=list(member.out_keys),
                      observation=list(member.observation))  # fmt: skip


@register_policy("mlp_sac")
def _mlp_sac(obs_dim: int, action_dim: int, hidden: Sequence[int], obs_key="observation") -> dict[str, nn.Module]:
    from torchrl_dexgrasp.modules.mlp import make_sac_actor_qvalue

    key = tuple(obs_key) if isinstance(obs_key, list) else obs_key
    actor, qvalue = make_sac_actor_qvalue(obs_dim, action_dim, tuple(hidden), obs_key=key)
    return {"actor": actor, "qvalue": qvalue}


@register_policy("vision_actor_critic")
def _vision_actor_critic(backbone: str, state_dim: int, action_dim: int, hidden: Sequence[int], init_std: float,
                         critic_dim: int, critic_hidden: Sequence[int], backbone_kwargs: dict | None = None,
                         critic_key="observation") -> dict[str, nn.Module]:  # fmt: skip
    from torchrl.modules import ValueOperator

    from torchrl_dexgrasp.modules.mlp import RunningNorm, mlp
    from torchrl_dexgrasp.modules.vision import make_vision_actor

    kwargs = {k: tuple(v) if isinstance(v, list) else v for k, v in (backbone_kwargs or {}).items()}
    actor = make_vision_actor(backbone, state_dim, action_dim, tuple(hidden), init_std, backbone_kwargs=kwargs)
    critic = ValueOperator(nn.Sequential(RunningNorm(critic_dim), mlp(critic_dim, 1, tuple(critic_hidden))),
                           in_keys=[critic_key])  # fmt: skip
    return {"actor": actor, "critic": critic}


def vision_policy_spec(backbone: str, action_dim: int = 24, hidden: Sequence[int] = (256, 256, 128),
                       init_std: float = 0.5, *, critic_dim: int, critic_hidden: Sequence[int] = (256, 256, 128),
                       backbone_kwargs: dict | None = None, observation: Sequence[dict],
                       leak_object_pose: bool = False) -> PolicySpec:  # fmt: skip
    """The vision student: a ``backbone`` ("pn" or "transpn") actor on the scene cloud and the
    honest robot state (:func:`~torchrl_dexgrasp.envs.observations.robot_observation`; with
    ``leak_object_pose`` the reference's leak, an ablation), and a critic on the privileged state
    vector ``"observation"`` of ``critic_dim`` (training only: an asymmetric actor-critic, so the
    vision critic costs no second backbone; the deployed actor never reads it). ``observation``
    is the stack that makes the cloud, the state vector and ``"robot_state"``."""
    from torchrl_dexgrasp.envs.observations import ROBOT_STATE_DIM

    state_dim = ROBOT_STATE_DIM + (12 if leak_object_pose else 0)
    return PolicySpec("vision_actor_critic", {"backbone": backbone, "state_dim": state_dim,
                                              "action_dim": int(action_dim), "hidden": [int(h) for h in hidden],
                                              "init_std": float(init_std), "critic_dim": int(critic_dim),
                                              "critic_hidden": [int(h) for h in critic_hidden],
                                              "backbone_kwargs": dict(backbone_kwargs or {})},
                      in_keys=[("pointcloud", "points"), ("pointcloud", "mask"), "robot_state"],
                      out_keys=["loc", "scale", "action", "action_log_prob"],
                      observation=list(observation))  # fmt: skip


def vision_observation_stack(state_stack: Sequence[dict], *, leak_object_pose: bool = False,
                             **cloud) -> list[dict]:  # fmt: skip
    """The vision student's stack: the teachers' state stack (``state_stack``, e.g.
    :func:`latent_state_observation`'s, for the distillation labels and the critic), then the scene
    cloud (``cloud``: :class:`~torchrl_dexgrasp.transforms.ScenePointCloud`'s arguments) and the robot state."""
    return [*state_stack, {"name": "scene_point_cloud", "kwargs": dict(cloud)},
            {"name": "robot_observation", "kwargs": {"leak_object_pose": bool(leak_object_pose)}}]


def sac_policy_spec(obs_dim: int, action_dim: int, hidden: Sequence[int] = (256, 256), *, obs_key="observation",
                    observation: Sequence[dict] | None = None) -> PolicySpec:  # fmt: skip
    """The spec of :func:`~torchrl_dexgrasp.modules.mlp.make_sac_actor_qvalue`'s TanhNormal actor and Q network."""
    return PolicySpec("mlp_sac", {"obs_dim": int(obs_dim), "action_dim": int(action_dim),
                                  "hidden": [int(h) for h in hidden], "obs_key": obs_key},
                      in_keys=[obs_key], out_keys=["loc", "scale", "action"],
                      observation=list(observation if observation is not None else state_observation_stack(obs_key)))


def mlp_policy_spec(obs_dim: int, action_dim: int, hidden: Sequence[int] = (1024, 1024, 512, 512),
                    init_std: float = 0.8, *, obs_key="observation", obs_norm: bool = True,
                    observation: Sequence[dict] | None = None) -> PolicySpec:  # fmt: skip
    """The spec of :func:`~torchrl_dexgrasp.modules.mlp.make_actor_critic`'s Gaussian MLP actor and
    critic reading ``obs_key``; the observation stack defaults to the state vector."""
    if observation is None:
        observation = state_observation_stack(obs_key)
    return PolicySpec("mlp_actor_critic", {"obs_dim": int(obs_dim), "action_dim": int(action_dim),
                                           "hidden": [int(h) for h in hidden], "init_std": float(init_std),
                                           "obs_key": obs_key, "obs_norm": bool(obs_norm)},
                      in_keys=[obs_key], out_keys=["loc", "scale", "action", "action_log_prob"],
                      observation=list(observation))  # fmt: skip


@register_observation("state_observation")
def _state_observation(out_key="observation", in_keys=None) -> Transform:
    from torchrl_dexgrasp.envs.observations import STATE_KEYS, state_observation

    keys = STATE_KEYS if in_keys is None else [tuple(k) if isinstance(k, list) else k for k in in_keys]
    return state_observation(keys, out_key)


@register_observation("robot_observation")
def _robot_observation(out_key="robot_state", leak_object_pose: bool = False) -> Transform:
    from torchrl_dexgrasp.envs.observations import robot_observation

    return robot_observation(out_key, leak_object_pose)


@register_observation("scene_point_cloud")
def _scene_point_cloud(**kwargs) -> Transform:
    from torchrl_dexgrasp.transforms import ScenePointCloud

    kwargs = {k: tuple(v) if isinstance(v, list) and k == "cameras" else v for k, v in kwargs.items()}
    return ScenePointCloud(**kwargs)


@register_observation("object_point_cloud")
def _object_point_cloud(out_key=("pointcloud", "object_initial")) -> Transform:
    from torchrl_dexgrasp.transforms import ObjectPointCloud

    return ObjectPointCloud(out_key=tuple(out_key) if isinstance(out_key, list) else out_key)


@register_observation("geometry_feature")
def _geometry_feature(encoder: dict, scale: float = 1.0, append_scale: bool = False,
                      out_key="geometry_feature") -> Transform:  # fmt: skip
    from torchrl_dexgrasp.modules.pointnet import AutoencoderConfig, PointNetEncoder
    from torchrl_dexgrasp.transforms import GeometryFeature

    config = AutoencoderConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in encoder["config"].items()})
    net = PointNetEncoder(config)
    net.load_state_dict(encoder["state_dict"])
    return GeometryFeature(net, scale=scale, append_scale=append_scale, out_key=out_key)


def latent_state_observation(encoder: nn.Module, *, scale: float = 1.0, append_scale: bool = True,
                             out_key: str = "observation") -> list[dict]:  # fmt: skip
    """The observation stack of the paper's state S^S = (R_t, O_t, z): P_0 of each episode, its latent
    z = E(P_0) from the frozen ``encoder`` (and the object's size, with ``append_scale``), and the
    state vector with z appended. The encoder's weights are part of the spec."""
    from torchrl_dexgrasp.envs.observations import STATE_KEYS

    enc = {"config": dataclasses.asdict(encoder.config),
           "state_dict": {k: v.detach().cpu().clone() for k, v in encoder.state_dict().items()}}  # fmt: skip
    return [{"name": "object_point_cloud", "kwargs": {}},
            {"name": "geometry_feature", "kwargs": {"encoder": enc, "scale": scale, "append_scale": append_scale}},
            {"name": "state_observation", "kwargs": {"out_key": out_key,
                                                     "in_keys": [*STATE_KEYS, "geometry_feature"]}}]  # fmt: skip
