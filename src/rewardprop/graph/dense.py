"""The dense, paper-faithful graph (exact mode): the full Z x Z row-softmax W and the closed
form ``R_U = inv(I - W_UU) W_UL R_L``, behind the same ``solve`` as :class:`SparseGraph`.

For small Z and as a test oracle only: a dense float64 W is 8 Z^2 bytes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp

from rewardprop.errors import InputError
from rewardprop.graph.edges import edge_energies, row_chunks, softmax_neg
from rewardprop.graph.model import EdgeModel
from rewardprop.solve import SolveResult, harmonic_solve

F64 = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
Fallback = Callable[[BoolArray, BoolArray], F64]
#: above this many nodes exact mode refuses (a dense Z x Z float64 matrix is 8 Z^2 bytes)
EXACT_LIMIT = 40_000


def dense_weights(model: EdgeModel, X: np.ndarray) -> F64:
    """The full Z x Z row-softmax W of the paper (W_ii = 0), filled in row chunks in place.

    With the linear energy and p = 2 the energies are squared distances in the theta-scaled
    space, computed by matrix products; otherwise factor by factor.
    """
    Z = X.shape[0]
    if Z > EXACT_LIMIT:
        raise InputError(
            "exact",
            f"exact mode builds a dense {Z} x {Z} matrix ({8 * Z * Z / 2**30:.1f} GiB)",
            f"use the default sparse mode, or slice_size <= {EXACT_LIMIT}",
        )
    layout, p = model.layout, model.p
    W = np.empty((Z, Z))
    all_nodes = np.arange(Z)
    matmul = model.linear and p == 2.0
    if matmul:
        Xs = np.asarray(X, dtype=np.float64) * np.sqrt(model.theta)[layout.owner]
        sq = np.einsum("ij,ij->i", Xs, Xs)
        chunks = [slice(a, min(Z, a + 1024)) for a in range(0, Z, 1024)]
    else:
        chunks = row_chunks(Z, Z, X.shape[1])
    for sl in chunks:
        rows = np.arange(sl.start, sl.stop)
        if matmul:
            e = np.maximum(sq[sl, None] + sq[None, :] - 2.0 * (Xs[sl] @ Xs.T), 0.0)
        else:
            nbrs = np.broadcast_to(all_nodes, (rows.size, Z))
            e = edge_energies(X[sl], X, nbrs, layout.factor_starts, p, model.energy)
        e[np.arange(rows.size), rows] = np.inf  # no self-loop
        W[sl] = softmax_neg(e)
    return W


def _reaching_nodes(W: F64, targets: BoolArray) -> BoolArray:
    """Nodes with a path of non-zero weights to a target, by frontier expansion on dense W."""
    reach = targets.copy()
    frontier = np.flatnonzero(targets)
    while frontier.size:
        new = ~reach & (W[:, frontier] > 0).any(axis=1)
        reach |= new
        frontier = np.flatnonzero(new)
    return reach


@dataclass(frozen=True, eq=False)
class DenseGraph:
    """A dense W; ``solve`` is the paper's closed form."""

    W: F64

    def solve(
        self,
        lab: BoolArray,
        rewards: F64,
        fallback: Fallback,
        x0: F64 | None = None,
        tol: float | None = None,
        prior_weight: float = 0.0,
    ) -> SolveResult:
        W = self.W
        u = ~lab
        lo, hi = float(rewards[lab].min()), float(rewards[lab].max())
        if prior_weight > 0:
            # every node is linked to its prior: ((1 - eta) W_UU, (1 - eta) W_UL y + eta g)
            keep = 1.0 - prior_weight
            prior = np.clip(fallback(lab, u), lo, hi)
            A = np.eye(int(u.sum())) - keep * W[np.ix_(u, u)]
            b = keep * (W[np.ix_(u, lab)] @ rewards[lab]) + prior_weight * prior
        else:
            # paper-faithful: only exact zeros (exp underflow) cut a path
            reach = _reaching_nodes(W, lab)
            if np.any(u & ~reach):
                # exp underflow cut every path: the sparse solver handles such components
                return harmonic_solve(sp.csr_matrix(W), lab, rewards, fallback, solver="direct")
            A = np.eye(int(u.sum())) - W[np.ix_(u, u)]
            b = W[np.ix_(u, lab)] @ rewards[lab]
        x = np.linalg.solve(A, b)
        residual = float(np.linalg.norm(b - A @ x)) / max(float(np.linalg.norm(b)), 1e-300)
        violation = float(max(0.0, lo - x.min(), x.max() - hi))
        values = np.array(rewards, dtype=np.float64)
        values[u] = np.clip(x, lo, hi)
        return SolveResult(values, "dense", 1, residual, 0, 0, violation)
