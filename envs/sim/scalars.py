"""0-d float64 arrays of the constants in the simulator's per-step arithmetic.

A numpy operation on the step's small arrays costs about 1 us, of which about 0.5 us goes to
converting a Python float operand; a 0-d float64 array operand skips that and gives the same
values (the Python float is converted to float64 either way). The step's hot paths use these
instead of literals.
"""

from __future__ import annotations

import numpy as np


def const(value: float) -> np.ndarray:
    """A read-only 0-d float64 array holding ``value``."""
    out = np.array(value, dtype=np.float64)
    out.flags.writeable = False
    return out


ZERO_INDEX = np.zeros((), dtype=np.int64)
ZERO_INDEX.flags.writeable = False
ZERO = const(0.0)
HALF = const(0.5)
ONE = const(1.0)
INF = const(np.inf)
