"""Neighbour search backends agree with exact search; CUDA is tested where present."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rewardprop.errors import InputError
from rewardprop.graph.neighbours import knn, resolve_device


def data(n: int = 3000, d: int = 8, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(n, d)).astype(np.float32)


def brute(x: np.ndarray, k: int) -> np.ndarray:
    d2 = ((x[:, None, :] - x[None, :, :]) ** 2).sum(-1)
    np.fill_diagonal(d2, np.inf)
    return np.argsort(d2, axis=1, kind="stable")[:, :k]


def test_flat_self_search_excludes_self_and_is_exact() -> None:
    x = data(400)
    res = knn(x, 7, backend="flat")
    assert res.indices.shape == (400, 7)
    assert not (res.indices == np.arange(400)[:, None]).any()
    np.testing.assert_array_equal(np.sort(res.indices, 1), np.sort(brute(x, 7), 1))
    assert np.all(np.diff(res.distances, axis=1) >= 0)


def test_query_rows_match_the_full_self_search() -> None:
    x = data(500)
    rows = np.array([3, 10, 499, 0])
    full = knn(x, 5, backend="flat")
    part = knn(x, 5, backend="flat", query_rows=rows)
    np.testing.assert_array_equal(part.indices, full.indices[rows])


@pytest.mark.parametrize("backend", ["hnsw", "ivf", "nndescent"])
def test_approximate_backends_report_high_recall(backend: str) -> None:
    x = data(4000)
    res = knn(x, 10, backend=backend, recall_sample=300)  # type: ignore[arg-type]
    assert res.recall is not None
    assert res.recall > 0.9
    assert not (res.indices == np.arange(4000)[:, None]).any()


def test_torch_backend_equals_flat_on_cpu() -> None:
    x = data(600)
    a = knn(x, 6, backend="flat")
    b = knn(x, 6, backend="torch", device="cpu")
    np.testing.assert_array_equal(np.sort(a.indices, 1), np.sort(b.indices, 1))
    np.testing.assert_allclose(a.distances, b.distances, rtol=1e-4, atol=1e-4)


def test_duplicates_still_exclude_self() -> None:
    x = np.repeat(data(50), 3, axis=0)
    res = knn(x, 4, backend="flat")
    assert not (res.indices == np.arange(150)[:, None]).any()


def test_bad_requests() -> None:
    with pytest.raises(InputError, match="k="):
        knn(data(5), 5)
    with pytest.raises(InputError, match="backend"):
        knn(data(50), 3, backend="annoy")  # type: ignore[arg-type]
    with pytest.raises(InputError, match="device"):
        resolve_device("tpu")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
def test_cuda_search_and_fit_match_cpu() -> None:
    from helpers import smooth_dataset
    from rewardprop import RewardPropagator

    x = data(2000)
    a = knn(x, 8, backend="flat")
    b = knn(x, 8, device="cuda")
    assert b.backend == "torch"
    np.testing.assert_array_equal(np.sort(a.indices, 1), np.sort(b.indices, 1))
    t, _ = smooth_dataset(n=1000, seed=1)
    cpu = RewardPropagator(k=8, device="cpu").fit(t)
    gpu = RewardPropagator(k=8, device="cuda").fit(t)
    np.testing.assert_allclose(gpu.transduction_, cpu.transduction_, atol=1e-5)


@pytest.mark.parametrize("backend", ["flat", "hnsw"])
def test_blocked_queries_search_one_index(backend: str, monkeypatch: pytest.MonkeyPatch) -> None:
    from rewardprop.graph import neighbours

    rng = np.random.default_rng(5)
    base = rng.normal(size=(500, 6)).astype(np.float32)
    queries = rng.normal(size=(700, 6))
    rows = np.sort(rng.choice(700, 350, replace=False))
    whole = knn(base, 4, queries=queries[rows], backend=backend)
    built = []
    real = neighbours._faiss_index

    def counted(*args: object) -> object:
        built.append(args)
        return real(*args)  # type: ignore[arg-type]

    monkeypatch.setattr(neighbours, "_faiss_index", counted)
    blocked = knn(base, 4, queries=queries, query_rows=rows, query_block=64, backend=backend)
    assert len(built) == 1  # 6 blocks, one index
    np.testing.assert_array_equal(blocked.indices, whole.indices)
    np.testing.assert_array_equal(blocked.distances, whole.distances)


def test_descent_answers_self_searches_from_its_graph_and_queries_go_to_hnsw() -> None:
    from rewardprop.graph.neighbours import NeighbourIndex

    x = data(3000)
    index = NeighbourIndex(x, 11, 3000, backend="nndescent", self_only=True)
    assert index.backend == "nndescent"
    whole = index.search(10, recall_sample=300)
    rows = np.arange(100, 400)
    part = index.search(10, query_rows=rows)
    np.testing.assert_array_equal(part.indices, whole.indices[rows])
    assert whole.recall is not None and whole.recall > 0.95
    assert np.mean(whole.indices[:, 0] == brute(x, 1)[:, 0]) > 0.97
    with pytest.raises(ValueError, match="self-searches"):
        index.search(5, queries=x[:10])
    with pytest.raises(ValueError, match="self-searches"):
        index.search(11)
    assert NeighbourIndex(x, 10, 10, backend="nndescent").backend == "hnsw"
    again = NeighbourIndex(x, 11, 3000, backend="nndescent", self_only=True).search(10)
    np.testing.assert_array_equal(again.indices, whole.indices)  # seeded: the same graph


def test_auto_builds_big_graphs_by_descent_and_answers_queries_by_hnsw(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import rewardprop.graph.neighbours as nbrs

    monkeypatch.setattr(nbrs, "FLAT_WORK", 1.0)
    x = data(2000)
    assert nbrs.NeighbourIndex(x, 6, 2000, self_only=True).backend == "nndescent"
    assert nbrs.NeighbourIndex(x, 6, 2000).backend == "hnsw"
    monkeypatch.setattr(nbrs, "NNDESCENT_MAX_NODES", 1999)
    assert nbrs.NeighbourIndex(x, 6, 2000, self_only=True).backend == "hnsw"
