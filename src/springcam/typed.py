"""Array type aliases used in docstrings and signatures."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


def frozen(array, dtype=None) -> np.ndarray:
    """Return a read-only copy of ``array`` (stage results are immutable)."""
    out = np.array(array, dtype=dtype, copy=True)
    out.flags.writeable = False
    return out
