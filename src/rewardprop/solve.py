"""The harmonic solve ``(I - W_UU) R_U = W_UL R_L`` on a sparse row-stochastic graph.

W is non-negative with rows summing to 1, so the solution holds absorption probabilities: every
inferred reward is a convex combination of given rewards and lies in [min R_L, max R_L]. An
unlabelled node with no directed path to a labelled node makes ``I - W_UU`` singular; such nodes
are found first, given a fallback value (the caller's inductive prediction from labelled nodes),
counted, and then held fixed like labels while the rest is solved.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.sparse.csgraph import breadth_first_order, connected_components

from rewardprop.errors import ConvergenceWarning, DegenerateInputWarning, InputError

F64 = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
Solver = Literal["auto", "direct", "gmres", "bicgstab", "fixed_point"]
SOLVERS = ("auto", "direct", "gmres", "bicgstab", "fixed_point")
#: edges lighter than this do not count as a path to a label
EDGE_EPS = 1e-10
#: "auto" factorises directly up to this many unknowns, then uses GMRES
DIRECT_LIMIT = 20_000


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


def reaching_nodes(W: sp.csr_matrix, targets: BoolArray, min_weight: float = EDGE_EPS) -> BoolArray:
    """Nodes with a directed path to any target node along edges heavier than ``min_weight``.

    Edges lighter than that (exp underflow territory) are ignored: a set of nodes joined to
    the labels only through them makes ``I - W_UU`` numerically singular.
    """
    n = W.shape[0]
    # reverse every edge and add a super-source pointing at the targets, then one BFS
    coo = W.tocoo()
    keep = coo.data > min_weight
    rows = np.concatenate([coo.col[keep], np.full(int(targets.sum()), n)])
    cols = np.concatenate([coo.row[keep], np.flatnonzero(targets)])
    rev = sp.csr_matrix((np.ones(rows.shape[0], dtype=np.int8), (rows, cols)), shape=(n + 1, n + 1))
    order = breadth_first_order(rev, n, directed=True, return_predecessors=False)
    out = np.zeros(n + 1, dtype=bool)
    out[order] = True
    return out[:n]


def _fixed_point(
    A_off: sp.csr_matrix, b: F64, x0: F64, tol: float, maxiter: int
) -> tuple[F64, int]:
    x = x0
    bnorm = max(float(np.linalg.norm(b)), 1e-300)
    for it in range(1, maxiter + 1):
        x_new = A_off @ x + b
        if np.linalg.norm(x_new - x) <= tol * bnorm:
            return x_new, it
        x = x_new
    return x, maxiter


def _krylov(
    method: str, A: sp.csr_matrix, b: F64, x0: F64, tol: float, maxiter: int
) -> tuple[F64, int]:
    count = [0]

    def cb(_: object) -> None:
        count[0] += 1

    if method == "gmres":
        x, _info = spla.gmres(
            A,
            b,
            x0=x0,
            rtol=tol,
            atol=0.0,
            restart=50,
            maxiter=maxiter,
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
    fallback: F64 | Callable[[BoolArray], F64] | None = None,
    solver: Solver = "auto",
    tol: float = 1e-8,
    maxiter: int = 20_000,
    x0: F64 | None = None,
) -> SolveResult:
    """Solve for the unlabelled nodes; return values for all nodes.

    Parameters
    ----------
    W : (Z, Z) sparse row-stochastic matrix (rows of labelled nodes are ignored)
    labelled : (Z,) bool
    rewards : (Z,) given rewards where ``labelled`` (other entries ignored)
    fallback : (Z,) values for unlabelled nodes that cannot reach a label, or a function of
        the labelled mask that returns them (called only when such nodes exist); if None their
        value is the mean given reward
    x0 : (Z,) initial values for the iterative solvers (default: one propagation step from
        the mean given reward)
    solver : ``auto`` (direct up to DIRECT_LIMIT unknowns, GMRES beyond), ``direct``,
        ``gmres``, ``bicgstab`` or ``fixed_point``. Each solve's relative residual is
        checked; a solver that misses ``tol`` by more than 100x is replaced by the next one.
    """
    if solver not in SOLVERS:
        raise InputError("solver", f"unknown solver {solver!r}", f"use one of {SOLVERS}")
    n = W.shape[0]
    lab = np.asarray(labelled, dtype=bool)
    r_l = rewards[lab]
    lo, hi = float(r_l.min()), float(r_l.max())
    values = np.array(rewards, dtype=np.float64)
    reach = reaching_nodes(W, lab)
    unreachable = ~lab & ~reach
    n_unreach = int(unreachable.sum())
    n_comp = 0
    if n_unreach:
        sub = W[unreachable][:, unreachable]
        n_comp = int(connected_components(sub, directed=True, connection="weak")[0])
        if fallback is None:
            fb = np.full(n, float(r_l.mean()))
        elif callable(fallback):
            fb = fallback(lab)
        else:
            fb = fallback
        values[unreachable] = np.clip(fb[unreachable], lo, hi)
        warnings.warn(
            f"{n_unreach} unlabelled node(s) in {n_comp} component(s) have no path to a "
            "labelled node; they get the fallback (nearest labelled neighbours)",
            DegenerateInputWarning,
            stacklevel=2,
        )
    free = ~lab & reach
    fixed = ~free
    m = int(free.sum())
    if m == 0:
        return SolveResult(values, "none", 0, 0.0, n_unreach, n_comp, 0.0)
    W_free = W[free]
    W_ff = W_free[:, free].tocsr()
    b = W_free[:, fixed] @ values[fixed]
    A = (sp.identity(m, format="csr") - W_ff).tocsr()
    order = [solver] if solver != "auto" else (["direct"] if m <= DIRECT_LIMIT else ["gmres"])
    for fallback_solver in ("gmres", "direct", "bicgstab"):
        if fallback_solver not in order:
            order.append(fallback_solver)
    if x0 is None:
        # one propagation step from the mean given reward
        x_start = W_ff @ np.full(m, float(r_l.mean())) + b
    else:
        x_start = np.asarray(x0, dtype=np.float64)[free]
    bnorm = max(float(np.linalg.norm(b)), 1e-300)
    best: tuple[float, F64, str, int] | None = None
    for name in order:
        if name == "direct" and m > 200_000 and solver != "direct":
            continue
        if name == "direct":
            x = np.asarray(spla.spsolve(A.tocsc(), b), dtype=np.float64)
            it = 1
        elif name == "fixed_point":
            x, it = _fixed_point(W_ff, b, x_start, tol, maxiter)
        else:
            x, it = _krylov(name, A, b, x_start, tol, maxiter)
        res = float(np.linalg.norm(b - A @ x) / bnorm) if np.all(np.isfinite(x)) else np.inf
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
    assert best is not None
    res, x, name, it = best
    if not np.isfinite(res) or res > 1e-3:
        raise RuntimeError(
            f"no solver reached a usable residual (best {res:.2e} with {name}); "
            "the graph may be badly conditioned: try a larger k or more labels"
        )
    violation = float(max(0.0, lo - x.min(), x.max() - hi))
    values[free] = np.clip(x, lo, hi)
    return SolveResult(values, name, it, res, n_unreach, n_comp, violation)
