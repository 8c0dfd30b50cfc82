"""modules.specs: a policy described by its spec rebuilds from a safe file, a run or an old checkpoint."""

import pytest
import torch
from tensordict import TensorDict

from torchrl_dexgrasp.modules.specs import (
    PolicySpec,
    export_policy,
    load_policy,
    mlp_policy_spec,
    save_policy,
)


def _out(actor, obs_dim):
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        return actor(TensorDict({"observation": torch.linspace(-1, 1, 3 * obs_dim).reshape(3, obs_dim)}, [3]))["action"]


@pytest.mark.parametrize("obs_dim", [218, 282])  # the state, and the state with a 64-d latent
def test_saved_policy_loads_safely_and_acts_the_same(tmp_path, obs_dim):
    spec = mlp_policy_spec(obs_dim, 24, hidden=(32, 16), init_std=0.5)
    modules = spec.build()
    modules["actor"].module[0].module[0].update(torch.randn(50, obs_dim) * 3)  # observation statistics
    save_policy(tmp_path / "policy.pt", spec, modules, meta={"frames": 7})
    raw = torch.load(tmp_path / "policy.pt", weights_only=True)  # plain tensors and containers only
    assert raw["spec"]["kwargs"]["obs_dim"] == obs_dim
    loaded = load_policy(tmp_path / "policy.pt")
    assert loaded.spec == spec and loaded.meta["frames"] == 7
    assert torch.equal(_out(loaded.actor, obs_dim), _out(modules["actor"], obs_dim))
    assert load_policy(tmp_path).spec == spec  # a run directory finds its policy.pt


def test_the_observation_stack_is_part_of_the_spec():
    transform = mlp_policy_spec(218, 24, hidden=(8,)).make_transform()
    from torchrl.envs import TransformedEnv

    from torchrl_dexgrasp.envs import DexGraspEnv

    env = TransformedEnv(DexGraspEnv(num_envs=2, seed=0, nthread=1), transform)
    assert env.reset()["observation"].shape == (2, 218)


def test_a_checkpoint_of_the_ppo_stage_before_the_runner_still_loads(tmp_path):
    """Checkpoints written before policy specs held "actor", "critic" and the flat PPO config."""
    from torchrl_dexgrasp.modules.mlp import make_actor_critic

    actor, critic = make_actor_critic(218, 24, hidden=(16, 16), init_std=0.5)
    torch.save({"actor": actor.state_dict(), "critic": critic.state_dict(), "frames": 5,
                "config": {"hidden": [16, 16], "init_std": 0.5, "obs_norm": True}, "scene": {"root_force": 277.8}},
               tmp_path / "checkpoint.pt")  # fmt: skip
    loaded = load_policy(tmp_path)
    assert loaded.spec.kwargs["hidden"] == [16, 16] and loaded.meta["scene"] == {"root_force": 277.8}
    assert torch.equal(_out(loaded.actor, 218), _out(actor, 218))
    export_policy(tmp_path, tmp_path / "shipped.pt")  # and it can be shipped as a safe file
    assert torch.load(tmp_path / "shipped.pt", weights_only=True)["spec"]["builder"] == "mlp_actor_critic"


def test_clear_errors():
    with pytest.raises(ValueError, match="unknown policy builder 'nope'"):
        PolicySpec("nope", {}, [], []).build()
    with pytest.raises(ValueError, match="not a policy spec"):
        PolicySpec.from_dict({"builder": "x"})
    with pytest.raises(FileNotFoundError, match="no policy at"):
        load_policy("/nonexistent-dir-for-test")


@pytest.mark.parametrize("latent", [False, True])
def test_shipped_observation_stacks_pass_check_env_specs(latent):
    """The stacks the recipes train through (with the runner's episode statistics) keep their specs."""
    from torchrl.envs import TransformedEnv
    from torchrl.envs.utils import check_env_specs

    from torchrl_dexgrasp.envs import DexGraspEnv
    from torchrl_dexgrasp.modules.pointnet import PointNetEncoder
    from torchrl_dexgrasp.modules.specs import build_observation, latent_state_observation, state_observation_stack
    from torchrl_dexgrasp.runners.runner import with_episode_stats

    stack = latent_state_observation(PointNetEncoder()) if latent else state_observation_stack()
    env = with_episode_stats(TransformedEnv(DexGraspEnv(num_envs=2, seed=0, nthread=1), build_observation(stack)))
    check_env_specs(env, seed=0)
    assert env.observation_spec["observation"].shape == (2, 218 + 65 * latent)
