"""The fitted edge model as one frozen record: what turns features into graph edges.

:class:`EdgeModel` bundles what every edge computation needs (the feature layout, the norm
p, the energy f_theta and its linear weights theta, k, and how to search neighbours), so the
graph, the inductive prediction and the fallback for unreachable nodes take one argument
instead of ten.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from rewardprop.graph.edges import (
    Energy,
    edge_energies,
    scaled_energy,
    softmax_neg,
    top_k_by_energy,
    with_episode_neighbours,
)
from rewardprop.graph.features import FeatureLayout
from rewardprop.graph.neighbours import NeighbourIndex, knn
from rewardprop.seeding import make_rng

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
#: nodes whose neighbours are searched at once when the graph is built: 262,144 x 33
#: candidates' int64 indices and float32 distances are 100 MB; every graph up to that size
#: is searched in one block
GRAPH_BLOCK = 2**18
#: queries on which an approximate search's recall against the exact search is measured
RECALL_SAMPLE = 1000


@dataclass(frozen=True)
class GraphEdges:
    """The sparse graph's candidate edges before the softmax.

    Attributes
    ----------
    energies : (Z, k) float64, f_theta of each node's edges
    neighbours : (Z, k) int32 (int64 beyond 2**31 nodes; int64 with episode edges)
    nearest : (Z, m) int32, each node's m nearest nodes in the search space, nearest first
    backend : the neighbour search that answered
    recall : its recall@k against the exact search on a sample (None when exact)
    """

    energies: F64
    neighbours: npt.NDArray[np.integer[Any]]
    nearest: npt.NDArray[np.int32]
    backend: str
    recall: float | None


def scale_columns(X: np.ndarray, theta: F64, owner: I64) -> npt.NDArray[np.float32]:
    """Features multiplied by sqrt(theta) of their factor: squared L2 there is the energy."""
    w = np.sqrt(np.maximum(theta, 0.0))[owner].astype(np.float32)
    out: npt.NDArray[np.float32] = np.asarray(X, dtype=np.float32) * w
    return out


def candidate_count(k: int, n_base: int, exact_top_k: bool) -> int:
    """Candidates to retrieve for the top ``k``: k when a k-NN search in the theta-scaled
    space returns the exact top k (the linear energy with p = 2), else 2k re-ranked by the
    energy (at most ``n_base``)."""
    return k if exact_top_k else min(2 * k, n_base)


@dataclass(frozen=True, eq=False)
class EdgeModel:
    """How features become edges.

    Attributes
    ----------
    layout : the standardised, factor-grouped feature layout
    p : the factor distance's norm
    energy : f_theta over the factors' squared distances
    theta : the linear weights (the search space's column scales, also for the MLP energy)
    k : neighbours per node
    linear : whether the energy is the linear one: with p = 2 a k-NN search in the
        theta-scaled space returns the exact top k, otherwise 2k candidates are re-ranked
    backend, device, seed : how neighbours are searched
    """

    layout: FeatureLayout
    p: float
    energy: Energy
    theta: F64
    k: int
    linear: bool = True
    backend: Any = "auto"
    device: str = "cpu"
    seed: int = 0

    def n_candidates(self, k: int, n_base: int) -> int:
        """Candidates to retrieve for the top ``k`` (:func:`candidate_count`)."""
        return candidate_count(k, n_base, self.linear and self.p == 2.0)

    def scaled(self, c: float) -> EdgeModel:
        """The same ranking at temperature 1/c: ``c * f_theta``."""
        if c == 1.0:
            return self
        return replace(self, theta=self.theta * c, energy=scaled_energy(self.energy, c))

    def graph_edges(
        self,
        X: np.ndarray,
        episode_ids: np.ndarray | None = None,
        n_nearest: int = 0,
        block: int = GRAPH_BLOCK,
    ) -> GraphEdges:
        """Each node's k edge energies and neighbours (plus its episode neighbours when
        ``episode_ids`` is given), from one index of the theta-scaled points searched
        ``block`` nodes at a time: a block's (block, candidates) search result is the only
        temporary, so the whole graph needs its (Z, k) energies and int32 neighbours (12
        bytes per edge) where one search of all nodes held 24 more (10M nodes: 8 GB)."""
        Z = X.shape[0]
        kc = min(self.n_candidates(self.k, Z - 1), Z - 1)
        index = NeighbourIndex(
            scale_columns(X, self.theta, self.layout.owner),
            kc + 1,
            Z,  # all blocks' queries weigh the choice of flat or HNSW, as one search did
            backend=self.backend,
            device=self.device,
            seed=self.seed,
            self_only=True,
        )
        k = min(self.k, kc)
        index_dtype = np.int32 if Z < 2**31 else np.int64
        e = np.empty((Z, k), dtype=np.float64)
        nb = np.empty((Z, k), dtype=index_dtype)
        m = min(n_nearest, kc)
        nearest = np.empty((Z, m), dtype=np.int32)
        starts = self.layout.factor_starts
        for a in range(0, Z, block):
            sl = slice(a, min(Z, a + block))
            res = index.search(kc, query_rows=np.arange(a, sl.stop))
            eb = edge_energies(X[sl], X, res.indices, starts, self.p, self.energy)
            e[sl], nb[sl] = top_k_by_energy(eb, res.indices, k)
            nearest[sl] = res.indices[:, :m]
            del res, eb
        recall = None
        if index.backend in {"hnsw", "ivf", "nndescent"}:
            # HNSW answers each query on its own: the sample's rows are those of the graph
            sample = np.sort(make_rng(self.seed).choice(Z, min(RECALL_SAMPLE, Z), replace=False))
            recall = index.search(kc, query_rows=sample, recall_sample=sample.size).recall
        if episode_ids is not None:
            e, nb = with_episode_neighbours(e, nb, episode_ids, X, starts, self.p, self.energy)
        return GraphEdges(e, nb, nearest, index.backend, recall)

    def predict(
        self,
        Xq: np.ndarray,
        Xb: np.ndarray,
        rb: F64,
        k: int | None = None,
        n_candidates: int | None = None,
        index: NeighbourIndex | None = None,
    ) -> F64:
        """Inductive prediction: softmax-weighted mean of the k lowest-energy base points.

        ``index``: an index of ``Xb`` in this model's search space (theta-scaled) to query
        instead of building one."""
        k = self.k if k is None else k
        kc = min(self.n_candidates(k, Xb.shape[0]) if n_candidates is None else n_candidates,
                 Xb.shape[0])  # fmt: skip
        queries = scale_columns(Xq, self.theta, self.layout.owner)
        if index is None:
            res = knn(
                scale_columns(Xb, self.theta, self.layout.owner),
                kc,
                queries=queries,
                backend=self.backend,
                device=self.device,
                seed=self.seed,
            )
        else:
            if index.base.shape != Xb.shape:
                raise ValueError(f"index of {index.base.shape} points, base {Xb.shape}")
            res = index.search(kc, queries)
        e = edge_energies(Xq, Xb, res.indices, self.layout.factor_starts, self.p, self.energy)
        e, nb = top_k_by_energy(e, res.indices, min(k, kc))
        out: F64 = np.einsum("ij,ij->i", softmax_neg(e), rb[nb])
        return out


#: candidates kept per node for the prior's masked predictions, relative to k: a validation
#: fold hides a fifth of the labels, which leaves about k of 1.25 k
PRIOR_SPARE = 1.25
#: queries converted and searched at a time when the candidates are built
PRIOR_QUERY_BLOCK = 2**18


@dataclass(frozen=True, eq=False)
class LabelledNeighbours:
    """Every node's lowest-energy labelled nodes, searched once, so that the inductive
    prediction from a subset of those labels (a validation fold's) is a mask away: the
    softmax over the top k candidates the subset keeps. A node left with no candidate (a
    subset far smaller than the labels) is predicted by a search of the subset itself.

    Attributes
    ----------
    model : the edge model whose energy ranks the candidates
    X : (Z, d) features
    base : (n,) positions of the labelled nodes
    rewards : (Z,) rewards (read at ``base``)
    energies : (Z, c) float32, each node's candidates' energies, lowest first
    neighbours : (Z, c) int32, their rows of ``base``
    k : candidates in each prediction
    """

    model: EdgeModel
    X: np.ndarray
    base: I64
    rewards: F64
    energies: npt.NDArray[np.float32]
    neighbours: npt.NDArray[np.int32]
    k: int

    @classmethod
    def search(
        cls, model: EdgeModel, X: np.ndarray, lab: np.ndarray, rewards: F64, k: int
    ) -> LabelledNeighbours:
        base = np.flatnonzero(lab)
        c = min(base.size, int(np.ceil(PRIOR_SPARE * k)))
        kc = min(model.n_candidates(c, base.size), base.size)
        Xb = X[base]
        res = knn(
            scale_columns(Xb, model.theta, model.layout.owner),
            kc,
            queries=scale_columns(X, model.theta, model.layout.owner),
            backend=model.backend,
            device=model.device,
            seed=model.seed,
            query_block=PRIOR_QUERY_BLOCK,
        )
        if model.linear and model.p == 2.0:
            # the search's squared distances in the theta-scaled space are the energies (to
            # float32, which is what is kept): the top c, nearest first
            e32 = np.asarray(res.distances, dtype=np.float32)[:, :c]
            return cls(model, X, base, rewards, e32, res.indices[:, :c].astype(np.int32), k)
        e = edge_energies(X, Xb, res.indices, model.layout.factor_starts, model.p, model.energy)
        e, nb = top_k_by_energy(e, res.indices, c)
        return cls(model, X, base, rewards, e.astype(np.float32), nb.astype(np.int32), k)

    def predict(self, lab: np.ndarray, nodes: np.ndarray) -> F64:
        """The prediction of ``nodes`` from the labels in ``lab`` (a subset of the searched
        ones)."""
        rows = np.flatnonzero(nodes)
        e = self.energies[rows].astype(np.float64)
        nb = self.neighbours[rows]
        e[~lab[self.base[nb]]] = np.inf
        k = min(self.k, e.shape[1])
        if e.shape[1] > k:
            # candidates are sorted by energy: the first k kept ones, in a stable order
            order = np.argsort(e, axis=1, kind="stable")[:, :k]
            e = np.take_along_axis(e, order, axis=1)
            nb = np.take_along_axis(nb, order, axis=1)
        empty = ~np.isfinite(e[:, 0])
        e[empty] = 0.0
        out: F64 = np.einsum("ij,ij->i", softmax_neg(e), self.rewards[self.base[nb]])
        if empty.any():
            lab_idx = np.flatnonzero(lab)
            out[empty] = self.model.predict(
                self.X[rows[empty]], self.X[lab_idx], self.rewards[lab_idx],
                k=min(self.k, lab_idx.size),
            )  # fmt: skip
        return out
