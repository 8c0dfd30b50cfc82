"""DAggerValueLoss: zero where the student is its teacher, a gradient that moves the student toward the
teacher, and the critic trained on the value targets of its own states (the reference's s_{t+1} quirk fixed)."""

import pytest
import torch
from tensordict import TensorDict

from torchrl_dexgrasp.modules.mlp import make_actor_critic
from torchrl_dexgrasp.objectives import DAggerValueLoss


def _nets(seed=0):
    torch.manual_seed(seed)
    return make_actor_critic(6, 3, hidden=(32,), obs_norm=False)


def _batch(n=64, seed=1):
    g = torch.Generator().manual_seed(seed)
    return TensorDict({"observation": torch.randn(n, 6, generator=g), "value_target": torch.randn(n, 1, generator=g)},
                      [n])  # fmt: skip


def test_the_loss_is_zero_when_the_student_is_its_teacher():
    student, critic = _nets()
    loss_fn = DAggerValueLoss(student, critic)
    td = _batch()
    with torch.no_grad():
        td["teacher_action"] = student(td.clone())["loc"]
    assert loss_fn(td)["loss_actor"].item() == 0.0
    teacher, _ = _nets(seed=5)
    with torch.no_grad():
        td["teacher_action"] = teacher(td.clone())["loc"]
    assert loss_fn(td)["loss_actor"].item() > 0


def test_gradient_steps_move_the_student_toward_the_teacher():
    student, critic = _nets()
    teacher, _ = _nets(seed=5)
    td = _batch()
    with torch.no_grad():
        td["teacher_action"] = teacher(td.clone())["loc"] * 50  # a teacher far from the initial student
    loss_fn = DAggerValueLoss(student, critic)
    opt = torch.optim.Adam(student.parameters(), lr=1e-2)
    losses = []
    for _ in range(50):
        loss = loss_fn(td)["loss_actor"]
        losses.append(loss.item())
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert losses[-1] < 0.2 * losses[0]
    assert all(p.grad is None for p in critic.parameters())  # the actor loss leaves the critic alone


def test_the_critic_learns_the_targets_of_its_own_states():
    student, critic = _nets()
    td = _batch(n=32)
    td["teacher_action"] = torch.zeros(32, 3)
    td["value_target"] = td["observation"][:, :1] * 2.0  # V(s) depends on s itself, not on s_{t+1}
    loss_fn = DAggerValueLoss(student, critic, value_clip=None)
    opt = torch.optim.Adam(critic.parameters(), lr=1e-2)
    first = loss_fn(td)["loss_critic"].item()
    for _ in range(200):
        loss = loss_fn(td)["loss_critic"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.05 * first


def test_the_value_loss_is_clipped_about_the_value_at_collection():
    student, critic = _nets()
    td = _batch(n=8)
    td["teacher_action"] = torch.zeros(8, 3)
    with torch.no_grad():
        v = critic(td.clone())["state_value"]
    td["old_state_value"] = v - 1.0  # the value moved by 1 since collection, beyond the 0.2 clip
    td["value_target"] = v - 1.0
    clipped = DAggerValueLoss(student, critic, value_clip=0.2)(td)["loss_critic"]
    plain = DAggerValueLoss(student, critic, value_clip=None)(td)["loss_critic"]
    assert clipped.item() == pytest.approx(plain.item())  # max(unclipped, clipped) = unclipped here: 1.0
    td["value_target"] = v + 1.0  # now the clipped value (old + 0.2 at most) is further from the target
    # unclipped (v - target)^2 = 1; clipped (v - 0.8 - (v + 1))^2 = 1.8^2: the larger is taken
    assert DAggerValueLoss(student, critic, value_clip=0.2)(td)["loss_critic"].item() == pytest.approx(1.8**2, rel=1e-4)
    with pytest.raises(ValueError, match="value_clip must be > 0"):
        DAggerValueLoss(student, critic, value_clip=0.0)


def test_keys_are_configurable():
    student, critic = _nets()
    loss_fn = DAggerValueLoss(student, critic)
    loss_fn.set_keys(teacher_action="label", value_target="returns")
    td = _batch(n=4).rename_key_("value_target", "returns")
    td["label"] = torch.zeros(4, 3)
    assert torch.isfinite(loss_fn(td)["loss_actor"])
