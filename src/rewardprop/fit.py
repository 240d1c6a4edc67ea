"""Learning the edge energy f_theta from the labelled nodes (TRAIN's graph training step).

Among the training labels, each node predicts its own reward from its k nearest labelled
neighbours, leaving itself out: ``xi_l = sum_k W_lk r_k``. We minimise
``H = 1/(2|L|) sum_l (xi_l - r_l)^2`` over theta.

The leave-one-out loss has a degenerate optimum (theta -> infinity: every row one-hot, the
gradient vanishes). So the fit (1) starts from a per-factor length scale (mean squared factor
distance of random pairs), (2) searches one global scale on a log grid, (3) runs L-BFGS-B on
log theta inside a box of +-3 around the current point, (4) re-runs the neighbour search after
theta moves, for a few rounds, and (5) keeps the round with the best held-out MSE.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.optimize import minimize

from rewardprop.errors import InputError
from rewardprop.graph.edges import (
    Energy,
    MLPEnergy,
    contract_last,
    edge_energies,
    edge_weights,
    factor_sq_distances,
    linear_energy,
    row_chunks,
    softmax_neg,
    top_k_by_energy,
)
from rewardprop.graph.features import FeatureLayout
from rewardprop.graph.model import EdgeModel, candidate_count, scale_columns
from rewardprop.graph.neighbours import NeighbourIndex, knn
from rewardprop.metrics import location_scale
from rewardprop.seeding import make_rng
from rewardprop.threads import map_blocks

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
#: cached (n, k, F) distances above this many bytes are recomputed per evaluation instead
CACHE_BYTES = 256 * 2**20
#: ... and kept in float32 when their float64 copy would take more than this: each of the
#: fit's ~200 loss evaluations reads the whole cache, so it costs its size in memory traffic
#: (humanoid-run 100k: 8k queries x 32 x 87 factors, 178 MB in float64, 39 ms an
#: evaluation); the study's 10k fits (18 MB) stay in float64
FLOAT64_CACHE_BYTES = 64 * 2**20
SCALE_GRID = np.logspace(-1.0, 4.0, 21)


@dataclass
class FitResult:
    """Outcome of the graph training."""

    theta: F64
    energy: Energy
    val_mse: float | None
    train_loss: float
    mean_max_weight: float
    n_evaluations: int
    history: list[dict[str, float]] = field(default_factory=list)
    mlp: MLPEnergy | None = None
    search_seconds: float = 0.0

    def diagnostics(self) -> dict[str, Any]:
        """What the estimator reports of the fit (``diagnostics_``)."""
        return {
            "fit_history": self.history,
            "fit_mean_max_weight": self.mean_max_weight,
            "fit_val_mse_inductive": self.val_mse,
            "fit_evaluations": self.n_evaluations,
            "fit_search_seconds": self.search_seconds,
        }


def fixed_theta(fw: Any, names: list[str], layout: FeatureLayout) -> F64:
    """Theta of the kept factors from fixed weights (by factor name, or one per factor)."""
    if isinstance(fw, dict):
        unknown = sorted(set(fw) - set(names))
        if unknown:
            raise InputError(
                "factor_weights", f"unknown factor names {unknown}", f"use names from {names}"
            )
        full = np.array([float(fw.get(n, 0.0)) for n in names])
    else:
        full = np.asarray(fw, dtype=np.float64).reshape(-1)
        if full.size != len(names):
            raise InputError(
                "factor_weights",
                f"has {full.size} weights for {len(names)} factors",
                "give one weight per factor",
            )
    if not np.all(np.isfinite(full)) or np.any(full < 0):
        raise InputError("factor_weights", "has negative or non-finite values", "use >= 0")
    out: F64 = full[layout.kept_factors]
    return out


def initial_theta(layout: FeatureLayout, p: float) -> F64:
    """theta_f = 1 / (F * E[rho_f^2]) for standardised features, so each factor starts on one scale.

    For p = 2 the mean squared distance of two rows of standardised columns is exactly twice the
    factor's width; for other p the width enters as ``width**(2/p)``. Depending on no sample,
    the start (and so the fit) is the same under any reordering of the data.
    """
    widths = np.diff(np.r_[layout.factor_starts, layout.n_features]).astype(np.float64)
    power = 0.0 if p == float("inf") else 2.0 / p
    out: F64 = 1.0 / (layout.n_factors * 2.0 * widths**power)
    return out


class LeaveOneOut:
    """The leave-one-out loss H and its analytic gradient on a fixed neighbour set."""

    def __init__(
        self,
        X: np.ndarray,
        r: F64,
        queries: I64,
        neighbours: I64,
        layout: FeatureLayout,
        p: float,
    ) -> None:
        self.X = X
        self.r = r
        self.queries = queries
        self.neighbours = neighbours
        self.starts = layout.factor_starts
        self.p = p
        self.n_evaluations = 0
        nq, k = neighbours.shape
        self.chunks = row_chunks(nq, k, X.shape[1])
        self.cache: list[np.ndarray] | None = None
        size = nq * k * layout.n_factors
        if size * 8 <= FLOAT64_CACHE_BYTES:
            self.cache = map_blocks(self._rho_sq, self.chunks)
        elif size * 4 <= CACHE_BYTES:
            # float32 rather than recomputed at every evaluation (humanoid-run 1M: 20k queries
            # x 32 x 87 factors, 0.30 s an evaluation recomputed, 145 of them); the loss and
            # gradient still sum in float64 across blocks
            self.cache = map_blocks(lambda sl: self._rho_sq(sl).astype(np.float32), self.chunks)

    def _rho_sq(self, sl: slice) -> F64:
        return factor_sq_distances(
            self.X[self.queries[sl]], self.X, self.neighbours[sl], self.starts, self.p
        )

    def rho_sq(self, i: int) -> np.ndarray:
        """Block i's factor distances: cached (float32 beyond FLOAT64_CACHE_BYTES), or computed
        now in float64 (one block in memory at a time beyond CACHE_BYTES)."""
        return self.cache[i] if self.cache is not None else self._rho_sq(self.chunks[i])

    def loss_grad(self, log_theta: F64) -> tuple[float, F64]:
        theta = np.exp(log_theta)
        self.n_evaluations += 1
        nq = self.queries.shape[0]

        def block(i: int) -> tuple[float, F64]:
            sl = self.chunks[i]
            rho_sq = self.rho_sq(i)
            # a float32 cache is contracted in float32 (an upcast would copy it each time)
            th = theta.astype(rho_sq.dtype, copy=False)
            w = softmax_neg(contract_last(rho_sq, th).astype(np.float64, copy=False))
            r_nb = self.r[self.neighbours[sl]]
            xi = np.einsum("ij,ij->i", w, r_nb)
            err = xi - self.r[self.queries[sl]]
            # d xi / d theta_f = -sum_k w_k (r_k - xi) rho_kf^2
            coef = err[:, None] * w * (r_nb - xi[:, None])
            g = coef.reshape(-1).astype(rho_sq.dtype, copy=False) @ rho_sq.reshape(
                -1, rho_sq.shape[-1]
            )
            return 0.5 * float(err @ err), np.asarray(g, dtype=np.float64)

        total = 0.0
        grad = np.zeros_like(theta)
        for part, g in map_blocks(block, range(len(self.chunks))):  # summed in block order
            total += part
            grad -= g
        return total / nq, grad * theta / nq

    def max_weight(self, theta: F64) -> float:
        vals = [
            softmax_neg(contract_last(self.rho_sq(i), theta).astype(np.float64)).max(axis=1)
            for i in range(len(self.chunks))
        ]
        return float(np.concatenate(vals).mean())


def fit_linear(
    X_train: np.ndarray,
    r_train: F64,
    X_val: np.ndarray | None,
    r_val: F64 | None,
    layout: FeatureLayout,
    p: float,
    k: int,
    *,
    rounds: int = 3,
    max_queries: int | None = 20_000,
    max_iter: int = 60,
    backend: Any = "auto",
    device: str = "cpu",
    seed: int = 0,
    progress: Callable[[str], None] | None = None,
) -> FitResult:
    """Fit theta of the linear energy on training labels; early stopping on validation labels."""
    n = X_train.shape[0]
    mu, sd = location_scale(r_train)
    r = (r_train - mu) / sd
    rv = None if r_val is None else (r_val - mu) / sd
    k_train = min(k, n - 1)
    n_cand = candidate_count(k_train, n - 1, p == 2.0)
    rng = make_rng(seed)
    queries = np.arange(n, dtype=np.int64)
    if max_queries is not None and n > max_queries:
        queries = np.sort(rng.choice(n, max_queries, replace=False)).astype(np.int64)
    theta = initial_theta(layout, p)
    history: list[dict[str, float]] = []
    n_eval = 0

    search_seconds = [0.0]
    # the rounds' searches by theta: the final graph's is one of them when the best round
    # was not the last, and is then not searched again
    searched: dict[bytes, I64] = {}
    # the index of the training points in each theta's space: a round's validation queries
    # and the next round's leave-one-out search share it (humanoid-run 1M: 80k points in 88
    # dimensions, 7 s an HNSW build); the last two are kept
    indexes: dict[bytes, NeighbourIndex] = {}
    n_val = 0 if X_val is None else X_val.shape[0]

    def index_for(th: F64) -> NeighbourIndex:
        key = th.tobytes()
        if key not in indexes:
            t0 = time.perf_counter()
            if len(indexes) >= 2:
                del indexes[next(iter(indexes))]
            # flat or HNSW as each of the two searches would choose on its own (their sum
            # had put drawer-open 1M's exact searches of 80k points on HNSW: MSE +4 %)
            indexes[key] = NeighbourIndex(
                scale_columns(X_train, th, layout.owner),
                n_cand + 1,
                max(queries.size, n_val),
                backend=backend,
                device=device,
                seed=seed,
            )
            search_seconds[0] += time.perf_counter() - t0
        return indexes[key]

    def neighbours_for(th: F64) -> I64:
        key = th.tobytes()
        if key in searched:
            return searched[key]
        index = index_for(th)
        t0 = time.perf_counter()
        res = index.search(n_cand, query_rows=queries)
        search_seconds[0] += time.perf_counter() - t0
        idx = res.indices
        e = edge_energies(
            X_train[queries], X_train, idx, layout.factor_starts, p, linear_energy(th)
        )
        searched[key] = top_k_by_energy(e, idx, k_train)[1]
        return searched[key]

    def validate(th: F64) -> float | None:
        if X_val is None or rv is None or len(rv) == 0:
            return None
        model = EdgeModel(layout, p, linear_energy(th), th, k, True, backend, device, seed)
        pred = model.predict(X_val, X_train, r, k=k, n_candidates=n_cand, index=index_for(th))
        return float(np.mean((pred - rv) ** 2)) * sd * sd

    # (1)-(2): one global scale on a grid; the neighbour ranking does not depend on it
    loo = LeaveOneOut(X_train, r, queries, neighbours_for(theta), layout, p)
    losses = [loo.loss_grad(np.log(theta * c))[0] for c in SCALE_GRID]
    theta = theta * SCALE_GRID[int(np.argmin(losses))]
    n_eval += loo.n_evaluations
    best_theta, best_val, best_loss = theta.copy(), validate(theta), float(min(losses))
    history.append({"round": 0.0, "train_loss": best_loss, "val_mse": _nan(best_val)})
    for rnd in range(1, rounds + 1):
        if progress is not None:
            progress(f"fit round {rnd}/{rounds}")
        if rnd > 1:
            loo = LeaveOneOut(X_train, r, queries, neighbours_for(theta), layout, p)
        phi0 = np.log(theta)
        opt = minimize(
            loo.loss_grad,
            phi0,
            jac=True,
            method="L-BFGS-B",
            bounds=list(zip(phi0 - 3.0, phi0 + 3.0, strict=True)),
            options={"maxiter": max_iter},
        )
        n_eval += loo.n_evaluations
        theta = np.exp(opt.x)
        val = validate(theta)
        history.append({"round": float(rnd), "train_loss": float(opt.fun), "val_mse": _nan(val)})
        better = (
            val < best_val
            if (val is not None and best_val is not None)
            else (float(opt.fun) < best_loss)
        )
        if better:
            best_theta, best_val, best_loss = theta.copy(), val, float(opt.fun)
    final = LeaveOneOut(X_train, r, queries, neighbours_for(best_theta), layout, p)
    return FitResult(
        theta=best_theta,
        energy=linear_energy(best_theta),
        val_mse=best_val,
        train_loss=best_loss * sd * sd,
        mean_max_weight=final.max_weight(best_theta),
        n_evaluations=n_eval,
        history=history,
        search_seconds=search_seconds[0],
    )


def fit_mlp(
    linear: FitResult,
    X_train: np.ndarray,
    r_train: F64,
    X_val: np.ndarray | None,
    r_val: F64 | None,
    layout: FeatureLayout,
    p: float,
    k: int,
    *,
    hidden: int = 32,
    epochs: int = 300,
    lr: float = 1e-2,
    max_queries: int = 10_000,
    backend: Any = "auto",
    device: str = "cpu",
    seed: int = 0,
) -> FitResult:
    """The MLP energy, started from the fitted linear energy and trained on the same loss.

    Candidates are 2k neighbours in the linear-theta space; the MLP re-weights them. Training
    stops at the epoch with the best held-out MSE.
    """
    import torch

    n = X_train.shape[0]
    mu, sd = location_scale(r_train)
    r = (r_train - mu) / sd
    n_cand = candidate_count(k, n - 1, exact_top_k=False)  # the MLP re-ranks
    theta = linear.theta
    res = knn(
        scale_columns(X_train, theta, layout.owner),
        n_cand,
        backend=backend,
        device=device,
        seed=seed,
    )
    queries = np.arange(n)
    if n > max_queries:
        queries = np.sort(make_rng(seed).choice(n, max_queries, replace=False))
    idx = res.indices[queries]
    rho = torch.as_tensor(
        factor_sq_distances(X_train[queries], X_train, idx, layout.factor_starts, p)
    )
    r_t = torch.as_tensor(r[queries])
    r_nb = torch.as_tensor(r)[torch.as_tensor(idx)]
    mlp = MLPEnergy(layout.n_factors, hidden, seed)
    opt = torch.optim.Adam(mlp.net.parameters(), lr=lr)
    lin = rho @ torch.as_tensor(theta)
    for _ in range(200):  # distil the linear energy first, so training starts from it
        opt.zero_grad()
        loss = torch.mean((mlp.torch_energy(rho) - lin) ** 2)
        loss.backward()  # type: ignore[no-untyped-call]
        opt.step()
    rv = None if r_val is None else (r_val - mu) / sd

    def val_mse() -> float | None:
        if X_val is None or rv is None or len(rv) == 0:
            return None
        model = EdgeModel(layout, p, mlp, theta, n_cand, False, backend, device, seed)
        pred = model.predict(X_val, X_train, r, k=n_cand, n_candidates=n_cand)
        return float(np.mean((pred - rv) ** 2)) * sd * sd

    best_state = {k_: v.clone() for k_, v in mlp.net.state_dict().items()}
    best_val, best_loss = val_mse(), float("inf")
    history: list[dict[str, float]] = []
    for epoch in range(1, epochs + 1):
        opt.zero_grad()
        w = torch.softmax(-mlp.torch_energy(rho), dim=1)
        xi = (w * r_nb).sum(1)
        loss = 0.5 * torch.mean((xi - r_t) ** 2)
        loss.backward()  # type: ignore[no-untyped-call]
        opt.step()
        if epoch % 25 == 0:
            val = val_mse()
            history.append(
                {"epoch": float(epoch), "train_loss": float(loss.detach()), "val_mse": _nan(val)}
            )
            if val is None or best_val is None or val < best_val:
                best_val, best_loss = val, float(loss.detach())
                best_state = {k_: v.clone() for k_, v in mlp.net.state_dict().items()}
    mlp.net.load_state_dict(best_state)
    with torch.no_grad():
        mmw = float(torch.softmax(-mlp.torch_energy(rho), dim=1).max(1).values.mean())
    return FitResult(
        theta=theta,
        energy=mlp,
        val_mse=best_val,
        train_loss=best_loss * sd * sd,
        mean_max_weight=mmw,
        n_evaluations=epochs,
        history=history,
        mlp=mlp,
    )


def _nan(x: float | None) -> float:
    return float("nan") if x is None else float(x)


#: candidate global scales of the learned energy for the scale search
SEARCH_SCALES = (0.001, 0.003, 0.01, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0)
#: the scale search ranks candidates; it needs no 1e-8 solve
SCALE_SEARCH_TOL = 1e-5


def search_scale(
    energies: F64,
    neighbours: npt.NDArray[np.integer[Any]],
    lab: npt.NDArray[np.bool_],
    val_idx: I64,
    rewards: F64,
    solve: Callable[[Any, npt.NDArray[np.bool_], float], Any],
) -> tuple[float, list[dict[str, float]]]:
    """The global scale c of the learned energy that best predicts the held-out labels on the
    whole graph (unlabelled nodes included), and the search's history.

    The fit scores theta by leave-one-out among labelled nodes only, whose neighbours are
    about ``1/label_ratio`` times sparser than in the full graph, so its temperature can be
    far off for the transductive solve. Scaling every energy by c keeps each node's neighbour
    ranking, so only the softmax and the solve are redone per candidate: ``solve(W, mask, c)``
    solves on ``W`` with the labels of ``mask`` (the fallback at scale c).
    """
    import warnings

    from rewardprop.errors import DegenerateInputWarning

    mask = lab.copy()
    mask[val_idx] = False
    history = []
    best, best_mse = 1.0, np.inf
    for c in SEARCH_SCALES:
        with warnings.catch_warnings():
            # unreachable nodes at a candidate scale are counted in the history instead
            warnings.simplefilter("ignore", DegenerateInputWarning)
            res = solve(edge_weights(energies * c, neighbours, inplace=True), mask, c)
        mse = float(np.mean((res.values[val_idx] - rewards[val_idx]) ** 2))
        history.append({"scale": c, "val_mse": mse, "n_unreachable": res.n_unreachable})
        # once c = 1 (the fit's own scale) leads, a larger c must beat it by 1 % (noise)
        if mse < best_mse * (0.99 if best == 1.0 and np.isfinite(best_mse) else 1.0):
            best, best_mse = c, mse
    return best, history
