"""The vision student: backbones invariant to the order of the points, the honest observation (no
object state), the spec rebuilds it, and distilling a state teacher into it resumes exactly."""

import copy

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import TransformedEnv

from torchrl_dexgrasp.algorithms import Distillation, DistillConfig
from torchrl_dexgrasp.envs import DexGraspEnv
from torchrl_dexgrasp.envs.observations import ROBOT_KEYS, ROBOT_STATE_KEYS
from torchrl_dexgrasp.modules.ensemble import StackedModules
from torchrl_dexgrasp.modules.mlp import make_actor_critic, norm_key
from torchrl_dexgrasp.modules.specs import (
    PolicySpec,
    build_observation,
    state_observation_stack,
    vision_observation_stack,
    vision_policy_spec,
)
from torchrl_dexgrasp.modules.vision import PointMLP, PointNetBackbone, TransPNBackbone
from torchrl_dexgrasp.objects.builtin import builtin_task
from torchrl_dexgrasp.runners import CheckpointConfig, CollectorConfig, Runner

SMALL = {"pn": {"point_widths": (16, 32), "head_widths": (32,), "out_dim": 16},
         "transpn": {"embed": 16, "heads": 2, "blocks": 1, "point_widths": (16, 16), "out_dim": 16}}  # fmt: skip


def _cloud(n=3, p=50, seed=0):
    g = torch.Generator().manual_seed(seed)
    points = torch.randn(n, p, 3, generator=g)
    label = torch.randint(0, 3, (n, p), generator=g)  # 0: padding (nothing), 1 hand, 2 object
    mask = torch.stack([label == 1, label == 2], -1).float()
    return points, mask, torch.randn(n, 197, generator=g)


@pytest.mark.parametrize("kind", ["pn", "transpn"])
def test_backbones_do_not_depend_on_the_order_of_the_points(kind):
    torch.manual_seed(0)
    net = PointNetBackbone(**SMALL["pn"]) if kind == "pn" else TransPNBackbone(197, **SMALL["transpn"])
    net.eval()  # no dropout
    points, mask, state = _cloud()
    perm = torch.randperm(points.shape[1])
    out = net(points, mask, state)
    torch.testing.assert_close(out, net(points[:, perm], mask[:, perm], state), atol=1e-5, rtol=1e-5)
    assert out.shape == (3, 16)
    # points outside every mask (an empty ray) change nothing; an all-empty cloud is still finite
    moved = points.clone()
    moved[mask.sum(-1) == 0] = 100.0
    torch.testing.assert_close(out, net(moved, mask, state), atol=1e-5, rtol=1e-5)
    assert torch.isfinite(net(points, torch.zeros_like(mask), state)).all()


def _masked_pool(features, weight):
    """The pool as written in ManiSkill: mask the whole [..., P, C] map, max over half its channels,
    mean over the rest, zeros for an empty set."""
    half = features.shape[-1] // 2
    w = weight.unsqueeze(-1)
    mx = features[..., :half].masked_fill(w == 0, float("-inf")).amax(-2)
    mx = torch.where(weight.sum(-1, keepdim=True) > 0, mx, torch.zeros_like(mx))
    mean = (features[..., half:] * w).sum(-2) / w.sum(-2).clamp_min(1.0)
    return torch.cat([mx, mean], -1)


def test_the_point_mlp_pool_equals_pooling_the_masked_feature_map():
    """PointMLP.pool (the last layer in two halves, max over features x weight) gives the masked
    formula's values and parameter gradients: partial, full and empty clouds, two leading dims."""
    torch.manual_seed(0)
    mlp = PointMLP([8, 16, 32])
    x = torch.randn(2, 3, 40, 8)
    weight = (torch.rand(2, 3, 40) > 0.4).float()
    weight[0, 0] = 0.0  # an empty cloud
    weight[0, 1] = 1.0  # a full one
    grads = []
    for pool in (lambda: mlp.pool(x, weight), lambda: _masked_pool(mlp(x), weight)):
        mlp.zero_grad()
        out = pool()
        (out * torch.linspace(-1, 1, out.shape[-1])).sum().backward()
        grads.append((out.detach(), [p.grad.clone() for p in mlp.parameters()]))
    (fast, fast_grads), (plain, plain_grads) = grads
    assert fast.shape == (2, 3, 32)
    torch.testing.assert_close(fast, plain, atol=1e-6, rtol=1e-5)
    assert (fast[0, 0] == 0).all()
    for a, b in zip(fast_grads, plain_grads, strict=True):
        torch.testing.assert_close(a, b, atol=1e-6, rtol=1e-5)


def test_the_honest_robot_state_reads_no_object_state():
    # reviewed as the robot's own state: its joints, fingertips (incl. their force/torque sensors),
    # root and last action. Adding a key here must be a decision: this list fails the test otherwise.
    assert set(ROBOT_KEYS) == {"joint_pos", "joint_vel", "joint_force", "fingertip_pos", "fingertip_quat",
                               "fingertip_linvel", "fingertip_angvel", "fingertip_force", "fingertip_torque",
                               "root_pos", "root_rot", "prev_action"}  # fmt: skip
    assert all(k[0] == "robot" for k in ROBOT_STATE_KEYS)
    spec = vision_policy_spec("pn", critic_dim=218, observation=[], backbone_kwargs=SMALL["pn"])
    actor = spec.build()["actor"]
    assert set(actor.in_keys) == {("pointcloud", "points"), ("pointcloud", "mask"), "robot_state"}
    env = TransformedEnv(DexGraspEnv(num_envs=2, nthread=1), build_observation(
        [{"name": "robot_observation", "kwargs": {}}]))  # fmt: skip
    td = env.reset()
    expected = torch.cat([td[k] for k in ROBOT_STATE_KEYS], -1)
    assert torch.equal(td["robot_state"], expected)
    leaky = TransformedEnv(DexGraspEnv(num_envs=2, nthread=1), build_observation(
        [{"name": "robot_observation", "kwargs": {"leak_object_pose": True}}]))  # fmt: skip
    assert leaky.reset()["robot_state"].shape[-1] == 197 + 12


def _stack():
    return vision_observation_stack(state_observation_stack(), resolution=12, num_points=64)


def _env():
    tasks = [builtin_task("box", 0.06)]
    return TransformedEnv(DexGraspEnv(tasks, num_envs=4, seed=0, nthread=1, episode_length=5),
                          build_observation(_stack()))  # fmt: skip


def _make(made):
    def make(env, device):
        torch.manual_seed(1)
        teacher, _ = make_actor_critic(218, 24, hidden=(16,))
        spec = vision_policy_spec("pn", critic_dim=218, hidden=(32,), critic_hidden=(32,), observation=_stack(),
                                  backbone_kwargs=SMALL["pn"])  # fmt: skip
        m = PolicySpec.from_dict(copy.deepcopy(spec.to_dict())).build()
        algo = Distillation(m["actor"], m["critic"], StackedModules([teacher.module[0].module]),
                            lambda flat: torch.zeros(flat.numel(), dtype=torch.long),
                            DistillConfig(buffer_steps=4, epochs=2, minibatches=2), device=device,
                            spec=spec)  # fmt: skip
        made.append(algo)
        return algo

    return make


def test_a_state_teacher_distils_into_the_vision_student_and_resumes_exactly(tmp_path, same_weights):
    def run(out, frames, resume=False, made=None):
        return Runner(_env, _make(made if made is not None else []), out, collector=CollectorConfig(frames, 2),
                      checkpoint=CheckpointConfig(1), progress=False).run(resume=resume)  # fmt: skip

    made = []
    whole = run(tmp_path / "whole", 8 * 4, made=made)
    student = made[0].actor
    assert norm_key(student) == "robot_state" and whole.metrics["train/buffer"] == 16
    norm = student.module[0].module.norm
    assert norm.count == 32 and norm.mean.shape == (197,)  # the robot state's statistics, not the cloud's
    run(tmp_path / "split", 8 * 2)
    resumed = run(tmp_path / "split", 8 * 4, resume=True)
    same_weights(whole.algorithm.modules, resumed.algorithm.modules)
    td = TensorDict({("pointcloud", "points"): torch.zeros(1, 64, 3), ("pointcloud", "mask"): torch.zeros(1, 64, 2),
                     "robot_state": torch.zeros(1, 197)}, [1])  # fmt: skip
    assert whole.algorithm.actor(td)["action"].shape == (1, 24)


def test_vision_teachers_stack_and_route_with_their_three_inputs():
    from torchrl_dexgrasp.modules.vision import make_vision_actor

    torch.manual_seed(0)
    nets = [make_vision_actor("pn", 197, 24, hidden=(16,), backbone_kwargs=SMALL["pn"]).module[0].module
            for _ in range(3)]  # fmt: skip
    for k, net in enumerate(nets):  # distinct statistics too
        net.norm.update(torch.randn(20, 197) * (k + 1))
    stacked = StackedModules(nets)
    points, mask, state = _cloud(n=7)
    member = torch.tensor([2, 0, 1, 1, 0, 2, 2])
    loc, scale = stacked.routed((points, mask, state), member)
    for i in range(7):
        ref_loc, ref_scale = nets[int(member[i])](points[i:i + 1], mask[i:i + 1], state[i:i + 1])
        torch.testing.assert_close(loc[i], ref_loc[0], atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(scale[i], ref_scale[0])
    from torchrl_dexgrasp.algorithms.distillation import TeacherActor

    keys = [("pointcloud", "points"), ("pointcloud", "mask"), "robot_state"]
    td = TensorDict({keys[0]: points, keys[1]: mask, keys[2]: state}, [7])
    out = TeacherActor(stacked, lambda flat: member, keys)(td)
    torch.testing.assert_close(out["action"], loc)


def test_vision_specialists_train_their_head_with_the_backbone_frozen(tmp_path, monkeypatch):
    """The vision stage's specialists: clones of the student, PPO on their cluster, backbone frozen;
    the clustering feature f = B(P_0) of every bank entry comes from its first frame."""
    import numpy as np

    from torchrl_dexgrasp.curriculum import TaskBank
    from torchrl_dexgrasp.modules.vision import freeze_backbone
    from torchrl_dexgrasp.stages.evaluate import entry_observations
    from torchrl_dexgrasp.stages.specialists import train_specialists

    torch.manual_seed(0)
    spec = vision_policy_spec("pn", critic_dim=218, hidden=(16,), critic_hidden=(16,), observation=_stack(),
                              backbone_kwargs=SMALL["pn"])  # fmt: skip
    m = spec.build()
    tasks = [builtin_task("box", 0.06), builtin_task("sphere", 0.06)]
    bank = TaskBank(np.array([0, 1, 0, 1]), np.zeros(4, np.int64), np.array([0.0, 0.0, 1.0, 1.0]), np.zeros((4, 2)),
                    np.array(["box", "sphere"] * 2, object), np.array(["b", "s"] * 2, object))  # fmt: skip

    def env():
        return TransformedEnv(DexGraspEnv(tasks, num_envs=4, seed=0, nthread=1, episode_length=5),
                              build_observation(_stack()))  # fmt: skip

    res = train_specialists(env, tmp_path, actor=m["actor"], critic=m["critic"], spec=spec, bank=bank,
                            labels=np.array([0, 1, 0, 1]), collector=CollectorConfig(16, 2), progress=False,
                            prepare=lambda a, c: freeze_backbone(a))  # fmt: skip
    before = m["actor"].module[0].module
    for actor in res.actors:
        net = actor.module[0].module
        same_backbone = all(torch.equal(a, b) for a, b in zip(net.backbone.parameters(), before.backbone.parameters()))
        moved_head = any(not torch.equal(a, b) for a, b in zip(net.body.parameters(), before.body.parameters()))
        assert same_backbone and moved_head
    keys = [("pointcloud", "points"), ("pointcloud", "mask"), "robot_state"]
    first = entry_observations(tasks, bank, [0, 1, 2, 3], keys, num_envs=3, env_transform=lambda: build_observation(
        _stack()))  # fmt: skip
    f = before.feature(*(first[k] for k in keys))
    assert f.shape == (4, 16) and not torch.allclose(f[0], f[1])  # box and sphere look different
    with pytest.raises(TypeError, match="vision actor"):
        freeze_backbone(make_actor_critic(218, 24, hidden=(8,))[0])


def _ppo_batch(actor, critic, n=8, t=4, points=40, seed=0):
    """A [n, t] rollout-like batch of the student's and the critic's observations, acted on by ``actor``."""
    g = torch.Generator().manual_seed(seed)
    label = torch.randint(0, 3, (n, t, points), generator=g)
    td = TensorDict({("pointcloud", "points"): torch.randn(n, t, points, 3, generator=g),
                     ("pointcloud", "mask"): torch.stack([label == 1, label == 2], -1).float(),
                     "robot_state": torch.randn(n, t, 197, generator=g),
                     critic.in_keys[0]: torch.randn(n, t, 218, generator=g)}, [n, t])  # fmt: skip
    with torch.no_grad():
        actor(td)
    td["next"] = TensorDict({critic.in_keys[0]: torch.randn(n, t, 218, generator=g),
                             "reward": torch.randn(n, t, 1, generator=g),
                             "done": torch.zeros(n, t, 1, dtype=torch.bool),
                             "terminated": torch.zeros(n, t, 1, dtype=torch.bool)}, [n, t])  # fmt: skip
    td.names = [None, "time"]
    return td


@pytest.mark.parametrize("kind", ["pn", "transpn"])
def test_ppo_computes_a_frozen_backbone_once_per_update_with_the_same_result(kind, monkeypatch):
    """A vision specialist's PPO update (backbone frozen) reads each sample's feature from one
    backbone pass per update instead of two per minibatch (the loss and the KL after the step), and
    ends at the same parameters and KL as without the cache."""
    from torchrl_dexgrasp.algorithms import PPO
    from torchrl_dexgrasp.configs.algorithms import PPOLossConfig
    from torchrl_dexgrasp.modules.vision import FrozenFeatures, freeze_backbone

    torch.manual_seed(0)
    spec = vision_policy_spec(kind, critic_dim=218, hidden=(16,), critic_hidden=(16,), observation=_stack(),
                              backbone_kwargs=SMALL[kind])  # fmt: skip
    m = spec.build()
    freeze_backbone(m["actor"])
    m["actor"].eval()
    data = _ppo_batch(m["actor"], m["critic"])
    runs = {}
    for cached in (True, False):
        actor, critic = copy.deepcopy(m["actor"]), copy.deepcopy(m["critic"])
        if not cached:
            monkeypatch.setattr(FrozenFeatures, "of", classmethod(lambda cls, *a, **k: None))
        calls = []
        actor.module[0].module.backbone.register_forward_hook(lambda *a, calls=calls: calls.append(1))
        algo = PPO(actor, critic, loss=PPOLossConfig(epochs=3, minibatches=4),
                   generator=torch.Generator().manual_seed(1))  # fmt: skip
        metrics = algo.update(data.clone())
        runs[cached] = (actor, metrics, len(calls))
        monkeypatch.undo()
    (a1, m1, calls1), (a0, m0, calls0) = runs[True], runs[False]
    assert calls0 == 3 * 4 * 2 and calls1 == 4  # (the loss + the KL) per minibatch; 32 samples in chunks of 8
    assert m1["train/kl"] == pytest.approx(m0["train/kl"], rel=1e-5, abs=1e-9)
    for p, q in zip(a1.parameters(), a0.parameters(), strict=True):
        torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-6)
    assert any(not torch.equal(p, q) for p, q in zip(a1.parameters(), m["actor"].parameters()))  # it trained


def test_frozen_features_are_only_for_a_frozen_backbone_and_only_for_their_minibatch():
    from torchrl_dexgrasp.modules.vision import FrozenFeatures, freeze_backbone

    torch.manual_seed(0)
    spec = vision_policy_spec("pn", critic_dim=218, hidden=(16,), critic_hidden=(16,), observation=_stack(),
                              backbone_kwargs=SMALL["pn"])  # fmt: skip
    m = spec.build()
    actor = m["actor"].eval()
    flat = _ppo_batch(actor, m["critic"]).reshape(-1)
    assert FrozenFeatures.of(actor, flat) is None  # the backbone trains (distillation): nothing to reuse
    freeze_backbone(actor)
    assert FrozenFeatures.of(actor.train(), flat) is None  # train mode: dropout would vary per pass
    assert FrozenFeatures.of(make_actor_critic(218, 24, hidden=(8,))[0], flat) is None  # not a vision actor
    cache = FrozenFeatures.of(actor.eval(), flat, chunk=5)
    net = actor.module[0].module
    keys = actor.module[0].in_keys
    idx = torch.tensor([3, 0, 7])
    batch, other = flat[idx], flat[torch.tensor([1, 2, 4])]
    with torch.no_grad():
        direct, direct_other = (net(*(b.get(k) for k in keys))[0] for b in (batch, other))
        torch.testing.assert_close(cache.features[idx], net.feature(*(batch.get(k) for k in keys)))
        saved = cache.features.clone()
        cache.features.fill_(100.0)  # the cached values are what the net reads inside the block ...
        with cache.minibatch(idx, batch):
            assert not torch.allclose(net(*(batch.get(k) for k in keys))[0], direct)
            # ... for that minibatch's points only
            torch.testing.assert_close(net(*(other.get(k) for k in keys))[0], direct_other)
        cache.features.copy_(saved)
        torch.testing.assert_close(net(*(batch.get(k) for k in keys))[0], direct)  # and outside it, none


def test_each_episode_carries_the_backbone_feature_of_its_first_frame():
    import numpy as np

    from torchrl_dexgrasp.curriculum import Clustering, latent_router
    from torchrl_dexgrasp.modules.vision import make_vision_actor
    from torchrl_dexgrasp.transforms import EpisodeFeature

    torch.manual_seed(0)
    net = make_vision_actor("pn", 197, 24, hidden=(16,), backbone_kwargs=SMALL["pn"]).module[0].module
    env = _env()
    env.append_transform(EpisodeFeature(net))
    td = env.reset()
    keys = [("pointcloud", "points"), ("pointcloud", "mask"), "robot_state"]
    with torch.no_grad():
        expected = net.feature(*(td[k] for k in keys))
    torch.testing.assert_close(td["vision_feature"], expected)
    for _ in range(3):  # the hand moves, the cloud changes, the episode's feature does not
        td = env.step(td.set("action", torch.rand(4, 24) * 2 - 1))["next"]
        torch.testing.assert_close(td["vision_feature"], expected)
    clustering = Clustering("geo", n=2, seed=0)
    clustering.centres = np.stack([expected[0].numpy(), expected[1].numpy()]).astype(np.float64)
    route = latent_router(clustering, obs_key="vision_feature")
    assert route(td)[:2].tolist() == [0, 1]  # each env to its own episode's cluster
