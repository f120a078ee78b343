"""How far the model's layer heights are from their points, layer by layer (where the model's
programs alone lose their mean to the footprint LOD1 on Delft).

    python benchmarks/model_heights.py -o docs/bench/delft_model_heights.json
    python benchmarks/model_heights.py --no-height-refit -o docs/bench/delft_model_heights_no_refit.json

Runs ``arcpro run`` on Delft (both LAZ files, the BGT footprints) with the shipped model (or
``--model``) and the model's programs alone (``--no-roof-fit --no-fit-vs-lod1 --fallback-rmse-m
1000``; with ``--no-height-refit`` the decoded heights, not refitted to the points), then, per predicted layer, takes the building points (class 6) inside the part of its
contour that no child layer covers and compares the layer's top with the points' median height
above the run's ground: a flat top is off by their difference (0.25 m of slack), a roofed layer's
top spans its eave ``h`` to its ridge ``h + rise`` and is off only where the median lies outside. Writes
the per-layer rows and a summary: the share of layers and of their area whose top lies more than
1 m below or above their points, split into root and child layers, and the buildings' fit RMSE
beside it.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

DATA = ("delft/ahn3_cropped_1.laz", "delft/ahn3_cropped_2.laz")


def layer_rows(programs: list[dict], xyz: np.ndarray, cls: np.ndarray) -> list[dict]:
    import shapely

    b6 = cls == 6
    X, Y, Z = xyz[b6, 0], xyz[b6, 1], xyz[b6, 2]
    tree_pts = shapely.points(X, Y)
    rows = []
    for rec in programs:
        prog = rec.get("program")
        if not prog or rec.get("source") != "model":
            continue
        g = float(prog["ground_z"])
        layers = prog["layers"]
        polys = {L["name"]: shapely.make_valid(shapely.Polygon(L["contour"])) for L in layers}
        tops = {}
        for L in layers:  # layers come parents first
            base = tops[L["parent"]] if L.get("parent") in tops else 0.0
            tops[L["name"]] = base + float(L["h"])
        for L in layers:
            own = polys[L["name"]]
            for c in layers:
                if c.get("parent") == L["name"]:
                    own = own.difference(polys[c["name"]])
            if own.is_empty or own.area < 0.5:
                continue
            bx = own.bounds
            near = np.flatnonzero((X >= bx[0]) & (X <= bx[2]) & (Y >= bx[1]) & (Y <= bx[3]))
            inside = near[shapely.contains(own, tree_pts[near])] if near.size else near
            if inside.size < 5:
                continue
            z = np.median(Z[inside]) - g
            roof = L.get("roof") or {}
            eave = tops[L["name"]]
            ridge = eave + float(roof.get("rise", 0.0))
            err = 0.0 if eave - 0.25 <= z <= ridge + 0.25 else (eave - z if z < eave else ridge - z)
            rows.append({"building": rec["id"], "layer": L["name"], "root": L.get("parent") is None,
                         "roof": roof.get("type", "flat"), "area_m2": round(float(own.area), 2),
                         "points": int(inside.size), "points_median_m": round(float(z), 3),
                         "eave_m": round(eave, 3), "ridge_m": round(ridge, 3), "top_error_m": round(float(err), 3),
                         "building_fit_rmse_m": rec.get("fit_rmse")})
    return rows


def summary(rows: list[dict]) -> dict:
    out = {}
    for name, sel in (("all", rows), ("root", [r for r in rows if r["root"]]),
                      ("child", [r for r in rows if not r["root"]])):
        if not sel:
            continue
        a = np.array([r["area_m2"] for r in sel])
        e = np.array([r["top_error_m"] for r in sel])
        out[name] = {"layers": len(sel), "area_m2": round(float(a.sum()), 1),
                     "below_1m_share": round(float(np.mean(e < -1)), 3),
                     "below_1m_area_share": round(float(a[e < -1].sum() / a.sum()), 3),
                     "above_1m_share": round(float(np.mean(e > 1)), 3),
                     "above_1m_area_share": round(float(a[e > 1].sum() / a.sum()), 3),
                     "error_median_m": round(float(np.median(e)), 3),
                     "area_weighted_abs_error_m": round(float((np.abs(e) * a).sum() / a.sum()), 3)}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=None, help="checkpoint (default: the shipped model)")
    ap.add_argument("--run-dir", type=Path, default=None, help="reuse this model-only run instead of running one")
    ap.add_argument("-o", "--out", type=Path, default=None)
    ap.add_argument("--no-height-refit", action="store_true",
                    help="the model's decoded heights (arcpro run --no-height-refit)")
    args = ap.parse_args()

    import laspy

    from arcpro_geo.bench.datasets import shared_data_root
    from arcpro_geo.bench.quality import environment
    from arcpro_geo.bench.report import describe_checkpoint
    from arcpro_geo.processing.cli import main as arcpro

    root = shared_data_root()
    tmp = None
    run = args.run_dir
    if run is None:
        tmp = Path(tempfile.mkdtemp(prefix="model-heights-"))
        run = tmp / "run"
        cmd = ["run", "--points", *(str(root / p) for p in DATA), "--footprints", str(root / "delft/bgt_pand.sqlite"),
               "--points-crs", "EPSG:28992", "--formats", "cityjson", "--no-roof-fit", "--no-fit-vs-lod1",
               "--fallback-rmse-m", "1000", "--out", str(run), "--quiet"]
        if args.model:
            cmd += ["--model", args.model]
        if args.no_height_refit:
            cmd += ["--no-height-refit"]
        code = arcpro(cmd)
        if code not in (0, 1):
            raise SystemExit(f"arcpro run failed with exit code {code}")
    programs = [json.loads(l) for l in (run / "programs.jsonl").read_text().splitlines() if l.strip()]
    las = [laspy.read(root / p) for p in DATA]
    xyz = np.concatenate([np.column_stack([l.x, l.y, l.z]) for l in las])
    cls = np.concatenate([np.asarray(l.classification) for l in las])
    rows = layer_rows(programs, xyz, cls)
    record = {"kind": "model_heights", "command": "python benchmarks/model_heights.py " + " ".join(sys.argv[1:]),
              "model": describe_checkpoint(args.model), "height_refit": not args.no_height_refit,
              "environment": environment(),
              "buildings": sum(1 for p in programs if p.get("source") == "model"),
              "summary": summary(rows), "layers": rows}
    if tmp is not None:
        shutil.rmtree(tmp, ignore_errors=True)
    text = json.dumps(record, indent=1) + "\n"
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    print(json.dumps(record["summary"], indent=1))


if __name__ == "__main__":
    main()
