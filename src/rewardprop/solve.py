"""The harmonic solve ``(I - W_UU) R_U = W_UL R_L`` on a sparse row-stochastic graph.

W is non-negative with rows summing to 1, so the solution holds absorption probabilities: every
inferred reward is a convex combination of given rewards and lies in [min R_L, max R_L]. An
unlabelled node with no directed path to a labelled node makes ``I - W_UU`` singular; such nodes
are found first, given a fallback value (the caller's inductive prediction from labelled nodes),
counted, and then held fixed like labels while the rest is solved.

With a prior weight eta > 0 (Zhu, Ghahramani and Lafferty 2003, section 6: a "dongle" node
attached to each unlabelled node, labelled with an external classifier's output) the solve is
``(I - (1 - eta) W_UU) R_U = (1 - eta) W_UL R_L + eta g_U``, g the inductive prediction: the
harmonic solution of the graph in which each unlabelled node has one more labelled neighbour,
of weight eta, holding its prediction. Every node then reaches a label, the walk ends within
1 / eta steps on average, and the system's condition number is bounded by about 2 / eta,
whatever the learned weights.
"""

from __future__ import annotations

import functools
import itertools
import warnings
import weakref
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal, get_args

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.sparse.csgraph import connected_components

from rewardprop.errors import ConvergenceWarning, DegenerateInputWarning, InputError
from rewardprop.seeding import NUMPY_RNG_LOCK

F64 = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
Solver = Literal[
    "auto",
    "direct",
    "gmres",
    "lgmres",
    "ilu_gmres",
    "amg_gmres",
    "bicgstab",
    "fixed_point",
    "torch_gmres",
]
SOLVERS: tuple[str, ...] = get_args(Solver)
#: edges lighter than this do not count as a path to a label: a set of nodes that escapes to
#: the labels only through lighter edges makes the solve as ill-conditioned as 1 / weight
EDGE_EPS = 1e-6
#: "auto" may factorise directly up to this many unknowns, and uses GMRES beyond
DIRECT_LIMIT = 20_000
#: "auto" first tries this many plain GMRES iterations (enough on well-conditioned graphs:
#: cheetah 10k in 0.4 s); when they do not reach the tolerance, GMRES preconditioned by
#: algebraic multigrid comes next (humanoid 10k: plain GMRES 595 iterations, with the
#: multigrid 41 and 3 s with its set-up, the sparse LU 78 s: a k-NN graph in many
#: dimensions fills the factors), and the factorisation only after that, below DIRECT_LIMIT
QUICK_GMRES_ITER = 300
#: below DIRECT_LIMIT the multigrid gets this many iterations before the factorisation: on
#: graphs of near one-hot rows (hammer 10k: half the rows put over 0.99 on one neighbour) it
#: does not help (1,000 iterations to 1e-6) while the LU is cheap there (0.2 s, little fill)
QUICK_AMG_ITER = 150
#: below DIRECT_LIMIT, GMRES preconditioned by incomplete LU factors (SuperLU's ILUTP with
#: these drop tolerances in turn, fill factor ILU_FILL, no pivoting: ``I - W_UU`` is an
#: M-matrix, whose incomplete factors exist) comes before the multigrid and the full LU. On
#: k-NN graphs in many dimensions the LU fills (humanoid-run 10k fold graphs: 1.2M-9.5M factor
#: entries, 0.2-4.8 s each; quadruped-run 10k: 32M-37M, 18-21 s) where these factors hold
#: 0.1M-1.3M. The coarse factors suit quadruped's graphs (36-38 iterations; finer ones need
#: 350-500 and fill 2.4M-3.6M), the fine ones the stack's residual solves on humanoid's
#: (1e-3: 650-1,600 iterations, 1e-6: 31-41) and hammer's near one-hot rows (1e-6: 17-50).
#: The coarse factors get ILU_COARSE_ITER iterations, the fine ones QUICK_ILU_ITER; a graph
#: remembers the level that answered. Measured on the stack's solves at 10k (44 systems):
#: humanoid 2.5 s for 18 (the LU 34 s), quadruped 4.7 s for 2 (41 s), hammer 10 s for 24
#: from the coarse level each time (the LU 3.9 s: little fill there)
ILU_DROP_TOLS = (1e-3, 1e-6)
ILU_FILL = 10
ILU_COARSE_ITER = 50
QUICK_ILU_ITER = 250
#: beyond DIRECT_LIMIT, when the first GMRES attempt stalls, LGMRES (restarted GMRES that keeps
#: LGMRES_OUTER error approximations from earlier cycles, ``scipy.sparse.linalg.lgmres``) with
#: the same trap preconditioner gets this many operator applications before the multigrid:
#: restarted GMRES stagnates on graphs with a large near-closed set, where keeping the earlier
#: directions does not (Meta-World hammer 100k, 89,486 unknowns, 57,836 of them in one
#: strongly connected set over edges above 0.01: GMRES 7.1e-8 after 3,000 iterations, the
#: multigrid's GMRES 5.5e-8 after 5,000 (172 s), LGMRES 1e-8 in 120 cycles, 33 s)
QUICK_LGMRES_ITER = 5_000
LGMRES_INNER = 30
LGMRES_OUTER = 3
#: up to this many unknowns "auto" factorises first: exact and cheap at any fill, where an
#: iterative answer to a relative residual of 1e-8 can be off by far more on the
#: near-disconnected small graphs of a few labels (condition numbers of 1e9)
SMALL_DIRECT = 2_000
GMRES_RESTART = 50
#: bytes the GMRES basis (restart + 1 vectors of the unknowns) may take: 50 vectors up to
#: 5M unknowns, fewer beyond (10M: 26, where 50 were 4 GB)
KRYLOV_BYTES = 2 * 1024**3
#: the shortest basis GMRES restarts with, whatever the budget
MIN_RESTART = 20


def gmres_restart(m: int) -> int:
    """GMRES's restart length for ``m`` unknowns: GMRES_RESTART within KRYLOV_BYTES."""
    return int(np.clip(KRYLOV_BYTES // (8 * max(m, 1)) - 1, MIN_RESTART, GMRES_RESTART))


#: non-zeros below which a sparse product stays on one thread
PARALLEL_NNZ = 4_000_000


def parallel_matvec(W: sp.csr_matrix, x: F64) -> F64:
    """``W @ x`` for a CSR matrix, its rows split into one block per usable core."""
    from rewardprop.threads import map_blocks, usable_cores

    n = W.shape[0]
    parts = usable_cores()
    if W.nnz < PARALLEL_NNZ or parts < 2:
        out: F64 = W @ x
        return out
    y = np.empty(n, dtype=np.result_type(W.dtype, x.dtype))
    cuts = np.searchsorted(W.indptr, np.linspace(0, W.nnz, parts + 1)[1:-1])
    bounds = np.r_[0, cuts, n]

    def block(ab: tuple[int, int]) -> None:
        a, b = ab
        lo, hi = W.indptr[a], W.indptr[b]
        view = sp.csr_matrix(
            (W.data[lo:hi], W.indices[lo:hi], W.indptr[a : b + 1] - lo), shape=(b - a, W.shape[1])
        )
        y[a:b] = view @ x

    map_blocks(block, [(int(a), int(b)) for a, b in itertools.pairwise(bounds)])
    return y


class FreeSystem(spla.LinearOperator):  # type: ignore[misc]
    """``A = I - W_FF`` on the free nodes F, applied through the whole W: ``A x`` is
    ``x - (W x_full)[F]`` with ``x_full`` zero off F. W's rows of the other nodes cost 10 %
    more per product at 10 % labels, where the block ``W_FF`` and ``A`` as matrices were two
    more copies of the graph (10M nodes: 7.5 GB). ``matrix()`` builds ``A`` for the solvers
    that need its entries (the LU, the multigrid, torch)."""

    def __init__(self, W: sp.csr_matrix, free: BoolArray, keep: float = 1.0) -> None:
        # keep: 1 - the prior weight, the share of each row's mass left on W's edges
        self.W, self.free, self.keep = W, free, keep
        self.rows = np.flatnonzero(free)
        m = self.rows.size
        super().__init__(np.dtype(np.float64), (m, m))
        self._A: sp.csr_matrix | None = None

    def off_diagonal(self, x: F64) -> F64:
        """``W_FF x``: W's product in row blocks on every core (scipy's sparse product runs
        on one thread and releases the GIL; each row's sum is the one it would be whole)."""
        full = np.zeros(self.W.shape[0])
        full[self.rows] = x
        out: F64 = parallel_matvec(self.W, full)[self.rows]
        if self.keep != 1.0:
            out *= self.keep
        return out

    def _matvec(self, x: np.ndarray) -> F64:
        x = np.asarray(x, dtype=np.float64).reshape(-1)
        return x - self.off_diagonal(x)

    def matrix(self) -> sp.csr_matrix:
        if self._A is None:
            W_ff, _ = split_rows(self.W, self.free, np.zeros(self.W.shape[0]))
            self._A = (sp.identity(W_ff.shape[0], format="csr") - self.keep * W_ff).tocsr()
        return self._A


@dataclass(frozen=True)
class SolveResult:
    """Inferred values for every node (given ones copied) and the solve's diagnostics."""

    values: F64
    solver: str
    n_iter: int
    residual: float
    n_unreachable: int
    n_unreachable_components: int
    max_bound_violation: float
    #: non-zeros of the sparse LU factors (L + U) when the direct solver answered, else 0: a
    #: measure of what one more factorisation of this graph costs that does not depend on the
    #: machine's load (humanoid-run 10k: up to 40M, hammer 10k: 1.6M)
    factor_nnz: int = 0


#: the solver that last reached the tolerance on each graph W (``auto`` only), kept apart for
#: the plain solve and the solve with an inductive prior: the held-out folds and the stack's
#: extra solves of one graph have the same conditioning, so they go straight to it instead of
#: failing the quick attempts again (hammer 10k: 0.7 s to 0.2 s). The two kinds do not share
#: it: a prior bounds the condition number, so a graph whose plain solve needed the sparse LU
#: solves with a prior by GMRES in tens of iterations (quadruped-run 10k fold graphs: 36 s
#: for the LU of 27M-40M non-zeros that the remembered plain solve sent it to, 0.03 s by GMRES)
_SOLVED_BY: dict[tuple[int, bool], str] = {}


#: ... and, where that was ``ilu_gmres``, the level of ILU_DROP_TOLS that answered
_ILU_LEVEL: dict[tuple[int, bool], int] = {}


def _solved_by(W: Any, prior: bool = False) -> str | None:
    return _SOLVED_BY.get((id(W), prior))


def _ilu_level(W: Any, prior: bool = False) -> int:
    return _ILU_LEVEL.get((id(W), prior), 0)


def _forget(key: int) -> None:
    for prior in (False, True):
        _SOLVED_BY.pop((key, prior), None)
        _ILU_LEVEL.pop((key, prior), None)


def _remember(W: Any, name: str, ilu_level: int | None = None, prior: bool = False) -> None:
    # by id (sparse matrices are unhashable), forgotten when W is collected
    key = id(W)
    if (key, False) not in _SOLVED_BY and (key, True) not in _SOLVED_BY:
        try:
            weakref.finalize(W, _forget, key)
        except TypeError:  # no weak references: nothing remembered
            return
    _SOLVED_BY[(key, prior)] = name
    if ilu_level is not None:
        _ILU_LEVEL[(key, prior)] = ilu_level


def reaching_nodes(W: sp.csr_matrix, targets: BoolArray, min_weight: float = EDGE_EPS) -> BoolArray:
    """Nodes with a directed path to any target node along edges heavier than ``min_weight``.

    Edges lighter than that (exp underflow territory) are ignored: a set of nodes joined to
    the labels only through them makes ``I - W_UU`` numerically singular.

    A breadth-first search from the targets along reversed edges, level by level: W's CSC
    form lists each node's predecessors, so the reversed graph costs 5 bytes per edge (its
    row indices and which edges are heavy), where a reversed CSR with a super-source and
    scipy's search (which converts every graph to float64) took 25.
    """
    n = W.shape[0]
    W = W.tocsr()
    heavy = sp.csr_matrix((W.data > min_weight, W.indices, W.indptr), shape=W.shape).tocsc()
    reached = np.asarray(targets, dtype=bool).copy()
    frontier = np.flatnonzero(reached)
    while frontier.size:
        found = np.zeros(n, dtype=bool)
        for rows in _row_blocks(heavy.indptr, frontier):
            pos = _positions(heavy.indptr, rows)
            found[heavy.indices[pos[heavy.data[pos]]]] = True
        found &= ~reached
        reached |= found
        frontier = np.flatnonzero(found)
    return reached


#: entries of a sparse matrix gathered at once by the row-wise passes over its arrays
GATHER_ENTRIES = 8_000_000


def _row_blocks(indptr: np.ndarray, rows: np.ndarray) -> list[np.ndarray]:
    """``rows`` in consecutive runs of at most about GATHER_ENTRIES entries."""
    lengths = np.diff(indptr)[rows]
    ends = np.cumsum(lengths)
    cuts = np.searchsorted(ends, np.arange(GATHER_ENTRIES, int(ends[-1]), GATHER_ENTRIES))
    return np.split(rows, np.unique(cuts + 1)) if cuts.size else [rows]


def _positions(indptr: np.ndarray, rows: np.ndarray) -> npt.NDArray[np.int64]:
    """The positions in a CSR (CSC) matrix's arrays of the entries of ``rows`` (columns)."""
    starts = indptr[rows].astype(np.int64)
    lengths = (indptr[rows + 1] - indptr[rows]).astype(np.int64)
    offsets = np.repeat(starts - np.r_[0, np.cumsum(lengths)[:-1]], lengths)
    out: npt.NDArray[np.int64] = offsets + np.arange(int(lengths.sum()))
    return out


def split_rows(W: sp.csr_matrix, keep: BoolArray, values: F64) -> tuple[sp.csr_matrix, F64]:
    """The block ``W[keep][:, keep]`` and ``W[keep][:, ~keep] @ values[~keep]`` in one pass.

    Done on the CSR arrays directly: scipy's column fancy-indexing of a 1M x 1M matrix with
    32M non-zeros took tens of seconds, this takes about one.
    """
    W = W.tocsr()
    rows = np.flatnonzero(keep)
    m = rows.size
    lengths = np.diff(W.indptr)[rows]
    pos = _positions(W.indptr, rows)
    cols, vals = W.indices[pos], W.data[pos]
    row_of = np.repeat(np.arange(m), lengths)
    inside = keep[cols]
    b = np.bincount(
        row_of[~inside], weights=vals[~inside] * values[cols[~inside]], minlength=m
    ).astype(np.float64)
    new_index = np.full(W.shape[0], -1, dtype=np.int64)
    new_index[rows] = np.arange(m)
    indptr = np.r_[0, np.cumsum(np.bincount(row_of[inside], minlength=m))]
    block = sp.csr_matrix((vals[inside], new_index[cols[inside]], indptr), shape=(m, m))
    return block, b


def _fixed_point(A: FreeSystem, b: F64, x0: F64, tol: float, maxiter: int) -> tuple[F64, int]:
    x = x0
    bnorm = max(float(np.linalg.norm(b)), 1e-300)
    for it in range(1, maxiter + 1):
        x_new = A.off_diagonal(x) + b
        if np.linalg.norm(x_new - x) <= tol * bnorm:
            return x_new, it
        x = x_new
    return x, maxiter


def _torch_csr(A: sp.csr_matrix, dev: Any) -> Any:
    import torch

    return torch.sparse_csr_tensor(
        torch.as_tensor(A.indptr, dtype=torch.int64),
        torch.as_tensor(A.indices, dtype=torch.int64),
        torch.as_tensor(A.data, dtype=torch.float64),
        size=A.shape,
        device=dev,
        check_invariants=False,  # scipy's CSR is valid; checking costs a pass over it
    )


def _torch_gmres(
    A: sp.csr_matrix,
    b: F64,
    x0: F64,
    tol: float,
    maxiter: int,
    device: str,
    restart: int = 50,
) -> tuple[F64, int]:
    """Restarted GMRES with the mat-vecs and the Krylov basis in torch (on CUDA when asked).

    Classical Gram-Schmidt applied twice keeps the basis orthogonal; the small Hessenberg
    least-squares problem is solved on the host with Givens rotations.
    """
    import torch

    dev = torch.device(device)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Sparse CSR tensor support is in beta")
        At = _torch_csr(A, dev)
    bt = torch.as_tensor(b, dtype=torch.float64, device=dev)
    x = torch.as_tensor(x0, dtype=torch.float64, device=dev).clone()
    bnorm = max(float(torch.linalg.norm(bt)), 1e-300)
    n = b.shape[0]
    total = 0
    while total < maxiter:
        r = bt - At @ x
        beta = float(torch.linalg.norm(r))
        if beta <= tol * bnorm:
            break
        V = torch.zeros((restart + 1, n), dtype=torch.float64, device=dev)
        V[0] = r / beta
        H = np.zeros((restart + 1, restart))
        g = np.zeros(restart + 1)
        g[0] = beta
        cs, sn = np.zeros(restart), np.zeros(restart)
        k = 0
        for j in range(restart):
            w = At @ V[j]
            h = V[: j + 1] @ w
            w = w - h @ V[: j + 1]
            h2 = V[: j + 1] @ w
            w = w - h2 @ V[: j + 1]
            col = (h + h2).cpu().numpy()
            hn = float(torch.linalg.norm(w))
            if hn > 0:
                V[j + 1] = w / hn
            for i in range(j):  # earlier rotations
                col[i], col[i + 1] = (
                    cs[i] * col[i] + sn[i] * col[i + 1],
                    (-sn[i] * col[i] + cs[i] * col[i + 1]),
                )
            denom = float(np.hypot(col[j], hn))
            cs[j], sn[j] = (col[j] / denom, hn / denom) if denom > 0 else (1.0, 0.0)
            H[: j + 1, j] = col[: j + 1]
            H[j, j] = cs[j] * col[j] + sn[j] * hn
            g[j + 1] = -sn[j] * g[j]
            g[j] = cs[j] * g[j]
            k = j + 1
            total += 1
            if abs(g[j + 1]) <= tol * bnorm or hn == 0 or total >= maxiter:
                break
        y = np.linalg.solve(np.triu(H[:k, :k]), g[:k]) if k else np.zeros(0)
        x = x + torch.as_tensor(y, device=dev) @ V[:k]
    return x.cpu().numpy().astype(np.float64), total


#: edges heavier than this join the near-closed sets of :func:`trap_preconditioner`; sets of
#: more than TRAP_MAX_NODES nodes are left out (their exact block solve could fill in). On
#: quadruped-run 1M's graph (90,000 unknowns at 100k, 900,000 at 1M) GMRES needed 2,423
#: iterations at 100k without it; with sets of edges over 0.5 (pairs only) 148 at 100k and
#: 1,081 at 1M, over 0.1 (70,310 nodes in 24,469 sets of at most 58) 81 and 100
TRAP_WEIGHT = 0.1
TRAP_MAX_NODES = 64


def trap_preconditioner(A: FreeSystem) -> spla.LinearOperator | None:
    """Block Jacobi on the near-closed sets of ``A = I - W_FF``: the strongly connected
    components of the edges heavier than TRAP_WEIGHT among free nodes, each solved exactly;
    every other node is left as it is. None when there are no such sets.

    A walk that enters such a set leaves it with a small probability: A has an eigenvalue
    that small on it, and plain GMRES needs thousands of iterations to resolve it
    (quadruped-run 100k: 2,423 iterations, 81 with this preconditioner, 60 with the
    smoothed-aggregation multigrid after its 3 s set-up; at 1M the multigrid took 277
    iterations and 324 s, this 100 and 12 s). Found from W's heavy entries alone.
    """
    W, free, m = A.W, A.free, A.shape[0]
    new_index = np.full(W.shape[0], -1, dtype=np.int32 if m < 2**31 else np.int64)
    new_index[free] = np.arange(m)
    parts: list[tuple[np.ndarray, np.ndarray]] = []
    for a in range(0, W.nnz, GATHER_ENTRIES):  # in blocks: heavy edges can be a third of W
        heavy = a + np.flatnonzero(W.data[a : a + GATHER_ENTRIES] > TRAP_WEIGHT)
        rows = np.searchsorted(W.indptr, heavy, side="right") - 1
        cols = W.indices[heavy]
        inside = free[rows] & free[cols]
        parts.append((new_index[rows[inside]], new_index[cols[inside]]))
    r = np.concatenate([q[0] for q in parts])
    c = np.concatenate([q[1] for q in parts])
    del parts
    S = sp.csr_matrix((np.ones(r.size, dtype=np.int8), (r, c)), shape=(m, m))
    _, comp = connected_components(S, directed=True, connection="strong")
    size = np.bincount(comp)
    nodes = np.flatnonzero((size[comp] > 1) & (size[comp] <= TRAP_MAX_NODES))
    if nodes.size == 0:
        return None
    # the block of A on those nodes, kept only within each set
    in_set = np.zeros(W.shape[0], dtype=bool)
    in_set[A.rows[nodes]] = True
    W_b, _ = split_rows(W, in_set, np.zeros(W.shape[0]))
    W_b = W_b.tocoo()
    same = comp[nodes[W_b.row]] == comp[nodes[W_b.col]]
    block = sp.identity(nodes.size, format="csc") - A.keep * sp.csc_matrix(
        (W_b.data[same], (W_b.row[same], W_b.col[same])), shape=W_b.shape
    )
    lu = spla.splu(block)

    def apply(x: np.ndarray) -> F64:
        y = np.array(x, dtype=np.float64).reshape(-1)
        y[nodes] = lu.solve(y[nodes])
        return y

    return spla.LinearOperator((m, m), matvec=apply, dtype=np.float64)


#: a ``quick_only`` solve whose LU factors hold more than this many non-zeros is too costly
#: to repeat (the stack's ``SLOW_FILL``): quadruped-run's 10k fold graphs 40M-48M (30-55 s per
#: solve), the largest on the study's 15 tasks 6.6M (Meta-World hammer at 1 % labels, 3.2 s)
QUICK_FILL = 10_000_000
#: the first attempts of "auto", each with a short iteration budget, and the solver each is
QUICK = {
    "quick_gmres": "gmres",
    "quick_lgmres": "lgmres",
    "quick_ilu": "ilu_gmres",
    "quick_amg": "amg_gmres",
}


def ilu_preconditioner(A: sp.csc_matrix, drop_tol: float) -> spla.LinearOperator | None:
    """Incomplete LU factors of ``A = I - W_UU`` as a preconditioner (None where SuperLU finds
    a zero pivot: the next solver answers)."""
    try:
        ilu = spla.spilu(A, drop_tol=drop_tol, fill_factor=ILU_FILL, diag_pivot_thresh=0.0)
    except RuntimeError:
        return None
    return spla.LinearOperator(A.shape, ilu.solve, dtype=np.float64)


def _ilu_gmres(
    A: FreeSystem, b: F64, tol: float, last_maxiter: int, start: int = 0
) -> tuple[F64, int, int] | None:
    """GMRES preconditioned by incomplete LU factors, from level ``start`` of ILU_DROP_TOLS on
    (coarse first), each started from its factors' own answer ``M b``, not from the caller's
    start or a failed attempt's: their errors lie along the near-closed sets, which the
    factors resolve slowly (humanoid-run 10k: 2-3 iterations from ``M b``, 50-1,000 from one
    propagation step). Returns the answer, the iterations over every level tried and the
    level of the answer; None when no factors exist."""
    matrix = A.matrix().tocsc()
    out: tuple[F64, int, int] | None = None
    total = 0
    bnorm = max(float(np.linalg.norm(b)), 1e-300)
    last = len(ILU_DROP_TOLS) - 1
    for level in range(start, last + 1):
        M = ilu_preconditioner(matrix, ILU_DROP_TOLS[level])
        if M is None:
            continue
        limit = last_maxiter if level == last else ILU_COARSE_ITER
        x, it = _krylov("gmres", A, b, np.asarray(M @ b), tol, limit, M=M)
        total += it
        out = (x, total, level)
        if np.all(np.isfinite(x)) and np.linalg.norm(b - A @ x) <= tol * bnorm:
            break
    return out


def amg_preconditioner(A: sp.csr_matrix) -> spla.LinearOperator:
    """One V-cycle of smoothed-aggregation multigrid (pyamg) for ``A = I - W_UU``.

    A is a non-symmetric M-matrix (W is row-stochastic): aggregation groups the nodes that a
    random walk moves between almost freely (the near-closed cycles that make the graph
    ill-conditioned), and the coarse levels solve for them together.
    """
    import pyamg

    # pyamg's spectral-radius estimate starts from numpy's global random state: seeded here
    # (and the caller's state restored) so that a seeded run reproduces bit for bit, under a
    # lock: the stack's fits solve in parallel threads
    with NUMPY_RNG_LOCK:
        state = np.random.get_state()  # noqa: NPY002
        try:
            np.random.seed(0)  # noqa: NPY002
            ml = pyamg.smoothed_aggregation_solver(A, symmetry="nonsymmetric")
        finally:
            np.random.set_state(state)  # noqa: NPY002
    return ml.aspreconditioner(cycle="V")


def _krylov(
    method: str,
    A: sp.csr_matrix | spla.LinearOperator,
    b: F64,
    x0: F64,
    tol: float,
    maxiter: int,
    M: spla.LinearOperator | None = None,
) -> tuple[F64, int]:
    count = [0]
    restart = gmres_restart(b.shape[0])

    def cb(_: object) -> None:
        count[0] += 1

    if method == "lgmres":
        # scipy's lgmres calls back once per cycle: count the operator applications instead
        def apply(v: F64) -> F64:
            count[0] += 1
            return np.asarray(A @ v)

        op = spla.LinearOperator(A.shape, matvec=apply, dtype=np.float64)
        x, _info = spla.lgmres(
            op,
            b,
            x0=x0,
            rtol=tol,
            atol=0.0,
            # scipy counts cycles; maxiter bounds the operator applications
            maxiter=max(1, -(-maxiter // (LGMRES_INNER + LGMRES_OUTER))),
            M=M,
            inner_m=LGMRES_INNER,
            outer_k=LGMRES_OUTER,
        )
        return np.asarray(x, dtype=np.float64), count[0]
    if method == "gmres":
        x, _info = spla.gmres(
            A,
            b,
            x0=x0,
            rtol=tol,
            atol=0.0,
            restart=restart,
            # scipy counts restart cycles; maxiter bounds the inner iterations
            maxiter=max(1, -(-maxiter // restart)),
            M=M,
            callback=cb,
            callback_type="pr_norm",
        )
    else:
        x, _info = spla.bicgstab(A, b, x0=x0, rtol=tol, atol=0.0, maxiter=maxiter, callback=cb)
    return np.asarray(x, dtype=np.float64), count[0]


def harmonic_solve(
    W: sp.csr_matrix,
    labelled: BoolArray,
    rewards: F64,
    fallback: F64 | Callable[[BoolArray, BoolArray], F64] | None = None,
    solver: Solver = "auto",
    tol: float = 1e-8,
    maxiter: int = 5_000,
    x0: F64 | None = None,
    device: str = "cpu",
    warn: bool = True,
    prior_weight: float = 0.0,
    quick_only: bool = False,
) -> SolveResult:
    """Solve for the unlabelled nodes; return values for all nodes.

    Parameters
    ----------
    W : (Z, Z) sparse row-stochastic matrix (rows of labelled nodes are ignored)
    labelled : (Z,) bool
    rewards : (Z,) given rewards where ``labelled`` (other entries ignored)
    fallback : (Z,) values for unlabelled nodes that cannot reach a label, or a function
        ``(labelled, nodes) -> values of those nodes`` (called only when such nodes exist);
        if None their value is the mean given reward
    x0 : (Z,) initial values for the iterative solvers (default: one propagation step from
        the mean given reward)
    device : where ``torch_gmres`` runs; on a CUDA device ``auto`` starts with it
    warn : False leaves the unreachable nodes to ``n_unreachable`` instead of a warning (for
        callers that count them over many solves, in threads, where catching warnings would
        change the process's global warning state under another thread's feet)
    prior_weight : eta in [0, 1): each unlabelled node's link to its ``fallback`` value
        (module docstring); 0 is the plain harmonic solution. With eta > 0 ``fallback`` is
        the prior of every unlabelled node, no node is unreachable, and the iterative
        solvers start from the prior unless ``x0`` is given
    solver : ``auto`` (GMRES for QUICK_GMRES_ITER iterations, preconditioned by an exact
        solve on each near-closed set of nodes (:func:`trap_preconditioner`); then, up to
        DIRECT_LIMIT unknowns, GMRES preconditioned by incomplete LU factors, by algebraic
        multigrid, and the direct factorisation; beyond it LGMRES with the same
        preconditioner for QUICK_LGMRES_ITER operator applications, then GMRES preconditioned
        by algebraic multigrid; torch GMRES on CUDA), ``direct``, ``gmres``, ``lgmres``,
        ``ilu_gmres``, ``amg_gmres``, ``bicgstab``, ``fixed_point`` or ``torch_gmres``. Each
        solve's relative residual is checked; a solver that misses ``tol`` by more than 100x
        is replaced by the next one.
    quick_only : with ``auto``, only its quick GMRES, the incomplete factors and the
        factorisation, in that order; :class:`CostlySolveError` when none reaches ``tol`` or the
        LU factors hold more than QUICK_FILL non-zeros. The multigrid is left out: its
        set-up costs seconds, and a graph that remembers it sends later solves to its full
        iterations (quadruped-run's 10k fold graphs: 14-25 s per solve). For optional extra
        solves whose cost must stay bounded: a caller leaves them out on graphs whose plain
        solve needs more (those graphs' LU: 40M-48M non-zeros, 30-55 s per solve)
    """
    if solver not in SOLVERS:
        raise InputError("solver", f"unknown solver {solver!r}", f"use one of {SOLVERS}")
    if not 0.0 <= prior_weight < 1.0:
        raise InputError("prior_weight", f"is {prior_weight}", "use a weight in [0, 1)")
    n = W.shape[0]
    lab = np.asarray(labelled, dtype=bool)
    r_l = rewards[lab]
    lo, hi = float(r_l.min()), float(r_l.max())
    values = np.array(rewards, dtype=np.float64)

    def fallback_of(nodes: BoolArray) -> F64:
        if fallback is None:
            return np.full(int(nodes.sum()), float(r_l.mean()))
        if callable(fallback):
            return np.clip(fallback(lab, nodes), lo, hi)
        return np.clip(np.asarray(fallback)[nodes], lo, hi)

    # a prior bounds the condition number: such solves keep their own solver memory
    with_prior = prior_weight > 0
    reach = np.ones(n, dtype=bool) if with_prior else reaching_nodes(W, lab)
    unreachable = ~lab & ~reach
    n_unreach = int(unreachable.sum())
    n_comp = 0
    if n_unreach:
        sub, _ = split_rows(W, unreachable, np.zeros(n))
        n_comp = int(connected_components(sub, directed=True, connection="weak")[0])
        values[unreachable] = fallback_of(unreachable)
    if n_unreach and warn:
        warnings.warn(
            f"{n_unreach} unlabelled node(s) in {n_comp} component(s) have no path to a "
            "labelled node; they get the fallback (nearest labelled neighbours)",
            DegenerateInputWarning,
            stacklevel=2,
        )
    free = ~lab & reach
    m = int(free.sum())
    if m == 0:
        return SolveResult(values, "none", 0, 0.0, n_unreach, n_comp, 0.0)
    A = FreeSystem(W, free, keep=1.0 - prior_weight)
    fixed = np.where(free, 0.0, values)
    b = parallel_matvec(W, fixed)[A.rows]  # W_FL R_L (and the unreachable nodes' fallbacks)
    del fixed
    prior = None
    if with_prior:
        prior = fallback_of(free)
        b *= A.keep
        b += prior_weight * prior
    order: list[str]
    remembered = _solved_by(W, with_prior)
    if solver != "auto":
        order = [solver]
    elif device.startswith("cuda"):
        order = ["torch_gmres"]
    elif m <= SMALL_DIRECT or (remembered == "direct" and m <= DIRECT_LIMIT):
        order = ["direct"]
    elif remembered == "amg_gmres":
        order = ["amg_gmres"]
    elif remembered == "ilu_gmres" and m <= DIRECT_LIMIT:
        order = ["quick_ilu", "direct"]
    elif m <= DIRECT_LIMIT:
        order = ["quick_gmres", "quick_ilu", "quick_amg", "direct"]
    elif remembered == "lgmres":
        order = ["quick_lgmres", "amg_gmres"]
    else:
        order = ["quick_gmres", "quick_lgmres", "amg_gmres"]
    if quick_only and solver == "auto":
        order = [n for n in order if n in ("quick_gmres", "quick_ilu", "direct")]
        if not order:
            raise CostlySolveError(f"{m:,} unknowns that only the multigrid answered before")
    else:
        for fallback_solver in ("amg_gmres", "gmres", "direct", "bicgstab"):
            if fallback_solver not in order:
                order.append(fallback_solver)
    if x0 is None and prior is not None:
        x_start = prior.copy()
    elif x0 is None:
        # one propagation step from the mean given reward
        x_start = A.off_diagonal(np.full(m, float(r_l.mean()))) + b
    else:
        x_start = np.asarray(x0, dtype=np.float64)[free]
    bnorm = max(float(np.linalg.norm(b)), 1e-300)
    best: tuple[float, F64, str, int] | None = None
    factor_nnz = 0
    ilu_level = 0
    # built once per solve, shared by the GMRES and LGMRES attempts
    traps = functools.cache(functools.partial(trap_preconditioner, A))

    for name in order:
        if name == "direct" and m > 200_000 and solver != "direct":
            continue
        if name == "direct":
            # splu, not spsolve: the same SuperLU factorisation (bit for bit), with its fill
            it = 1
            try:
                lu = spla.splu(A.matrix().tocsc())
            except RuntimeError:  # exactly singular: no answer here, as spsolve's NaNs said
                x = np.full(m, np.nan)
            else:
                x = np.asarray(lu.solve(b), dtype=np.float64)
                factor_nnz = int(lu.L.nnz + lu.U.nnz)
                if quick_only and factor_nnz > QUICK_FILL:
                    raise CostlySolveError(
                        f"{m:,} unknowns needed the sparse LU, {factor_nnz:,} non-zeros in "
                        f"its factors (more than {QUICK_FILL:,})"
                    )
        elif name == "quick_gmres":
            x, it = _krylov("gmres", A, b, x_start, tol, QUICK_GMRES_ITER, M=traps())
        elif name in ("lgmres", "quick_lgmres"):
            limit = QUICK_LGMRES_ITER if name == "quick_lgmres" else maxiter
            x, it = _krylov("lgmres", A, b, x_start, tol, limit, M=traps())
        elif name in ("ilu_gmres", "quick_ilu"):
            got = _ilu_gmres(
                A,
                b,
                tol,
                QUICK_ILU_ITER if name == "quick_ilu" else maxiter,
                _ilu_level(W, with_prior),
            )
            if got is None:
                continue
            x, it, ilu_level = got
        elif name in ("amg_gmres", "quick_amg"):
            limit = QUICK_AMG_ITER if name == "quick_amg" else maxiter
            M = amg_preconditioner(A.matrix())
            x, it = _krylov("gmres", A.matrix(), b, x_start, tol, limit, M=M)
        elif name == "fixed_point":
            x, it = _fixed_point(A, b, x_start, tol, maxiter)
        elif name == "torch_gmres":
            x, it = _torch_gmres(A.matrix(), b, x_start, tol, maxiter, device)
        else:
            x, it = _krylov(name, A, b, x_start, tol, maxiter)
        res = float(np.linalg.norm(b - A @ x) / bnorm) if np.all(np.isfinite(x)) else np.inf
        if name in QUICK:
            if res <= tol:
                best = (res, x, QUICK[name], it)
                break
            # expected on ill-conditioned graphs: the next solver starts from here
            x_start = x if np.all(np.isfinite(x)) else x_start
            continue
        if best is None or res < best[0]:
            best = (res, x, name, it)
        if res <= 100 * tol:
            break
        warnings.warn(
            f"solver {name} stopped at relative residual {res:.2e} (tol {tol:.0e}); "
            "trying the next solver",
            ConvergenceWarning,
            stacklevel=2,
        )
    if best is None and quick_only:
        raise CostlySolveError(f"{m:,} unknowns: no quick solver reached {tol:.0e}")
    assert best is not None
    res, x, name, it = best
    if solver == "auto" and res <= 100 * tol:
        _remember(W, name, ilu_level if name == "ilu_gmres" else None, with_prior)
    if not np.isfinite(res) or res > 1e-3:
        raise UnsolvableError(
            f"no solver reached a usable residual (best {res:.2e} with {name}); "
            "the graph may be badly conditioned: try a larger k or more labels"
        )
    violation = float(max(0.0, lo - x.min(), x.max() - hi))
    values[free] = np.clip(x, lo, hi)
    return SolveResult(
        values, name, it, res, n_unreach, n_comp, violation, factor_nnz if name == "direct" else 0
    )


class CostlySolveError(RuntimeError):
    """A ``quick_only`` solve that the quick solvers could not answer."""


class UnsolvableError(RuntimeError):
    """No solver reached a usable residual (1e-3): the graph is too badly conditioned for a
    plain solve with these known values (a prior, ``prior_weight > 0``, bounds it)."""


@dataclass(frozen=True, eq=False)
class SparseGraph:
    """A sparse row-stochastic W with its solver settings; ``solve`` is
    :func:`harmonic_solve` (the dense exact mode's ``DenseGraph`` has the same ``solve``)."""

    W: sp.csr_matrix
    solver: Solver = "auto"
    tol: float = 1e-8
    device: str = "cpu"

    def solve(
        self,
        lab: BoolArray,
        rewards: F64,
        fallback: Callable[[BoolArray, BoolArray], F64],
        x0: F64 | None = None,
        tol: float | None = None,
        prior_weight: float = 0.0,
    ) -> SolveResult:
        return harmonic_solve(
            self.W,
            lab,
            rewards,
            fallback,
            solver=self.solver,
            tol=self.tol if tol is None else tol,
            x0=x0,
            device=self.device,
            prior_weight=prior_weight,
        )
