"""Train the geometry autoencoder (PointNet (1024, 512, 64) + decoder, Chamfer loss).

    python recipes/train_autoencoder.py                        # CPU preset, 'small' benchmark, ~5 min
    python recipes/train_autoencoder.py preset=paper           # the paper's sizes
    python recipes/train_autoencoder.py optim.steps=50 logger.backend=csv

Writes checkpoint.pt, encoder.pt (load with torchrl_dexgrasp.modules.pointnet.load_encoder),
metrics.json and embedding.png (a 2-D PCA of the latents by category) to the run directory.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from torchrl_dexgrasp.stages import configs
from torchrl_dexgrasp.utils.config import check_overrides
from torchrl_dexgrasp.utils.files import atomic_write_json
from torchrl_dexgrasp.utils.logging import make_logger, run_metadata

configs.register()


def embedding_plot(encoder, tasks, path: Path, title: str) -> bool:
    import torch

    from torchrl_dexgrasp.stages.autoencoder import encode, initial_clouds

    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    z = encode(encoder, initial_clouds(tasks))
    z = z - z.mean(0)
    _, _, v = torch.pca_lowrank(z, q=2, center=False)
    xy = (z @ v[:, :2]).numpy()
    cats = tasks.task_categories()
    fig, ax = plt.subplots(figsize=(8, 6.5))
    cmap = plt.get_cmap("tab20")
    for k, cat in enumerate(sorted(set(cats))):
        sel = cats == cat
        ax.scatter(xy[sel, 0], xy[sel, 1], s=8, color=cmap(k % 20), marker="os^"[k // 20 % 3], label=cat)
    ax.set_title(title)
    ax.set_xlabel("PC 1")
    ax.set_ylabel("PC 2")
    ax.legend(fontsize=7, ncol=2, markerscale=2, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


@hydra.main(config_path="config/autoencoder", config_name="autoencoder", version_base=None)
def main(raw: DictConfig) -> None:
    cfg: configs.AutoencoderRecipeConfig = configs.to_object(raw, "train_autoencoder")
    # the heavy imports after the config is checked: a bad setting is refused in under a second, not ~10 s
    import numpy as np
    import torch

    from torchrl_dexgrasp.modules.pointnet import PointNetEncoder
    from torchrl_dexgrasp.stages.autoencoder import (
        AutoencoderTrainConfig,
        encode,
        initial_clouds,
        latent_accuracy,
        train_autoencoder,
    )

    torch.set_num_threads(cfg.threads)
    out = Path(hydra.core.hydra_config.HydraConfig.get().runtime.output_dir)
    try:
        bench = cfg.benchmark.load()
    except (ValueError, FileNotFoundError) as err:
        raise SystemExit(f"train_autoencoder: {err}") from None
    sizes = bench.split_sizes()
    if "train" not in sizes:
        raise SystemExit(f"train_autoencoder: the objects {cfg.benchmark.objects!r} have no train split ({sizes})")
    train, evals = bench.split("train"), {s: bench.split(s) for s in ("unseen_object", "unseen_category") if s in sizes}
    model_cfg = cfg.model
    try:
        train_cfg = AutoencoderTrainConfig(seed=cfg.seed, data=cfg.data, optim=cfg.optim, model=model_cfg,
                                           eval=cfg.eval, checkpoint=cfg.checkpoint)  # fmt: skip
    except ValueError as err:
        raise SystemExit(f"train_autoencoder: {err}") from None
    config = OmegaConf.to_container(raw, resolve=True)
    log = make_logger(cfg.logger.backend, out, cfg.logger.exp_name, cfg.logger.project, config)
    model, final = train_autoencoder(train, evals, train_cfg, out, log)

    # baselines for the latent: an untrained encoder of the same shape, and the majority category
    torch.manual_seed(cfg.seed)
    random_encoder = PointNetEncoder(model_cfg).eval()
    train_z = encode(random_encoder, initial_clouds(train))
    baselines = {}
    for name, ts in evals.items():
        baselines[f"{name}/nn_category_acc_untrained_encoder"] = latent_accuracy(random_encoder, train, train_z, ts)
        _, counts = np.unique(ts.task_categories(), return_counts=True)
        baselines[f"{name}/majority_category"] = float(counts.max() / counts.sum())
    shown = "unseen_object" if "unseen_object" in evals else "train"
    plotted = embedding_plot(model.encoder, evals.get(shown, train), out / "embedding.png",
                             f"autoencoder latent (PCA) of {shown.replace('_', '-')} tasks, by category")  # fmt: skip
    result = {"recipe": "train_autoencoder", **run_metadata(cfg.seed, cfg.preset_name),
              "benchmark": dataclasses.asdict(cfg.benchmark), "objects": dict(bench.meta),
              "tasks": {name: [t.name for t in ts] for name, ts in {"train": train, **evals}.items()},
              "final": final, "baselines": baselines,
              "embedding_plot": plotted, "config": config}  # fmt: skip
    atomic_write_json(result, out / "result.json")
    print(json.dumps({"final": final, "baselines": baselines}, indent=2))
    print(f"run directory: {out}")
    if log is not None and hasattr(log, "experiment") and hasattr(log.experiment, "finish"):
        log.experiment.finish()


if __name__ == "__main__":
    check_overrides(configs.AutoencoderRecipeConfig, sys.argv[1:], "train_autoencoder")
    main()
