"""Factor distances between node pairs, the edge energy f_theta and softmax edge weights.

For a pair (i, j) the factor distance vector is ``l_ij = [rho(x_i^f, x_j^f)]_f`` with rho a
p-norm over the factor's standardised features. The linear energy is
``f_theta(l) = sum_f theta_f * rho_f^2`` (the paper's appendix gradient); the MLP energy is a
Linear-ReLU-Linear network over ``rho_f^2`` (the authors' public code). Edge weights are
``W_ij = exp(-f(l_ij)) / sum_j' exp(-f(l_ij'))`` over each node's neighbours, ``W_ii = 0``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp

from rewardprop.errors import InputError
from rewardprop.seeding import TORCH_RNG_LOCK
from rewardprop.threads import map_blocks

F64 = npt.NDArray[np.float64]
NORMS = (1.0, 1.5, 2.0, 2.5, float("inf"))
#: rows of (n, k, F) distance work done at once, bounding the temporary memory
CHUNK_ELEMENTS = 8_000_000

Energy = Callable[[F64], F64]


def check_norm(p: float | str) -> float:
    """Parse and validate the norm order p."""
    value = float("inf") if str(p).lower() in {"inf", "infinity", "max"} else float(p)
    if value not in NORMS:
        raise InputError("norm", f"unsupported norm p={p}", "use 1, 1.5, 2, 2.5 or inf")
    return value


def factor_sq_distances(
    queries: np.ndarray,
    base: np.ndarray,
    neighbours: np.ndarray,
    factor_starts: np.ndarray,
    p: float,
) -> F64:
    """``rho_f(q_i, base[neighbours[i, j]])**2`` for every query i, neighbour j and factor f.

    Returns an (n, k, F) float64 array; callers chunk the rows to bound memory.
    """
    q = np.asarray(queries, dtype=np.float64)
    diff: F64 = np.asarray(base, dtype=np.float64)[neighbours] - q[:, None, :]
    if p == 2.0:
        np.square(diff, out=diff)
        if len(factor_starts) == diff.shape[2]:
            # one column per factor (the paper's Method 1): the reduction is the identity
            return diff
        return np.add.reduceat(diff, factor_starts, axis=2)
    np.abs(diff, out=diff)
    if p == float("inf"):
        return np.maximum.reduceat(diff, factor_starts, axis=2) ** 2
    rho = np.add.reduceat(diff**p, factor_starts, axis=2) ** (1.0 / p)
    out: F64 = rho * rho
    return out


def row_chunks(n_rows: int, k: int, n_features: int) -> list[slice]:
    step = max(1, CHUNK_ELEMENTS // max(1, k * n_features))
    return [slice(a, min(n_rows, a + step)) for a in range(0, n_rows, step)]


def softmax_neg(energies: F64, out: F64 | None = None) -> F64:
    """Row softmax of ``-energies`` (stable); into ``out`` (which may be ``energies``)."""
    w: F64 = np.subtract(energies, energies.min(axis=1, keepdims=True), out=out)
    np.negative(w, out=w)
    np.exp(w, out=w)
    w /= w.sum(axis=1, keepdims=True)
    return w


@dataclass(frozen=True, eq=False)
class LinearEnergy:
    """``f_theta(l) = sum_f theta_f rho_f^2`` (a class, not a closure: fitted models pickle)."""

    theta: F64

    def __call__(self, rho_sq: F64) -> F64:
        return contract_last(rho_sq, self.theta)


def contract_last(a: F64, v: F64) -> F64:
    """``a @ v`` over a's last axis as one 2-D product (numpy's stacked matmul of a 3-D array
    with a vector does not reach BLAS: 2-3x slower on the fit's (n, k, F) distances)."""
    out: F64 = (a.reshape(-1, a.shape[-1]) @ v).reshape(a.shape[:-1])
    return out


@dataclass(frozen=True, eq=False)
class ScaledEnergy:
    """``c * f(l)``: the same neighbour ranking at another temperature."""

    energy: Energy
    scale: float

    def __call__(self, rho_sq: F64) -> F64:
        out: F64 = self.scale * self.energy(rho_sq)
        return out


def edge_weights(e: F64, nb: npt.NDArray[np.integer[Any]], inplace: bool = False) -> sp.csr_matrix:
    """Row-softmax of ``-e`` over each node's candidates as a CSR matrix.

    ``inplace``: the softmax overwrites ``e`` and the matrix holds ``e`` and ``nb`` (int32)
    as its data and indices, so the graph costs no memory beyond its candidates' (10M nodes
    x 32 edges: 3.8 GB, where copies of them had needed three times that)."""
    Z, k = e.shape
    w = e if inplace else e.copy()
    for sl in row_chunks(Z, k, 1):  # the row minima and sums: one chunk's temporaries
        softmax_neg(w[sl], out=w[sl])
    index_dtype = np.int32 if Z < 2**31 else np.int64
    indptr = np.arange(0, Z * k + 1, k, dtype=index_dtype)
    indices = nb.reshape(-1).astype(index_dtype, copy=not inplace)
    graph = sp.csr_matrix((w.reshape(-1), indices, indptr), shape=(Z, Z), copy=False)
    graph.eliminate_zeros()  # the episode candidates that were duplicates or missing
    graph.sort_indices()
    return graph


def linear_energy(theta: F64) -> Energy:
    return LinearEnergy(np.asarray(theta, dtype=np.float64))


def scaled_energy(energy: Energy, c: float) -> Energy:
    return energy if c == 1.0 else ScaledEnergy(energy, c)


def edge_energies(
    queries: np.ndarray,
    base: np.ndarray,
    neighbours: np.ndarray,
    factor_starts: np.ndarray,
    p: float,
    energy: Energy,
) -> F64:
    """f_theta(l_ij) for each query row and its neighbours, computed in row chunks.

    The linear energy with p = 2 is a weighted squared distance over the columns, computed
    without the (n, k, F) factor distances: a third of the work on the 88 one-column factors
    of humanoid data (bench/results/scale.md).
    """
    n, k = neighbours.shape
    d = queries.shape[1]
    out = np.empty((n, k), dtype=np.float64)
    theta = linear_theta(energy) if p == 2.0 else None
    col_w = None
    if theta is not None:
        widths = np.diff(np.r_[factor_starts, d]).astype(np.int64)
        col_w = np.repeat(theta, widths)
    base64 = np.asarray(base, dtype=np.float64)

    def block(sl: slice) -> None:
        if col_w is not None:
            diff = base64[neighbours[sl]] - np.asarray(queries[sl], dtype=np.float64)[:, None, :]
            np.square(diff, out=diff)
            out[sl] = contract_last(diff, col_w)
        else:
            rho_sq = factor_sq_distances(queries[sl], base64, neighbours[sl], factor_starts, p)
            out[sl] = energy(rho_sq)

    # the MLP energy is a torch module: evaluated block by block in the caller's thread
    if col_w is not None or isinstance(energy, LinearEnergy):
        map_blocks(block, row_chunks(n, k, d))
    else:
        for sl in row_chunks(n, k, d):
            block(sl)
    return out


def linear_theta(energy: Energy) -> F64 | None:
    """theta of a linear energy (also of one at another temperature), else None."""
    scale = 1.0
    while isinstance(energy, ScaledEnergy):
        scale *= energy.scale
        energy = energy.energy
    if isinstance(energy, LinearEnergy):
        out: F64 = energy.theta * scale if scale != 1.0 else energy.theta
        return out
    return None


def top_k_by_energy(
    energies: F64, neighbours: np.ndarray, k: int
) -> tuple[F64, npt.NDArray[np.int64]]:
    """Keep the k lowest-energy candidates of each row (ties broken by candidate order)."""
    if energies.shape[1] == k:
        return energies, neighbours.astype(np.int64, copy=False)
    order = np.argsort(energies, axis=1, kind="stable")[:, :k]
    return (
        np.take_along_axis(energies, order, axis=1),
        np.take_along_axis(neighbours, order, axis=1).astype(np.int64),
    )


def with_episode_neighbours(
    energies: F64,
    neighbours: npt.NDArray[np.int64],
    episode_ids: np.ndarray,
    X: np.ndarray,
    factor_starts: np.ndarray,
    p: float,
    energy: Energy,
) -> tuple[F64, npt.NDArray[np.int64]]:
    """Add each node's previous and next transition of the same episode as candidates.

    Their energy is the same learned ``f_theta`` of the factor distances, so the softmax still
    decides how much they count; a step that is already a neighbour, or that does not exist
    (episode start or end), gets an infinite energy, i.e. weight 0.
    """
    n = energies.shape[0]
    ids = np.asarray(episode_ids)
    idx = np.arange(n)
    cols_e, cols_nb = [energies], [neighbours]
    for shift in (-1, 1):
        other = idx + shift
        inside = (other >= 0) & (other < n)
        other = np.where(inside, other, idx)
        valid = inside & (ids[other] == ids)
        valid &= ~np.any(neighbours == other[:, None], axis=1)
        e = np.full(n, np.inf)
        rows = np.flatnonzero(valid)
        if rows.size:
            e[rows] = edge_energies(
                X[rows], X, other[rows, None], factor_starts, p, energy
            ).reshape(-1)
        cols_e.append(e[:, None])
        cols_nb.append(np.where(valid, other, idx)[:, None].astype(np.int64))
    return np.hstack(cols_e), np.hstack(cols_nb)


class MLPEnergy:
    """f(l) = Linear-ReLU-Linear over the factor distances ``rho_f^2`` (torch, float64)."""

    def __init__(self, n_factors: int, hidden: int = 32, seed: int = 0) -> None:
        import torch

        gen = torch.Generator().manual_seed(seed)
        self.n_factors = n_factors
        with TORCH_RNG_LOCK:  # the layers' default init draws from the global generator
            self.net = torch.nn.Sequential(
                torch.nn.Linear(n_factors, hidden, dtype=torch.float64),
                torch.nn.ReLU(),
                torch.nn.Linear(hidden, 1, dtype=torch.float64),
            )
        with torch.no_grad():
            for layer in self.net:
                if isinstance(layer, torch.nn.Linear):
                    layer.weight.copy_(
                        torch.randn(layer.weight.shape, generator=gen, dtype=torch.float64)
                        / np.sqrt(layer.weight.shape[1])
                    )
                    layer.bias.zero_()

    def torch_energy(self, rho_sq: Any) -> Any:
        return self.net(rho_sq).squeeze(-1)

    def __call__(self, rho_sq: F64) -> F64:
        import torch

        with torch.no_grad():
            out = self.torch_energy(torch.as_tensor(rho_sq, dtype=torch.float64))
        result: F64 = out.numpy()
        return result
