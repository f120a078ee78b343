"""The paper's Figure 6 analysis: HD against point count, incompleteness and noise.

Each sweep fixes one augmentation parameter of the held-out synthetic set (the others keep the
paper's random ranges) and measures every method on the same buildings at every value: linear HD
and HD² in the unit cube (mean over successful buildings) and R_s. The buildings' programs are the
same at every value of a sweep (the seeds are), only their point clouds change.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

from arcpro_geo.bench.cases import load_cases
from arcpro_geo.bench.quality import QualitySettings, run_quality

#: name -> (SynthConfig field, values, x-axis label, value -> override)
SWEEPS: dict[str, tuple[str, tuple[float, ...], str, Callable]] = {
    "points": ("n_points", (200, 500, 1000, 1500, 2000), "number of input points",
               lambda v: (int(v), int(v))),
    "incompleteness": ("incomplete_ratio", (0.0, 0.1, 0.3, 0.5, 0.7), "incompleteness ratio (share dropped)",
                       lambda v: (float(v), float(v))),
    "noise": ("noise_scale", (0.0, 0.01, 0.02, 0.04, 0.08), "noise scale (fraction of the extent)",
              lambda v: float(v)),
}


@dataclass(frozen=True)
class SweepResult:
    name: str
    label: str
    values: tuple[float, ...]
    methods: tuple[str, ...]
    n_buildings: int
    points: tuple[dict, ...]   # one per (value, method): hd_unit, hd_sq_unit, success_rate, n

    def to_json(self) -> dict:
        return {"kind": "sweep", "name": self.name, "label": self.label, "values": list(self.values),
                "methods": list(self.methods), "n_buildings": self.n_buildings, "points": list(self.points)}


def run_sweep(name: str, methods: Sequence[str], predictor=None, n_buildings: int = 50,
              values: Sequence[float] | None = None, settings: QualitySettings = QualitySettings(lfd_limit=0),
              log: Callable[[str], None] | None = None) -> SweepResult:
    if name not in SWEEPS:
        raise ValueError(f"unknown sweep {name!r}; known: {', '.join(SWEEPS)}")
    field, default_values, label, as_override = SWEEPS[name]
    values = tuple(values) if values is not None else default_values
    settings = QualitySettings(**{**settings.__dict__, "lfd_limit": 0})
    out = []
    for v in values:
        cases, spec = load_cases("synthetic", limit=n_buildings, seed=settings.seed,
                                 synth_overrides={field: as_override(v)})
        res = run_quality("synthetic", methods, predictor, None, settings=settings, cases=cases, spec=spec)
        for row in res.rows:
            if row["group"] == "all":
                out.append({"value": v, "method": row["method"], "n": row["n"], "success_rate": row["success_rate"],
                            "hd_unit": row["hd_unit"], "hd_unit_median": row["hd_unit_median"],
                            "hd_sq_unit": row["hd_sq_unit"]})
        if log:
            log(f"  {name} = {v}: " + ", ".join(f"{r['method']} {r['hd_unit']:.4f}" for r in out[-len(res.rows):]
                                                  if r["hd_unit"] is not None))
    ran = tuple(dict.fromkeys(p["method"] for p in out))
    return SweepResult(name, label, values, ran, n_buildings, tuple(out))


def plot_sweep(result, path: str | Path) -> Path:
    """Two panels (linear HD, HD²) of mean unit-cube distance against the swept value."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = result if isinstance(result, dict) else result.to_json()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, key, title in ((axes[0], "hd_unit", "Hausdorff distance (linear, unit cube)"),
                           (axes[1], "hd_sq_unit", "HD² (unit cube)")):
        for m in d["methods"]:
            pts = [(p["value"], p[key]) for p in d["points"] if p["method"] == m and p[key] is not None]
            if pts:
                ax.plot(*zip(*pts), marker="o", label=m)
        ax.set_xlabel(d["label"])
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"HD vs {d['name']} ({d['n_buildings']} held-out synthetic buildings per value)")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_sweep(result, out_dir: str | Path, image_dir: str | Path | None = None) -> dict[str, Path]:
    from arcpro_geo.bench.report import _atomic_write

    d = result if isinstance(result, dict) else result.to_json()
    out = Path(out_dir)
    paths = {"json": out / f"sweep_{d['name']}.json"}
    _atomic_write(paths["json"], json.dumps(d, indent=1) + "\n")
    paths["png"] = plot_sweep(d, Path(image_dir or out) / f"bench_sweep_{d['name']}.png")
    return paths


def sweep_markdown(result) -> str:
    d = result if isinstance(result, dict) else result.to_json()
    methods = d["methods"]
    lines = [f"| {d['label']} | " + " | ".join(f"{m} HD / HD² / R_s" for m in methods) + " |",
             "|---|" + "---|" * len(methods)]
    for v in d["values"]:
        cells = []
        for m in methods:
            p = next((p for p in d["points"] if p["value"] == v and p["method"] == m), None)
            if p is None or p["hd_unit"] is None:
                cells.append("–")
            else:
                cells.append(f"{p['hd_unit']:.4f} / {p['hd_sq_unit']:.4f} / {100 * p['success_rate']:.0f}%")
        lines.append(f"| {v:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
