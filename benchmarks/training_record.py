"""A training run's record as a markdown page: checkpoint, lineage, schedule events and validation.

    python benchmarks/training_record.py RUN_DIR CHECKPOINT [--title T] [--eval docs/bench/delft_gis.json] -o PAGE.md

Reads RUN_DIR's log.jsonl (init / resume / validation events) and the checkpoint's metadata (model
config, grammar, steps, samples seen, lineage, seed, versions); numbers are copied, never typed.
With ``--eval`` the per-density summaries of ``benchmarks/delft_gis.py`` are added as a table.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

VAL_COLUMNS = [("step", "step"), ("samples_seen", "samples"), ("val_loss", "val loss"), ("token_acc", "token acc."),
               ("numeric_within_1", "numeric ±1 bin"), ("roof_token_acc", "roof token acc."), ("validity", "valid"),
               ("layer_count_acc", "layer acc."), ("hd_mean", "mean HD"), ("hd_median", "median HD")]


def _cell(v) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.3f}"
    if isinstance(v, int):
        return f"{v:,}"
    return str(v)


def validation_table(events: list[dict]) -> str:
    rows = [e for e in events if e.get("event") == "val"]
    out = ["| " + " | ".join(h for _, h in VAL_COLUMNS) + " |", "|" + "---|" * len(VAL_COLUMNS)]
    out += ["| " + " | ".join(_cell(r.get(k)) for k, _ in VAL_COLUMNS) + " |" for r in rows]
    return "\n".join(out)


def eval_table(result: dict) -> str:
    out = ["| points kept | method | modelled | median RMSE (m) | mean RMSE (m) | better than footprint LOD1 | "
           "triangles (median) | sources |", "|---|---|---|---|---|---|---|---|"]
    for d in result["densities"]:
        for m, s in d["summary"].items():
            better = "–" if s.get("better_than_lod1") is None else f"{100 * s['better_than_lod1']:.0f} %"
            src = ", ".join(f"{k} {v}" for k, v in (s.get("sources") or {}).items()) or "–"
            out.append(f"| {d['keep']:g} | {m} | {s['modelled']}/{s['of']} | {_cell(s['rmse_median_m'])} | "
                       f"{_cell(s['rmse_mean_m'])} | {better} | {_cell(s['triangles_median'])} | {src} |")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("--title", default=None)
    ap.add_argument("--eval", type=Path, default=None)
    ap.add_argument("--earlier-log", type=Path, action="append", default=[],
                    help="log.jsonl of an earlier stage of the lineage (repeatable, oldest first)")
    ap.add_argument("-o", "--out", type=Path, required=True)
    args = ap.parse_args()

    from arcpro_geo.model.checkpoint import read_metadata

    meta = read_metadata(args.checkpoint)
    events = [json.loads(l) for l in (args.run_dir / "log.jsonl").read_text().splitlines() if l.strip()]
    cfg = meta.get("train_config", {})
    lines = [f"# {args.title or args.checkpoint.name}", "",
             f"`{args.checkpoint}`, written by `benchmarks/training_record.py` from the run's log and the "
             "checkpoint's metadata.", "", "| | |", "|---|---|",
             f"| model config | `{json.dumps(meta.get('model_config'), sort_keys=True)}` |",
             f"| grammar | {meta.get('grammar_version')} (vocabulary hash `{meta.get('vocab_hash')}`) |",
             f"| steps of this run | {meta.get('step')} |",
             f"| samples seen by the weights | {_cell(meta.get('samples_seen'))} |",
             f"| seed | {meta.get('seed')} |",
             f"| generator | `{cfg.get('train', {}).get('generator')}` with `{json.dumps(cfg.get('train', {}).get('synth'))}` |",
             f"| versions | `{json.dumps(meta.get('versions'), sort_keys=True)}` |", "",
             "## Lineage", "", "| checkpoint | step | seed | samples seen | vocabulary | grown |", "|---|---|---|---|---|---|"]
    for r in meta.get("lineage", []):
        grown = [f"grammar {r['grammar_version']} -> {r['grown_to']}"] if r.get("grown_to") else []
        grown += [f"added {', '.join(r['added'])}"] if r.get("added") else []
        grown = ", ".join(grown)
        lines.append(f"| {r.get('checkpoint')} | {r.get('step')} | {r.get('seed')} | {_cell(r.get('samples_seen_total'))} | "
                     f"`{r.get('vocab_hash')}` | {grown or '–'} |")
    lines += ["", "## Schedule events", ""]
    for e in events:
        if e.get("event") in ("init", "resume"):
            lines.append(f"- {e['event']} at step {e['step']} ({_cell(e['samples_seen'])} samples seen)")
    lines += ["", "## Validation", "", "A fixed synthetic set of the run's own generator (seeds 2^31 + k); "
              "teacher-forced loss and accuracies, greedy decoding for validity, layer count and Hausdorff "
              "distance in the unit cube.", "", validation_table(events), ""]
    for k, path in enumerate(args.earlier_log, 1):
        earlier = [json.loads(l) for l in path.read_text().splitlines() if l.strip()]
        lines += [f"### Earlier stage {k} (`{path.name}`)", ""]
        lines += [f"- {e['event']} at step {e['step']} ({_cell(e['samples_seen'])} samples seen)"
                  for e in earlier if e.get("event") in ("init", "resume")]
        lines += ["", validation_table(earlier), ""]
    if args.eval:
        result = json.loads(args.eval.read_text())
        lines += ["## Delft through `arcpro run`", "", f"`{result['settings']['command']}`", "",
                  "RMSE of each building's dense class-6 points to its model, every method measured the same way.", "",
                  eval_table(result), ""]
    args.out.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
