"""Filtering city files in place of records: read each building's program back from the file's
own attributes, evaluate the expression, and write the same format with only the matches
(``arcpro filter``). Formats: CityJSON, CityJSONSeq, USD stages, CityGML, GeoPackage/GeoParquet.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

from .filter import Expression, Subject, compile_filter
from .read_cityjson import program_from_attributes

FILTERABLE = ("cityjson", "cityjsonseq", "usd", "citygml", "gpkg", "parquet")


def detect_format(path) -> str:
    """The format of ``path`` from its name (``.city.json``, ``.city.jsonl``, ``.usda``, ...)."""
    name = str(path).lower()
    for suffix, fmt in ((".jsonl", "cityjsonseq"), (".json", "cityjson"), (".usda", "usd"), (".usdc", "usd"),
                        (".usd", "usd"), (".gml", "citygml"), (".gpkg", "gpkg"), (".parquet", "parquet")):
        if name.endswith(suffix):
            return fmt
    raise ValueError(f"{path}: cannot tell the format from the name; expected one of .city.json, .city.jsonl, "
                     ".usda/.usdc/.usd, .gml, .gpkg, .parquet")


def _clean(v):
    if isinstance(v, float) and math.isnan(v):
        return None
    return v


def _subject(bid: str, attrs: dict) -> Subject:
    values = {"id": bid}
    for key, names in (("verdict", ("verdict",)), ("reason", ("reason",)), ("source", ("source",)),
                       ("fit_rmse", ("fit_rmse", "fitRmse")),
                       ("fit_p90", ("fit_p90", "fitP90")), ("model_id", ("model_id", "modelId")), ("tile", ("tile",))):
        for n in names:
            if _clean(attrs.get(n)) is not None:
                values[key] = _clean(attrs[n])
                break
    prog_attrs = {"program_json": _clean(attrs.get("program_json", attrs.get("programJson"))),
                  "program": _clean(attrs.get("program"))}
    return Subject(program_from_attributes(prog_attrs), values)


def file_subjects(path, fmt: str | None = None) -> list[tuple[str, Subject]]:
    """``(id, Subject)`` for every building of the file, in file order."""
    fmt = fmt or detect_format(path)
    if fmt in ("cityjson", "cityjsonseq"):
        from .read_cityjson import load_documents

        _, feats = load_documents(path)
        return [(oid, _subject(oid, obj.get("attributes", {}))) for f in feats
                for oid, obj in f["CityObjects"].items() if obj.get("type") == "Building"]
    if fmt == "usd":
        from .read_usd import read_usd

        return [(b.id, _subject(b.id, b.attributes)) for b in read_usd(path, load=False)]
    if fmt == "citygml":
        from .citygml import read_citygml

        return [(b["id"], _subject(b["id"], b["attributes"])) for b in read_citygml(path)]
    if fmt in ("gpkg", "parquet"):
        from .index import read_index

        df = read_index(path)
        return [(str(row["id"]), _subject(str(row["id"]), row.to_dict())) for _, row in df.iterrows()]
    raise ValueError(f"cannot filter format {fmt!r}; filterable: {', '.join(FILTERABLE)}")


def matching_ids(path, predicate, fmt: str | None = None) -> list[str]:
    """Ids of the buildings in ``path`` for which ``predicate`` (an expression string, an
    ``Expression`` or a callable on ``Subject``) holds."""
    if isinstance(predicate, str):
        predicate = compile_filter(predicate)
    test = predicate.matches if isinstance(predicate, Expression) else predicate
    return [bid for bid, subj in file_subjects(path, fmt) if test(subj)]


def write_subset(src, dst, keep: set[str], fmt: str | None = None) -> Path:
    """Write ``dst`` in ``src``'s format with only the buildings whose id is in ``keep``."""
    fmt = fmt or detect_format(src)
    dst = Path(dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "cityjson":
        from .read_cityjson import subset_cityjson

        doc = json.loads(Path(src).read_text(encoding="utf-8"))
        dst.write_text(json.dumps(subset_cityjson(doc, keep), separators=(",", ":"), ensure_ascii=False), encoding="utf-8")
    elif fmt == "cityjsonseq":
        with open(src, encoding="utf-8") as f, open(dst, "w", encoding="utf-8") as out:
            for n, line in enumerate(f):
                if not line.strip():
                    continue
                if n == 0 or json.loads(line).get("id") in keep:
                    out.write(line if line.endswith("\n") else line + "\n")
    elif fmt == "usd":
        from .read_usd import subset_usd

        subset_usd(src, dst, keep)
    elif fmt == "citygml":
        _subset_citygml(src, dst, keep)
    elif fmt in ("gpkg", "parquet"):
        from .index import LAYER, read_index

        df = read_index(src)
        sub = df[df["id"].astype(str).isin(keep)]
        if fmt == "gpkg":
            dst.unlink(missing_ok=True)
            sub.to_file(dst, layer=LAYER, driver="GPKG", engine="pyogrio")
        else:
            sub.to_parquet(dst)
    else:
        raise ValueError(f"cannot filter format {fmt!r}; filterable: {', '.join(FILTERABLE)}")
    return dst


def _subset_citygml(src, dst, keep: set[str]) -> None:
    import xml.etree.ElementTree as ET

    from .citygml import _q

    tree = ET.parse(src)
    root = tree.getroot()
    for member in list(root.findall(_q("core:cityObjectMember"))):
        b = member.find(_q("bldg:Building"))
        if b is not None and b.find(_q("gml:name")).text not in keep:
            root.remove(member)
    tree.write(dst, encoding="utf-8", xml_declaration=True)


def filter_file(src, predicate, dst=None, fmt: str | None = None) -> list[str]:
    """Ids matching ``predicate`` in ``src``; with ``dst``, also write them in ``src``'s format."""
    ids = matching_ids(src, predicate, fmt)
    if dst is not None:
        write_subset(src, dst, set(ids), fmt)
    return ids
