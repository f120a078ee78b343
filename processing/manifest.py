"""The run manifest: a SQLite file in the run directory listing finished buildings.

Each ``record`` is one committed transaction (WAL journal, synchronous=NORMAL), so after a crash or
``kill -9`` the manifest holds exactly the buildings whose results were recorded, never half a
row (a committed transaction is in the WAL file, i.e. with the operating system, before
``record`` returns; only a power cut or an OS crash can lose the last few, never the file's
consistency, and a resume recomputes what was lost; FULL's fsync per building cost 3.3 ms, NORMAL
0.2 ms); re-running the same command opens it again, skips ``is_done`` buildings and records the
rest. A building's compiled model (``BuildingResult.model``) is recorded with its result, in the
same transaction, as a compact mesh blob (``arcpro_geo.export.meshblob``, table ``meshes``): the
export streams the models back from here in footprint order instead of the run holding them all
in memory. Results are keyed by footprint id (recording an id twice keeps the latest, so a building
is never duplicated) and returned in footprint order. The manifest remembers the run's config
hash: reopening it with a different configuration is an error, since mixing results of two
configurations would make the output differ from an uninterrupted run.

Tests interrupt a run at an exact building with ``ARCPRO_FAULT`` (see :mod:`.faults`): the fault
fires in ``record`` right after the N-th commit of this process.
"""
from __future__ import annotations

import json
import os
import sqlite3
from typing import Iterable, Iterator

from .faults import fault_from_env
from .results import BuildingResult

MANIFEST_NAME = "manifest.sqlite"
SCHEMA_VERSION = 1


class ManifestMismatchError(Exception):
    """The run directory belongs to a run with another configuration (or schema)."""


class RunManifest:
    def __init__(self, conn: sqlite3.Connection, path: str, config_hash: str):
        self._conn = conn
        self.path = path
        self.config_hash = config_hash
        self._fault = None  # test hook: ARCPRO_FAULT=ACTION-after:N (set by open)
        self._recorded = 0

    @classmethod
    def open(cls, run_dir, config_hash: str, footprint_order: Iterable[str] | None = None) -> "RunManifest":
        """Open (or create) the manifest of ``run_dir`` for a run with ``config_hash``.

        ``footprint_order`` (ids in footprint-file order) is stored on first open and fixes the
        order of ``results()``; ids recorded that are not in it come after, in recording order.
        """
        fault = fault_from_env()
        os.makedirs(run_dir, exist_ok=True)
        path = os.path.join(os.fspath(run_dir), MANIFEST_NAME)
        conn = sqlite3.connect(path, isolation_level=None, timeout=30.0)
        conn.execute("PRAGMA journal_mode=WAL")
        conn.execute("PRAGMA synchronous=NORMAL")
        conn.executescript("""
            CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
            CREATE TABLE IF NOT EXISTS footprints (id TEXT PRIMARY KEY, position INTEGER NOT NULL);
            CREATE TABLE IF NOT EXISTS results (id TEXT PRIMARY KEY, seq INTEGER NOT NULL,
                                                status TEXT NOT NULL, result TEXT NOT NULL);
            CREATE TABLE IF NOT EXISTS meshes (id TEXT PRIMARY KEY, mesh BLOB NOT NULL);
        """)
        m = cls(conn, path, config_hash)
        m._fault = fault
        m._check_meta()
        if footprint_order is not None:
            m._store_order(list(footprint_order))
        return m

    def _check_meta(self) -> None:
        meta = dict(self._conn.execute("SELECT key, value FROM meta").fetchall())
        if not meta:
            with self._tx():
                self._conn.executemany("INSERT INTO meta VALUES (?, ?)",
                                       [("config_hash", self.config_hash), ("schema", str(SCHEMA_VERSION))])
            return
        if meta.get("schema") != str(SCHEMA_VERSION):
            raise ManifestMismatchError(f"{self.path}: manifest schema {meta.get('schema')} is not {SCHEMA_VERSION}")
        if meta.get("config_hash") != self.config_hash:
            raise ManifestMismatchError(
                f"{self.path}: this run directory was made with configuration {meta.get('config_hash')}, "
                f"not {self.config_hash}; use a new --out directory (or delete this one) to start over")

    def _store_order(self, ids: list[str]) -> None:
        have = self._conn.execute("SELECT COUNT(*) FROM footprints").fetchone()[0]
        if have:
            stored = [r[0] for r in self._conn.execute("SELECT id FROM footprints ORDER BY position")]
            if stored != ids:
                raise ManifestMismatchError(f"{self.path}: the footprints differ from those of the run being resumed")
            return
        with self._tx():
            self._conn.executemany("INSERT INTO footprints VALUES (?, ?)", [(i, k) for k, i in enumerate(ids)])

    def _tx(self):
        conn = self._conn

        class _T:
            def __enter__(self):
                conn.execute("BEGIN IMMEDIATE")

            def __exit__(self, et, ev, tb):
                conn.execute("COMMIT" if et is None else "ROLLBACK")
                return False

        return _T()

    def is_done(self, building_id: str) -> bool:
        return self._conn.execute("SELECT 1 FROM results WHERE id = ?", (building_id,)).fetchone() is not None

    def done_ids(self) -> set[str]:
        return {r[0] for r in self._conn.execute("SELECT id FROM results")}

    def record(self, result: BuildingResult | dict) -> None:
        """Durably record one building's result and, where it has one, its compiled model (atomic:
        all of it or nothing)."""
        if not isinstance(result, BuildingResult):
            result = BuildingResult.from_dict(result)
        blob = None
        if result.model is not None:
            from arcpro_geo.export.meshblob import encode_model

            blob = encode_model(result.model)
        with self._tx():
            seq = self._conn.execute("SELECT COALESCE(MAX(seq), -1) + 1 FROM results").fetchone()[0]
            self._conn.execute("INSERT OR REPLACE INTO results VALUES (?, ?, ?, ?)",
                               (result.id, seq, result.status, result.to_json()))
            if blob is not None:
                self._conn.execute("INSERT OR REPLACE INTO meshes VALUES (?, ?)", (result.id, blob))
            else:  # a re-recorded building without a model must not keep an older mesh
                self._conn.execute("DELETE FROM meshes WHERE id = ?", (result.id,))
        self._recorded += 1
        if self._fault is not None and self._recorded == self._fault.after:
            self._fault.trigger()

    def results(self) -> Iterator[BuildingResult]:
        """Recorded results in footprint order (then recording order for unknown ids)."""
        rows = self._conn.execute("""
            SELECT r.result FROM results r LEFT JOIN footprints f ON f.id = r.id
            ORDER BY f.position IS NULL, f.position, r.seq""")
        for (text,) in rows:
            yield BuildingResult.from_dict(json.loads(text))

    def mesh(self, building_id: str) -> bytes | None:
        """The stored mesh blob of ``building_id`` (None when the run recorded no model for it,
        e.g. a manifest written before meshes were stored: the export then compiles the program)."""
        return _stored_mesh(self._conn, building_id)

    def n_meshes(self) -> int:
        return self._conn.execute("SELECT COUNT(*) FROM meshes").fetchone()[0]

    def counts(self) -> dict[str, int]:
        return dict(self._conn.execute("SELECT status, COUNT(*) FROM results GROUP BY status").fetchall())

    def close(self) -> None:
        self._conn.close()

    def __enter__(self) -> "RunManifest":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_manifest(run_dir, config_hash: str, footprint_order: Iterable[str] | None = None) -> RunManifest:
    return RunManifest.open(run_dir, config_hash, footprint_order)


def _stored_mesh(conn: sqlite3.Connection, building_id: str) -> bytes | None:
    row = conn.execute("SELECT mesh FROM meshes WHERE id = ?", (building_id,)).fetchone()
    return None if row is None else row[0]


class StoredMeshes:
    """The meshes a finished run stored, read back by building id (a callable for
    ``export.run_dir.iter_run``'s ``models``), from a read-only connection to its manifest: what
    ``arcpro export`` writes instead of compiling every program again. The caller closes it."""

    def __init__(self, conn: sqlite3.Connection):
        self._conn = conn

    def __call__(self, building_id: str) -> bytes | None:
        return _stored_mesh(self._conn, building_id)

    def close(self) -> None:
        self._conn.close()


def stored_meshes(run_dir) -> StoredMeshes | None:
    """The stored meshes of the run in ``run_dir``, or None where it has no manifest or one without
    meshes (a run of an older version) or it cannot be read: the export then compiles the programs."""
    path = os.path.join(os.fspath(run_dir), MANIFEST_NAME)
    if not os.path.isfile(path):
        return None
    try:
        conn = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=30.0)
        if conn.execute("SELECT name FROM sqlite_master WHERE type = 'table' AND name = 'meshes'").fetchone() is None:
            conn.close()
            return None
    except sqlite3.Error:
        return None
    return StoredMeshes(conn)
