"""Standardised feature matrix with columns grouped by factor."""

from __future__ import annotations

import math
import re
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from rewardprop.data.mapped import release_rows
from rewardprop.errors import DegenerateInputWarning, InputError
from rewardprop.factors import SOURCES, FactorSpec, Source

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]


@dataclass(frozen=True)
class FeatureLayout:
    """How raw columns map to the standardised, factor-grouped feature matrix.

    Attributes
    ----------
    sources, columns : the raw source and column of each feature, in factor order
    mean, scale : standardisation per feature (x - mean) / scale
    owner : factor index of each feature (non-decreasing: features of a factor are contiguous)
    factor_starts : start offset of each kept factor's block (for ``np.add.reduceat``)
    kept_factors : indices (into the spec) of factors that kept at least one column
    dropped_columns : names of the constant columns left out (see :func:`column_name`), in
        column order
    """

    sources: tuple[Source, ...]
    columns: I64
    mean: F64
    scale: F64
    owner: I64
    factor_starts: I64
    kept_factors: I64
    dropped_columns: tuple[str, ...]

    @property
    def n_features(self) -> int:
        return int(self.columns.shape[0])

    @property
    def n_factors(self) -> int:
        return int(self.kept_factors.shape[0])

    def transform(
        self,
        observations: np.ndarray,
        actions: np.ndarray,
        next_observations: np.ndarray | None,
        dtype: type[np.floating[Any]] = np.float64,
    ) -> np.ndarray:
        """The standardised feature matrix (n, n_features) in ``dtype``."""
        arrays = {"obs": observations, "act": actions, "next_obs": next_observations}
        n = observations.shape[0]
        out = np.empty((n, self.n_features), dtype=dtype)
        for src in SOURCES:
            sel = np.flatnonzero(np.asarray(self.sources) == src)
            if sel.size == 0:
                continue
            arr = arrays[src]
            if arr is None:
                raise InputError(
                    "next_observations",
                    "the factors use next observations but none were given",
                    "pass next_observations",
                )
            a, cols = np.asarray(arr), self.columns[sel]
            mean, scale = self.mean[sel], self.scale[sel]
            # in row blocks: the temporaries of one block only (100k pooled pixel rows would
            # need three more whole float64 copies at once), the same values
            step = max(1, TRANSFORM_BLOCK_BYTES // (8 * max(1, sel.size)))
            for lo in range(0, n, step):
                hi = min(n, lo + step)
                out[lo:hi, sel] = (a[lo:hi][:, cols] - mean) / scale
                # a memory-mapped input's pages leave the resident set once read (the page
                # cache keeps them): the features are all that is used until the write,
                # and 10M drawer-open transitions' are 3.4 GB
                release_rows(a, lo, hi)
        return out


#: bytes of float64 temporaries per row block of :meth:`FeatureLayout.transform`
TRANSFORM_BLOCK_BYTES = 64 << 20


_PIXEL_FACTOR = re.compile(r"frame\d+_[rgb]")


def column_name(factor: str, position: int, width: int) -> str:
    """A column by its factor: the factor's name for a one-column factor, the pixel's row and
    column for a frame's colour channel (the ``pixels`` preset), else its index in the
    factor."""
    if width == 1:
        return factor
    side = math.isqrt(width)
    if side * side == width and _PIXEL_FACTOR.fullmatch(factor):
        return f"{factor}[row {position // side}, col {position % side}]"
    return f"{factor}[{position}]"


def build_layout(
    spec: FactorSpec,
    observations: np.ndarray,
    actions: np.ndarray,
    next_observations: np.ndarray | None,
    constant_tol: float = 1e-9,
) -> FeatureLayout:
    """Standardisation statistics per factor column; constant columns are dropped with a warning.

    Next observations are standardised with the observation's statistics so that a state and the
    following state are on one scale.
    """
    spec.validate(observations.shape[1], actions.shape[1], next_observations is not None)
    stats: dict[Source, tuple[F64, F64]] = {}
    obs_mean, obs_std = _stats(observations)
    stats["obs"] = (obs_mean, obs_std)
    stats["next_obs"] = (obs_mean, obs_std)
    stats["act"] = _stats(actions)
    sources: list[Source] = []
    columns: list[int] = []
    owner: list[int] = []
    kept: list[int] = []
    dropped: list[str] = []
    for i, f in enumerate(spec.factors):
        mean, std = stats[f.source]
        n_before = len(columns)
        for j, c in enumerate(f.columns):
            # constant relative to the column's own magnitude: the same in any units
            if std[c] <= constant_tol * abs(mean[c]):
                dropped.append(column_name(f.name, j, len(f.columns)))
                continue
            sources.append(f.source)
            columns.append(c)
            owner.append(len(kept))
        if len(columns) > n_before:
            kept.append(i)
    if dropped:
        warnings.warn(
            f"{len(dropped)} constant column(s) dropped from the distances: "
            # in the order of the columns (the factors' order), not sorted as text
            f"{', '.join(list(dict.fromkeys(dropped))[:10])}"
            f"{' ...' if len(set(dropped)) > 10 else ''}",
            DegenerateInputWarning,
            stacklevel=3,
        )
    if not columns:
        raise InputError(
            "observations",
            "every factor column is constant, so no distance can be computed",
            "give columns that vary across transitions",
        )
    cols = np.asarray(columns, dtype=np.int64)
    src_arr = np.asarray(sources)
    mean = np.empty(len(cols))
    scale = np.empty(len(cols))
    for src in SOURCES:
        sel = src_arr == src
        if sel.any():
            m, s = stats[src]
            mean[sel] = m[cols[sel]]
            scale[sel] = s[cols[sel]]
    owner_arr = np.asarray(owner, dtype=np.int64)
    starts = np.flatnonzero(np.r_[True, np.diff(owner_arr) != 0]).astype(np.int64)
    return FeatureLayout(
        sources=tuple(sources),
        columns=cols,
        mean=mean,
        scale=scale,
        owner=owner_arr,
        factor_starts=starts,
        kept_factors=np.asarray(kept, dtype=np.int64),
        dropped_columns=tuple(dropped),
    )


#: rows per block of the standardisation statistics (bounds the temporary memory), fewer
#: for wide data so that a block's float64 temporaries stay within STATS_BLOCK_BYTES (100k
#: rows of 2,304 pooled pixel columns would otherwise make three 1.2 GB temporaries)
STATS_BLOCK = 65_536
STATS_BLOCK_BYTES = 256 << 20


def _stats(arr: np.ndarray) -> tuple[F64, F64]:
    """Mean and standard deviation per column, independent of each column's units.

    Each column is divided by its largest magnitude first, so values near the float limits
    (1e200 and up) neither overflow when squared nor lose their variation, and the result
    for ``c * x`` is ``c`` times the result for ``x``. Computed in row blocks (two passes),
    so a memory-mapped input is never copied whole.
    """
    a = np.asarray(arr)
    n, d = a.shape
    rows = max(1, min(STATS_BLOCK, STATS_BLOCK_BYTES // (8 * max(1, d))))
    blocks = [slice(i, min(n, i + rows)) for i in range(0, n, rows)]
    top = np.zeros(d)
    for sl in blocks:
        top = np.maximum(top, np.abs(a[sl]).max(axis=0))
        release_rows(a, sl.start, sl.stop)
    unit = np.where(top > 0, top, 1.0)
    total = np.zeros(d)
    for sl in blocks:
        total += (a[sl] / unit).sum(axis=0)
        release_rows(a, sl.start, sl.stop)
    mean_u = total / n
    sq = np.zeros(d)
    for sl in blocks:
        sq += (((a[sl] / unit) - mean_u) ** 2).sum(axis=0)
        release_rows(a, sl.start, sl.stop)
    std_u = np.sqrt(sq / n)
    return mean_u * unit, std_u * unit
