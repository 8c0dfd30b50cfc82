"""Statistics of a collected batch (the runner's ``train/*`` metrics; also per env group, e.g. each
stacked specialist's)."""

from __future__ import annotations

from tensordict import TensorDictBase


def batch_stats(data: TensorDictBase) -> dict[str, float]:
    """``train/*`` statistics of a collected batch: the mean reward and its components, and the
    return, length and both success rates of the episodes that ended in it."""
    nxt = data["next"]
    done = nxt["done"].squeeze(-1)
    out = {"train/reward": nxt["reward"].mean().item()}
    info = nxt.get("info", None)
    if info is not None:
        for key in info.keys():
            if isinstance(key, str) and key.startswith("r_"):
                out[f"train/{key}"] = info[key].mean().item()
    if done.any():
        out["train/episode_return"] = nxt["episode_reward"].squeeze(-1)[done].mean().item()
        out["train/episode_length"] = nxt["step_count"].squeeze(-1)[done].float().mean().item()
        if info is not None and "success" in info.keys():
            out["train/success"] = info["success"].squeeze(-1)[done].float().mean().item()
            out["train/success_held"] = info["success_held"].squeeze(-1)[done].float().mean().item()
        out["train/episodes"] = int(done.sum())
    return out
