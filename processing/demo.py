"""The built-in default: synthesise a demo city, run the whole job on it, and score it.

Because the demo city's true programs are known (``truth.jsonl``), the demo reports its own
accuracy: the mean symmetric Hausdorff distance (metres, 2,000 surface samples per mesh) between
each predicted and true compiled building, and the layer-count accuracy (exact number of layers),
both over the buildings that got a program, plus the verdict counts.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

from .report import atomic_write_text

HD_SAMPLES = 2000


@dataclass(frozen=True)
class DemoAccuracy:
    n_scored: int
    mean_hausdorff_m: float | None
    layer_count_accuracy: float | None
    n_with_truth: int


def score_demo(run_dir, truth_path) -> DemoAccuracy:
    from arcpro_geo.compiler import CompileError, compile_program
    from arcpro_geo.dsl import program_from_json
    from arcpro_geo.metrics import hausdorff
    from arcpro_geo.synth.city import read_truth

    truth = {t.id: t.program for t in read_truth(truth_path)}
    hds, layers_ok = [], []
    lines = [json.loads(l) for l in (Path(run_dir) / "programs.jsonl").read_text().splitlines() if l.strip()]
    for line in lines:
        if line["program"] is None or line["id"] not in truth:
            continue
        pred = program_from_json(line["program"])
        try:
            a, b = compile_program(pred, line["id"]), compile_program(truth[line["id"]], line["id"])
        except CompileError:
            continue
        hds.append(hausdorff(a, b, samples=HD_SAMPLES))
        layers_ok.append(len(pred.layers) == len(truth[line["id"]].layers))
    n = len(hds)
    return DemoAccuracy(n, sum(hds) / n if n else None, sum(layers_ok) / n if n else None, len(truth))


def demo_text(acc: DemoAccuracy) -> str:
    if not acc.n_scored:
        return "demo accuracy: no building could be scored"
    return (f"demo accuracy over {acc.n_scored} of {acc.n_with_truth} buildings: mean Hausdorff distance "
            f"{acc.mean_hausdorff_m:.2f} m, layer-count accuracy {100 * acc.layer_count_accuracy:.0f} %")


def write_accuracy(run_dir, acc: DemoAccuracy) -> Path:
    return atomic_write_text(Path(run_dir) / "demo_accuracy.json", json.dumps(asdict(acc), indent=2) + "\n")
