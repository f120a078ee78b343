"""Writers of city files (CityJSON/CityJSONSeq, CityGML, USD, GeoPackage/GeoParquet index, OBJ/GLB)
and the program-attribute filter that reads them back.

Importing this package adds the ``ArcProProgramAPI`` USD schema folder to ``PXR_PLUGINPATH_NAME``
when pxr is not loaded yet, so that pxr's schema registry knows the schema from its first use
(``arcpro_geo.export.usd`` also registers it explicitly; that only helps before the registry is
built). Nothing heavy is imported here.
"""
from __future__ import annotations

import os
import sys

if "pxr" not in sys.modules:
    from arcpro_geo.resources import usd_schema_dir

    _schema = str(usd_schema_dir())
    _paths = [p for p in os.environ.get("PXR_PLUGINPATH_NAME", "").split(os.pathsep) if p]
    if _schema not in _paths:
        os.environ["PXR_PLUGINPATH_NAME"] = os.pathsep.join([_schema, *_paths])

from .records import BuildingRecord, CityMeta  # noqa: E402
from .write import FORMATS, write_outputs  # noqa: E402

__all__ = ["BuildingRecord", "CityMeta", "FORMATS", "write_outputs"]
