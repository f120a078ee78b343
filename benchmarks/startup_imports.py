"""Start-up: what importing open3d costs a process, directly and through arcpro_geo.o3d.

    python benchmarks/startup_imports.py [--repeat 7] [-o docs/bench/startup_imports.json]

Each measurement is a fresh interpreter (``python -c``) timing its own import with
``time.perf_counter`` (the interpreter's own start is left out); the two ways alternate, so a
loaded machine slows both alike. Printed: the median of each and their ratio, and which of
plotly and dash each left imported.
"""
from __future__ import annotations

import argparse
import json
import platform
import statistics
import subprocess
import sys
from pathlib import Path

WAYS = {
    "import open3d": "import open3d",
    "arcpro_geo.o3d.open3d()": "from arcpro_geo.o3d import open3d; open3d()",
}
PROBE = ("import sys, time, json; t = time.perf_counter(); {code}; "
         "print(json.dumps([time.perf_counter() - t, 'plotly' in sys.modules, 'dash' in sys.modules]))")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("-o", "--out", type=Path, default=None)
    args = ap.parse_args()
    runs = {name: [] for name in WAYS}
    loaded = {}
    for _ in range(args.repeat):
        for name, code in WAYS.items():
            out = subprocess.run([sys.executable, "-c", PROBE.format(code=code)], check=True, capture_output=True,
                                 text=True).stdout
            seconds, plotly, dash = json.loads(out.strip().splitlines()[-1])
            runs[name].append(seconds)
            loaded[name] = {"plotly": plotly, "dash": dash}
    med = {name: statistics.median(v) for name, v in runs.items()}
    direct, ours = med["import open3d"], med["arcpro_geo.o3d.open3d()"]
    for name in WAYS:
        print(f"{name:26s} median {med[name]:6.3f} s over {args.repeat}   plotly/dash imported: "
              f"{loaded[name]['plotly']}/{loaded[name]['dash']}")
    print(f"ratio {ours / direct:.2f} (saves {direct - ours:.3f} s per process)")
    if args.out:
        from arcpro_geo.bench.quality import environment

        args.out.write_text(json.dumps({
            "command": " ".join(["python", "benchmarks/startup_imports.py", *sys.argv[1:]]),
            "python": platform.python_version(), "environment": environment(), "repeat": args.repeat,
            "seconds": runs, "median_s": med, "ratio": ours / direct, "saved_s": direct - ours, "loaded": loaded,
        }, indent=1) + "\n")


if __name__ == "__main__":
    main()
