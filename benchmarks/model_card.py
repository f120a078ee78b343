"""Write docs/model_card.md: the shipped model's record (how it was trained, its validation curve,
and its held-out evaluation against baselines), from the files that hold those facts.

    python benchmarks/model_card.py --run runs/small --bench docs/bench -o docs/model_card.md

Reads the run's config.json and log.jsonl, the shipped checkpoint's metadata, and the
``arcpro bench quality`` results for the synthetic held-out sets (synthetic, synthetic-4gon,
synthetic-6gon) in the bench folder. Numbers are copied, never typed.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from arcpro_geo.resources import default_weights

WEIGHTS = default_weights()
COLUMNS = [("method", "method"), ("n", "n"), ("success_rate", "R_s"), ("hd_unit", "mean HD"),
           ("hd_unit_median", "median HD"), ("hd_sq_unit", "HD²"), ("layer_accuracy", "layer-count acc."),
           ("vertex_error", "vertex-count error"), ("root_vertices", "#n"), ("true_root_vertices", "true #n"),
           ("fit_rmse_m", "fit RMSE (m)"), ("seconds_per_building", "s/building")]


def _fmt(key: str, v) -> str:
    if v is None:
        return "–"
    if key == "success_rate" or key == "layer_accuracy":
        return f"{100 * v:.0f}%"
    if isinstance(v, float):
        return f"{v:.4f}" if key.startswith("hd") else f"{v:.3f}" if abs(v) < 10 else f"{v:.1f}"
    return str(v)


def table(rows: list[dict]) -> str:
    out = ["| " + " | ".join(label for _, label in COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for r in rows:
        if r.get("group", "all") != "all":
            continue
        out.append("| " + " | ".join(_fmt(k, r.get(k)) for k, _ in COLUMNS) + " |")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, default=Path("runs/small"))
    ap.add_argument("--bench", type=Path, default=Path("docs/bench"))
    ap.add_argument("--weights", type=Path, default=WEIGHTS)
    ap.add_argument("-o", "--out", type=Path, default=Path("docs/model_card.md"))
    ap.add_argument("--curve", default="images/training_curve.png", help="curve picture, relative to the card")
    args = ap.parse_args()

    from arcpro_geo.model.checkpoint import read_metadata

    meta = read_metadata(args.weights)
    log = [json.loads(l) for l in (args.run / "log.jsonl").read_text().splitlines() if l.strip()]
    train = [r for r in log if r.get("event") == "train"]
    val = [r for r in log if r.get("event") == "val"]
    resumes = [r for r in log if r.get("event") == "resume"]
    last = train[-1]
    hours = last["elapsed_s"] / 3600
    parts = ["# The shipped model", "",
             f"`arcpro_geo/model/weights/default.safetensors` (fp16, {args.weights.stat().st_size / 1e6:.1f} MB) is what "
             "`Predictor.load()` and every command use when no `--model` is given.", "",
             "| | |", "|---|---|",
             f"| model config | `{meta.get('train_config', {}).get('model_name', '?')}`: {json.dumps(meta.get('model_config'))} |",
             f"| grammar | {meta.get('grammar_version')} (vocabulary hash `{meta.get('vocab_hash')}`) |",
             f"| steps | {meta.get('step')} |",
             f"| samples seen | {meta.get('samples_seen'):,} (synthesised online, never repeated) |",
             f"| training time | {hours:.2f} h of wall time on one CPU core of a shared 2-core machine |",
             f"| seed | {meta.get('seed', '?')} |",
             f"| versions | {json.dumps(meta.get('versions'))} |", "",
             "## How it was trained", "",
             "```bash",
             "arcpro train --config configs/small.toml --out runs/small --threads 1",
             ]
    for r in resumes:
        parts.append(f"# resumed at step {r['step']}:")
        parts.append("arcpro train --config configs/small.toml --out runs/small --threads 1 --resume "
                     f"--steps {meta.get('step')}")
    parts += [f"arcpro train --export-fp16 runs/small/best.safetensors arcpro_geo/model/weights/default.safetensors",
              "```", "",
              "The resolved configuration (model + training + synthesis) is in the checkpoint's metadata and "
              "in `configs/small.toml`; the comment at the top of that file explains the sizing and the "
              "shortened schedule.", "",
              "## Validation curve", "",
              f"![training curve]({args.curve})", "",
              "Validation: a fixed synthetic set (seeds 2^31 + k, never drawn in training); teacher-forced "
              "loss and token accuracy on 256 buildings, greedy decoding of 64 for validity (before repair), "
              "layer-count accuracy and the Hausdorff distance in the unit cube (exact point-to-prism distances).", "",
              "| step | samples | val loss (floor) | token acc. | numeric ±1 bin | valid | layer acc. | mean HD | median HD |",
              "|---|---|---|---|---|---|---|---|---|"]
    for v in val:
        parts.append(f"| {v['step']} | {v['samples_seen']:,} | {v['val_loss']:.3f} ({v['val_loss_floor']:.3f}) | "
                     f"{v['token_acc']:.3f} | {v['numeric_within_1']:.3f} | {v.get('validity', 0):.2f} | "
                     f"{v.get('layer_count_acc', 0):.2f} | {v.get('hd_mean', 0):.3f} | {v.get('hd_median', 0):.3f} |")
    parts += ["", "## Held-out evaluation against baselines", ""]
    for name, title in (("synthetic", "Synthetic held-out test set (the paper's augmentation, all six tree modes)"),
                        ("synthetic-4gon", "4-gon single-layer buildings (supplement Table 3)"),
                        ("synthetic-6gon", "6-gon single-layer buildings (supplement Table 3)")):
        p = args.bench / f"quality_{name}.json"
        if not p.is_file():
            parts += [f"### {title}", "", f"(not measured: {p} is missing)", ""]
            continue
        d = json.loads(p.read_text())
        parts += [f"### {title}", "",
                  f"{d['rows'][0]['n']} buildings, seeds from the held-out range, measured in one run "
                  f"({d['seconds']:.0f} s). HD is the symmetric Hausdorff distance in the unit cube "
                  "(linear; HD² beside it for comparison with the paper, whose figures look squared).", "",
                  table(d["rows"]), ""]
    parts += ["The paper's supplement Table 3 reports HD 0.0085-0.0091 with #n 4.03-5.95 for its 4-gon/6-gon "
              "tests after 100k steps x batch 128 on 8 GPUs; compare with the HD² column. The model here saw "
              f"{meta.get('samples_seen'):,} samples (about {meta.get('samples_seen', 0) / 12.8e6:.1%} of the paper's "
              "12.8 M) on one CPU core, trained on the general six-mode mix rather than the paper's 4-gon:6-gon mixes.", "",
              "Held-out synthetic buildings (input points / our mesh / the true program's mesh / the best baseline):", "",
              "![synthetic picture grid](images/bench_grid_synthetic.png)", "",
              "Full benchmark tables (Den Haag, Rotterdam, AHN3, sweeps, more pictures) are in [benchmarks.md](benchmarks.md)."]
    args.out.write_text("\n".join(parts) + "\n")
    print(args.out)


if __name__ == "__main__":
    main()
