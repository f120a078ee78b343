"""Plot a training run's curves (loss, learning rate, validation) from its log.jsonl.

    python benchmarks/plot_training.py runs/small/log.jsonl -o docs/images/training_curve.png
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path


def read_log(path: Path) -> tuple[list[dict], list[dict]]:
    train, val = [], []
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        rec = json.loads(line)
        if rec.get("event") == "train":
            train.append(rec)
        elif rec.get("event") == "val":
            val.append(rec)
    return train, val


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", type=Path)
    ap.add_argument("-o", "--out", type=Path, default=Path("docs/images/training_curve.png"))
    args = ap.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    train, val = read_log(args.log)
    if not train:
        raise SystemExit(f"{args.log}: no training records")
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    steps = [r["step"] for r in train]
    axes[0].plot(steps, [r["loss"] for r in train], lw=0.8, label="train loss")
    if val:
        axes[0].plot([r["step"] for r in val], [r["val_loss"] for r in val], "o-", label="validation loss")
        axes[0].plot([r["step"] for r in val], [r["val_loss_floor"] for r in val], "--", c="grey",
                     label="label-smoothing floor")
    axes[0].set_xlabel("step")
    axes[0].set_ylabel("cross-entropy")
    axes[0].legend()
    ax2 = axes[0].twinx()
    ax2.plot(steps, [r["lr"] for r in train], c="tab:green", lw=0.6, alpha=0.5)
    ax2.set_ylabel("learning rate", color="tab:green")
    if val:
        vs = [r["step"] for r in val]
        for key, label in [("token_acc", "token accuracy"), ("numeric_within_1", "numeric within ±1 bin"),
                           ("validity", "valid before repair"), ("layer_count_acc", "layer-count accuracy")]:
            if key in val[0]:
                axes[1].plot(vs, [r[key] for r in val], "o-", label=label)
        axes[1].set_ylim(0, 1.02)
        axes[1].set_xlabel("step")
        axes[1].legend(loc="lower right")
        if "hd_mean" in val[0]:
            axes[2].plot(vs, [r["hd_mean"] for r in val], "o-", label="mean HD")
            axes[2].plot(vs, [r["hd_median"] for r in val], "s-", label="median HD")
            axes[2].set_xlabel("step")
            axes[2].set_ylabel("Hausdorff distance (unit cube)")
            axes[2].legend()
    fig.suptitle(f"training run {args.log.parent.name}: {train[-1]['samples_seen']:,} samples, step {train[-1]['step']}")
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(args.out)


if __name__ == "__main__":
    main()
