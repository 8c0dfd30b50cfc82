"""The vision policy's point-cloud backbones (method.md 5.6) and its actor.

* :class:`PointNetBackbone` ("pn", ManiSkill's ``SimplePointNetV0``): per point the centred xyz,
  the cloud's mean xyz and the hand/object masks; a shared point MLP; max-pool over half the
  channels and mean-pool over the other half; an MLP head.
* :class:`TransPNBackbone` ("transpn", ManiSkill's ``PointNetWithInstanceInfoV0``): one PointNet
  per mask group (background, hand, object, the whole cloud), each point also carrying the robot
  state; a state MLP token and a learned task token; a Transformer encoder over the tokens (empty
  groups masked out); attention pooling and an MLP head.

Both read ``points [..., P, 3]``, ``mask [..., P, 2]`` (hand, object; float 0/1) and, for transpn,
the robot state ``[..., S]``, and are invariant to the order of the points. Our clouds have no
colour (the ray-cast cameras give depth and segmentation), so the per-point input is xyz + masks
where the reference also has rgb.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator, Sequence

import torch
from tensordict.nn import AddStateIndependentNormalScale, TensorDictModule
from torch import nn
from torchrl.envs.utils import ExplorationType
from torchrl.modules import IndependentNormal, ProbabilisticActor

from torchrl_dexgrasp.configs.models import PNConfig, TransPNConfig
from torchrl_dexgrasp.modules.mlp import RunningNorm, mlp


class PointMLP(nn.Sequential):
    """A shared per-point MLP (Linear on the last dim, ReLU after every layer, as the reference's
    Conv1d) whose :meth:`pool` is ManiSkill's max/mean mix over the points."""

    def __init__(self, sizes: Sequence[int]):
        layers: list[nn.Module] = []
        for a, b in zip(sizes[:-1], sizes[1:]):
            layers += [nn.Linear(a, b), nn.ReLU()]
        super().__init__(*layers)

    def pool(self, x: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
        """``self(x) [..., P, C]`` pooled over the points where ``weight [..., P]`` is 1: max over the
        first C/2 channels, mean over the rest; zeros for an empty set.

        The last layer is computed as its two halves (no ``[..., P, C]`` map to slice, whose
        backward writes a zero map of that size), the mean is one batched product with the weights,
        and the max is taken over ``features x weight``: the features are ReLU outputs (>= 0), so the
        excluded points' zeros never exceed the included points' max, and an empty set gives 0. The
        same values as masking the map and pooling it, to float rounding (tested); training per
        sample 1.4-1.8x faster on a 2-core CPU (docs/vision.md).
        """
        for layer in list(self)[:-2]:
            x = layer(x)
        last = self[-2]
        half = last.out_features // 2
        top = torch.relu(nn.functional.linear(x, last.weight[:half], last.bias[:half]))
        rest = torch.relu(nn.functional.linear(x, last.weight[half:], last.bias[half:]))
        mx = (top * weight.unsqueeze(-1)).max(-2).values
        mean = torch.einsum("...p,...pc->...c", weight, rest) / weight.sum(-1, keepdim=True).clamp_min(1.0)
        return torch.cat([mx, mean], -1)


def _point_input(points: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """Centred xyz and the mean xyz of the points where ``weight`` is 1: ``[..., P, 6]``."""
    w = weight.unsqueeze(-1)
    centre = (points * w).sum(-2, keepdim=True) / w.sum(-2, keepdim=True).clamp_min(1.0)
    return torch.cat([points - centre, centre.expand_as(points)], -1)


class PointNetBackbone(nn.Module):
    """The paper's "pn" PointNet: ``(points, mask) -> [..., out_dim]`` (method.md 5.6).

    Args:
        point_widths: the point MLP's widths after the 8-d input (the reference: 128, 256).
        head_widths: the head MLP's hidden widths (the reference: 256).
        out_dim: the feature (128).
    """

    def __init__(self, point_widths: Sequence[int] = PNConfig.point_widths,
                 head_widths: Sequence[int] = PNConfig.head_widths, out_dim: int = PNConfig.out_dim):  # fmt: skip
        super().__init__()
        self.points = PointMLP([8, *point_widths])
        self.head = mlp(point_widths[-1], out_dim, head_widths, activation=nn.ReLU)
        self.out_dim = out_dim

    def forward(self, points: torch.Tensor, mask: torch.Tensor, state: torch.Tensor | None = None) -> torch.Tensor:
        seen = (mask.sum(-1) > 0).to(points.dtype)  # an all-zero cloud (nothing in view) has no point
        x = torch.cat([_point_input(points, seen), mask], -1)
        return self.head(self.points.pool(x, seen))


class TransPNBackbone(nn.Module):
    """The paper's "transpn" PointNet + Transformer: ``(points, mask, state) -> [..., out_dim]``.

    Args:
        state_dim: the robot state broadcast to every point and fed to the state token.
        embed: token width (the reference: 128).
        heads, blocks, dropout: the Transformer encoder's (4, 2, 0.1).
        point_widths: each group PointNet's point MLP (128, 128).
        out_dim: the feature (128).
    """

    GROUPS = ("background", "hand", "object", "all")

    def __init__(self, state_dim: int, embed: int = TransPNConfig.embed, heads: int = TransPNConfig.heads,
                 blocks: int = TransPNConfig.blocks, dropout: float = TransPNConfig.dropout,
                 point_widths: Sequence[int] = TransPNConfig.point_widths,
                 out_dim: int = TransPNConfig.out_dim):  # fmt: skip
        super().__init__()
        self.out_dim = out_dim
        self.nets = nn.ModuleList(nn.ModuleDict({"points": PointMLP([6 + state_dim, *point_widths]),
                                                 "head": mlp(point_widths[-1], embed, (embed,), activation=nn.ReLU)})
                                  for _ in self.GROUPS)  # fmt: skip
        self.state = mlp(state_dim, embed, (embed,), activation=nn.ReLU)
        self.task_token = nn.Parameter(torch.zeros(embed))
        layer = nn.TransformerEncoderLayer(embed, heads, dim_feedforward=embed, dropout=dropout, batch_first=True)
        self.encoder = nn.TransformerEncoder(layer, blocks, enable_nested_tensor=False)
        self.attention = nn.Linear(embed, 1)
        self.head = mlp(embed, out_dim, (embed,), activation=nn.ReLU)

    def forward(self, points: torch.Tensor, mask: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        lead = points.shape[:-2]
        points, mask, state = points.reshape(-1, *points.shape[-2:]), mask.reshape(-1, *mask.shape[-2:]), \
            state.reshape(-1, state.shape[-1])  # fmt: skip
        hand, obj = mask[..., 0], mask[..., 1]
        seen = ((hand + obj) > 0).to(points.dtype)
        weights = [torch.zeros_like(seen), hand, obj, seen]  # our clouds hold no background: always empty
        broadcast = state.unsqueeze(-2).expand(*points.shape[:-1], state.shape[-1])
        tokens, present = [], []
        for net, w in zip(self.nets, weights, strict=True):
            x = torch.cat([_point_input(points, w), broadcast], -1)
            tokens.append(net["head"](net["points"].pool(x, w)))
            present.append(w.sum(-1) > 0)
        tokens += [self.state(state), self.task_token.expand(len(state), -1)]
        present += [torch.ones_like(present[0])] * 2
        seq = torch.stack(tokens, 1)
        empty = ~torch.stack(present, 1)  # key padding: True where a token is absent
        out = self.encoder(seq, src_key_padding_mask=empty)
        score = self.attention(out).squeeze(-1).masked_fill(empty, float("-inf"))
        pooled = (torch.softmax(score, -1).unsqueeze(-1) * out).sum(1)
        return self.head(pooled).reshape(*lead, self.out_dim)


BACKBONES = {"pn": PointNetBackbone, "transpn": TransPNBackbone}


class VisionPolicyNet(nn.Module):
    """``(points, mask, robot_state) -> (loc, scale)``: the backbone's feature and the (normalised)
    robot state into an MLP (the reference's student: robot state + feature -> Table B's MLP)."""

    def __init__(self, backbone: nn.Module, state_dim: int, action_dim: int, hidden: Sequence[int],
                 init_std: float, obs_norm: bool = True):  # fmt: skip
        super().__init__()
        self.backbone = backbone
        self.norm = RunningNorm(state_dim) if obs_norm else nn.Identity()
        self.body = mlp(backbone.out_dim + state_dim, action_dim, hidden, out_gain=0.01)
        self.scale = AddStateIndependentNormalScale(action_dim, scale_mapping="exp", init_value=math.log(init_std))
        self._cached: tuple[int, torch.Size, torch.Tensor] | None = None  # FrozenFeatures.minibatch's

    def feature(self, points: torch.Tensor, mask: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """The backbone's feature f = B(P, s) (s normalised): what the vision stage clusters on."""
        return self.backbone(points, mask, self.norm(state))

    def forward(self, points: torch.Tensor, mask: torch.Tensor, state: torch.Tensor):
        s = self.norm(state)
        cached = self._cached
        if cached is not None and points.data_ptr() == cached[0] and points.shape == cached[1]:
            f = cached[2]  # this very minibatch's feature, computed once for the update (FrozenFeatures)
        else:
            f = self.backbone(points, mask, s)
        return self.scale(self.body(torch.cat([f, s], -1)))

    @property
    def backbone_frozen(self) -> bool:
        """Whether the backbone's output is fixed: no parameter of it trains and it is in eval mode."""
        return not self.backbone.training and not any(p.requires_grad for p in self.backbone.parameters())


class FrozenFeatures:
    """A frozen backbone's feature of every sample of an update's batch, computed once for the
    update's many passes over its minibatches (PPO's epochs, and the KL after each step).

    With the backbone frozen (:func:`freeze_backbone`, in eval mode) and the state normalisation
    folded in only after the epochs (as PPO does), every pass of an update would compute the same
    feature of a sample again: 2 x ``epochs`` backbone forwards per sample (10 at Table B's 5 epochs),
    about 90 % of a vision specialist's update at the CPU preset (docs/vision.md, "Cost"). Inside
    :meth:`minibatch` the net reads the cached feature instead, for that minibatch's points tensor
    only (matched by storage and shape: any other input, e.g. DAPG's demonstrations, is computed as
    usual). The values are the backbone's on a batch of another size, so equal to float rounding.

    Args:
        net: the actor's :class:`VisionPolicyNet`.
        batch: the update's flat batch (its points, mask and robot state under the net's in-keys).
        keys: the net's in-keys (points, mask, state).
        chunk: samples per backbone call (bounds the memory of the point features).
    """

    def __init__(self, net: VisionPolicyNet, batch, keys: Sequence, chunk: int = 512):
        self.net, self.points_key = net, keys[0]
        points, mask, state = (batch.get(k) for k in keys)
        with torch.no_grad():
            self.features = torch.cat([net.feature(p, m, s) for p, m, s in
                                       zip(points.split(chunk), mask.split(chunk), state.split(chunk), strict=True)])

    @classmethod
    def of(cls, actor: nn.Module, batch, chunk: int = 512) -> FrozenFeatures | None:
        """The cache for ``actor``'s update on ``batch``, or None where the actor is not a vision
        actor with a frozen backbone (its features change with every step: nothing to reuse)."""
        head = actor.module[0]  # a ProbabilisticActor's TensorDictModule (make_vision_actor's)
        net = head.module
        if not isinstance(net, VisionPolicyNet) or not net.backbone_frozen:
            return None
        return cls(net, batch, head.in_keys, chunk)

    @contextlib.contextmanager
    def minibatch(self, idx: torch.Tensor, batch) -> Iterator[None]:
        """Within the block the net reads ``features[idx]`` for ``batch``'s points (``batch`` the
        minibatch ``flat[idx]`` the loss and the KL are given)."""
        points = batch.get(self.points_key)
        self.net._cached = (points.data_ptr(), points.shape, self.features[idx])
        try:
            yield
        finally:
            self.net._cached = None


def freeze_backbone(actor: nn.Module) -> list[str]:
    """Stop gradients into a vision actor's backbone (the vision specialists train their head with
    it frozen, method.md 5.5); returns the frozen parameters' names."""
    net = actor.module[0].module
    if not isinstance(net, VisionPolicyNet):
        raise TypeError(f"freeze_backbone needs a vision actor (make_vision_actor), got {type(net).__name__}")
    names = []
    for name, p in net.backbone.named_parameters():
        p.requires_grad_(False)
        names.append(name)
    return names


def make_vision_actor(backbone: str, state_dim: int, action_dim: int, hidden: Sequence[int] = (256, 256, 128),
                      init_std: float = 0.5, *, points_key=("pointcloud", "points"), mask_key=("pointcloud", "mask"),
                      state_key="robot_state", obs_norm: bool = True, backbone_kwargs: dict | None = None,
                      ) -> ProbabilisticActor:  # fmt: skip
    """A Gaussian vision actor with a state-independent std, as
    :func:`~torchrl_dexgrasp.modules.mlp.make_actor_critic`'s, reading the cloud and the robot state.

    Examples:
        >>> from tensordict import TensorDict
        >>> actor = make_vision_actor("pn", 197, 24, hidden=(32,), backbone_kwargs={"point_widths": (16, 32)})
        >>> td = TensorDict({("pointcloud", "points"): torch.zeros(2, 64, 3),
        ...                  ("pointcloud", "mask"): torch.ones(2, 64, 2), "robot_state": torch.zeros(2, 197)}, [2])
        >>> actor(td)["action"].shape
        torch.Size([2, 24])
    """
    if backbone not in BACKBONES:
        raise ValueError(f"backbone must be one of {sorted(BACKBONES)}, got {backbone!r}")
    kwargs = dict(backbone_kwargs or {})
    if backbone == "transpn":
        kwargs["state_dim"] = state_dim
    net = VisionPolicyNet(BACKBONES[backbone](**kwargs), state_dim, action_dim, hidden, init_std, obs_norm)
    if obs_norm:
        net.norm.key = state_key  # what PPO and the distiller fold into its statistics (modules.mlp.norm_key)
    module = TensorDictModule(net, in_keys=[points_key, mask_key, state_key], out_keys=["loc", "scale"])
    return ProbabilisticActor(module, in_keys=["loc", "scale"], distribution_class=IndependentNormal,
                              return_log_prob=True, default_interaction_type=ExplorationType.RANDOM)  # fmt: skip
