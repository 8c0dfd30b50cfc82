"""One cluster's specialist under several fine-tuning settings, with its own-cluster success as it
trains: does PPO on a cluster improve the generalist there, and with which lr / epochs?

    python benchmarks/specialist_sweep.py start=outputs/curr_geo4 --cluster 3 --frames 1000000 \\
        --variant base= --variant lr2e-6=igsl.specialist_lr=2e-6,optim.min_lr=1e-7

Everything is the iGSL recipe's (its config, its cpu preset, overrides as on its command line before
the options): the same bank, GeoClusters and evaluation entries as ``recipes/igsl.py``'s loop
(``stages.igsl.cluster_probe``), the specialist's seed as iteration 0's, so the ``base`` variant
retraces the loop's first specialist of that cluster. ``--recipe vision`` probes the vision loop's
specialists instead (the vision recipe's config with ``teachers=`` and ``start=<VG_1>``: clusters on
VG_1's backbone feature, the backbone frozen), e.g.

    python benchmarks/specialist_sweep.py --recipe vision \
        teachers=benchmarks/results/policies/igsl_kl4_specialists_it0.pt \
        start=benchmarks/results/policies/vision_pn_ss_2M.pt loop=true igsl.specialist_lr=1e-5 \
        optim.desired_kl=0.004 optim.min_lr=1e-7 --cluster 2 --frames 250000 --eval-every 50000 \
        --variant base= --variant warmup=optim.critic_warmup_frames=50000 Each variant's own-cluster held success
(one deterministic episode per entry, the loop's ``igsl.eval_entries``) is measured at the start
and every ``--eval-every`` frames, with the policy's mean actions (the loop's measure) and with
sampled actions (as it acts while it trains). Runs live in ``--out/<variant>`` and resume where they stopped.
Writes ``results/<name>.json`` and ``docs/figures/<name>.png``.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import torch
from _meta import run_metadata, write_result
from hydra import compose, initialize_config_dir

from torchrl_dexgrasp.modules.specs import CHECKPOINT_FILE
from torchrl_dexgrasp.runners import CollectorConfig
from torchrl_dexgrasp.stages import configs
from torchrl_dexgrasp.stages.igsl import IGSLInputError, StateStage, cluster_probe, specialists_optim
from torchrl_dexgrasp.stages.specialists import train_specialists
from torchrl_dexgrasp.stages.train import igsl_inputs, vision_loop_inputs

ROOT = Path(__file__).resolve().parents[1]
FIGURES = ROOT / "docs" / "figures"
configs.register()


def recipe_config(recipe: str, overrides: list[str]):
    with initialize_config_dir(str(ROOT / "recipes" / "config" / recipe), version_base=None):
        raw = compose(recipe, overrides=overrides)
    return configs.to_object(raw, recipe)


def parse_variant(text: str) -> tuple[str, list[str]]:
    name, _, rest = text.partition("=")
    if not name:
        raise argparse.ArgumentTypeError(f"--variant {text!r}: NAME=override,override,... (NAME= for none)")
    return name, [o for o in rest.split(",") if o]


def run_variant(recipe: str, overrides: list[str], cluster: int, frames: int, eval_every: int, out: Path) -> dict:
    cfg = recipe_config(recipe, overrides)
    inputs = (igsl_inputs if recipe == "igsl" else vision_loop_inputs)(cfg, "specialist_sweep")
    ic = inputs.igsl
    if not 0 <= cluster < ic.clusters:
        sys.exit(f"specialist_sweep: --cluster {cluster}: igsl.clusters is {ic.clusters}")
    stage = inputs.stage or StateStage(inputs.bank, ic.clustering)
    _, labels = stage.cluster(inputs.start.modules["actor"], ic.clusters, ic.seed)
    _, probe = cluster_probe(labels, ic)
    entries = probe[cluster]

    def own(policy) -> dict:  # the loop's measure (mean actions) and the policy as it acts in training
        with torch.random.fork_rng():  # the sampled actions' draws: the same at every point, none of training's
            torch.manual_seed(ic.seed + 1)
            sampled = inputs.on_entries(policy, entries, deterministic=False)["success_held"]
        return {"own_cluster_held": inputs.on_entries(policy, entries)["success_held"],
                "own_cluster_held_sampled": sampled}

    start = inputs.start.modules
    initial = own(start["actor"])
    try:
        optim = specialists_optim(cfg.optim, ic)
    except IGSLInputError as err:
        sys.exit(f"specialist_sweep: {err}")
    res = train_specialists(inputs.setup.make_env, out, actor=start["actor"], critic=start["critic"],
                            spec=inputs.start.spec, bank=inputs.bank, labels=labels, clusters=[cluster],
                            collector=CollectorConfig(frames, ic.rollout_steps), loss=cfg.loss, optim=optim,
                            checkpoint=cfg.checkpoint, seed=ic.run_seed, device=cfg.device, prepare=stage.prepare,
                            resume=(out / f"specialist_{cluster}" / CHECKPOINT_FILE).exists(),
                            evaluator=own, eval_every=eval_every)  # fmt: skip
    run = res.results[f"specialist_{cluster}"]
    curve = [(0, initial["own_cluster_held"], initial["own_cluster_held_sampled"])]
    curve += [(e["frames"], e["eval/own_cluster_held"], e["eval/own_cluster_held_sampled"]) for e in run.evals]
    if curve[-1][0] != run.metrics["frames"]:
        last = own(res.actors[0])
        curve.append((run.metrics["frames"], last["own_cluster_held"], last["own_cluster_held_sampled"]))
    final = curve[-1][1]
    return {"overrides": overrides, "specialist_lr": ic.specialist_lr, "min_lr": cfg.optim.min_lr,
            "epochs": cfg.loss.epochs, "entries": len(entries), "curve": curve, "final_held": final,
            "last_lr": run.metrics.get("train/lr"), "kl": run.metrics.get("train/kl"),
            "seconds": run.metrics.get("time/wall_s")}  # fmt: skip


def plot(rows: dict, cluster: int, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for i, (name, row) in enumerate(rows.items()):
        f, h, sampled = zip(*row["curve"], strict=True)
        x = [v / 1e6 for v in f]
        ax.plot(x, h, marker="o", color=f"C{i}", label=f"{name} (mean action)")
        ax.plot(x, sampled, marker=".", ls="--", color=f"C{i}", label=f"{name} (sampled)")
    ax.set_xlabel("specialist frames (M)")
    ax.set_ylabel(f"held success, cluster {cluster}'s entries")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2 if len(rows) > 3 else 1)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    print(f"wrote {path}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("overrides", nargs="*", help="the recipe's overrides (start=... required)")
    parser.add_argument("--recipe", choices=("igsl", "vision"), default="igsl",
                        help="whose specialists: the state loop's (recipes/igsl.py) or the vision loop's")
    parser.add_argument("--cluster", type=int, default=0)
    parser.add_argument("--frames", type=int, default=1_000_000, help="per variant")
    parser.add_argument("--eval-every", type=int, default=250_000)
    parser.add_argument("--variant", type=parse_variant, action="append", required=True,
                        help="NAME=override,override (the variant's iGSL overrides; NAME= for none)")  # fmt: skip
    parser.add_argument("--out", type=Path, default=Path("outputs/specialist_sweep"))
    parser.add_argument("--name", default="specialist_sweep")
    args = parser.parse_args()
    cfg = recipe_config(args.recipe, args.overrides)
    torch.set_num_threads(cfg.threads or os.cpu_count())
    rows = {}
    for name, extra in args.variant:
        rows[name] = run_variant(args.recipe, [*args.overrides, *extra], args.cluster, args.frames, args.eval_every,
                                 args.out / name)  # fmt: skip
        print(name, [(f, round(h, 3), round(p, 3)) for f, h, p in rows[name]["curve"]])
    out = {"benchmark": "specialist_sweep", **run_metadata(cfg.seed, cfg.preset_name),
           "recipe": args.recipe, "overrides": args.overrides, "cluster": args.cluster, "frames": args.frames,
           "variants": rows}  # fmt: skip
    write_result(args.name, out)
    plot(rows, args.cluster, FIGURES / f"{args.name}.png")


if __name__ == "__main__":
    main()
