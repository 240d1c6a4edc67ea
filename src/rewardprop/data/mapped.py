"""Memory-mapped inputs: handing pages that were read back to the OS."""

from __future__ import annotations

import contextlib
import mmap
from typing import Any

import numpy as np


def release_rows(arr: np.ndarray, start: int, stop: int) -> None:
    """Hand the pages of rows ``start:stop`` of a memory-mapped array back to the OS.

    The pages stay in the page cache (a later read is cheap) but leave this process's
    resident set, so a pass over a file larger than memory keeps only one block resident.
    Arrays that are not file mappings are left alone.
    """
    owner: Any = arr
    while isinstance(owner, np.ndarray) and not isinstance(owner, np.memmap):
        owner = owner.base  # np.asarray of a memmap is a plain view of it
    base = getattr(owner, "_mmap", None)
    if not isinstance(base, mmap.mmap) or not arr.flags.c_contiguous:
        return
    row = arr.strides[0]
    # offset of the array's first byte inside the mapping
    buf = np.frombuffer(base, dtype=np.uint8)
    offset = arr.__array_interface__["data"][0] - buf.__array_interface__["data"][0]
    lo = offset + start * row
    hi = offset + stop * row
    page = mmap.PAGESIZE
    lo = (lo + page - 1) // page * page  # whole pages inside the rows only
    hi = hi // page * page
    if hi > lo:
        with contextlib.suppress(OSError, ValueError):  # advice only
            base.madvise(mmap.MADV_DONTNEED, lo, hi - lo)
