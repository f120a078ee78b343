"""Writers for benchmark results: Markdown tables, CSV and JSON, and the checkpoint description.

A quality result is written as ``quality_<dataset>.{md,csv,json}``: the Markdown table is what
``arcpro bench quality`` prints and what docs/benchmarks.md embeds; the CSV has one line per
table row with machine-readable column names; the JSON has everything (settings, protocol,
checkpoint, per-building records) so the table can be recomputed or audited.
"""
from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import tempfile
from pathlib import Path
from typing import Sequence

#: (key, Markdown header, format) of the Table 2 columns, in order.
COLUMNS = (
    ("method", "method", "s"),
    ("group", "group", "s"),
    ("n", "n", "d"),
    ("n_vertices", "#V", ".0f"),
    ("n_faces", "#F", ".0f"),
    ("n_planes", "#P", ".0f"),
    ("success_rate", "R_s", "%"),
    ("hd_m", "HD (m)", ".2f"),
    ("hd_unit", "HD (unit)", ".4f"),
    ("hd_unit_median", "median HD (unit)", ".4f"),
    ("hd_sq_unit", "HD² (unit)", ".4f"),
    ("chamfer_l1_unit", "Chamfer-L1 (unit)", ".4f"),
    ("hd_open_unit", "HD, party walls out (unit)", ".4f"),
    ("lfd", "LFD", ".1f"),
    ("n_lfd", "n LFD", "d"),
    ("fit_rmse_m", "fit RMSE (m)", ".2f"),
    ("fit_p90_m", "fit p90 (m)", ".2f"),
    ("seconds_per_building", "s/building", ".3f"),
)
SYNTH_COLUMNS = (
    ("layer_accuracy", "layer acc.", "%"),
    ("vertex_error", "vertex err.", ".2f"),
    ("root_vertices", "#n", ".2f"),
    ("true_root_vertices", "true #n", ".2f"),
)
NO_REFERENCE = {"hd_m", "hd_unit", "hd_unit_median", "hd_sq_unit", "chamfer_l1_unit", "lfd", "n_lfd", "hd_open_unit"}


def fmt(value, spec: str) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    if spec == "%":
        return f"{100 * value:.0f}%"
    if spec == "d":
        return f"{int(value)}"
    if spec == "s":
        return str(value)
    return format(value, spec)


def columns_for(rows: Sequence[dict]) -> tuple:
    cols = list(COLUMNS)
    if rows and all(r.get("hd_m") is None for r in rows):
        cols = [c for c in cols if c[0] not in NO_REFERENCE]
    if rows and all(r.get("hd_open_unit") is None for r in rows):  # result files from before it was measured
        cols = [c for c in cols if c[0] != "hd_open_unit"]
    if rows and "layer_accuracy" in rows[0]:
        cols += list(SYNTH_COLUMNS)
    return tuple(cols)


def markdown_table(rows: Sequence[dict], columns: Sequence[tuple] | None = None) -> str:
    cols = columns or columns_for(rows)
    lines = ["| " + " | ".join(h for _, h, _ in cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        lines.append("| " + " | ".join(fmt(r.get(k), f) for k, _, f in cols) + " |")
    return "\n".join(lines)


def quality_markdown(result) -> str:
    """Title, protocol line, checkpoint line and the table of a QualityResult (dict or object)."""
    d = result if isinstance(result, dict) else result.to_json()
    s, ds = d["settings"], d["dataset"]
    n_cases = len({r["id"] for r in d["records"]})
    lines = [f"### {ds['name']}: {n_cases} buildings", ""]
    lines.append(f"HD from {s['samples']:,} surface samples per mesh, normalised by each input's unit-cube "
                 f"scale; LFD ({s['lfd_sets']} camera sets) on the first {min(s['lfd_limit'], n_cases)} "
                 f"buildings only (column n LFD); R_s and s/building over all buildings, other columns over "
                 f"the successful ones; seed {s['seed']}; {d['seconds']:.0f} s in all.")
    if d.get("model"):
        lines += ["", "Model: " + describe_model_line(d["model"])]
    lines += ["", markdown_table(d["rows"])]
    return "\n".join(lines)


def describe_model_line(m: dict) -> str:
    parts = [f"`{m.get('name', m.get('path'))}`", f"sha256 {m.get('sha256', '?')[:12]}",
             f"config {m.get('config', '?')}", f"{m.get('parameters', '?'):,} parameters" if isinstance(m.get('parameters'), int) else None,
             f"step {m.get('step', '?')}", f"{m.get('samples_seen', '?'):,} samples seen" if isinstance(m.get('samples_seen'), int) else None]
    return ", ".join(p for p in parts if p)


def _atomic_write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    with os.fdopen(fd, "w", encoding="utf-8", newline="") as f:
        f.write(text)
    os.replace(tmp, path)


def write_csv_rows(path: Path, rows: Sequence[dict]) -> None:
    keys = list(dict.fromkeys(k for r in rows for k in r))
    import io

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in keys})
    _atomic_write(path, buf.getvalue())


def write_quality(result, out_dir: str | Path) -> dict[str, Path]:
    """``quality_<dataset>.md/.csv/.json`` in ``out_dir``; returns the paths by extension."""
    d = result if isinstance(result, dict) else result.to_json()
    out = Path(out_dir)
    stem = f"quality_{d['dataset']['name']}"
    paths = {ext: out / f"{stem}.{ext}" for ext in ("md", "csv", "json")}
    _atomic_write(paths["md"], quality_markdown(d) + "\n")
    write_csv_rows(paths["csv"], d["rows"])
    _atomic_write(paths["json"], json.dumps(d, indent=1, default=_json_default) + "\n")
    return paths


def _json_default(o):
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def read_result(path: str | Path) -> dict:
    return json.loads(Path(path).read_text())


# ---------------------------------------------------------------- the checkpoint behind a table


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def default_checkpoint_path() -> Path:
    from arcpro_geo.resources import default_weights

    return default_weights()


def describe_checkpoint(path: str | Path | None) -> dict:
    """What a table must say about its model: file, sha256, config, training step, samples seen.
    ``path`` None means the shipped default."""
    from arcpro_geo.model.checkpoint import read_metadata

    p = Path(path) if path is not None else default_checkpoint_path()
    meta = read_metadata(p)
    cfg = meta.get("model_config", {})
    train = meta.get("train_config") or {}
    try:  # a result file names a checkpoint of the checkout by its place in it, not this machine's
        shown = str(p.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        shown = str(p)
    return {"path": shown, "name": p.name, "default": path is None, "sha256": sha256_file(p),
            "bytes": p.stat().st_size, "step": meta.get("step"), "samples_seen": meta.get("samples_seen"),
            "config": train.get("model_name", "custom"), "d_model": cfg.get("d_model"),
            "n_layers": cfg.get("n_layers"), "voxel_resolution": cfg.get("voxel_resolution"),
            "fp16": bool(meta.get("exported_fp16")), "val": meta.get("val")}
