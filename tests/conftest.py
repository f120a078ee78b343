"""Test-session settings shared by every test module.

Numerical libraries run single-threaded in the tests: results are deterministic, and on a small
CI machine oversubscribed OpenMP threads (torch, open3d) would spin against each other.
"""
import os

for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import pytest

from needs import DATA_ENV, NEEDS_PREFIX, REQUIRE_ENV, SHARED_DATA

# the library (arcpro_geo.bench.datasets.shared_data_root) looks where tests/needs.py looks
os.environ[DATA_ENV] = str(SHARED_DATA)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """Under ``ARCPRO_REQUIRE_EXTERNAL=1`` (CI), a skip for missing shared data or validators fails."""
    outcome = yield
    rep = outcome.get_result()
    if rep.skipped and os.environ.get(REQUIRE_ENV) == "1":
        reason = str(rep.longrepr[2]) if isinstance(rep.longrepr, tuple) else str(rep.longrepr)
        if NEEDS_PREFIX in reason:
            rep.outcome = "failed"
            rep.longrepr = f"{reason} -- CI must have it ({REQUIRE_ENV}=1)"


# session fixtures for the real validators and clients (val3dity, schemas, glTF validator, Blender)
pytest_plugins = ["validators"]
