"""Cyclic neighbours of a ring's rows: the values of ``np.roll(a, -1, axis=0)`` and
``np.roll(a, 1, axis=0)``, about ten times cheaper on the few vertices of a building's contour
(the roof fit and the compiler take them thousands of times per building)."""
from __future__ import annotations

import numpy as np


def next_rows(a: np.ndarray) -> np.ndarray:
    """``a`` shifted so that row i holds row i + 1 (cyclic)."""
    return np.concatenate([a[1:], a[:1]])


def prev_rows(a: np.ndarray) -> np.ndarray:
    """``a`` shifted so that row i holds row i - 1 (cyclic)."""
    return np.concatenate([a[-1:], a[:-1]])
