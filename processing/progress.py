"""Progress per stage on stderr: tqdm bars with ETA for people (``--progress bar``, the default),
one JSON object a line for programs that drive ``arcpro`` (``--progress json``: the QGIS plugin),
or nothing (``--progress none``, or ``--quiet`` with bars).

The JSON stream (:data:`JSON_EVENTS` names every event; each line is a complete object, flushed):

* ``{"event": "start", "run_dir": ..., "footprints": N, "recorded": K, "pending": M}``: the run
  knows its footprints; ``recorded`` were finished by an earlier, interrupted run (resume);
* ``{"event": "progress", "stage": "buildings"|"reading points", "done": D, "total": T}``: ``T`` is
  null while unknown; ``buildings`` counts the pending buildings recorded in the manifest so far;
* ``{"event": "interrupted", "recorded": K, "footprints": N}``: stopped by Ctrl-C/SIGTERM (resumable);
* ``{"event": "finished", "counts": {...}, "outputs": {...}, "report": PATH}``: the run is complete.

Other stderr lines (warnings, errors) are plain text; a reader keeps the lines that parse as JSON
objects with an ``event`` key.
"""
from __future__ import annotations

import json
import sys

PROGRESS_MODES = ("bar", "json", "none")
JSON_EVENTS = ("start", "progress", "interrupted", "finished")


def emit_json(event: str, stream=None, **fields) -> None:
    """Write one JSON progress event as a line on stderr (flushed: the reader acts on it at once)."""
    assert event in JSON_EVENTS, event
    stream = stream or sys.stderr
    stream.write(json.dumps({"event": event, **fields}, default=str) + "\n")
    stream.flush()


class _Bar:
    def __init__(self, bar):
        self._bar = bar

    def update(self, n: int = 1) -> None:
        if self._bar is not None:
            self._bar.update(n)

    def absolute(self, done: int, total: int) -> None:
        """A ``(done, total)`` callback (the tiling stage's points progress)."""
        if self._bar is None:
            return
        if self._bar.total != total:
            self._bar.total = total
        self._bar.update(done - self._bar.n)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


class _JsonBar:
    """The bar's interface, writing ``progress`` events instead of drawing."""

    def __init__(self, stage: str, total: int | None):
        self.stage, self.total, self.n = stage, total, 0

    def _emit(self) -> None:
        emit_json("progress", stage=self.stage, done=self.n, total=self.total)

    def update(self, n: int = 1) -> None:
        self.n += n
        self._emit()

    def absolute(self, done: int, total: int) -> None:
        if (done, total) != (self.n, self.total):
            self.n, self.total = done, total
            self._emit()

    def close(self) -> None:
        pass


class Progress:
    """``mode``: ``bar``, ``json`` or ``none`` (:data:`PROGRESS_MODES`); ``enabled=False`` turns bars
    off (``--quiet``) but not a JSON stream, which a program asked for."""

    def __init__(self, enabled: bool = True, mode: str = "bar"):
        if mode not in PROGRESS_MODES:
            raise ValueError(f"progress mode must be one of {', '.join(PROGRESS_MODES)}, got {mode!r}")
        self.mode = "none" if mode == "bar" and not enabled else mode
        self.enabled = self.mode != "none"
        self._bars: list[_Bar] = []

    @property
    def json(self) -> bool:
        return self.mode == "json"

    def event(self, event: str, **fields) -> None:
        """A ``start``/``interrupted``/``finished`` event, written only in JSON mode."""
        if self.json:
            emit_json(event, **fields)

    def bar(self, desc: str, total: int | None, unit: str = "it"):
        if self.json:
            return _JsonBar(desc, total)
        if not self.enabled:
            return _Bar(None)
        from tqdm import tqdm

        b = _Bar(tqdm(total=total, desc=desc, unit=unit, unit_scale=unit == "pt", file=sys.stderr,
                      dynamic_ncols=True, leave=True))
        self._bars.append(b)
        return b

    def close(self) -> None:
        for b in self._bars:
            b.close()
        self._bars.clear()
