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


def location_scale(values: F64) -> tuple[float, float]:
    """Mean and standard deviation for standardising targets (a spread of 0 counts as 1)."""
    mu, sd = float(np.mean(values)), float(np.std(values))
    return mu, (sd if sd > 0 else 1.0)
