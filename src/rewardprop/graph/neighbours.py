"""k-nearest-neighbour search in the weighted feature space (FAISS on CPU, torch on CUDA).

With the linear f and p = 2, f(l_ij) is the squared Euclidean distance after scaling each
factor's features by sqrt(theta_f), so an exact search in that space returns the true top-k of
the softmax. Beyond a size where exact search is slow, an HNSW graph is used and its recall
against exact search is measured on a sample.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from rewardprop.errors import InputError
from rewardprop.seeding import make_rng
from rewardprop.threads import faiss_threads

Backend = Literal["auto", "flat", "hnsw", "ivf", "nndescent", "torch"]
BACKENDS = ("auto", "flat", "hnsw", "ivf", "nndescent", "torch")
#: "auto" searches exactly (flat) while queries x base points x dimensions stay below this,
#: HNSW beyond. A flat self-search costs Z^2 d: 100k points in 17 dimensions took 10 s on 2
#: cores, in 88 dimensions (dm_control humanoid) 79 s, where HNSW took 23 s at recall 0.98
#: (bench/results/neighbour_search.md); 40k x 40k x 17 (the scale study's 40k row) and every
#: 10k study dataset stay exact
FLAT_WORK = 5e10
#: HNSW links per node and efConstruction: 16 and 40 in few dimensions (1M x 17: recall
#: 0.99), 24 and 20 beyond. On humanoid-run's 100k theta-scaled points in 88 dimensions,
#: at efSearch 48: M 32 / efConstruction 40 built and searched in 16.5 s at recall 0.980,
#: M 24 / 20 in 7.5-11 s at 0.94, with the same MSE on the hidden rewards (4.78e-6 against
#: 4.78e-6; bench/results/scale.md); M 16 / 20 0.92, M 8 / 16 0.65
HNSW_M_LOW, HNSW_M_HIGH, HNSW_HIGH_DIM = 16, 24, 32
HNSW_EF_CONSTRUCTION_LOW, HNSW_EF_CONSTRUCTION_HIGH = 40, 20
#: "auto" builds the graph's own k-NN graph (a self-search of every node) by nearest-neighbour
#: descent (pynndescent) where the exact search is too slow, up to this many nodes, and by
#: HNSW beyond. On theta-scaled points, 2 cores: humanoid-run 1M x 88 in 70 s at recall
#: 0.985, where HNSW took 153 s at 0.931; drawer-open 1M x 17 in 27.5 s at 1.000 (HNSW 38 s
#: at 0.986); 100k x 88 in 5.0 s at 0.993 (HNSW 13.5 s at 0.940); drawer-open 10M x 17 in
#: 412 s at 0.996 (HNSW 848 s at 0.992), the whole run's peak 12.06 GiB against HNSW's 10.60
#: (bench/results/scale.md). It needs about 1 GB per million nodes while it runs, HNSW about
#: 0.3, so beyond 12M nodes (16 GiB) HNSW builds the graph
NNDESCENT_MAX_NODES = 12_000_000
#: nearest neighbours per node a fitted TRAIN keeps from its graph's search (``nearest_``),
#: for ``suggest``'s graph strategy: 40 bytes per node, where a second search in 88
#: dimensions cost 29 s at 100k (bench/results/suggest_scale.md)
NEAREST_KEPT = 10


@dataclass(frozen=True)
class SearchResult:
    """Neighbours of each query: indices (n, k) into the base and squared distances (n, k)."""

    indices: npt.NDArray[np.int64]
    distances: npt.NDArray[np.float32]
    backend: str
    recall: float | None = None


def resolve_device(device: str) -> str:
    """``auto`` becomes ``cuda`` when torch sees a GPU, else ``cpu``."""
    if device not in {"auto", "cpu", "cuda"} and not device.startswith("cuda:"):
        raise InputError("device", f"unknown device {device!r}", "use auto, cpu or cuda")
    if device == "auto":
        import torch

        return "cuda" if torch.cuda.is_available() else "cpu"
    if device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise InputError("device", "CUDA was asked for but torch sees no GPU", "use cpu")
    return device


def _drop_self(
    idx: np.ndarray, dist: np.ndarray, own: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray]:
    """Remove each query's own base index ``own[i]`` from its row and keep k columns."""
    is_self = idx == own[:, None]
    # rows where self was not returned (ties with duplicates) lose their last column instead
    no_self = ~is_self.any(axis=1)
    is_self[no_self, -1] = True
    order = np.argsort(is_self, axis=1, kind="stable")[:, :k]
    return np.take_along_axis(idx, order, axis=1), np.take_along_axis(dist, order, axis=1)


def ivf_nlist(n: int) -> int:
    """IVF's number of lists for ``n`` base points: 4 sqrt(n)."""
    return max(1, int(4 * np.sqrt(n)))


def _faiss_search(
    base: np.ndarray, queries: np.ndarray, k: int, backend: str, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    with faiss_threads():
        return _faiss_query(_faiss_index(base, k, backend, seed), base, queries, k)


def _faiss_index(base: np.ndarray, k: int, backend: str, seed: int) -> Any:
    """A FAISS index of ``base`` (float32, C-contiguous) for k-NN queries."""
    import faiss

    d = base.shape[1]
    n = base.shape[0]
    index: Any
    if backend == "flat":
        index = faiss.IndexFlatL2(d)
    elif backend == "hnsw":
        # M 16, efConstruction 40: 1M x 43 built in under 30 s on 2 cores at recall ~0.98
        low = d <= HNSW_HIGH_DIM
        index = faiss.IndexHNSWFlat(d, HNSW_M_LOW if low else HNSW_M_HIGH)
        index.hnsw.efConstruction = HNSW_EF_CONSTRUCTION_LOW if low else HNSW_EF_CONSTRUCTION_HIGH
        index.hnsw.efSearch = max(48, k + 16)
    else:  # ivf
        nlist = ivf_nlist(n)
        quant = faiss.IndexFlatL2(d)
        index = faiss.IndexIVFFlat(quant, d, nlist)
        index.cp.seed = seed
        train = base
        if n > 64 * nlist:
            train = base[make_rng(seed).choice(n, 64 * nlist, replace=False)]
        index.train(train)
        index.nprobe = max(8, nlist // 16)
    index.add(base)
    return index


def _faiss_query(
    index: Any, base: np.ndarray, queries: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray]:
    import faiss

    dist, idx = index.search(queries, k)
    if (idx < 0).any():
        # an approximate index can come back short: redo those rows exactly
        bad = np.flatnonzero((idx < 0).any(axis=1))
        flat = faiss.IndexFlatL2(base.shape[1])
        flat.add(base)
        dist[bad], idx[bad] = flat.search(queries[bad], k)
    return dist, idx.astype(np.int64)


def _descent_graph(base: np.ndarray, k: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Each point's ``k`` nearest points (itself included), nearest first, by
    nearest-neighbour descent (pynndescent, on every core): int32 indices and float32
    squared distances. Rows the descent left short are searched exactly."""
    import pynndescent

    from rewardprop.threads import usable_cores

    graph = pynndescent.NNDescent(
        base,
        n_neighbors=k,
        metric="sqeuclidean",
        random_state=seed,
        n_jobs=usable_cores(),
        low_memory=True,
        compressed=True,
    )
    idx, dist = graph.neighbor_graph
    del graph
    idx = np.ascontiguousarray(idx, dtype=np.int32)
    dist = np.ascontiguousarray(dist, dtype=np.float32)
    short = np.flatnonzero((idx < 0).any(axis=1))
    if short.size:
        d, i = _faiss_search(base, np.ascontiguousarray(base[short]), k, "flat", seed)
        dist[short], idx[short] = d, i
    return idx, dist


def _torch_search(
    base: np.ndarray, queries: np.ndarray, k: int, device: str, chunk: int = 4096
) -> tuple[np.ndarray, np.ndarray]:
    import torch

    dev = torch.device(device)
    b = torch.as_tensor(base, device=dev)
    b_sq = (b * b).sum(1)
    out_d = np.empty((queries.shape[0], k), dtype=np.float32)
    out_i = np.empty((queries.shape[0], k), dtype=np.int64)
    for start in range(0, queries.shape[0], chunk):
        q = torch.as_tensor(queries[start : start + chunk], device=dev)
        d2 = (q * q).sum(1, keepdim=True) - 2.0 * q @ b.T + b_sq[None, :]
        vals, inds = torch.topk(d2, k, dim=1, largest=False, sorted=True)
        out_d[start : start + chunk] = vals.clamp_min(0).cpu().numpy()
        out_i[start : start + chunk] = inds.cpu().numpy()
    return out_d, out_i


class NeighbourIndex:
    """A search index of one base, built once and queried any number of times (the fit's
    leave-one-out search and its validation queries share the base of each theta).

    ``n_queries``: the query rows of the largest search it will answer, for ``auto``'s
    choice between the exact flat search (up to FLAT_WORK query-base pairs x dimensions per
    search: a flat index costs nothing to build, so each search is weighed on its own) and
    HNSW. ``self_only``: it will answer self-searches only (the graph's), which ``auto``
    answers by nearest-neighbour descent up to NNDESCENT_MAX_NODES: the whole k-NN graph
    (``k`` neighbours, self included) is built at once and each search reads its rows.
    """

    def __init__(
        self,
        base: np.ndarray,
        k: int,
        n_queries: int,
        backend: Backend = "auto",
        device: str = "cpu",
        seed: int = 0,
        self_only: bool = False,
    ) -> None:
        if backend not in BACKENDS:
            raise InputError("neighbours", f"unknown backend {backend!r}", f"use one of {BACKENDS}")
        self.base = np.ascontiguousarray(base, dtype=np.float32)
        self.device, self.seed = device, seed
        n, d = self.base.shape
        chosen: str = backend
        if backend == "auto":
            exact_cpu = "flat" if n * n_queries * d <= FLAT_WORK else "hnsw"
            if exact_cpu == "hnsw" and self_only and n <= NNDESCENT_MAX_NODES:
                exact_cpu = "nndescent"
            chosen = "torch" if device.startswith("cuda") else exact_cpu
        elif backend == "nndescent" and not self_only:
            chosen = "hnsw"  # descent builds a k-NN graph of the base: other queries use HNSW
        self.backend = chosen
        self._index: Any = None
        self._graph: tuple[np.ndarray, np.ndarray] | None = None
        if chosen == "nndescent":
            if k >= n:
                raise InputError("k", f"k={k} needs {k + 1} points but there are {n}", "lower k")
            self._graph = _descent_graph(self.base, k, seed)
        elif chosen != "torch":
            with faiss_threads():
                self._index = _faiss_index(self.base, k, chosen, seed)

    def search(
        self,
        k: int,
        queries: np.ndarray | None = None,
        query_rows: np.ndarray | None = None,
        query_block: int | None = None,
        recall_sample: int = 0,
    ) -> SearchResult:
        """The k nearest base points of each query (of each base point, self excluded, if
        no queries); ``query_rows``, ``query_block`` and ``recall_sample`` as for
        :func:`knn`."""
        base32 = self.base
        self_search = queries is None
        own = np.arange(base32.shape[0]) if query_rows is None else np.asarray(query_rows)
        if queries is None:
            source: np.ndarray = base32
            rows: np.ndarray | None = None if query_rows is None else own
        else:
            source = queries
            rows = None if query_rows is None else np.asarray(query_rows)
        m = source.shape[0] if rows is None else rows.size

        def take(pos: slice | np.ndarray) -> np.ndarray:
            """The query rows at positions ``pos`` of the query set, float32, C-contiguous."""
            part = source[pos] if rows is None else source[rows[pos]]
            return np.ascontiguousarray(part, dtype=np.float32)

        n = base32.shape[0]
        k_ask = k + 1 if self_search else k
        if k_ask > n:
            raise InputError("k", f"k={k} needs {k_ask} base points but there are {n}", "lower k")
        step = m if self_search or query_block is None else max(1, int(query_block))
        blocks = [(a, min(m, a + step)) for a in range(0, m, step)] or [(0, 0)]
        with faiss_threads():

            def search(a: int, b: int) -> tuple[np.ndarray, np.ndarray]:
                if self._graph is not None:
                    g_idx, g_dist = self._graph
                    if not self_search or k_ask > g_idx.shape[1]:
                        msg = f"a descent graph of {g_idx.shape[1]} neighbours per node"
                        raise ValueError(msg + " answers self-searches of at most that")
                    pos = own[a:b]
                    return g_dist[pos, :k_ask], g_idx[pos, :k_ask].astype(np.int64)
                if self._index is None:
                    return _torch_search(base32, take(slice(a, b)), k_ask, self.device)
                return _faiss_query(self._index, base32, take(slice(a, b)), k_ask)

            if len(blocks) == 1:  # no second (m, k) copy: the 1M graph search's is 400 MB
                dist, idx = search(*blocks[0])
            else:
                dist = np.empty((m, k_ask), dtype=np.float32)
                idx = np.empty((m, k_ask), dtype=np.int64)
                for a, b in blocks:
                    dist[a:b], idx[a:b] = search(a, b)
        if self_search:
            idx, dist = _drop_self(idx, dist, own, k)
        recall = None
        if recall_sample > 0 and self.backend in {"hnsw", "ivf", "nndescent"}:
            rng = make_rng(self.seed)
            sample = np.sort(rng.choice(m, min(recall_sample, m), replace=False))
            exact_d, exact_i = _faiss_search(base32, take(sample), k_ask, "flat", self.seed)
            if self_search:
                exact_i, exact_d = _drop_self(exact_i, exact_d, own[sample], k)
            hits = [len(np.intersect1d(a, b)) for a, b in zip(idx[sample], exact_i, strict=True)]
            recall = float(np.sum(hits) / (len(sample) * k))
        return SearchResult(indices=idx, distances=dist, backend=self.backend, recall=recall)


def knn(
    base: np.ndarray,
    k: int,
    queries: np.ndarray | None = None,
    backend: Backend = "auto",
    device: str = "cpu",
    seed: int = 0,
    recall_sample: int = 0,
    query_rows: np.ndarray | None = None,
    query_block: int | None = None,
) -> SearchResult:
    """The k nearest base points of each query (of each base point, self excluded, if no queries).

    Parameters
    ----------
    base : (n, d) array, converted to C-contiguous float32
    k : neighbours per query
    queries : (m, d) array or None for a self-search
    query_rows : only these rows are queried: of the base in a self-search (self still
        excluded), else of ``queries``
    query_block : with ``queries``, convert and search this many query rows at a time against
        one index (an index is built once, however many blocks; the float32 copy of the
        queries is one block's)
    backend : ``auto`` (flat up to FLAT_WORK query-base pairs x dimensions, HNSW beyond;
        torch on CUDA),
        ``flat``,
        ``hnsw``, ``ivf``, ``nndescent`` (a self-search by nearest-neighbour descent; HNSW
        for queries) or ``torch``
    recall_sample : if > 0 and the backend is approximate, measure recall@k on that many queries
    """
    source = base if queries is None else queries
    m = np.shape(source)[0] if query_rows is None else np.asarray(query_rows).size
    # the index checks the backend, its search checks k against the base
    index = NeighbourIndex(
        base, k + 1 if queries is None else k, m, backend, device, seed, self_only=queries is None
    )
    return index.search(k, queries, query_rows, query_block, recall_sample)
