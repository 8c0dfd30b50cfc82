"""stages.train: the recipes' shared setup."""

from types import SimpleNamespace

import torch
from tensordict.nn import TensorDictModule

from torchrl_dexgrasp.algorithms.distillation import MeanActor
from torchrl_dexgrasp.stages import train as train_stage


def test_the_same_weights_are_evaluated_once_and_changed_weights_or_a_video_again(monkeypatch):
    """The recipe's final evaluation of the weights its last periodic evaluation saw is that result
    (deterministic episodes), so a vision run does not spend one more evaluation on it."""
    calls = []

    def fake_evaluate(policy, tasks, **kwargs):
        assert kwargs["episode_length"] == 20  # the recipe's env.episode_length
        calls.append(kwargs["video"])
        return SimpleNamespace(n=len(calls))

    monkeypatch.setattr(train_stage, "evaluate", fake_evaluate)
    cfg = SimpleNamespace(eval=SimpleNamespace(episodes_per_task=1), env=SimpleNamespace(num_envs=2, reward="x",
                          nthread=1, episode_length=20), seed=0)  # fmt: skip
    setup = train_stage.RecipeSetup(cfg, [], {"train": ["a task"]}, {}, None, [])
    actor = TensorDictModule(torch.nn.Linear(3, 2), in_keys=["observation"], out_keys=["action"])
    first = setup.evaluate(MeanActor(actor))  # as the runner's periodic evaluation gets it
    assert setup.evaluate(actor) is first and len(calls) == 1  # the final one: the same weights
    with torch.no_grad():
        actor.module.weight[0, 0] += 1e-6
    assert setup.evaluate(actor).n == 2  # other weights: evaluated
    assert setup.evaluate(actor, video="rollout.gif").n == 3 and calls[-1] == "rollout.gif"  # a video is recorded
    other = TensorDictModule(torch.nn.Linear(3, 2), in_keys=["observation"], out_keys=["action"])
    other.load_state_dict(actor.state_dict())
    assert setup.evaluate(other).n == 2  # equal weights in another module of the same kind: the same actions
    assert train_stage.policy_fingerprint(torch.nn.Linear(3, 2)) != train_stage.policy_fingerprint(actor)
    stateless = torch.nn.Identity()  # nothing tells two such policies apart: never a cached result
    assert train_stage.policy_fingerprint(stateless) is None
    assert setup.evaluate(stateless).n == 4 and setup.evaluate(stateless).n == 5


def test_a_kept_result_is_read_back_only_under_the_same_key(tmp_path):
    from torchrl_dexgrasp.stages.train import cached_json

    calls = []

    def compute():
        calls.append(1)
        return {"held": 0.5 * len(calls)}

    path = tmp_path / "kept.json"
    key = {"policy": ("Net", "ab12"), "episodes": 3}
    assert cached_json(path, key, compute) == {"held": 0.5}
    assert cached_json(path, key, compute) == {"held": 0.5} and len(calls) == 1  # read back (tuples as lists)
    assert cached_json(path, {**key, "episodes": 4}, compute) == {"held": 1.0} and len(calls) == 2  # another key
    assert cached_json(path, {**key, "episodes": 4}, compute) == {"held": 1.0} and len(calls) == 2


def test_a_start_policy_is_refused_in_one_line_unreadable_unfit_or_from_another_scene(tmp_path):
    """``start=`` of the igsl and vision recipes: ``load_start`` reads the policy, asks the recipe's ``fits``
    what is wrong with it, and checks its scene; every refusal is one line naming the setting."""
    import pytest

    from torchrl_dexgrasp.modules.specs import mlp_policy_spec, save_policy
    from torchrl_dexgrasp.sim.scene import SceneConfig

    spec = mlp_policy_spec(8, 2, hidden=(4,))
    path = tmp_path / "policy.pt"
    modules = spec.build()
    scene = SceneConfig.from_overrides({})
    save_policy(path, spec, {"actor": modules["actor"]}, {"scene": train_stage.dataclasses.asdict(scene)})

    def no_critic(loaded):
        return None if "critic" in loaded.modules else "has no critic: the specialists' PPO needs one"

    def refusal(*args) -> str:
        with pytest.raises(SystemExit) as err:
            train_stage.load_start(*args)
        assert "\n" not in str(err.value)
        return str(err.value)

    loaded = train_stage.load_start(path, lambda p: None, scene, "x")
    assert set(loaded.modules) == {"actor"}
    told = refusal(path, no_critic, scene, "x")  # the file holds no critic: none is made up with fresh weights
    assert told == f"x: start={str(path)!r} has no critic: the specialists' PPO needs one"
    assert refusal(tmp_path / "none.pt", no_critic, scene, "x").startswith(f"x: start={str(tmp_path / 'none.pt')!r}: ")
    other = SceneConfig.from_overrides({"root_force": 300.0})
    assert "trained in another scene (root_force=" in refusal(path, lambda p: None, other, "x")


def test_a_start_policy_of_another_reward_is_loaded_with_a_warning(tmp_path, caplog):
    """A start trained under another ``env.reward`` (e.g. a policy of the old default ``reference``) loads,
    with one warning that names both presets and how to continue it as it was."""
    from torchrl_dexgrasp.modules.specs import mlp_policy_spec, save_policy
    from torchrl_dexgrasp.sim.scene import SceneConfig

    spec = mlp_policy_spec(8, 2, hidden=(4,))
    path = tmp_path / "policy.pt"
    scene = SceneConfig.from_overrides({})
    meta = {"scene": train_stage.dataclasses.asdict(scene), "config": {"env": {"reward": "reference"}}}
    save_policy(path, spec, {"actor": spec.build()["actor"]}, meta)
    with caplog.at_level("WARNING", logger=train_stage.__name__):
        train_stage.load_start(path, lambda p: None, scene, "igsl", "reference")
        assert not caplog.records
        train_stage.load_start(path, lambda p: None, scene, "igsl", "reference_lifted")
    (record,) = caplog.records
    assert "trained with env.reward=reference, this run uses env.reward=reference_lifted" in record.getMessage()
    assert "set env.reward=reference to continue it" in record.getMessage()
