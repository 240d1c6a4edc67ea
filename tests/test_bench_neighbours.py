"""bench/neighbour_search.py on small random points: recall against exact search, and a
written row's key read back so that a rerun skips it."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"
sys.path.insert(0, str(BENCH))

import neighbour_search as ns  # noqa: E402  (bench/ is not a package)


@pytest.fixture(scope="module")
def points() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    import faiss

    X = np.random.default_rng(0).standard_normal((2000, 12)).astype(np.float32)
    sample = np.arange(0, 2000, 20)
    flat = faiss.IndexFlatL2(12)
    flat.add(X)
    _, truth = flat.search(X[sample], ns.K)
    return X, truth, sample


def test_ivf_probing_every_list_is_exact(points: tuple[np.ndarray, ...]) -> None:
    X, truth, sample = points
    base = {"task": "t", "n": 2000, "space": "standardised", "backend": "ivf"}
    every = ns.measure(X, {**base, "nlist": 16, "nprobe": 16}, truth, sample)
    assert every["recall"] == 1.0
    few = ns.measure(X, {**base, "nlist": 16, "nprobe": 1}, truth, sample)
    assert few["recall"] < 1.0
    assert few["total_s"] >= few["search_s"] >= 0.0


def test_a_written_row_is_skipped_on_rerun(tmp_path: Path, points: tuple[np.ndarray, ...]) -> None:
    X, truth, sample = points
    tab = ns.table(tmp_path)
    setting = {"task": "t", "n": 2000, "space": "fitted", "backend": "ivf", "nlist": 0}
    row = ns.measure(X, {**setting, "nprobe": 4}, truth, sample)
    tab.append(ns._blank({**row, "d": 12, "machine": "m"}))
    hnsw = {"task": "t", "n": 2000, "space": "fitted", "backend": "hnsw", "M": 8,
            "efConstruction": 16, "efSearch": 40}  # fmt: skip
    tab.append(ns._blank({**ns.measure(X, dict(hnsw), truth, sample), "d": 12, "machine": "m"}))
    done = tab.finished_keys()
    # the settings as main() lists them (nlist 0: the default, 4 sqrt(n)) are both done
    assert ns.key(ns._blank({**setting, "nprobe": 4})) in done
    assert ns.key(ns._blank(hnsw)) in done
    assert ns.key(ns._blank({**setting, "nprobe": 8})) not in done
    assert 0.0 < float(tab.read()[1]["recall"]) <= 1.0
