"""What a test needs from outside the repository: the shared real data and the real validators.

A user's fresh clone has no ``../shared``: such tests skip there, with a reason that starts with
:data:`NEEDS_PREFIX` and says what is missing. CI always has them, so ``.ci/run`` sets
``ARCPRO_REQUIRE_EXTERNAL=1`` and ``conftest.py`` turns exactly those skips into failures.

Use ``data = shared_data("delft")`` inside a test (or a fixture), or the markers
``needs_shared("delft")`` / ``needs_tool(path_or_name)`` on a test.

Where it lives: ``$ARCPRO_SHARED`` (the folder holding ``data/``, ``validators/``, ``notes/``;
default ``../shared`` beside the checkout) and ``$ARCPRO_SHARED_DATA`` (the data folder, the
variable the library's ``arcpro_geo.bench.datasets.shared_data_root`` reads; default
``$ARCPRO_SHARED/data``). ``conftest.py`` exports the resolved data folder as
``ARCPRO_SHARED_DATA``, so the library and these helpers always look at the same place:
``ARCPRO_SHARED=/nonexistent pytest`` is a run without shared data.
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

NEEDS_PREFIX = "needs external:"
REQUIRE_ENV = "ARCPRO_REQUIRE_EXTERNAL"
DATA_ENV = "ARCPRO_SHARED_DATA"
SHARED = Path(os.environ.get("ARCPRO_SHARED") or Path(__file__).resolve().parents[2] / "shared")
SHARED_DATA = Path(os.environ.get(DATA_ENV) or SHARED / "data")


def shared_path(rel: str) -> Path:
    """``SHARED_DATA/REL`` (or ``SHARED/REL`` for ``validators/...``, ``notes/...``), without checking."""
    if rel.startswith("data/"):
        return SHARED_DATA / rel[len("data/"):]
    if rel.startswith(("validators/", "notes/")):
        return SHARED / rel
    return SHARED_DATA / rel


def shared_data(rel: str) -> Path:
    """The shared file or folder, or a skip that names it."""
    p = shared_path(rel)
    if not p.exists():
        pytest.skip(f"{NEEDS_PREFIX} shared data {p} is absent (CI has it beside the clone)")
    return p


def needs_shared(rel: str):
    p = shared_path(rel)
    return pytest.mark.skipif(not p.exists(), reason=f"{NEEDS_PREFIX} shared data {p} is absent")


def needs_tool(name: str, why: str = ""):
    """Skip unless ``name`` is an executable path or on PATH."""
    found = (os.access(name, os.X_OK) if os.sep in name else shutil.which(name) is not None)
    return pytest.mark.skipif(not found, reason=f"{NEEDS_PREFIX} tool {name} not found {why}".rstrip())


def delft_tiles(*prefixes: str) -> list:
    """The tiles (RD New) of the Delft buildings whose ids start with ``prefixes``, one each."""
    from arcpro_geo.tiling import TilingOptions, TilingPlan

    laz = [shared_path("delft/ahn3_cropped_1.laz"), shared_path("delft/ahn3_cropped_2.laz")]
    plan = TilingPlan.prepare([str(p) for p in laz], str(shared_path("delft/bgt_pand.sqlite")),
                              TilingOptions(points_crs="EPSG:28992"))
    tiles = [t for t in plan.iter_building_tiles() if t.id.startswith(prefixes)]
    assert len(tiles) == len(prefixes), f"expected one Delft building for each of {prefixes}"
    return tiles
