"""``arcpro program``: check, show, convert, compile and render program files.

A program file is the text form (``.txt``, one statement per line) or the JSON form (``.json``),
chosen by the extension; a run's ``programs.jsonl`` is read too, one building picked with
``--id ID``. Exit codes: 0 ok, 2 the program is invalid or cannot compile, or the id is not in
the file (the message says where), 3 a file is missing or cannot be read/written.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

_EPILOG = """examples:
  arcpro program check building.txt
  arcpro program show building.json
  arcpro program convert building.txt -o building.json
  arcpro program compile building.txt -o building.glb --snap 0.05
  arcpro program render building.txt -o building.png
  arcpro program show runs/delft/programs.jsonl --id 0503100000019695     (one building of a run)

FILE may be a run's programs.jsonl with --id ID choosing the building.
"""


def register(subparsers, summary: str) -> None:
    p = subparsers.add_parser(
        "program", help=summary, epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Work with architectural program files: SetGround(z) followed by a tree of "
        "CreateLayer prisms. FILE is the text form (.txt) or the JSON form (.json).",
    )
    sub = p.add_subparsers(dest="program_command", metavar="ACTION", required=True)

    c = sub.add_parser("check", help="validate a program and compile it with all post-conditions",
                       description="Parse FILE, check the program rules (parents, heights, simple "
                       "counter-clockwise contours, children inside parents, limits) and compile it, "
                       "checking that the mesh is watertight with the exact volume and footprint.")
    c.add_argument("file", type=Path, metavar="FILE")
    _add_id(c)
    c.add_argument("--no-compile", action="store_true", help="only check the program rules")
    c.set_defaults(func=_check)

    s = sub.add_parser("show", help="print the layer tree and the program attributes",
                       description="Print the layers as an indented tree (height, base and top z, "
                       "vertex count, area) followed by the attributes the filter can query.")
    s.add_argument("file", type=Path, metavar="FILE")
    _add_id(s)
    s.set_defaults(func=_show)

    v = sub.add_parser("convert", help="convert between the text and JSON forms",
                       description="Read IN and write OUT in the form given by OUT's extension "
                       "(.json: JSON form, .txt: canonical text form).")
    v.add_argument("file", type=Path, metavar="IN")
    v.add_argument("-o", "--output", type=Path, required=True, metavar="OUT")
    _add_id(v)
    v.set_defaults(func=_convert)

    m = sub.add_parser("compile", help="compile a program to a mesh (.obj, .ply, .glb)",
                       description="Compile FILE to one watertight mesh with merged planar faces. "
                       "PLY keeps double-precision vertices and per-face kind/layer; GLB and PLY carry "
                       "colours by surface kind.")
    m.add_argument("file", type=Path, metavar="FILE")
    m.add_argument("-o", "--output", type=Path, required=True, metavar="OUT", help="OUT.obj, OUT.ply or OUT.glb")
    m.add_argument("--id", default=None, help="building id used as the mesh name (default: FILE's stem); with a "
                   "programs.jsonl FILE, also the building to compile")
    _add_snap(m)
    m.set_defaults(func=_compile)

    r = sub.add_parser("render", help="render a program to a PNG picture (headless)",
                       description="Compile FILE and render it off-screen: walls, roofs and ground in "
                       "their colours, face outlines drawn, oblique view from the south-west.")
    r.add_argument("file", type=Path, metavar="FILE")
    r.add_argument("-o", "--output", type=Path, required=True, metavar="PNG")
    _add_id(r)
    r.add_argument("--size", type=int, nargs=2, default=(1200, 900), metavar=("W", "H"), help="picture size in pixels")
    _add_snap(r)
    r.set_defaults(func=_render)


def _add_snap(parser) -> None:
    parser.add_argument("--snap", type=float, default=0.0, metavar="DIST",
                        help="snap child vertices to parent vertices/edges within DIST (world units) first")


def _add_id(parser) -> None:
    parser.add_argument("--id", default=None, metavar="ID",
                        help="the building to read when FILE is a run's programs.jsonl")


def _from_jsonl(path: Path, building_id: str | None):
    """The program of building ``building_id`` in a run's ``programs.jsonl``."""
    import json

    from arcpro_geo.dsl import ProgramError, program_from_json
    from arcpro_geo.processing.cli import UsageError

    if building_id is None:
        raise UsageError(f"{path} is a run's programs.jsonl: choose the building with --id ID")
    with open(path, encoding="utf-8") as f:
        for n, line in enumerate(f, start=1):
            if not line.strip():
                continue
            try:
                doc = json.loads(line)
            except json.JSONDecodeError as e:
                raise ProgramError(f"not a JSON line ({e.msg})", f"{path}:{n}") from None
            if not isinstance(doc, dict) or str(doc.get("id")) != building_id:
                continue
            if doc.get("program") is None:
                raise ProgramError(f"building {building_id} has no program (verdict {doc.get('verdict')}, "
                                   f"reason {doc.get('reason')})", f"{path}:{n}")
            try:
                return program_from_json(doc["program"])
            except ProgramError as e:
                raise type(e)(e.message, f"{path}:{n}: {e.where}" if e.where else f"{path}:{n}") from None
    raise UsageError(f"{path}: no building with id {building_id!r}")


def _fail(message: str, code: int) -> int:
    print(f"arcpro program: error: {message}", file=sys.stderr)
    return code


def _load(args):
    """(program, None) or (None, exit code) after printing the located error."""
    from arcpro_geo.dsl import ProgramError, load_program
    from arcpro_geo.processing.cli import EXIT_CONFIG, EXIT_FATAL

    try:
        if args.file.suffix.lower() == ".jsonl":
            if not args.file.is_file():
                raise FileNotFoundError(f"program file not found: {args.file}")
            return _from_jsonl(args.file, getattr(args, "id", None)), None
        return load_program(args.file), None
    except FileNotFoundError as e:
        return None, _fail(str(e), EXIT_FATAL)
    except (OSError, UnicodeDecodeError) as e:
        return None, _fail(f"cannot read {args.file}: {e}", EXIT_FATAL)
    except RecursionError:
        return None, _fail(f"{args.file}: nested too deeply to be a program", EXIT_CONFIG)
    except ProgramError as e:
        return None, _fail(str(e), EXIT_CONFIG)


def _compiled(args):
    """(model, None) or (None, exit code)."""
    from arcpro_geo.compiler import CompileError, compile_program
    from arcpro_geo.processing.cli import EXIT_CONFIG, UsageError
    from arcpro_geo.refine import snap_program

    program, code = _load(args)
    if program is None:
        return None, code
    snap = getattr(args, "snap", 0.0)
    if not (math.isfinite(snap) and snap >= 0):
        raise UsageError(f"--snap must be a finite number >= 0, got {snap}")
    if snap > 0:
        program = snap_program(program, snap)
    try:
        return compile_program(program, id=getattr(args, "id", None) or args.file.stem), None
    except CompileError as e:
        return None, _fail(f"{args.file}: cannot compile: {e}", EXIT_CONFIG)


def _check(args) -> int:
    if args.no_compile:
        program, code = _load(args)
        if program is None:
            return code
        print(f"{args.file}: ok ({len(program.layers)} layers)")
        return 0
    model, code = _compiled(args)
    if model is None:
        return code
    print(f"{args.file}: ok ({len(model.program.layers)} layers, {model.n_planes} surfaces, "
          f"{model.n_faces} triangles, volume {model.volume:.6g})")
    return 0


def tree_lines(program) -> list[str]:
    """The layer tree, one line per layer, children indented under their parent."""
    base, top = program.base_z(), program.top_z()
    children = program.children_map()
    by_name = {l.name: l for l in program.layers}
    lines = [f"SetGround z={program.ground_z:g}"]

    def walk(name: str, depth: int) -> None:
        l = by_name[name]
        roof = ""
        if l.pitched:
            edge = f" on edge {l.roof.edge}" if l.roof.type in ("shed", "gable") else ""
            roof = f"  {l.roof.type} roof rising {l.roof.rise:g}{edge} to {top[name] + l.roof.rise:g}"
        lines.append(f"{'  ' * depth}{l.name}: h={l.h:g}  z {base[name]:g} -> {top[name]:g}  "
                     f"{len(l.contour)} vertices  area {abs(l.area):.6g}{roof}")
        for child in children.get(name, []):
            walk(child, depth + 1)

    for root in children[None]:
        walk(root, 1)
    return lines


def _show(args) -> int:
    from arcpro_geo.dsl import attributes

    program, code = _load(args)
    if program is None:
        return code
    print("\n".join(tree_lines(program)))
    print("attributes:")
    for key, value in attributes(program).items():
        fmt = lambda v: f"{v:g}" if isinstance(v, float) else "null" if v is None else str(v)
        shown = ", ".join(fmt(x) for x in value) if isinstance(value, (list, tuple)) else fmt(value)
        print(f"  {key}: {shown}")
    return 0


def _convert(args) -> int:
    from arcpro_geo.dsl import save_program
    from arcpro_geo.processing.cli import EXIT_FATAL, UsageError

    if args.output.suffix.lower() not in (".json", ".txt"):
        raise UsageError(f"output must end in .json or .txt, got {args.output.name!r}")
    program, code = _load(args)
    if program is None:
        return code
    try:
        save_program(program, args.output)
    except OSError as e:
        return _fail(f"cannot write {args.output}: {e}", EXIT_FATAL)
    return 0


def _compile(args) -> int:
    from arcpro_geo.compiler import export_mesh
    from arcpro_geo.compiler.io import MESH_SUFFIXES
    from arcpro_geo.processing.cli import EXIT_FATAL, UsageError

    if args.output.suffix.lower() not in MESH_SUFFIXES:
        raise UsageError(f"output must end in {', '.join(MESH_SUFFIXES)}, got {args.output.name!r}")
    model, code = _compiled(args)
    if model is None:
        return code
    try:
        export_mesh(model, args.output)
    except OSError as e:
        return _fail(f"cannot write {args.output}: {e}", EXIT_FATAL)
    print(f"{args.output}: {model.n_planes} surfaces, {model.n_faces} triangles, {model.n_vertices} vertices")
    return 0


def _render(args) -> int:
    from arcpro_geo.processing.extras import require

    require("render")
    from arcpro_geo.compiler import render_model
    from arcpro_geo.processing.cli import EXIT_FATAL, UsageError

    if args.output.suffix.lower() != ".png":
        raise UsageError(f"output must end in .png, got {args.output.name!r}")
    if min(args.size) < 16 or max(args.size) > 8192:
        raise UsageError(f"--size must be between 16 and 8192 pixels, got {args.size}")
    model, code = _compiled(args)
    if model is None:
        return code
    try:
        render_model(model, args.output, window_size=tuple(args.size))
    except OSError as e:
        return _fail(f"cannot write {args.output}: {e}", EXIT_FATAL)
    print(f"{args.output}: rendered")
    return 0
