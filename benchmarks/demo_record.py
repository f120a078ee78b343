"""``arcpro demo`` with its accuracy kept as a result file (the README's demo-city numbers).

    .venv/bin/python benchmarks/demo_record.py -o docs/bench/demo.json [-- extra arcpro demo flags]

Runs ``arcpro demo --out WORK --quiet`` (defaults: 60 footprints, seed 0, the shipped model, all
formats) and writes the verdict counts, reasons and repairs (``report.json``), the demo's own accuracy against the true programs
(``demo_accuracy.json``) and the command, checkpoint and package versions.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--out", type=Path, required=True)
    ap.add_argument("demo_args", nargs="*", help="extra arguments of arcpro demo (after --)")
    args = ap.parse_args()

    from arcpro_geo.bench.quality import environment
    from arcpro_geo.bench.report import describe_checkpoint
    from arcpro_geo.processing.cli import main as arcpro

    work = Path(tempfile.mkdtemp(prefix="demo-")) / "demo-run"
    code = arcpro(["demo", "--out", str(work), "--quiet", *args.demo_args])
    if code not in (0, 1):
        raise SystemExit(f"arcpro demo failed with exit code {code}")
    run = work / "run"  # arcpro demo writes the city to WORK/city and the run to WORK/run
    report = json.loads((run / "report.json").read_text())
    model = next((b for a, b in zip(args.demo_args, args.demo_args[1:]) if a == "--model"), None)
    record = {"kind": "demo", "command": "python benchmarks/demo_record.py " + " ".join(sys.argv[1:]),
              "arcpro_command": "arcpro demo " + " ".join(args.demo_args), "exit_code": code,
              "counts": report.get("counts"), "reasons": report.get("reasons"),
              "repairs": report.get("repairs"), "repaired_buildings": report.get("repaired_buildings"),
              "accuracy": json.loads((run / "demo_accuracy.json").read_text()),
              "model": describe_checkpoint(model), "environment": environment()}
    shutil.rmtree(work.parent, ignore_errors=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(record, indent=1) + "\n")
    print(json.dumps({k: record[k] for k in ("counts", "accuracy")}, indent=1))


if __name__ == "__main__":
    main()
