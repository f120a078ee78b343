"""Files of synthetic samples: binary PLY point clouds and the per-sample bundle the CLI writes."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..dsl.jsonform import program_to_json
from ..dsl.text import format_program
from .sample import Sample


def write_ply_points(path, points: np.ndarray) -> Path:
    """Binary little-endian PLY with float32 ``x y z`` vertices (readable by open3d, CloudCompare,
    pyvista); written to a temporary name first so a killed run leaves no half file."""
    path = Path(path)
    pts = np.ascontiguousarray(points, dtype="<f4").reshape(-1, 3)
    header = ("ply\nformat binary_little_endian 1.0\ncomment arcpro-geo synthetic sample\n"
              f"element vertex {len(pts)}\nproperty float x\nproperty float y\nproperty float z\nend_header\n")
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(pts.tobytes())
    tmp.replace(path)
    return path


def read_ply_points(path) -> np.ndarray:
    """Read back what :func:`write_ply_points` wrote (float32 x y z only)."""
    data = Path(path).read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    if "format binary_little_endian 1.0" not in header:
        raise ValueError(f"{path}: not a binary little-endian PLY")
    n = next(int(line.split()[2]) for line in header if line.startswith("element vertex"))
    return np.frombuffer(data, dtype="<f4", count=3 * n, offset=end).reshape(n, 3).copy()


def _atomic_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)


def write_sample(sample: Sample, out_dir, stem: str, mesh: bool = True) -> dict:
    """Write ``stem.json`` (program, JSON form), ``stem.txt`` (text form), ``stem.ply`` (points)
    and, with ``mesh``, ``stem.obj`` (the compiled mesh). Returns the manifest record."""
    out = Path(out_dir)
    doc = program_to_json(sample.program)
    _atomic_text(out / f"{stem}.json", json.dumps(doc, indent=1) + "\n")
    _atomic_text(out / f"{stem}.txt", format_program(sample.program))
    write_ply_points(out / f"{stem}.ply", sample.points)
    record = {"stem": stem, "seed": sample.seed, "mode": sample.mode, "points": int(len(sample.points)),
              "layers": len(sample.program.layers), "mesh": None}
    if mesh:
        from ..compiler import compile_program, export_mesh

        export_mesh(compile_program(sample.program, id=stem), out / f"{stem}.obj")
        record["mesh"] = f"{stem}.obj"
    return record
