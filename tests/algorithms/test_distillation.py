"""Distillation (DAgger + value) through the runner: each env labelled by its routed teacher, the student
moving toward its teachers, the buffer a ring of the last steps, exact resume."""

import pytest
import torch
from torchrl.envs import TransformedEnv

from torchrl_dexgrasp.algorithms import Distillation, DistillConfig
from torchrl_dexgrasp.algorithms.distillation import MeanActor, set_state_independent_std
from torchrl_dexgrasp.envs import DexGraspEnv, state_observation
from torchrl_dexgrasp.modules.ensemble import StackedModules
from torchrl_dexgrasp.modules.mlp import make_actor_critic
from torchrl_dexgrasp.objects.builtin import builtin_task
from torchrl_dexgrasp.runners import CheckpointConfig, CollectorConfig, Runner


def _env(one_task=False):
    tasks = [builtin_task("box", 0.06)] + ([] if one_task else [builtin_task("sphere", 0.08)])
    return TransformedEnv(DexGraspEnv(tasks, num_envs=4, seed=0, nthread=1, episode_length=5), state_observation())


def _teachers(constant=False, stds=None):
    """Two random teachers, or two that answer the constant actions 0.5 and -0.3 everywhere (``stds``:
    the two teachers' action std)."""
    nets = []
    for k in range(2):
        torch.manual_seed(100 + k)
        actor, _ = make_actor_critic(218, 24, hidden=(16,), obs_norm=False)
        net = actor.module[0].module
        if stds is not None:
            set_state_independent_std(net, torch.tensor(stds[k]))
        if constant:
            with torch.no_grad():
                last = [m for m in net.modules() if isinstance(m, torch.nn.Linear)][-1]
                last.weight.zero_()
                last.bias.fill_(0.5 if k == 0 else -0.3)
        nets.append(net)
    return StackedModules(nets), nets


def route_by_task(flat):
    return flat["next", "info", "task_id"].reshape(-1)  # teacher k for task k


def _make(cfg, log=None, constant=False, stds=None):
    def make(env, device):
        torch.manual_seed(0)
        actor, critic = make_actor_critic(218, 24, hidden=(32,))
        algo = Distillation(actor, critic, _teachers(constant, stds)[0], route_by_task, cfg, device=device)
        if log is not None:
            log.append(algo)
        return algo

    return make


def _run(out, frames, cfg, resume=False, log=None, stds=None, hooks=()):
    return Runner(_env, _make(cfg, log, stds=stds), out, collector=CollectorConfig(frames, 2),
                  checkpoint=CheckpointConfig(1), progress=False, hooks=list(hooks)).run(resume=resume)  # fmt: skip


def test_labels_come_from_each_envs_routed_teacher(tmp_path):
    made = []
    cfg = DistillConfig(buffer_steps=3, epochs=2, minibatches=2)
    res = _run(tmp_path / "a", 8 * 4, cfg, log=made)
    algo = made[0]
    assert res.metrics["train/buffer"] == 3 * 4  # a ring of the last 3 steps of the 4 envs
    _, nets = _teachers()
    td = _env().rollout(3, algo.policy).reshape(-1)
    labels = algo.label(td)
    for i, task in enumerate(td["next", "info", "task_id"].reshape(-1).tolist()):
        assert torch.allclose(labels[i], nets[task](td["observation"][i:i + 1])[0][0], atol=1e-5)


@pytest.mark.parametrize(("precision", "adam"), [("fp32", "default"), ("bf16", "default"), ("fp32", "fused")])
def test_the_student_moves_toward_its_teacher_and_acts_with_its_mean(tmp_path, precision, adam):
    """Also with the update autocast to bfloat16 (distill.precision=bf16) and with torch's fused Adam
    (distill.adam=fused): the student still learns."""
    made, losses = [], []
    cfg = DistillConfig(buffer_steps=20, epochs=5, minibatches=2, lr=3e-3, precision=precision, adam=adam)
    one = lambda: _env(one_task=True)  # noqa: E731 (every env runs the box: teacher 0, the constant 0.5)
    Runner(one, _make(cfg, made, constant=True), tmp_path, collector=CollectorConfig(8 * 12, 2), progress=False,
           hooks=[lambda data, metrics: losses.append(metrics["train/loss_actor"])]).run()  # fmt: skip
    td = one().rollout(8, made[0].policy).reshape(-1)
    assert torch.allclose(td["action"], td["loc"])  # the mean action, no exploration noise
    error = (td["loc"] - 0.5).pow(2).mean().item()  # an untrained student (near 0) is 0.25 away
    assert error < 0.01 and losses[-1] < 0.01, (error, losses)


@pytest.mark.parametrize("student_std", ["own", "teachers"])
def test_distillation_resumes_exactly(tmp_path, student_std):
    cfg = DistillConfig(buffer_steps=4, epochs=2, minibatches=2, student_std=student_std)
    stds = (0.2, 0.4)
    whole = _run(tmp_path / "whole", 8 * 6, cfg, stds=stds)
    _run(tmp_path / "split", 8 * 3, cfg, stds=stds)
    resumed = _run(tmp_path / "split", 8 * 6, cfg, resume=True, stds=stds)
    for name in ("actor", "critic"):
        for (k, a), b in zip(whole.algorithm.modules[name].state_dict().items(),
                             resumed.algorithm.modules[name].state_dict().values()):  # fmt: skip
            assert torch.equal(a, b), (name, k)


def test_the_student_takes_the_rms_std_of_its_routed_teachers(tmp_path):
    """DAgger trains the mean only: with student_std="teachers" the student's std is the root mean square
    of the std of the teachers its labelled samples were routed to (0.2 for the box, 0.4 for the sphere),
    with "own" it keeps the std it was built with."""
    from torchrl_dexgrasp.algorithms.ppo import policy_std

    made, tasks = [], []
    cfg = DistillConfig(buffer_steps=4, epochs=1, minibatches=2, student_std="teachers")
    _run(tmp_path / "t", 8 * 5, cfg, log=made, stds=(0.2, 0.4),
         hooks=[lambda data, metrics: tasks.append(data["next", "info", "task_id"].reshape(-1))])  # fmt: skip
    box = (torch.cat(tasks) == 0).double().mean().item()
    assert 0 < box < 1  # both teachers labelled some samples
    want = (box * 0.2**2 + (1 - box) * 0.4**2) ** 0.5
    assert policy_std(made[0].actor) == pytest.approx(want, rel=1e-5)
    kept = []
    _run(tmp_path / "o", 8 * 2, DistillConfig(buffer_steps=4, epochs=1, minibatches=2), log=kept, stds=(0.2, 0.4))
    assert policy_std(kept[0].actor) == pytest.approx(0.8)  # make_actor_critic's init_std
    with pytest.raises(ValueError, match="student_std"):
        DistillConfig(student_std="mean")


def test_behaviour_cloning_collects_with_the_teachers_and_learns_the_same_labels(tmp_path):
    made, losses = [], []
    cfg = DistillConfig(buffer_steps=20, epochs=5, minibatches=2, lr=3e-3, act="teacher")
    teachers, _ = _teachers(constant=True)

    def make(env, device):
        torch.manual_seed(0)
        actor, critic = make_actor_critic(218, 24, hidden=(32,))
        made.append(Distillation(actor, critic, teachers, lambda flat: torch.zeros(flat.numel(), dtype=torch.long),
                                 cfg, device=device))  # fmt: skip
        return made[-1]

    batches = []

    def seen(data, metrics):
        losses.append(metrics["train/loss_actor"])
        batches.append(data.clone())
        assert torch.allclose(data["action"], torch.full_like(data["action"], 0.5))  # teacher 0 acted

    judged = []

    def evaluator(policy):
        judged.append(policy)
        return {}

    one = lambda: _env(one_task=True)  # noqa: E731
    Runner(one, make, tmp_path, collector=CollectorConfig(8 * 12, 2), progress=False, hooks=[seen],
           evaluator=evaluator, eval_every=8 * 6).run()  # fmt: skip
    # the teachers collect, but the periodic evaluation judges the student, acting with its mean
    assert len(judged) == 2 and all(isinstance(p, MeanActor) and p.actor is made[0].actor for p in judged)
    with torch.no_grad():  # on the teacher's states (on its own, a BC student drifts: covariate shift)
        td = MeanActor(made[0].actor)(batches[-1].reshape(-1).exclude("loc", "scale", "action"))
    assert (td["loc"] - 0.5).pow(2).mean().item() < 0.01 and losses[-1] < 0.01
    with pytest.raises(ValueError, match="distill.act"):
        DistillConfig(act="expert")
    with pytest.raises(ValueError, match="distill.precision must be 'fp32' or 'bf16'"):
        DistillConfig(precision="fp16")
    with pytest.raises(ValueError, match="distill.adam must be"):
        DistillConfig(adam="sgd")


def test_the_replay_ratio_bounds_the_samples_each_update_trains_on(tmp_path):
    seen = []
    cfg = DistillConfig(buffer_steps=10, epochs=1, minibatches=2, replay_ratio=1.5)
    Runner(_env, _make(cfg), tmp_path, collector=CollectorConfig(8 * 6, 2), progress=False,
           hooks=[lambda data, m: seen.append((m["train/buffer"], m["train/actor_samples"]))]).run()  # fmt: skip
    # 8 frames per batch: 12 buffered samples per update, once the ring holds that many
    assert seen == [(8, 8), (16, 12), (24, 12), (32, 12), (40, 12), (40, 12)]
    whole = []
    Runner(_env, _make(DistillConfig(buffer_steps=10, epochs=1, minibatches=2)), tmp_path / "whole",
           collector=CollectorConfig(8 * 3, 2), progress=False,
           hooks=[lambda data, m: whole.append(m["train/actor_samples"])]).run()  # fmt: skip
    assert whole == [8, 16, 24]  # the reference: the whole buffer
    with pytest.raises(ValueError, match="replay_ratio"):
        DistillConfig(replay_ratio=0)
