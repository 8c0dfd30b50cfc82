"""The iGSL loop: specialists per GeoCluster, distilled into the next generalist, repeated until the gain
is under min_gain; every iteration recorded; a killed loop resumes to the same generalist."""

import json

import numpy as np
import pytest
import torch
from torchrl.envs import TransformedEnv

from torchrl_dexgrasp.algorithms import DistillConfig
from torchrl_dexgrasp.algorithms.dapg import DAPGConfig
from torchrl_dexgrasp.algorithms.gail import GAILConfig
from torchrl_dexgrasp.curriculum import build_bank
from torchrl_dexgrasp.envs import DexGraspEnv
from torchrl_dexgrasp.modules.pointnet import PointNetEncoder
from torchrl_dexgrasp.modules.specs import build_observation, latent_state_observation, load_policy, mlp_policy_spec
from torchrl_dexgrasp.objects.builtin import builtin_task
from torchrl_dexgrasp.runners import CheckpointConfig
from torchrl_dexgrasp.stages.igsl import IGSLConfig, best_generalist, igsl_loop
from torchrl_dexgrasp.utils.logging import RunLogs

TASKS = [builtin_task("box", 0.06), builtin_task("sphere", 0.08)]


def _setup(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCHRL_DEXGRASP_CACHE", str(tmp_path / "cache"))
    torch.manual_seed(0)
    encoder = PointNetEncoder()
    stack = latent_state_observation(encoder)

    def env():
        return TransformedEnv(DexGraspEnv(TASKS, num_envs=4, seed=0, nthread=1, episode_length=5),
                              build_observation(stack))  # fmt: skip

    bank = build_bank(TASKS, encoder, 8, seed=0, progress=False)
    spec = mlp_policy_spec(218 + 65, 24, hidden=(16,), observation=stack)
    return env, bank, spec


class _Scripted:
    """Scripted held rates, one per call: the first generalist on each of the 2 clusters, then per
    iteration the 2 specialists on their own clusters and the next generalist on both."""

    def __init__(self, values):
        self.values, self.calls = iter(values), []

    def __call__(self, policy, entries):
        self.calls.append(len(entries))
        return {"success": 0.0, "success_held": next(self.values)}


def _loop(tmp_path, env, bank, spec, mode, evaluate, resume=False, criterion="specialists", out="loop", logs=None,
          **kw):  # fmt: skip
    torch.manual_seed(1)
    m = spec.build()
    cfg = IGSLConfig(clusters=2, mode=mode, specialist_frames=kw.pop("specialist_frames", 16),
                     distill_frames=kw.pop("distill_frames", 8),
                     rollout_steps=2, max_iterations=kw.pop("max_iterations", 4), min_gain=0.005, criterion=criterion,
                     eval_entries=3, **kw)  # fmt: skip
    return igsl_loop(env, tmp_path / out, actor=m["actor"], critic=m["critic"], spec=spec, bank=bank,
                     evaluate=evaluate, splits=lambda policy: {"train": {"success_held": 0.5}}, config=cfg,
                     distill=DistillConfig(buffer_steps=4, epochs=1), dapg=DAPGConfig(demo_frames=8, demo_minibatch=4),
                     gail=GAILConfig(demo_frames=8, hidden=(8,), minibatch=4),
                     checkpoint=CheckpointConfig(1), resume=resume, progress=False, logs=logs)  # fmt: skip


@pytest.mark.parametrize("mode", ["sequential", "stacked"])
def test_the_loop_stops_when_the_gain_is_small_and_records_every_iteration(tmp_path, monkeypatch, mode):
    env, bank, spec = _setup(tmp_path, monkeypatch)
    # initial G; iteration 0: SS_1 [0.5, 0.7], G_2; iteration 1: SS_2 [0.6, 0.602] (+0.001 < 0.005: stop
    # there, before distilling SS_2: the paper's state stage hands SS_n to the vision stage)
    scripted = _Scripted([0.1, 0.2, 0.5, 0.7, 0.4, 0.6, 0.6, 0.602])
    record = _loop(tmp_path, env, bank, spec, mode, scripted)
    its = record["iterations"]
    assert [it["iteration"] for it in its] == [0, 1] and its[0]["gain"] is None
    assert np.isclose(its[1]["gain"], 0.001) and sum(record["cluster_sizes"]) == len(bank)
    assert its[0]["specialists"]["own_cluster_held"] == [0.5, 0.7] and its[0]["generalist"]["mean_held"] == 0.5
    assert np.isclose(its[0]["generalist_over_specialists"], 0.5 / 0.6)
    assert record["initial"]["per_cluster_held"] == [0.1, 0.2] and its[0]["generalist"]["splits"]["train"]
    assert its[1]["generalist"] is None and its[1]["distill_frames"] == 0
    assert its[1]["specialists"]["mean_held"] == 0.601
    assert set(scripted.calls) <= {3} and len(scripted.calls) == 8  # eval_entries per cluster
    runs = ["specialist_0", "specialist_1"] if mode == "sequential" else ["stacked"]
    for i in (0, 1):
        for run in runs:
            assert (tmp_path / "loop" / f"iter_{i}" / "specialists" / run / "policy.pt").exists()
    assert (tmp_path / "loop" / "iter_0" / "distill" / "policy.pt").exists()
    assert not (tmp_path / "loop" / "iter_1" / "distill").exists()  # SS_2 is not distilled
    distilled = load_policy(tmp_path / "loop" / "iter_0" / "distill" / "policy.pt").actor.state_dict()
    for k, v in record["final"]["actor"].state_dict().items():  # the last generalist is G_2
        assert torch.equal(v, distilled[k]), k
    saved = json.loads((tmp_path / "loop" / "igsl.json").read_text())
    assert [it["score"] for it in saved["iterations"]] == [0.6, 0.601]
    # generalists 0.15 (the start) and 0.5; the stopped iteration has none
    assert saved["best"] == {"iteration": 0, "mean_held": 0.5, "policy": "iter_0/distill/policy.pt"}
    assert best_generalist({"initial": {"mean_held": 0.6}, "iterations": saved["iterations"]})["iteration"] == "initial"

    def never(policy, entries):
        raise AssertionError("a resumed loop reuses the recorded evaluations")

    again = _loop(tmp_path, env, bank, spec, mode, never, resume=True)  # every run finished: all read back
    for (k, a), b in zip(record["final"]["actor"].state_dict().items(), again["final"]["actor"].state_dict().values()):
        assert torch.equal(a, b), k


def test_the_generalist_criterion_compares_generalists(tmp_path, monkeypatch):
    env, bank, spec = _setup(tmp_path, monkeypatch)
    # initial G 0.3; iteration 0: G_2 0.5 (+0.2); iteration 1: G_3 0.502 (+0.002: stop)
    scripted = _Scripted([0.3, 0.3, 0.9, 0.9, 0.5, 0.5, 0.9, 0.9, 0.502, 0.502])
    record = _loop(tmp_path, env, bank, spec, "sequential", scripted, criterion="generalist")
    assert [round(it["gain"], 6) for it in record["iterations"]] == [0.2, 0.002]


@pytest.mark.parametrize("distiller", ["bc", "dapg", "gail"])
def test_the_table_d_distillers_run_in_the_loop(tmp_path, monkeypatch, distiller):
    env, bank, spec = _setup(tmp_path, monkeypatch)
    record = _loop(tmp_path, env, bank, spec, "sequential", _Scripted([0.5] * 6), distiller=distiller,
                   distill_frames=16, max_iterations=1)  # fmt: skip
    assert len(record["iterations"]) == 1 and record["config"]["distiller"] == distiller
    saved = torch.load(tmp_path / "loop" / "iter_0" / "distill" / "checkpoint.pt", weights_only=True)
    demos = distiller in ("dapg", "gail")
    assert saved["frames"] == (8 if demos else 16)  # the 8 demonstration frames are in the budget
    assert ("updates" in saved["algorithm"]) == (distiller == "dapg")
    assert ("discriminator" in saved["algorithm"]) == (distiller == "gail")


@pytest.mark.parametrize("mode", ["sequential", "stacked"])
def test_every_run_of_the_loop_logs_its_own_curves(tmp_path, monkeypatch, mode):
    env, bank, spec = _setup(tmp_path, monkeypatch)
    _loop(tmp_path, env, bank, spec, mode, _Scripted([0.5] * 6), max_iterations=1, logs=RunLogs("csv", "run"))
    runs = ["specialist_0", "specialist_1"] if mode == "sequential" else ["stacked"]
    it = tmp_path / "loop" / "iter_0"
    for run, frames in [*((it / "specialists" / r, 16 * (2 if r == "stacked" else 1)) for r in runs),
                        (it / "distill", 8)]:  # fmt: skip
        rows = (run / "run" / "scalars" / "train" / "reward.csv").read_text().split()
        steps = [int(r.split(",")[0]) for r in rows]  # each run's own frames, from its first batch to its last
        assert steps == sorted(steps) and steps[-1] == frames, (run, steps)
    assert (it / "distill" / "run" / "scalars" / "train" / "loss_actor.csv").exists()  # the distiller's own metrics


@pytest.mark.parametrize("kind", ["random", "category"])
def test_the_table_f_clusterings_split_by_name_and_route_distillation_by_task(tmp_path, monkeypatch, kind):
    env, bank, spec = _setup(tmp_path, monkeypatch)
    import torchrl_dexgrasp.stages.igsl as igsl_stage

    routed = []
    real = igsl_stage.task_router

    def spy(clustering, objects, categories):
        route = real(clustering, objects, categories)
        return lambda batch: routed.append((batch["info", "task_id"].reshape(-1), route(batch))) or routed[-1][1]

    monkeypatch.setattr(igsl_stage, "task_router", spy)
    record = _loop(tmp_path, env, bank, spec, "sequential", _Scripted([0.5] * 6), max_iterations=1, clustering=kind)
    assert record["centres"] is None and set(record["table"]) == {"box", "sphere"}  # one group per object here
    assert sorted(record["table"].values()) == [0, 1] and record["config"]["clustering"] == kind
    assert routed, "the distillation routed no sample"
    for task, cluster in routed:  # every sample to its task's group (task 0 is the box, 1 the sphere)
        assert cluster.tolist() == [record["table"][["box", "sphere"][t]] for t in task.tolist()]


@pytest.mark.parametrize("mode", ["sequential", "stacked"])
def test_another_arm_shares_the_first_runs_specialists(tmp_path, monkeypatch, mode):
    env, bank, spec = _setup(tmp_path, monkeypatch)
    _loop(tmp_path, env, bank, spec, mode, _Scripted([0.5] * 6), max_iterations=1)
    source = tmp_path / "loop"
    with pytest.raises(ValueError, match="specialist_frames is 32"):  # another budget: other teachers
        _loop(tmp_path, env, bank, spec, mode, _Scripted([0.5] * 6), max_iterations=1, out="other",
              specialist_frames=32, teachers_from=str(source))  # fmt: skip
    with pytest.raises(ValueError, match="no iter_0/specialists"):
        _loop(tmp_path, env, bank, spec, mode, _Scripted([0.5] * 6), max_iterations=1, out="other",
              teachers_from=str(tmp_path / "cache"))  # fmt: skip
    import torchrl_dexgrasp.stages.specialists as specialists_stage

    trained = []
    real = specialists_stage.Runner.run
    monkeypatch.setattr(specialists_stage.Runner, "run", lambda self, resume=False: trained.append(resume) or
                        real(self, resume=resume))  # fmt: skip
    record = _loop(tmp_path, env, bank, spec, mode, _Scripted([0.5] * 6), max_iterations=1, out="bc",
                   distiller="bc", teachers_from=str(source))  # fmt: skip
    # the specialists' runs resume (finished: read back), then the distillation starts fresh
    runs = ["specialist_0", "specialist_1"] if mode == "sequential" else ["stacked"]
    assert trained == [True] * len(runs) + [False] and record["config"]["teachers_from"] == str(source)
    for run in runs:
        ours = load_policy(tmp_path / "bc" / "iter_0" / "specialists" / run).actor.state_dict()
        theirs = load_policy(source / "iter_0" / "specialists" / run).actor.state_dict()
        assert all(torch.equal(ours[key], theirs[key]) for key in theirs)


@pytest.mark.parametrize("mode", ["sequential", "stacked"])
def test_exported_specialists_stand_in_for_their_run(tmp_path, monkeypatch, mode):
    from torchrl_dexgrasp.stages.igsl import export_specialists, read_specialists

    env, bank, spec = _setup(tmp_path, monkeypatch)
    _loop(tmp_path, env, bank, spec, mode, _Scripted([0.5] * 6), max_iterations=1)
    source = tmp_path / "loop"
    export_specialists(source, tmp_path / "specialists.pt")
    exported = read_specialists(tmp_path / "specialists.pt")
    assert exported.info["clusters"] == 2 and exported.info["specialist_frames"] == 16 and exported.meta["frames"] > 0
    assert exported.info["centres"] == json.loads((source / "igsl.json").read_text())["centres"]
    runs = source / "iter_0" / "specialists"
    obs = torch.randn(5, 218 + 65)
    for k, actor in enumerate(exported.specialists.actors):  # each member its own weights, statistics included
        if mode == "stacked":
            theirs = load_policy(runs / "stacked").actor.module[0].stacked(obs)[0][k]
        else:
            theirs = load_policy(runs / f"specialist_{k}").actor.module[0].module(obs)[0]
        assert torch.allclose(actor.module[0].module(obs)[0], theirs)
    with pytest.raises(ValueError, match="specialist_frames=16 there, 32 here"):
        _loop(tmp_path, env, bank, spec, mode, _Scripted([0.5] * 6), max_iterations=1, out="other",
              specialist_frames=32, teachers_from=str(tmp_path / "specialists.pt"))  # fmt: skip
    import torchrl_dexgrasp.stages.igsl as igsl_stage

    trained = []
    monkeypatch.setattr(igsl_stage, "train_specialists", lambda *a, **k: trained.append(1))
    from_file = _loop(tmp_path, env, bank, spec, mode, _Scripted([0.5] * 6), max_iterations=1, out="bc_file",
                      distiller="bc", teachers_from=str(tmp_path / "specialists.pt"))  # fmt: skip
    monkeypatch.undo()
    monkeypatch.setenv("TORCHRL_DEXGRASP_CACHE", str(tmp_path / "cache"))
    from_run = _loop(tmp_path, env, bank, spec, mode, _Scripted([0.5] * 6), max_iterations=1, out="bc_run",
                     distiller="bc", teachers_from=str(source))  # fmt: skip
    assert not trained  # no specialist trained: the file's members taught
    ours, theirs = from_file["final"]["actor"].state_dict(), from_run["final"]["actor"].state_dict()
    assert all(torch.equal(ours[key], theirs[key]) for key in theirs)  # the same generalist as from the run


def test_train_seed_reseeds_the_runs_and_keeps_the_clusters_probe_and_teachers(tmp_path, monkeypatch):
    """A second seed of one Table D arm: igsl.train_seed reseeds the distillation while the clusters,
    the evaluation probe and the shared (exported) teachers stay those of igsl.seed."""
    from torchrl_dexgrasp.stages.igsl import export_specialists

    env, bank, spec = _setup(tmp_path, monkeypatch)
    source = _loop(tmp_path, env, bank, spec, "sequential", _Scripted([0.5] * 6), max_iterations=1)
    export_specialists(tmp_path / "loop", tmp_path / "specialists.pt")
    runs = {}
    for seed in (None, 0, 1):
        evaluate = _Scripted([0.5] * 6)
        runs[seed] = (_loop(tmp_path, env, bank, spec, "sequential", evaluate, max_iterations=1, out=f"bc_{seed}",
                            distiller="bc", teachers_from=str(tmp_path / "specialists.pt"), train_seed=seed),
                      evaluate.calls)  # fmt: skip
    for seed, (record, calls) in runs.items():
        assert record["centres"] == source["centres"] and calls == runs[None][1], seed
        assert record["config"]["train_seed"] == seed and record["config"]["seed"] == 0
    same = [torch.equal(a, b) for a, b in zip(runs[None][0]["final"]["actor"].state_dict().values(),
                                               runs[0][0]["final"]["actor"].state_dict().values())]  # fmt: skip
    other = [torch.equal(a, b) for a, b in zip(runs[None][0]["final"]["actor"].state_dict().values(),
                                                runs[1][0]["final"]["actor"].state_dict().values())]  # fmt: skip
    assert all(same) and not all(other)
    assert IGSLConfig(seed=3).run_seed == 3 and IGSLConfig(seed=3, train_seed=5).run_seed == 5


def test_a_loop_stopped_in_its_distillation_still_ships_its_specialists(tmp_path, monkeypatch):
    import torchrl_dexgrasp.stages.igsl as igsl_stage
    from torchrl_dexgrasp.stages.igsl import export_specialists, read_specialists

    env, bank, spec = _setup(tmp_path, monkeypatch)

    def killed(*args, **kwargs):
        raise RuntimeError("the session ended")

    monkeypatch.setattr(igsl_stage, "_distiller", killed)  # as the distillation starts
    with pytest.raises(RuntimeError, match="session ended"):
        _loop(tmp_path, env, bank, spec, "sequential", _Scripted([0.5, 0.5, 0.7, 0.8]), max_iterations=1)
    record = json.loads((tmp_path / "loop" / "igsl.json").read_text())
    assert record["iterations"] == [] and record["pending"]["specialists"]["own_cluster_held"] == [0.7, 0.8]
    trained_s, train_s = record["pending"]["specialist_seconds"], record["pending"]["specialist_train_seconds"]
    runs = [json.loads(p.read_text()) for p in (tmp_path / "loop" / "iter_0" / "specialists").glob("*/metrics.json")]
    assert len(runs) == 2 and train_s == pytest.approx(sum(m["time/collect_s"] + m["time/update_s"] for m in runs))
    export_specialists(tmp_path / "loop", tmp_path / "specialists.pt")
    assert read_specialists(tmp_path / "specialists.pt").info["own_cluster_held"] == [0.7, 0.8]
    monkeypatch.undo()
    monkeypatch.setenv("TORCHRL_DEXGRASP_CACHE", str(tmp_path / "cache"))
    scripted = _Scripted([0.5, 0.5, 0.9, 0.9])  # resumed: the start's rates read back, the specialists' too
    record = _loop(tmp_path, env, bank, spec, "sequential", scripted, max_iterations=1, resume=True)
    assert record["iterations"][0]["specialists"]["own_cluster_held"] == [0.7, 0.8] and "pending" not in record
    assert record["iterations"][0]["generalist"]["mean_held"] == 0.5  # only the new generalist was evaluated
    assert record["iterations"][0]["specialist_seconds"] == trained_s  # their training's, not the reading back
    assert record["iterations"][0]["specialist_train_seconds"] == pytest.approx(train_s)  # read back from the runs
    assert "pending" not in json.loads((tmp_path / "loop" / "igsl.json").read_text())


def test_the_vision_stage_clusters_on_the_backbone_trains_frozen_specialists_and_routes_by_episode(tmp_path):
    from torchrl_dexgrasp.curriculum import TaskBank
    from torchrl_dexgrasp.modules.specs import state_observation_stack, vision_observation_stack, vision_policy_spec
    from torchrl_dexgrasp.stages.evaluate import entry_observations
    from torchrl_dexgrasp.stages.igsl import VisionStage

    stack = vision_observation_stack(state_observation_stack(), resolution=10, num_points=48)
    small = {"point_widths": (8, 16), "head_widths": (16,), "out_dim": 8}
    spec = vision_policy_spec("pn", critic_dim=218, hidden=(16,), critic_hidden=(16,), observation=stack,
                              backbone_kwargs=small)  # fmt: skip
    torch.manual_seed(0)
    m = spec.build()
    bank = TaskBank(np.array([0, 1, 0, 1]), np.zeros(4, np.int64), np.array([0.0, 0.0, 1.5, 1.5]), np.zeros((4, 2)),
                    np.array(["box", "sphere"] * 2, object), np.array(["b", "s"] * 2, object))  # fmt: skip

    def env():
        return TransformedEnv(DexGraspEnv(TASKS, num_envs=4, seed=0, nthread=1, episode_length=5),
                              build_observation(stack))  # fmt: skip

    first = entry_observations(TASKS, bank, range(4), VisionStage.teacher_keys, env_transform=lambda: build_observation(
        stack))  # fmt: skip
    # initial G on 2 clusters; iteration 0: specialists, G_2 (+0.2); iteration 1: ..., G_3 (+0.001: stop)
    scripted = _Scripted([0.1, 0.1, 0.5, 0.5, 0.3, 0.3, 0.6, 0.6, 0.301, 0.301])
    cfg = IGSLConfig(clusters=2, specialist_frames=16, distill_frames=8, rollout_steps=2, max_iterations=3,
                     criterion="generalist", eval_entries=2)  # fmt: skip

    def loop(evaluate, resume=False):
        return igsl_loop(env, tmp_path / "loop", actor=m["actor"], critic=m["critic"], spec=spec, bank=bank,
                         evaluate=evaluate, config=cfg, distill=DistillConfig(buffer_steps=4, epochs=1),
                         checkpoint=CheckpointConfig(1), resume=resume, progress=False,
                         stage=VisionStage(bank, first))  # fmt: skip

    record = loop(scripted)
    its = record["iterations"]
    assert record["stage"] == "VisionStage" and [round(it["gain"], 6) for it in its] == [0.2, 0.001]
    assert all(len(it["centres"]) == 2 for it in its)
    start = m["actor"].module[0].module.backbone.state_dict()
    for k in (0, 1):  # the specialists of iteration 0 kept VG_1's backbone (frozen) and moved their head
        net = load_policy(tmp_path / "loop" / "iter_0" / "specialists" / f"specialist_{k}").actor.module[0].module
        assert all(torch.equal(v, start[n]) for n, v in net.backbone.state_dict().items())
    g2 = load_policy(tmp_path / "loop" / "iter_0" / "distill").actor.module[0].module  # trained end to end
    assert any(not torch.equal(v, start[n]) for n, v in g2.backbone.state_dict().items())

    def never(policy, entries):
        raise AssertionError("a resumed loop reuses the recorded evaluations")

    again = loop(never, resume=True)
    for (k, a), b in zip(record["final"]["actor"].state_dict().items(), again["final"]["actor"].state_dict().values()):
        assert torch.equal(a, b), k
    with pytest.raises(ValueError, match="vision stage"):
        igsl_loop(env, tmp_path / "x", actor=m["actor"], critic=m["critic"], spec=spec, bank=bank, evaluate=never,
                  config=IGSLConfig(clusters=2, distiller="bc"), stage=VisionStage(bank, first))  # fmt: skip


def test_the_specialists_and_ppo_distillers_start_at_igsl_specialist_lr(tmp_path, monkeypatch):
    """A trained generalist's PPO ended near the lr floor; fresh Adam at optim.lr (3e-4) wrecked it
    (the first iGSL run's specialist fell from 0.54 to 0.21 held): the specialists' PPO and DAPG's
    start at igsl.specialist_lr."""
    import torchrl_dexgrasp.stages.igsl as igsl

    seen = {}
    real_specialists, real_distiller = igsl.train_specialists, igsl._distiller

    def specialists(*args, **kw):
        seen["specialists"] = kw["optim"].lr
        return real_specialists(*args, **kw)

    def distiller(cfg, student, critic, teachers, route, spec, loss, optim, *rest):
        seen["distiller"] = optim.lr
        return real_distiller(cfg, student, critic, teachers, route, spec, loss, optim, *rest)

    monkeypatch.setattr(igsl, "train_specialists", specialists)
    monkeypatch.setattr(igsl, "_distiller", distiller)
    env, bank, spec = _setup(tmp_path, monkeypatch)
    record = _loop(tmp_path, env, bank, spec, "sequential", _Scripted([0.5] * 6), distiller="dapg",
                   distill_frames=16, max_iterations=1, specialist_lr=1e-5)  # fmt: skip
    assert seen == {"specialists": 1e-5, "distiller": 1e-5} and record["config"]["specialist_lr"] == 1e-5
    with pytest.raises(ValueError, match="igsl.specialist_lr must be > 0"):
        IGSLConfig(specialist_lr=0.0)


def test_a_specialist_lr_under_the_adaptive_floor_is_refused(tmp_path, monkeypatch):
    env, bank, spec = _setup(tmp_path, monkeypatch)
    with pytest.raises(ValueError, match="below optim.min_lr"):
        _loop(tmp_path, env, bank, spec, "sequential", _Scripted([0.5] * 6), max_iterations=1, specialist_lr=2e-6)


def test_last_ppo_lr_reads_the_run_checkpoint(tmp_path):
    from torchrl_dexgrasp.algorithms import PPO
    from torchrl_dexgrasp.runners import CollectorConfig, Runner
    from torchrl_dexgrasp.stages.train import last_ppo_lr

    def env():
        return TransformedEnv(DexGraspEnv(TASKS, num_envs=4, seed=0, nthread=1, episode_length=5),
                              build_observation(mlp_policy_spec(218, 24).observation))  # fmt: skip

    def make(e, device):
        s = mlp_policy_spec(218, 24, hidden=(8,))
        return PPO(**s.build(), device=device, spec=s)

    res = Runner(env, make, tmp_path / "run", collector=CollectorConfig(32, 2), progress=False).run()
    lr = res.algorithm.optim.param_groups[0]["lr"]
    assert lr != 3e-4 and last_ppo_lr(tmp_path / "run") == lr == last_ppo_lr(tmp_path / "run" / "policy.pt")
    assert last_ppo_lr(tmp_path) is None
    from torchrl_dexgrasp.modules.specs import export_policy

    export_policy(tmp_path / "run", tmp_path / "shipped.pt")  # a policy without its run: its meta says
    assert last_ppo_lr(tmp_path / "shipped.pt") == pytest.approx(lr)
