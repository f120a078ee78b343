"""Load a finished run directory into records: ``programs.jsonl`` (one line per footprint) and
``report.json`` (docs/formats.md, "Run directory"). Programs are compiled to models, so a
re-export needs no model and no point cloud; given the meshes the run stored in its manifest
(``models``, as ``arcpro run``'s own export and ``arcpro export`` pass them), nothing is compiled
again but a program whose stored mesh it no longer matches (``check_models``).
"""
from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np

from arcpro_geo.compiler import CompileError, compile_program
from arcpro_geo.dsl import ProgramError, program_from_json

from .records import VERDICTS, BuildingRecord, CityMeta

log = logging.getLogger(__name__)

PROGRAMS = "programs.jsonl"
REPORT = "report.json"


class RunDirError(ValueError):
    """The run directory is missing a file or has a malformed line (the message says where)."""


def _footprint(wkt: str | None, where: str):
    if not wkt:
        return None
    from shapely import wkt as shapely_wkt

    try:
        return shapely_wkt.loads(wkt)
    except Exception as e:  # shapely raises GEOSException subclasses of several kinds
        raise RunDirError(f"{where}: footprint_wkt is not valid WKT ({e})") from e


def record_from_line(doc: dict, where: str, compile_models: bool = True, compiled=None) -> BuildingRecord:
    """One ``programs.jsonl`` object -> a record (the program compiled when present, or
    ``compiled``: the model the run made of this very program, which compiling again would give)."""
    if not isinstance(doc, dict) or not isinstance(doc.get("id"), (str, int)):
        raise RunDirError(f"{where}: each line must be a JSON object with an 'id'")
    bid = str(doc["id"])
    verdict = doc.get("verdict", "ok")
    if verdict not in VERDICTS:
        raise RunDirError(f"{where}: verdict must be one of {VERDICTS}, got {verdict!r}")
    reason = doc.get("reason")
    program = model = None
    if doc.get("program") is not None:
        try:
            program = program_from_json(doc["program"])
        except ProgramError as e:
            raise RunDirError(f"{where}: building {bid}: program: {e}") from e
        if compile_models and compiled is not None:
            model = compiled
        elif compile_models:
            try:
                model = compile_program(program, bid)
            except CompileError as e:
                log.warning("building %s: program does not compile on re-export: %s", bid, e)
                verdict, reason = "failed", f"export_compile_error: {e}"
    num = {k: (float(doc[k]) if doc.get(k) is not None else None) for k in ("fit_rmse", "fit_p90")}
    return BuildingRecord(
        id=bid, footprint=_footprint(doc.get("footprint_wkt"), where), verdict=verdict, reason=reason,
        model=model, program=program, model_id=doc.get("model_id"), tile=doc.get("tile"),
        source=doc.get("source") if program is not None else None,
        footprint_attributes=doc.get("footprint_attributes") or None, **num,
    )


class RunRecords:
    """The records of a run directory as a stream: each iteration reads ``programs.jsonl`` again,
    one line at a time, in its (footprint) order, and yields one ``BuildingRecord``; nothing is
    kept between records, so writers can take several passes (a cheap one for the city's extent,
    then the writing one) at a memory cost of one building.

    ``models`` gives a building's compiled model of its program: a mapping or a callable of the
    building id returning a ``BuildingModel``, a stored mesh blob (:mod:`.meshblob`) or None;
    where it gives None the program is compiled (``compile_models``)."""

    def __init__(self, path: Path, compile_models: bool = True, models=None, check_models: bool = False):
        self.path = Path(path)
        self.compile_models = compile_models
        self._models = models
        self.check_models = check_models

    def _compiled(self, bid: str, program_json):
        if self._models is None or program_json is None or not self.compile_models:
            return None
        got = self._models(bid) if callable(self._models) else self._models.get(bid)
        if isinstance(got, (bytes, bytearray, memoryview)):
            from .meshblob import decode_model

            got = decode_model(bytes(got), bid, program_from_json(program_json))
        if got is not None and self.check_models and not _model_fits_program(got):
            return None  # the program was changed after the run stored its mesh: compile it
        return got

    def lines(self):
        """``(where, doc)`` of every non-empty line."""
        with open(self.path, encoding="utf-8") as f:
            for n, line in enumerate(f, start=1):
                if not line.strip():
                    continue
                where = f"{self.path}:{n}"
                try:
                    doc = json.loads(line)
                except json.JSONDecodeError as e:
                    raise RunDirError(f"{where}: not valid JSON ({e.msg}, column {e.colno})") from e
                yield where, doc

    def __iter__(self):
        for where, doc in self.lines():
            bid = str(doc.get("id")) if isinstance(doc, dict) else None
            compiled = self._compiled(bid, doc.get("program")) if bid is not None else None
            yield record_from_line(doc, where, self.compile_models, compiled)


def _model_fits_program(model) -> bool:
    """Whether a stored mesh is that of the record's program as far as its volume, top and ground
    area tell (about a tenth of a compile): a program edited in ``programs.jsonl`` after the run
    stored its mesh is compiled again rather than written with the old mesh."""
    from arcpro_geo.compiler.postcheck import expected_volume, footprint_area, ground_area, program_top

    program = model.program
    try:
        want_v, want_a = expected_volume(program), footprint_area(program)
    except Exception:  # a program the volume cannot be taken of: let the compiler judge it
        return False
    top = program_top(program)
    scale = max(float(np.ptp(model.vertices, axis=0).max()), 1.0)
    ground = ground_area(program, model.vertices, model.faces, model.face_kind, scale)
    return (abs(model.volume - want_v) <= 1e-6 * max(want_v, 1e-9) + 1e-9 * scale ** 3
            and abs(float(model.vertices[:, 2].max()) - top) <= 1e-6 * scale
            and abs(float(ground) - want_a) <= 1e-6 * max(want_a, 1e-9) + 1e-9 * scale ** 2)


def iter_run(run_dir, compile_models: bool = True, models=None,
             check_models: bool = False) -> tuple[RunRecords, CityMeta]:
    """:func:`load_run` as a stream: the records (a :class:`RunRecords`, read again at every
    iteration) and the city metadata of the run in ``run_dir``."""
    run_dir = Path(run_dir)
    path = run_dir / PROGRAMS
    if not path.is_file():
        raise RunDirError(f"{run_dir}: no {PROGRAMS}; is this a finished arcpro run directory?")
    report = {}
    if (run_dir / REPORT).is_file():
        try:
            report = json.loads((run_dir / REPORT).read_text(encoding="utf-8"))
        except json.JSONDecodeError as e:
            raise RunDirError(f"{run_dir / REPORT}: not valid JSON ({e})") from e
    records = RunRecords(path, compile_models, models, check_models)
    crs = report.get("crs")
    if not crs:  # the first line that names one (every line of a run does)
        crs = next((doc.get("crs") for _, doc in records.lines() if isinstance(doc, dict) and doc.get("crs")), None)
    model = report.get("model")
    model_id = report.get("model_id") or (model.get("id") or model.get("hash") if isinstance(model, dict) else None)
    meta = CityMeta(crs=crs, title=report.get("title", run_dir.name), model_id=model_id, source=str(run_dir))
    return records, meta


def load_run(run_dir, compile_models: bool = True, models=None) -> tuple[list[BuildingRecord], CityMeta]:
    """Records and city metadata of the finished run in ``run_dir``, as a list (see
    :func:`iter_run` for the stream the exports use); ``models`` maps building ids to the models
    the run compiled of their programs (or is a callable, see :class:`RunRecords`)."""
    records, meta = iter_run(run_dir, compile_models, models)
    return list(records), meta


def write_run_programs(records: list[BuildingRecord], meta: CityMeta, path) -> Path:
    """Write ``programs.jsonl`` in the run-directory format (what the run command writes; used by
    tests and by tools that produce programs outside ``arcpro run``)."""
    import shapely

    from arcpro_geo.dsl import program_to_json

    path = Path(path)
    lines = []
    for r in records:
        doc = {"id": r.id, "verdict": r.verdict, "reason": r.reason,
               "program": program_to_json(r.program) if r.program is not None else None,
               "fit_rmse": r.fit_rmse, "fit_p90": r.fit_p90, "model_id": r.model_id, "tile": r.tile,
               "source": r.source, "footprint_wkt": shapely.to_wkt(r.footprint, rounding_precision=-1) if r.footprint is not None else None, "crs": meta.crs}
        lines.append(json.dumps(doc, ensure_ascii=False))
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path
