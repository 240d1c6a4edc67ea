"""Accuracy measures shared by the estimators, masking, plots and benchmarks (a low layer:
it imports nothing of the package)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

F64 = npt.NDArray[np.float64]


def pearson(a: F64, b: F64) -> float:
    """Pearson correlation; NaN when either side is constant or has fewer than two values."""
    if a.size < 2 or np.std(a) == 0 or np.std(b) == 0:
        return float("nan")
    return float(np.corrcoef(a, b)[0, 1])


def mse(predicted: F64, truth: F64) -> float:
    """Mean squared error (NaN for no values)."""
    if predicted.size == 0:
        return float("nan")
    return float(np.mean((np.asarray(predicted) - np.asarray(truth)) ** 2))
