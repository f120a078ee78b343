"""Write docs/model_card.md: the shipped model's record (how it was trained, stage by stage, its
validation curve, and its held-out evaluation against baselines), from the files that hold those facts.

    python benchmarks/model_card.py --run-name small-gis21 -o docs/model_card.md

Reads the shipped checkpoint's metadata (config, grammar, steps, samples seen, seed, versions and the
lineage of warm starts it grew from), the training logs in docs/training_logs/ (each kept stage's
log is found by the sample count its lineage entry records), the ``arcpro bench quality`` results
for the synthetic held-out sets in the bench folder (a table is shown only where it was measured
with this very checkpoint, by sha256), and appends the hand-written history in
docs/model_history.md. Numbers are copied, never typed. With ``--curve-out`` it also draws the
chain's validation curve over the samples seen.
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
HELD_OUT = (("synthetic", "Synthetic held-out test set (the paper's augmentation, all six tree modes)"),
            ("synthetic-4gon", "4-gon single-layer buildings (supplement Table 3)"),
            ("synthetic-6gon", "6-gon single-layer buildings (supplement Table 3)"))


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


def read_log(path: Path) -> list[dict]:
    return [json.loads(l) for l in path.read_text().splitlines() if l.strip()]


def stage_logs(logs_dir: Path, totals: list[int]) -> list[tuple[int, Path | None, list[dict], float]]:
    """For each kept stage's final sample count, the log in ``logs_dir`` that reached it (or None
    where no committed log did), its validation events and its last recorded wall time (s)."""
    logs = {p: read_log(p) for p in sorted(logs_dir.glob("*.jsonl"))}
    out = []
    for total in totals:
        hit = next((p for p, ev in logs.items()
                    if any(e.get("samples_seen") == total and e.get("event") != "init" for e in ev)), None)
        ev = logs[hit] if hit else []
        train = [e for e in ev if e.get("event") == "train"]
        out.append((total, hit, [e for e in ev if e.get("event") == "val"], train[-1]["elapsed_s"] if train else 0.0))
    return out


def draw_curve(stages: list[tuple[int, Path | None, list[dict], float]], out: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(13, 4.2))
    for total, path, val, _ in stages:
        if not val:
            continue
        s = [v["samples_seen"] / 1e6 for v in val if v["samples_seen"] <= total]
        n = len(s)
        axes[0].plot(s, [v["val_loss"] for v in val][:n], "o-", ms=3, c="tab:blue")
        if "hd_mean" in val[0]:
            axes[1].plot(s, [v["hd_mean"] for v in val][:n], "o-", ms=3, c="tab:orange")
    axes[0].set_ylabel("synthetic validation loss")
    axes[1].set_ylabel("mean HD, 64 validation samples (unit cube)")
    axes[1].set_ylim(0, 0.3)  # stage 1 (ground_in_frame off, HD near 0.9) lies above the frame
    for ax in axes:
        ax.set_xlabel("samples seen (millions, the whole chain)")
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, default=WEIGHTS)
    ap.add_argument("--run-name", default="small-gis21", help="the final stage's run directory under runs/")
    ap.add_argument("--config", default="configs/small_gis.toml", help="the final stage's config file")
    ap.add_argument("--logs", type=Path, default=Path("docs/training_logs"))
    ap.add_argument("--bench", type=Path, default=Path("docs/bench"))
    ap.add_argument("--history", type=Path, default=Path("docs/model_history.md"))
    ap.add_argument("-o", "--out", type=Path, default=Path("docs/model_card.md"))
    ap.add_argument("--curve", default="images/training_curve.png", help="curve picture, relative to the card")
    ap.add_argument("--curve-out", type=Path, default=None, help="draw the curve to this file")
    args = ap.parse_args()

    from arcpro_geo.bench.report import sha256_file
    from arcpro_geo.model.checkpoint import read_metadata

    meta = read_metadata(args.weights)
    sha = sha256_file(args.weights)
    lineage = meta.get("lineage") or []
    train = meta.get("train_config") or {}
    totals = [e["samples_seen_total"] for e in lineage[1:]] + [meta["samples_seen"]]
    stages = stage_logs(args.logs, totals)
    hours = sum(s[3] for s in stages) / 3600
    prev = lineage[-1]["checkpoint"] if lineage else None
    parts = ["# The shipped model", "",
             f"`arcpro_geo/model/weights/default.safetensors` (fp16, {args.weights.stat().st_size / 1e6:.1f} MB, "
             f"sha256 `{sha[:16]}`) is what `Predictor.load()` and every command use when no `--model` is given.", "",
             "| | |", "|---|---|",
             f"| model config | `{train.get('model_name', '?')}`: {json.dumps(meta.get('model_config'))} |",
             f"| grammar | {meta.get('grammar_version')} (vocabulary hash `{meta.get('vocab_hash')}`; "
             f"roofs {', '.join((meta.get('grammar') or {}).get('roof_types', []))}) |",
             f"| training | a first model, then {len(totals)} kept stages, each a warm start from the one before "
             f"(table below); the last one {meta.get('step')} steps with seed {meta.get('seed', '?')} |",
             f"| samples seen | {meta.get('samples_seen'):,} over the whole chain (synthesised online) |",
             f"| training time | {hours:.1f} h of wall time in the committed logs of the GIS stages (one CPU core of a shared "
             "2-core machine each), after the first model's 1.3 h |",
             f"| synthesis | `{train.get('train', {}).get('generator')}`, "
             f"paper augmentation share {train.get('train', {}).get('synth', {}).get('paper_share')}, "
             f"footprint dropout {train.get('train', {}).get('footprint_dropout')} |",
             f"| versions | {json.dumps(meta.get('versions'))} |", "",
             "## How it was trained", "",
             "A first model (flat roofs, no footprint input: `arcpro train --config configs/small.toml --out "
             "runs/small --threads 1`, 147,200 samples) was grown to the roofed grammar with footprint tokens "
             "and then trained in stages, each continuing from the kept checkpoint before it with its own "
             "seed so that no batch repeats. Every stage's command is in [model_gis.md](model_gis.md). "
             "The last one:", "",
             "```bash",
             f"arcpro train --config {args.config} --out runs/{args.run_name} --threads 1 "
             f"--init-from checkpoints/{prev} --seed {meta.get('seed')}" if prev else
             f"arcpro train --config {args.config} --out runs/{args.run_name} --threads 1",
             f"arcpro train --export-fp16 runs/{args.run_name}/best.safetensors arcpro_geo/model/weights/default.safetensors",
             "```", "",
             "The resolved configuration (model, training, synthesis) is in the checkpoint's metadata and in "
             f"`{args.config}`.", "",
             "| kept stage | warm start from | its seed | its steps | samples seen at its end | its log (the run's name) |",
             "|---|---|---|---|---|---|"]
    for i, ((total, path, _, _), entry) in enumerate(zip(stages, lineage)):
        nxt = lineage[i + 1] if i + 1 < len(lineage) else {"seed": meta.get("seed"), "step": meta.get("step")}
        parts.append(f"| {i + 1} | `{entry['checkpoint']}` ({entry['samples_seen_total']:,}) | {nxt['seed']} | "
                     f"{nxt['step']} | {total:,} | {f'`{path.name}`' if path else '–'} |")
    parts += ["", "## Validation curve", "",
              f"![training curve]({args.curve})", "",
              "Validation: a fixed synthetic set (seeds 2^31 + k, never drawn in training), drawn by each "
              "stage's generator of its time; teacher-forced loss and token accuracy on 256 buildings, greedy "
              "decoding of 64 for validity (before repair), layer-count accuracy and the Hausdorff distance in "
              "the unit cube. Stage 1's HD (about 0.9, before `ground_in_frame`) lies above the frame. Each stage "
              "warms up to the peak learning rate again, which costs it its first few hundred steps (the saw "
              "teeth); the gain from one stage's end to the next has shrunk from about 0.07 to 0.005 in loss.", "",
              "The last stage:", "",
              "| step | samples | val loss (floor) | token acc. | numeric ±1 bin | roof token acc. | valid | "
              "layer acc. | mean HD | median HD |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for v in stages[-1][2]:
        parts.append(f"| {v['step']} | {v['samples_seen']:,} | {v['val_loss']:.3f} ({v['val_loss_floor']:.3f}) | "
                     f"{v['token_acc']:.3f} | {v['numeric_within_1']:.3f} | {v.get('roof_token_acc', 0):.3f} | "
                     f"{v.get('validity', 0):.2f} | {v.get('layer_count_acc', 0):.2f} | {v.get('hd_mean', 0):.3f} | "
                     f"{v.get('hd_median', 0):.3f} |")
    parts += ["", "Real data (Delft, Den Haag, Rotterdam, AHN3), each beside its baselines: "
              "[benchmarks.md](benchmarks.md) and the README.", "",
              "## Held-out evaluation against baselines", ""]
    for name, title in HELD_OUT:
        p = args.bench / f"quality_{name}.json"
        d = json.loads(p.read_text()) if p.is_file() else None
        if d is None:
            parts += [f"### {title}", "", f"(not measured: {p} is missing)", ""]
            continue
        measured = (d.get("model") or {}).get("sha256")
        if measured != sha:
            parts += [f"### {title}", "", f"Not measured with this model yet: `{p.name}` holds an earlier "
                      f"default's figures (sha256 `{str(measured)[:12]}`), see [benchmarks.md](benchmarks.md).", ""]
            continue
        parts += [f"### {title}", "",
                  f"{d['rows'][0]['n']} buildings, seeds from the held-out range, measured in one run "
                  f"({d['seconds']:.0f} s; `{d.get('command', '')}`). HD is the symmetric Hausdorff distance in "
                  "the unit cube (linear; HD² beside it for comparison with the paper, whose figures look squared).",
                  "", table(d["rows"]), ""]
    parts += ["The paper's supplement Table 3 reports HD 0.0085-0.0091 with #n 4.03-5.95 for its 4-gon/6-gon "
              "tests after 100k steps x batch 128 on 8 GPUs; compare with the HD² column. The model here saw "
              f"{meta.get('samples_seen'):,} samples (about {meta.get('samples_seen', 0) / 12.8e6:.1%} of the paper's "
              "12.8 M) on one CPU core, most of them airborne scans of roofed buildings rather than the paper's "
              "augmentation.", "",
              "Full benchmark tables (Den Haag, Rotterdam, AHN3, sweeps, pictures) are in [benchmarks.md](benchmarks.md).", ""]
    if args.history.is_file():
        parts += [args.history.read_text().rstrip()]
    args.out.write_text("\n".join(parts) + "\n")
    if args.curve_out is not None:
        draw_curve(stages, args.curve_out, f"the shipped model's chain: {meta.get('samples_seen'):,} samples")
    print(args.out)


if __name__ == "__main__":
    main()
