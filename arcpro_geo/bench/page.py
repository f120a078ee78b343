"""docs/benchmarks.md from one command: run every benchmark, keep the raw results, write the page.

``make_report(out_docs, model_path, plan)`` runs the quality tables (Den Haag, Rotterdam, AHN3,
held-out synthetic, 4-gon / 6-gon), the speed table, the three sweeps and the picture grids,
stores every raw result as JSON under ``<out_docs>/bench/`` (each with the exact command that
reproduces it, its settings, the checkpoint's sha256 and the package versions) and the pictures
under ``<out_docs>/images/bench_*.png``, then writes ``<out_docs>/benchmarks.md``. ``write_page``
alone renders the page from the stored JSON, deterministically (no model, no clock): the
committed page is exactly ``write_page`` of the committed results, which a test checks.

The paper's numbers are copied from its Table 2 and supplement Table 3
(/work/shared/paper/arcpro-cvpr2025.tex); their test sets (SfM of UAV imagery, UrbanBIS meshes)
are not ours, so the comparison is of magnitudes, and on HD² for the reasons the page explains.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

#: ArcPro (CVPR 2025) Table 2: method, then (#V, #F, #P, R_s, HD, LFD) for SfM and for sparse sampling.
PAPER_TABLE2 = (
    ("PolyFit", (84, 72, 11, 0.40, 0.0473, 4365), (91, 78, 12, 0.15, 0.0458, 7779)),
    ("KSR", (280, 97, 97, 0.78, 0.0397, 5905), (32, 42, 40, 0.54, 0.1131, 8713)),
    ("ProxyRecon", (107, 114, 58, 1.00, 0.0243, 4364), (60, 90, 34, 1.00, 0.0256, 5340)),
    ("CA", (60, 180, 180, 1.00, 0.0363, 6246), (56, 168, 168, 1.00, 0.0396, 6987)),
    ("BSP-Net", (132, 96, 84, 1.00, 0.0431, 6671), (102, 170, 67, 1.00, 0.0487, 7162)),
    ("ArcPro (paper)", (64, 36, 14, 1.00, 0.0154, 3873), (27, 32, 15, 1.00, 0.0219, 4932)),
)
#: Supplement Table 3: training mix (4-gon : 6-gon) -> (#n, HD) on the 4-gon and 6-gon test sets.
PAPER_TABLE3 = (("20% : 80%", (4.07, 0.0089), (5.95, 0.0085)),
                ("50% : 50%", (4.03, 0.0091), (5.94, 0.0089)),
                ("80% : 20%", (4.04, 0.0087), (5.95, 0.0090)))
ALL_METHODS = ("arcpro", "arcpro-bestk", "arcpro-refine", "obb", "hull-extrusion", "footprint-lod1", "ransac")
NGON_METHODS = ("arcpro", "arcpro-bestk", "obb", "hull-extrusion")
SWEEP_METHODS = ("arcpro", "obb", "hull-extrusion")
PICTURE_DATASETS = ("denhaag", "synthetic")


@dataclass(frozen=True)
class ReportPlan:
    """Sample sizes of the full report (``quick()``: a minute-long smoke version)."""

    denhaag: int = 100
    rotterdam: int = 16
    ahn3: int = 100
    synthetic: int = 200
    ngon: int = 100
    sweep_buildings: int = 12
    sweep_seeds: tuple[int, ...] = (0, 1, 2)
    picture_buildings: int = 4
    speed_buildings: int = 32
    lfd_limit: int = 40
    with_run: bool = True

    @classmethod
    def quick(cls) -> "ReportPlan":
        return cls(denhaag=3, rotterdam=2, ahn3=2, synthetic=3, ngon=2, sweep_buildings=2, sweep_seeds=(0, 1),
                   picture_buildings=2, speed_buildings=4, lfd_limit=2, with_run=False)


QUALITY_RUNS = (("denhaag", ALL_METHODS), ("rotterdam", ALL_METHODS), ("ahn3", ALL_METHODS),
                ("synthetic", ALL_METHODS), ("synthetic-4gon", NGON_METHODS),
                ("synthetic-6gon", NGON_METHODS))


def make_report(out_docs: str | Path, model_path: str | None = None, plan: ReportPlan = ReportPlan(),
                log: Callable[[str], None] = print, parts: tuple[str, ...] = ("quality", "speed", "sweeps", "pictures"),
                quality_runs: tuple = QUALITY_RUNS) -> Path:
    from arcpro_geo.bench.methods import load_predictor
    from arcpro_geo.bench.quality import QualitySettings, quality_command, run_quality
    from arcpro_geo.bench.report import describe_checkpoint, write_quality
    from arcpro_geo.bench.speed import run_speed, write_speed
    from arcpro_geo.bench.sweeps import SWEEPS, run_sweep, sweep_command, write_sweep

    out = Path(out_docs)
    res_dir, img_dir = out / "bench", out / "images"
    predictor, info = load_predictor(model_path), describe_checkpoint(model_path)
    settings = QualitySettings(lfd_limit=plan.lfd_limit)
    if "quality" in parts:
        for name, methods in quality_runs:
            log(f"quality {name} ...")
            limit = plan.ngon if name.endswith("gon") else getattr(plan, name)
            r = run_quality(name, methods, predictor, info, limit=limit, settings=settings, log=log,
                            command=quality_command(name, methods, limit, settings, model_path))
            write_quality(r, res_dir)
    if "speed" in parts:
        log("speed ...")
        write_speed(run_speed(predictor, model_path, info, plan.speed_buildings, with_run=plan.with_run, log=log), res_dir)
    if "sweeps" in parts:
        for name in SWEEPS:
            log(f"sweep {name} ...")
            cmd = sweep_command(name, SWEEP_METHODS, plan.sweep_buildings, plan.sweep_seeds, model_path)
            write_sweep(run_sweep(name, SWEEP_METHODS, predictor, plan.sweep_buildings, seeds=plan.sweep_seeds,
                                  log=log, model_info=info, command=cmd), res_dir, img_dir)
    if "pictures" in parts:
        for ds in PICTURE_DATASETS:
            log(f"pictures {ds} ...")
            make_pictures(ds, plan.picture_buildings, predictor, model_path, res_dir, img_dir)
    return write_page(out)


def make_pictures(dataset: str, n: int, predictor, model_path: str | None, res_dir: Path, img_dir: Path) -> Path:
    """``images/bench_grid_<dataset>.png`` and ``bench/pictures_<dataset>.json`` (what each row
    shows, its HDs and the command): the page links a grid only when its record exists."""
    from arcpro_geo.bench.cases import load_cases
    from arcpro_geo.bench.pictures import picture_rows, render_grid
    from arcpro_geo.bench.quality import environment
    from arcpro_geo.bench.report import _atomic_write

    cases, _ = load_cases(dataset, limit=n)
    rows = picture_rows(cases, predictor)
    png = render_grid(rows, Path(img_dir) / f"bench_grid_{dataset}.png")
    record = {"kind": "pictures", "dataset": dataset, "image": f"images/{png.name}",
              "command": f"arcpro bench pictures --dataset {dataset} --buildings {n}"
                         + (f" --model {model_path}" if model_path else "") + f" --out {res_dir} -o {png}",
              "environment": environment(),
              "rows": [{"id": r["case"].id, "ours_hd_unit": r["ours_hd"], "best_baseline": r["baseline"],
                        "best_baseline_hd_unit": r["baseline_hd"]} for r in rows]}
    path = Path(res_dir) / f"pictures_{dataset}.json"
    _atomic_write(path, json.dumps(record, indent=1) + "\n")
    return path


# ---------------------------------------------------------------- the page


def _load(res_dir: Path, name: str) -> dict | None:
    p = res_dir / name
    return json.loads(p.read_text()) if p.is_file() else None


def paper_table2_markdown() -> str:
    lines = ["| method | SfM #V | #F | #P | R_s | HD | LFD | sparse #V | #F | #P | R_s | HD | LFD |",
             "|---|" + "---|" * 12]
    for name, sfm, sp in PAPER_TABLE2:
        cell = lambda t: [f"{t[0]}", f"{t[1]}", f"{t[2]}", f"{100 * t[3]:.0f}%", f"{t[4]:.4f}", f"{t[5]}"]
        lines.append(f"| {name} | " + " | ".join(cell(sfm) + cell(sp)) + " |")
    return "\n".join(lines)


def comparison_markdown(quality: dict) -> str:
    """Our Den Haag rows (all buildings) beside the paper's sparse-sampling rows, on HD²."""
    from arcpro_geo.bench.report import fmt

    lines = ["| method | source | #V | #F | #P | R_s | HD (linear, unit) | HD² (unit) | paper HD |", "|---|---|---|---|---|---|---|---|---|"]
    for r in quality["rows"]:
        if r["group"] != "all":
            continue
        lines.append(f"| {r['method']} | ours, {quality['dataset']['name']} | {fmt(r['n_vertices'], '.0f')} | "
                     f"{fmt(r['n_faces'], '.0f')} | {fmt(r['n_planes'], '.0f')} | {fmt(r['success_rate'], '%')} | "
                     f"{fmt(r['hd_unit'], '.4f')} | {fmt(r['hd_sq_unit'], '.4f')} | |")
    for name, _, sp in PAPER_TABLE2:
        lines.append(f"| {name} | paper, sparse sampling | {sp[0]} | {sp[1]} | {sp[2]} | {100 * sp[3]:.0f}% | | | {sp[4]:.4f} |")
    return "\n".join(lines)


def ngon_markdown(q4: dict | None, q6: dict | None) -> str:
    from arcpro_geo.bench.report import fmt

    lines = ["| source | 4-gon #n | 4-gon HD (linear) | 4-gon HD² | 6-gon #n | 6-gon HD (linear) | 6-gon HD² |",
             "|---|---|---|---|---|---|---|"]
    methods = [r["method"] for r in (q4 or q6 or {"rows": []})["rows"] if r["group"] == "all"]
    for m in methods:
        cells = []
        for q in (q4, q6):
            r = next((r for r in (q or {"rows": []})["rows"] if r["method"] == m and r["group"] == "all"), None)
            cells += ([fmt(r.get("root_vertices"), ".2f"), fmt(r["hd_unit"], ".4f"), fmt(r["hd_sq_unit"], ".4f")]
                      if r else ["–"] * 3)
        lines.append(f"| ours: {m} | " + " | ".join(cells) + " |")
    for mix, a, b in PAPER_TABLE3:
        lines.append(f"| paper, trained {mix} | {a[0]} | | {a[1]} | {b[0]} | | {b[1]} |")
    return "\n".join(lines)


HD_DISCUSSION = """\
**Linear HD and HD².** The paper does not define its HD precisely. Its numbers look like *squared*
unit-cube distances: programs are quantised into 0.02-wide bins, so a linear maximum distance can
hardly fall below about 0.01-0.02 in the unit cube, yet the paper reports 0.0085-0.0091 on clean
synthetic n-gon buildings (supplement Table 3) and 0.0154-0.0219 on real data. We report both
the linear symmetric Hausdorff distance (`HD (unit)`, the max of the two one-sided maxima,
divided by the input's unit-cube scale) and its square (`HD²`), and compare with the paper on
HD². The paper's test sets (UAV SfM clouds; UrbanBIS meshes) are not available; ours are Den Haag
LOD2 references sampled with the same sparse protocol, so the comparison is of magnitudes."""


SUMMARY_METRIC = {"ahn3": ("fit_rmse_m", "fit RMSE (m)", ".2f")}


def summary_markdown(q: dict, delft: dict | None, prior: dict | None = None) -> str:
    """Every dataset, every method: the mean (HD in the unit cube, or the fit RMSE where there is no
    reference) with R_s beside it; the best mean of a row in bold."""
    from arcpro_geo.bench.report import fmt

    methods = [m for m in ALL_METHODS if any(r and m in r["methods"] for r in q.values())]
    lines = ["| data set | n | measure (mean) | " + " | ".join(methods) + " |", "|---|---|---|" + "---|" * len(methods)]
    for name, _ in QUALITY_RUNS:
        r = q.get(name)
        if not r:
            continue
        key, label, spec = SUMMARY_METRIC.get(name, ("hd_unit", "HD (unit)", ".4f"))
        rows = {x["method"]: x for x in r["rows"] if x["group"] == "all"}
        best = min((x[key] for x in rows.values() if x[key] is not None), default=None)
        cells = []
        for m in methods:
            x = rows.get(m)
            if x is None:
                cells.append("not run" if m not in r.get("skipped_methods", {}) else "n/a")
                continue
            v = fmt(x[key], spec)
            cells.append(f"{'**' + v + '**' if x[key] == best else v} ({fmt(x['success_rate'], '%')})")
        n = len({x["id"] for x in r["records"]})
        lines.append(f"| {name} | {n} | {label} | " + " | ".join(cells) + " |")
    if delft:
        sm = delft["summary"]
        raw = next((r for r in (prior or {}).get("rows", []) if r["data"] == "delft" and r["prior"]), None)
        ours = f"{sm['ours_rmse_m']['mean']:.2f} (run output)" + (
            f"; programs alone {raw['mean_fit_rmse_m']:.2f}" if raw else "")
        cell = {"arcpro": ours, "footprint-lod1": (f"{sm['footprint_lod1_rmse_m']['mean']:.2f}"
                                                   if "footprint_lod1_rmse_m" in sm else "–")}
        lines.append(f"| delft (`arcpro run`: the better of program, fitted roof and footprint LOD1 per building; "
                     f"3dfier's own LOD1: {sm['lod1_rmse_m']['mean']:.2f}) | {sm['buildings']} | fit RMSE (m) | "
                     + " | ".join(cell.get(m, "–") for m in methods) + " |")
    return "\n".join(lines)


def commands_markdown(res: Path) -> str:
    lines = ["| result file | command | seed / n | checkpoint | arcpro-geo, torch |", "|---|---|---|---|---|"]
    for p in sorted(res.glob("*.json")):
        d = json.loads(p.read_text())
        cmd = d.get("command") or (d.get("settings") or {}).get("command") or (d.get("provenance") or {}).get("command")
        model = d.get("model") or (d.get("provenance") or {}).get("model") or {}
        env = d.get("environment") or (d.get("provenance") or {}).get("environment") or {}
        ver = env.get("versions") or {}
        if d.get("kind") == "quality":
            sn = f"{d['settings']['seed']} / {len({r['id'] for r in d['records']})}"
        elif d.get("kind") == "sweep":
            sn = f"{','.join(map(str, d['seeds']))} / {d['n_buildings']} per seed"
        else:
            sn = "–"
        sha = model.get("sha256", "")[:12] if isinstance(model, dict) else ""
        lines.append(f"| `{p.name}` | `{cmd}` | {sn} | {sha or '–'} | {ver.get('arcpro-geo', '?')}, {ver.get('torch', '?')} |")
    return "\n".join(lines)


def write_page(out_docs: str | Path, results: str | Path | None = None) -> Path:
    """``<out_docs>/benchmarks.md`` from the result files in ``results`` (default ``<out_docs>/bench``)."""
    from arcpro_geo.bench.report import describe_model_line, quality_markdown
    from arcpro_geo.bench.speed import speed_markdown
    from arcpro_geo.bench.sweeps import SWEEPS, sweep_markdown

    out = Path(out_docs)
    res = Path(results) if results is not None else out / "bench"
    q = {name: _load(res, f"quality_{name}.json") for name, _ in QUALITY_RUNS}
    delft = _load(res, "delft_vs_3dfier.json")
    parts = ["# Benchmarks", "",
             "This page is `arcpro bench report --out docs --page-only`: it is rendered, exactly, from the "
             "result files in `docs/bench/*.json` (a test regenerates it and compares). Every result file "
             "records the command that produced it, its settings (seed, sample size), the checkpoint's "
             "sha256 and the package versions; the last section lists them. `arcpro bench report --out docs` "
             "reruns all of them with the sizes of `ReportPlan` (the ones below) and rewrites the page. "
             "Nothing is copied except the paper's rows, which are marked as such.", ""]
    model = next((r["model"] for r in q.values() if r and r.get("model")), None)
    if model:
        parts += ["**Checkpoint:** " + describe_model_line(model) + ".", ""]
    parts += ["## Every data set, every method", "",
              "Mean over the successful buildings, success rate R_s in brackets (a failure is a building "
              "without a solid); the best mean of each row in bold. HD in the unit cube (lower is better); "
              "AHN3 and Delft have no reference mesh, so their measure is the fit RMSE of the building's own "
              "points to the surface (m). `n/a`: the method needs footprints and the data set has none.", "",
              summary_markdown(q, delft, _load(res, "footprint_prior.json")), "",
              "## Methods", "",
              "`arcpro`: greedy grammar-masked decoding; `arcpro-bestk`: best-of-K (K = 8 beams, each "
              "compiled and scored by its two-sided fit to the input points); `arcpro-refine`: best-of-K "
              "plus continuous refinement of heights and vertices. Baselines (docs/metrics.md), on the same "
              "points and ground height: `obb` (upright oriented box), `hull-extrusion` (the points' convex "
              "hull extruded to the 90th height percentile: no footprint), `footprint-lod1` (what 3dfier does: "
              "the footprint polygon extruded from the ground to the 70th percentile of its points' heights; "
              "Den Haag and Rotterdam take the footprint from the reference's ground surfaces, so it is only "
              "run there), `ransac` (plane detection and assembly). Only `footprint-lod1` is given a "
              "footprint. A method that cannot run is listed as skipped, never reported under another name.", "",
              "## Den Haag and the paper's Table 2", "", HD_DISCUSSION, ""]
    if q["denhaag"]:
        parts += [comparison_markdown(q["denhaag"]), ""]
    parts += ["The paper's Table 2 in full (Q. Huang, R. Zhang, K. Liu, M. Gong, H. Zhang, H. Huang, *ArcPro: Architectural Programs for Structured 3D Abstraction of Sparse Points*, CVPR 2025, Table 2; their LFD is on the "
              "original LightField scale, ours is not comparable in absolute value, see docs/metrics.md):", "",
              paper_table2_markdown(), ""]
    parts += ["## Quality tables", "",
              "Sample sizes are those of the result files (the n column). The held-out synthetic set has "
              "200 buildings here; earlier versions of this page used 500 (the ranking of the methods was "
              "the same), reduced to keep a full rerun within a shared 2-core machine's budget.", ""]
    for name, _ in QUALITY_RUNS:
        if q[name]:
            parts += [quality_markdown(q[name]), ""]
            if q[name].get("skipped_methods"):
                parts += ["Skipped: " + "; ".join(f"{k}: {v}" for k, v in q[name]["skipped_methods"].items()), ""]
    parts += ["## Synthetic 4-gon / 6-gon (supplement Table 3)", "",
              "Single-layer buildings whose footprint has exactly 4 or 6 vertices; #n is the predicted "
              "root-contour vertex count (for the extrusion baselines, the vertices of their outline). "
              "Our model was trained on the general synthetic mix, not on the paper's three 4-gon:6-gon mixes.", "",
              ngon_markdown(q["synthetic-4gon"], q["synthetic-6gon"]), ""]
    speed = _load(res, "speed.json")
    if speed:
        parts += ["## Speed", "", speed_markdown(speed), "",
                  "Target of the shipped model: >= 30 buildings/s end-to-end prediction on 2 CPU cores "
                  "(the paper: ~29 buildings/s on an RTX 4090).", ""]
    parts += ["## Robustness sweeps (the paper's Figure 6 analysis)", "",
              "HD normalised by the *reference's* unit-cube scale (normalising by the corrupted input's "
              "extent would let incompleteness inflate the distance by itself); each value is run on "
              "several independent sets of held-out buildings (seeds): mean ± standard deviation across "
              "the seeds, error bars in the plots.", ""]
    for name in SWEEPS:
        sw = _load(res, f"sweep_{name}.json")
        if sw:
            parts += [f"### HD vs {name}", "",
                      f"{sw['n_buildings']} buildings per seed, seeds {', '.join(map(str, sw['seeds']))}.", "",
                      f"![HD vs {name}](images/bench_sweep_{name}.png)", "", sweep_markdown(sw), ""]
    pics = [(ds, _load(res, f"pictures_{ds}.json")) for ds in PICTURE_DATASETS]
    if any(p for _, p in pics):
        parts += ["## Pictures", ""]
    for ds, pic in pics:
        if pic:
            parts += [f"{ds}: input points / our mesh / reference / best baseline (by HD on that building).", "",
                      f"![{ds} grid]({pic['image']})", ""]
    parts += ["## How each result was produced", "",
              "Run from the repository root; `--out docs/bench` for the `arcpro bench` commands.", "",
              commands_markdown(res), ""]
    page = out / "benchmarks.md"
    out.mkdir(parents=True, exist_ok=True)
    page.write_text("\n".join(parts))
    return page
