"""Progress bars with ETA per stage (tqdm on stderr), silent with ``--quiet``."""
from __future__ import annotations

import sys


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


class Progress:
    def __init__(self, enabled: bool = True):
        self.enabled = enabled
        self._bars: list[_Bar] = []

    def bar(self, desc: str, total: int | None, unit: str = "it") -> _Bar:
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
