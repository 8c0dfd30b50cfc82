"""Train the geometry autoencoder (PointNet (1024, 512, 64) + decoder, Chamfer loss).

    python recipes/train_autoencoder.py                        # CPU preset, 'small' benchmark, ~5 min
    python recipes/train_autoencoder.py preset=paper           # the paper's sizes
    python recipes/train_autoencoder.py optim.steps=50 logger.backend=csv

Writes checkpoint.pt, encoder.pt (load with torchrl_dexgrasp.modules.pointnet.load_encoder),
metrics.json and embedding.png (a 2-D PCA of the latents by category) to the run directory.
"""

from __future__ import annotations

import json
from pathlib import Path

import hydra
import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from torchrl_dexgrasp.modules.pointnet import AutoencoderConfig, PointNetEncoder
from torchrl_dexgrasp.objects.tasks import procedural_benchmark
from torchrl_dexgrasp.stages.autoencoder import (
    AutoencoderTrainConfig,
    encode,
    initial_clouds,
    latent_accuracy,
    train_autoencoder,
)
from torchrl_dexgrasp.utils.logging import make_logger, run_metadata


def embedding_plot(encoder, tasks, path: Path, title: str) -> bool:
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
def main(cfg: DictConfig) -> None:
    torch.set_num_threads(cfg.threads)
    out = Path(hydra.core.hydra_config.HydraConfig.get().runtime.output_dir)
    bench = procedural_benchmark(cfg.benchmark.preset, seed=cfg.benchmark.seed)
    train, evals = bench.split("train"), {s: bench.split(s) for s in ("unseen_object", "unseen_category")}
    model_cfg = AutoencoderConfig(latent_dim=cfg.model.latent_dim, point_widths=tuple(cfg.model.point_widths),
                                  head_widths=tuple(cfg.model.head_widths),
                                  decoder_widths=tuple(cfg.model.decoder_widths),
                                  normalize=cfg.model.normalize)  # fmt: skip
    train_cfg = AutoencoderTrainConfig(
        seed=cfg.seed, num_samples=cfg.data.num_samples, points=cfg.data.points, jitter=cfg.data.jitter,
        rotation=cfg.data.rotation, steps=cfg.optim.steps, batch_size=cfg.optim.batch_size, lr=cfg.optim.lr,
        weight_decay=cfg.optim.weight_decay, lr_min=cfg.optim.lr_min, eval_every=cfg.eval.every,
        checkpoint_every=cfg.checkpoint.every, resume=cfg.checkpoint.resume, model=model_cfg,
    )  # fmt: skip
    log = make_logger(cfg.logger.backend, out, cfg.logger.exp_name, cfg.logger.project,
                      OmegaConf.to_container(cfg, resolve=True))  # fmt: skip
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
    plotted = embedding_plot(model.encoder, evals["unseen_object"], out / "embedding.png",
                             "autoencoder latent (PCA) of unseen-object tasks, by category")  # fmt: skip
    result = {"recipe": "train_autoencoder", **run_metadata(cfg.seed, cfg.preset_name),
              "benchmark": OmegaConf.to_container(cfg.benchmark), "final": final, "baselines": baselines,
              "embedding_plot": plotted, "config": OmegaConf.to_container(cfg, resolve=True)}  # fmt: skip
    (out / "result.json").write_text(json.dumps(result, indent=2))
    print(json.dumps({"final": final, "baselines": baselines}, indent=2))
    print(f"run directory: {out}")
    if log is not None and hasattr(log, "experiment") and hasattr(log.experiment, "finish"):
        log.experiment.finish()


if __name__ == "__main__":
    main()
