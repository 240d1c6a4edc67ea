"""Pixel observations as graph features, computed in row blocks from a memory-mapped array.

``make-dataset --pixels S`` stores ``pixels`` as uint8 ``(Z, 9, S, S)`` (the last 3 RGB
frames, channels frame-major). Flattened as they are, 64 x 64 pixels are 36,864 columns:
100,000 transitions would be 14.7 GB as float32 and every k-NN distance costs 36,864
multiply-adds. :func:`pixel_features` averages each channel over ``pool x pool`` squares
instead (64 x 64 at pool 4: 16 x 16 per channel, 2,304 columns; the mean keeps what a
down-sampled image keeps), reading the input a block of rows at a time and handing those
rows' pages back to the OS after each block, so a memory-mapped input is never resident
whole and never copied. The channel structure survives, so the paper's per-channel factors
(``--factors pixels``) apply unchanged.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import numpy.typing as npt

from rewardprop.data.mapped import release_rows
from rewardprop.data.transitions import Transitions
from rewardprop.errors import InputError

F32 = npt.NDArray[np.float32]

#: ``infer``'s pooling of image arrays (64 x 64 becomes 16 x 16 per channel); chosen by
#: the measurement in ``bench/results/image_accuracy.md`` (pool 1 keeps every pixel)
DEFAULT_POOL = 4
#: input bytes per block of rows (bounds the float32 temporary of a block at 4x this)
BLOCK_BYTES = 64 << 20


def is_image_array(arr: Any) -> bool:
    """Whether an array looks like stacked images: ``(Z, C, H, W)`` of integers."""
    a = np.asarray(arr) if not hasattr(arr, "ndim") else arr
    return bool(a.ndim == 4 and np.dtype(a.dtype).kind in "ui")


def pooled_shape(shape: tuple[int, ...], pool: int) -> tuple[int, int, int]:
    """``(channels, rows, columns)`` of one transition's features after pooling."""
    _, c, h, w = shape
    return c, h // pool, w // pool


def _check_pool(pool: int, shape: tuple[int, ...], field: str) -> None:
    if isinstance(pool, bool) or not isinstance(pool, int | np.integer) or pool < 1:
        raise InputError("pixel_pool", f"is {pool!r}", "give a positive integer (1: no pooling)")
    _, _, h, w = shape
    if h % pool or w % pool:
        raise InputError(
            "pixel_pool",
            f"{pool} does not divide the {h} x {w} images of {field!r}",
            f"use a divisor of {h} and {w}, e.g. {', '.join(map(str, _divisors(h, w)[:6]))}",
        )


def _divisors(h: int, w: int) -> list[int]:
    return [d for d in range(1, min(h, w) + 1) if h % d == 0 and w % d == 0]


def pixel_features(
    pixels: np.ndarray, pool: int = DEFAULT_POOL, block_bytes: int = BLOCK_BYTES
) -> F32:
    """Each channel of each image averaged over ``pool x pool`` squares, as float32 rows.

    Parameters
    ----------
    pixels : ``(Z, C, H, W)`` integers (``make-dataset --pixels``: uint8, C = 9), usually a
        read-only memory map; never written
    pool : side of the averaged squares; it must divide H and W (1 keeps every pixel)
    block_bytes : input bytes read per block of rows

    Returns
    -------
    ``(Z, C * (H // pool) * (W // pool))`` float32, columns ordered channel, row, column
    (the layout ``--factors pixels`` splits into one factor per channel).
    """
    if not is_image_array(pixels):
        raise InputError(
            "pixels",
            f"has shape {tuple(np.shape(pixels))} and dtype {np.asarray(pixels[:0]).dtype}",
            "give integer images (Z, channels, rows, columns), as make-dataset --pixels writes",
        )
    shape = tuple(int(s) for s in pixels.shape)
    _check_pool(pool, shape, "pixels")
    z, c, h, w = shape
    ph, pw = h // pool, w // pool
    out = np.empty((z, c * ph * pw), dtype=np.float32)
    per_row = max(1, c * h * w * pixels.dtype.itemsize)
    step = max(1, int(block_bytes) // per_row)
    for a in range(0, z, step):
        b = min(z, a + step)
        block = np.asarray(pixels[a:b], dtype=np.float32)
        if pool > 1:
            block = block.reshape(b - a, c, ph, pool, pw, pool).mean(axis=(3, 5))
        out[a:b] = block.reshape(b - a, -1)
        release_rows(pixels, a, b)
    return out


def default_pool(shape: tuple[int, ...]) -> int:
    """The pooling ``infer`` uses when none is given: :data:`DEFAULT_POOL` when it divides
    the images and leaves at least 8 x 8 per channel (64 x 64 becomes 16 x 16), else 1
    (small images keep every pixel)."""
    _, _, h, w = shape
    p = DEFAULT_POOL
    return p if h % p == 0 and w % p == 0 and min(h, w) // p >= 8 else 1


def pixel_observations(t: Transitions, key: str, pool: int | None = None) -> Transitions:
    """A copy of ``t`` whose observations are the extra array ``key``: pooled image features
    (:func:`pixel_features`; ``pool`` None: :func:`default_pool`) when ``key`` holds integer
    images, else the array flattened per transition
    (:meth:`Transitions.with_observations_from`). Next observations are dropped; ``t`` and
    its arrays are not changed."""
    if key not in t.extras:
        return t.with_observations_from(key)  # its error names the arrays there are
    arr = t.extras[key]
    if not is_image_array(arr):
        return t.with_observations_from(key)
    if arr.shape[0] != t.n_transitions:
        raise InputError(
            key, f"has shape {tuple(arr.shape)}", "use an array with one row per transition"
        )
    shape = tuple(int(s) for s in arr.shape)
    if pool is None:
        pool = default_pool(shape)
    _check_pool(pool, shape, key)
    c, ph, pw = pooled_shape(shape, pool)
    # pool 1: a view of the (mapped) array, converted by Transitions like any observation
    feats = arr.reshape(shape[0], -1) if pool == 1 else pixel_features(arr, pool)
    # the channels as fields: --factors fields / preset / method1-4 split per channel, and
    # one factor per column is named by frame, channel, row and column
    fields = tuple((f"frame{i // 3}_{'rgb'[i % 3]}", ph * pw) for i in range(c))
    return replace(
        t,
        observations=feats,
        next_observations=None,
        observation_fields=fields if c % 3 == 0 else None,
        layouts={},
        metadata={**t.metadata, "task": None},
    )
