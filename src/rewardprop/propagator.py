"""`RewardPropagator`: TRAIN's reward inference as a scikit-learn-style estimator."""

from __future__ import annotations

import numbers
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp

from rewardprop.data.transitions import Transitions
from rewardprop.errors import DegenerateInputWarning, InputError
from rewardprop.estimator import (
    BOOL,
    FRACTION,
    NONE,
    SEED,
    Check,
    Constraint,
    Estimator,
    Interval,
    Options,
    Types,
    check_params,
    check_same_data,
    fingerprint,
    positive_int,
    require_labels,
    trivial_transduction,
)
from rewardprop.factors import FactorSpec, parse_factor_spec
from rewardprop.fit import (
    FitResult,
    fit_linear,
    fit_mlp,
    initial_theta,
    predict_from,
    scale_columns,
)
from rewardprop.graph.edges import (
    Energy,
    check_norm,
    edge_energies,
    linear_energy,
    row_chunks,
    scaled_energy,
    softmax_neg,
    top_k_by_energy,
    with_episode_neighbours,
)
from rewardprop.graph.features import FeatureLayout, build_layout
from rewardprop.graph.neighbours import BACKENDS, knn, resolve_device
from rewardprop.metrics import pearson
from rewardprop.seeding import make_rng
from rewardprop.solve import SOLVERS, SolveResult, harmonic_solve
from rewardprop.threads import limited_threads

F64 = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
#: fewest labels for which part is held out to estimate the accuracy
MIN_LABELS_FOR_VALIDATION = 10
#: folds are added until this many labels have been held out (or validation_folds is reached)
MIN_HELD_OUT = 5_000
#: candidate global scales of the learned energy for ``scale_search``
SCALE_GRID = (0.001, 0.003, 0.01, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0)
#: the scale search ranks candidates; it needs no 1e-8 solve
SCALE_SEARCH_TOL = 1e-5
#: the held-out folds estimate an MSE; a 1e-6 relative residual moves it by far less than
#: its sampling error
VALIDATION_TOL = 1e-6
#: above this many nodes exact mode refuses (a dense Z x Z float64 matrix is 8 Z^2 bytes)
EXACT_LIMIT = 40_000

Progress = Callable[[str], None]


def _one_dim(v: Any) -> None:
    if np.ndim(v) != 1:
        raise ValueError("not one-dimensional")


def _callable(v: Any) -> None:
    if not callable(v):
        raise TypeError("not callable")


#: the declared parameter constraints, checked in `fit`
PARAMETERS: dict[str, list[Constraint]] = {
    "factors": [NONE, Types((str, FactorSpec), "a spec string or FactorSpec")],
    "k": positive_int(1),
    "norm": [Check(check_norm, "1, 1.5, 2, 2.5 or inf")],
    "f": [Options(("linear", "mlp"))],
    "solver": [Options(SOLVERS)],
    "exact": [BOOL],
    "slice_size": [NONE, *positive_int(2)],
    "validation_fraction": FRACTION,
    "validation_folds": positive_int(1),
    "tol": [Interval(numbers.Real, 0.0, 1.0, closed="neither")],
    "neighbours": [Options(BACKENDS)],
    "fit_rounds": positive_int(0),
    "max_train_queries": [NONE, *positive_int(1)],
    "next_observations": [BOOL],
    "episode_edges": [BOOL],
    "scale_search": [BOOL],
    "factor_weights": [
        NONE,
        Types((dict,)),
        Check(_one_dim, "None, a dict of factor name to weight, or one weight per factor"),
    ],
    "random_state": SEED,
    "device": [Types((str,), "'auto', 'cpu' or 'cuda'")],
    "progress": [NONE, Check(_callable, "None or a function of the stage name")],
}


class RewardPropagator(Estimator):
    """Infer missing rewards by transductive propagation on a learned graph (TRAIN).

    Parameters
    ----------
    factors : str or FactorSpec, default "columns"
        How states and actions split into factors (see :func:`parse_factor_spec`).
    k : int, default 32
        Neighbours per node in the sparse graph.
    norm : float or "inf", default 2
        The p of the factor distance rho.
    f : {"linear", "mlp"}, default "linear"
        The edge energy: ``sum_f theta_f rho_f^2`` or a Linear-ReLU-Linear network.
    solver : {"auto", "direct", "gmres", "bicgstab", "fixed_point"}, default "auto"
    exact : bool, default False
        Dense, paper-faithful computation (a full Z x Z graph); for small Z and as a test oracle.
    slice_size : int or None
        The paper's sequential slices: solve each run of ``slice_size`` transitions on its own.
    validation_fraction : float, default 0.2
        Share of the given rewards held out of the fit (early stopping) and solved for like
        missing rewards to estimate accuracy; every label is used in the final solve.
    validation_folds : int, default 5
        At most this many folds of that size are solved for the estimate, fewer once 5,000
        labels have been held out (5 x 0.2: every label is held out once). On real data one
        error in a hundred carries 40 % of the squared error, so a small fold tends to
        under-estimate; the folds reuse the fitted graph and warm-start the solver.
    tol : float, default 1e-8
        Relative residual at which the solve stops.
    neighbours : {"auto", "flat", "hnsw", "ivf", "torch"}, default "auto"
    fit_rounds : int, default 3
        L-BFGS rounds, each after a fresh neighbour search; 0 keeps the grid-searched scale.
    max_train_queries : int or None, default 20000
        Labelled nodes whose leave-one-out error enters the loss (a random subset beyond this).
    next_observations : bool, default False
        Add every state factor again, computed on next_observations.
    episode_edges : bool, default False
        Also join every node to the previous and next transition of its episode (episodes end
        at terminals and timeouts), weighted by the same learned energy; the k-NN edges stay.
        Sparse mode only.
    scale_search : bool, default False
        After the fit, choose one global factor c for the learned energy (``c * f_theta``,
        c in ``SCALE_GRID``) by the held-out labels' error on the whole graph; the held-out
        estimate then comes from the other folds when there are any. Sparse mode only.
    factor_weights : dict or array or None, default None
        Fixed theta per factor (by name, or one per factor in order): skips the graph training,
        e.g. to reuse the weights learned on another dataset.
    random_state : int or None, default 0
    device : {"auto", "cpu", "cuda"}, default "auto"

    Attributes
    ----------
    transduction_ : ndarray of shape (Z,)
        Every reward: given ones bit for bit, the rest inferred.
    labelled_ : ndarray of shape (Z,), bool
    factor_weights_ : dict of str to float
        Learned theta per factor (0 for factors whose columns were all constant).
    validation_ : dict
        ``mse``, ``pearson``, ``n`` and ``folds`` on held-out labels (NaN and 0 without).
    n_iter_ : int
    residual_ : float
        Relative residual of the final solve.
    n_unreachable_ : int
        Unlabelled nodes with no path to a label (given the fallback).
    graph_ : scipy.sparse.csr_matrix of shape (Z, Z) or None
        The row-stochastic edge weights (None in exact mode and with slices).
    diagnostics_ : dict
        Stage times, neighbour backend and recall, fit history, solver, bound violation.
    """

    def __init__(
        self,
        factors: str | FactorSpec | None = "columns",
        k: int = 32,
        norm: float | str = 2,
        f: str = "linear",
        solver: str = "auto",
        exact: bool = False,
        slice_size: int | None = None,
        validation_fraction: float = 0.2,
        validation_folds: int = 5,
        tol: float = 1e-8,
        neighbours: str = "auto",
        fit_rounds: int = 3,
        max_train_queries: int | None = 20_000,
        next_observations: bool = False,
        episode_edges: bool = False,
        scale_search: bool = False,
        factor_weights: dict[str, float] | np.ndarray | None = None,
        random_state: int | None = 0,
        device: str = "auto",
        progress: Progress | None = None,
    ) -> None:
        self.factors = factors
        self.k = k
        self.norm = norm
        self.f = f
        self.solver = solver
        self.exact = exact
        self.slice_size = slice_size
        self.validation_fraction = validation_fraction
        self.validation_folds = validation_folds
        self.tol = tol
        self.neighbours = neighbours
        self.fit_rounds = fit_rounds
        self.max_train_queries = max_train_queries
        self.next_observations = next_observations
        self.episode_edges = episode_edges
        self.scale_search = scale_search
        self.factor_weights = factor_weights
        self.random_state = random_state
        self.device = device
        self.progress = progress

    # ------------------------------------------------------------------------------------
    parameter_constraints = PARAMETERS

    def __getstate__(self) -> dict[str, Any]:
        # a progress callback (the CLI's bar) is a closure: a pickled model leaves it behind
        state = dict(self.__dict__)
        state["progress"] = None
        return state

    @contextmanager
    def _stage(self, name: str) -> Iterator[None]:
        if self.progress is not None:
            self.progress(name)
        start = time.perf_counter()
        yield
        seconds = self.diagnostics_.setdefault("seconds", {})
        seconds[name] = seconds.get(name, 0.0) + time.perf_counter() - start

    # ------------------------------------------------------------------------------------
    def fit(
        self,
        X: Transitions | np.ndarray,
        actions: np.ndarray | None = None,
        rewards: np.ndarray | None = None,
        *,
        next_observations: np.ndarray | None = None,
    ) -> RewardPropagator:
        """Fit on a :class:`Transitions` record, or on observations, actions and rewards."""
        with limited_threads():
            return self._fit(X, actions, rewards, next_observations)

    def _fit(
        self,
        X: Transitions | np.ndarray,
        actions: np.ndarray | None,
        rewards: np.ndarray | None,
        next_observations: np.ndarray | None,
    ) -> RewardPropagator:
        check_params(self)
        if isinstance(X, Transitions):
            t = X
        else:
            if actions is None or rewards is None:
                raise InputError(
                    "actions" if actions is None else "rewards",
                    "is missing",
                    "call fit(transitions) or fit(observations, actions, rewards)",
                )
            n = np.asarray(X).shape[0] if np.asarray(X).ndim else 0
            z = np.zeros(n, dtype=bool)
            t = Transitions(X, actions, rewards, z, z, next_observations=next_observations)
        self.diagnostics_: dict[str, Any] = {}
        device = resolve_device(self.device)
        self._device = device
        p = check_norm(self.norm)
        Z = len(t)
        lab = t.labelled_mask.copy()
        rewards_all = np.asarray(t.rewards, dtype=np.float64)
        self.labelled_ = lab
        self.n_samples_ = Z
        self.obs_dim_, self.act_dim_ = t.obs_dim, t.act_dim
        spec = parse_factor_spec(
            self.factors,
            t.obs_dim,
            t.act_dim,
            observation_fields=t.observation_fields,
            preset_hint=_preset_hint(t),
            next_observations=self.next_observations,
        )
        spec.validate(t.obs_dim, t.act_dim, t.next_observations is not None)
        self.factor_spec_ = spec
        self.factor_names_ = spec.names
        require_labels(lab)
        if Z < 2:
            raise InputError("observations", f"only {Z} transition", "give at least 2")
        block = self.slice_size or Z
        k_max = min(block, Z) - 1
        if self.k > k_max and not self.exact:
            raise InputError(
                "k",
                f"k={self.k} but each node has only {k_max} other nodes",
                f"use k <= {k_max} (k must be smaller than the number of transitions)",
            )
        self._defaults()
        self.fingerprint_ = fingerprint(t)
        trivial = trivial_transduction(rewards_all, lab)
        if trivial is not None:
            self.transduction_ = trivial
            return self
        with self._stage("standardise"):
            layout = build_layout(spec, t.observations, t.actions, t.next_observations)
            X_all = layout.transform(t.observations, t.actions, t.next_observations)
        self.layout_ = layout
        starts = range(0, Z, block)
        ids = t.episode_ids()
        results: list[tuple[slice, _BlockResult]] = []
        for a in starts:
            sl = slice(a, min(Z, a + block))
            results.append(
                (
                    sl,
                    self._fit_block(
                        X_all[sl], rewards_all[sl], lab[sl], layout, p, device, ids[sl]
                    ),
                )
            )
        self._collect(results, rewards_all, lab, layout, spec, X_all)
        return self

    def _defaults(self) -> None:
        self.factor_weights_: dict[str, float] = {n: float("nan") for n in self.factor_names_}
        self.validation_ = {"mse": float("nan"), "pearson": float("nan"), "n": 0, "folds": 0}
        self.n_iter_ = 0
        self.residual_ = 0.0
        self.n_unreachable_ = 0
        self.graph_: sp.csr_matrix | None = None
        self.solver_ = "none"

    # ------------------------------------------------------------------------------------
    def _fixed_theta(self, layout: FeatureLayout) -> F64:
        names = self.factor_names_
        fw = self.factor_weights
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

    def _fit_block(
        self,
        X: np.ndarray,
        rewards: F64,
        lab: BoolArray,
        layout: FeatureLayout,
        p: float,
        device: str,
        episode_ids: np.ndarray,
    ) -> _BlockResult:
        seed = int(self.random_state or 0)
        rng = make_rng(self.random_state)
        lab_idx = np.flatnonzero(lab)
        n_lab = lab_idx.size
        n_val = 0
        if n_lab >= MIN_LABELS_FOR_VALIDATION and self.validation_fraction > 0:
            n_val = max(1, round(self.validation_fraction * n_lab))
        elif self.validation_fraction > 0:
            warnings.warn(
                f"only {n_lab} given rewards: too few to hold some out, so no accuracy "
                "estimate is made",
                DegenerateInputWarning,
                stacklevel=3,
            )
        perm = rng.permutation(lab_idx)
        val_idx = np.sort(perm[:n_val])
        train_idx = np.sort(perm[n_val:])
        r_train = rewards[train_idx]
        exact = self.exact
        fit: FitResult | None = None
        if self.factor_weights is not None:
            theta = self._fixed_theta(layout)
            energy = linear_energy(theta)
        elif train_idx.size >= 3 and np.std(r_train) > 0:
            with self._stage("fit"):
                k_fit = train_idx.size - 1 if exact else self.k
                fit = fit_linear(
                    X[train_idx],
                    r_train,
                    X[val_idx] if n_val else None,
                    rewards[val_idx] if n_val else None,
                    layout,
                    p,
                    k_fit,
                    rounds=self.fit_rounds,
                    max_queries=None if self.exact else self.max_train_queries,
                    backend="flat" if exact else self.neighbours,
                    device=device,
                    seed=seed,
                    progress=self.progress,
                )
                if self.f == "mlp":
                    fit = fit_mlp(
                        fit,
                        X[train_idx],
                        r_train,
                        X[val_idx] if n_val else None,
                        rewards[val_idx] if n_val else None,
                        layout,
                        p,
                        k_fit,
                        backend="flat" if exact else self.neighbours,
                        device=device,
                        seed=seed,
                    )
            theta, energy = fit.theta, fit.energy
        else:
            warnings.warn(
                "too few distinct training rewards to learn factor weights; using the "
                "default length scales",
                DegenerateInputWarning,
                stacklevel=3,
            )
            theta = initial_theta(layout, p) * 100.0
            energy = linear_energy(theta)
        with self._stage("graph"):
            parts = self._graph(X, theta, energy, layout, p, device, seed, exact, episode_ids)
            graph = parts if isinstance(parts, np.ndarray) else _edge_weights(*parts)

        def fallback(mask: BoolArray, nodes: BoolArray) -> F64:
            return self._fallback(X, rewards, mask, nodes, layout, p, energy, theta, device, seed)

        scale = 1.0
        searched = False  # whether fold 0 chose the scale (it then leaves the estimate)
        if self.scale_search and n_val and not isinstance(parts, np.ndarray):
            searched = True
            with self._stage("scale search"):
                scale = self._search_scale(
                    parts, lab, val_idx, rewards, X, layout, p, energy, theta, device, seed
                )
            if scale != 1.0:
                theta, energy = theta * scale, scaled_energy(energy, scale)
                graph = _edge_weights(parts[0] * scale, parts[1])
                if fit is not None:
                    fit = replace(fit, theta=theta, energy=energy)
        self.diagnostics_["scale"] = scale
        del parts  # the candidate energies and indices: 16 bytes per edge, not needed again

        with self._stage("solve"):
            res = self._solve(graph, lab, rewards, fallback)
        values = res.values
        values[lab] = rewards[lab]
        val: dict[str, Any] = {"mse": float("nan"), "pearson": float("nan"), "n": 0}
        if n_val:
            # fold 0 is the fit's own hold-out; further folds of the same size come from the
            # training labels (the fit saw them, but only through 1 of thousands of terms)
            rest = perm[n_val:]
            # more folds only while the held-out labels are too few for a stable estimate
            n_folds = min(self.validation_folds, 1 + rest.size // n_val, -(-MIN_HELD_OUT // n_val))
            folds = [val_idx] + [
                np.sort(rest[i * n_val : (i + 1) * n_val]) for i in range(n_folds - 1)
            ]
            if searched:
                # fold 0 chose the scale: estimate on the other folds when there are any
                folds = folds[1:] or folds
            preds, truths = [], []
            with self._stage("validate"):
                for fold in folds:
                    mask = lab.copy()
                    mask[fold] = False
                    res_v = self._solve(
                        graph, mask, rewards, fallback, x0=values, tol=max(self.tol, VALIDATION_TOL)
                    )
                    preds.append(res_v.values[fold])
                    truths.append(rewards[fold])
            pred, truth = np.concatenate(preds), np.concatenate(truths)
            val = {
                "mse": float(np.mean((pred - truth) ** 2)),
                "pearson": pearson(pred, truth),
                "n": int(pred.size),
                "folds": len(folds),
                "scale_fold_reused": bool(searched and len(folds) == 1 and n_folds == 1),
                "pred": pred,
                "truth": truth,
            }
        return _BlockResult(values, res, theta, fit, val, graph if sp.issparse(graph) else None)

    def _graph(
        self,
        X: np.ndarray,
        theta: F64,
        energy: Energy,
        layout: FeatureLayout,
        p: float,
        device: str,
        seed: int,
        exact: bool,
        episode_ids: np.ndarray,
    ) -> np.ndarray | tuple[F64, npt.NDArray[np.int64]]:
        """The dense weights (exact mode) or each node's k edge energies and neighbours."""
        Z = X.shape[0]
        if exact:
            if Z > EXACT_LIMIT:
                raise InputError(
                    "exact",
                    f"exact mode builds a dense {Z} x {Z} matrix ({8 * Z * Z / 2**30:.1f} GiB)",
                    f"use the default sparse mode, or slice_size <= {EXACT_LIMIT}",
                )
            self.diagnostics_["neighbour_backend"] = "dense"
            linear = theta if self.f == "linear" else None
            return dense_weights(X, layout, p, energy, linear_theta=linear)
        linear_p2 = self.f == "linear" and p == 2.0
        n_cand = min(self.k if linear_p2 else 2 * self.k, Z - 1)
        with self._stage("neighbours"):
            res = knn(
                scale_columns(X, theta, layout.owner),
                n_cand,
                backend=self.neighbours,  # type: ignore[arg-type]
                device=device,
                seed=seed,
                recall_sample=1000,
            )
        self.diagnostics_["neighbour_backend"] = res.backend
        self.diagnostics_["neighbour_recall"] = res.recall
        e = edge_energies(X, X, res.indices, layout.factor_starts, p, energy)
        e, nb = top_k_by_energy(e, res.indices, self.k)
        if self.episode_edges:
            e, nb = with_episode_neighbours(e, nb, episode_ids, X, layout.factor_starts, p, energy)
        return e, nb

    def _search_scale(
        self,
        parts: tuple[F64, npt.NDArray[np.int64]],
        lab: BoolArray,
        val_idx: np.ndarray,
        rewards: F64,
        X: np.ndarray,
        layout: FeatureLayout,
        p: float,
        energy: Energy,
        theta: F64,
        device: str,
        seed: int,
    ) -> float:
        """The global scale c of the learned energy that best predicts the held-out labels
        on the whole graph (unlabelled nodes included).

        The fit scores theta by leave-one-out among labelled nodes only, whose neighbours are
        about ``1/label_ratio`` times sparser than in the full graph, so its temperature can be
        far off for the transductive solve. Scaling every energy by c keeps each node's
        neighbour ranking, so only the softmax and the solve are redone per candidate.
        """
        e, nb = parts
        mask = lab.copy()
        mask[val_idx] = False
        history = []
        best, best_mse = 1.0, np.inf
        for c in SCALE_GRID:

            def fb(m: BoolArray, nodes: BoolArray, c: float = c) -> F64:
                en = scaled_energy(energy, c)
                return self._fallback(X, rewards, m, nodes, layout, p, en, theta * c, device, seed)

            with warnings.catch_warnings():
                # unreachable nodes at a candidate scale are counted in the history instead
                warnings.simplefilter("ignore", DegenerateInputWarning)
                res = self._solve(_edge_weights(e * c, nb), mask, rewards, fb, tol=SCALE_SEARCH_TOL)
            mse = float(np.mean((res.values[val_idx] - rewards[val_idx]) ** 2))
            history.append({"scale": c, "val_mse": mse, "n_unreachable": res.n_unreachable})
            # once c = 1 (the fit's own scale) leads, a larger c must beat it by 1 % (noise)
            if mse < best_mse * (0.99 if best == 1.0 and np.isfinite(best_mse) else 1.0):
                best, best_mse = c, mse
        self.diagnostics_["scale_search"] = history
        return best

    def _fallback(
        self,
        X: np.ndarray,
        rewards: F64,
        lab: BoolArray,
        nodes: BoolArray,
        layout: FeatureLayout,
        p: float,
        energy: Energy,
        theta: F64,
        device: str,
        seed: int,
    ) -> F64:
        """Inductive prediction of ``nodes`` from the labelled nodes alone."""
        lab_idx = np.flatnonzero(lab)
        k = min(self.k, lab_idx.size)
        n_cand = (
            k if (self.f == "linear" and check_norm(self.norm) == 2.0) else min(2 * k, lab_idx.size)
        )
        return predict_from(
            X[nodes],
            X[lab_idx],
            rewards[lab_idx],
            layout,
            p,
            k,
            energy,
            theta,
            n_cand,
            "flat" if self.exact else self.neighbours,
            device,
            seed,
        )

    def _solve(
        self,
        graph: sp.csr_matrix | np.ndarray,
        lab: BoolArray,
        rewards: F64,
        fallback: Callable[[BoolArray, BoolArray], F64],
        x0: F64 | None = None,
        tol: float | None = None,
    ) -> SolveResult:
        if isinstance(graph, np.ndarray):
            return _dense_solve(graph, lab, rewards, fallback)
        return harmonic_solve(
            graph,
            lab,
            rewards,
            fallback,
            solver=self.solver,  # type: ignore[arg-type]
            tol=self.tol if tol is None else tol,
            x0=x0,
            device=self._device,
        )

    # ------------------------------------------------------------------------------------
    def _collect(
        self,
        results: list[tuple[slice, _BlockResult]],
        rewards: F64,
        lab: BoolArray,
        layout: FeatureLayout,
        spec: FactorSpec,
        X_all: np.ndarray,
    ) -> None:
        out = rewards.copy()
        n_unreach = 0
        n_iter = 0
        residual = 0.0
        violation = 0.0
        preds, truths = [], []
        for sl, r in results:
            block_out = r.values
            out[sl] = np.where(lab[sl], rewards[sl], block_out)
            n_unreach += r.solve.n_unreachable
            n_iter = max(n_iter, r.solve.n_iter)
            residual = max(residual, r.solve.residual)
            violation = max(violation, r.solve.max_bound_violation)
            if r.val["n"]:
                preds.append(r.val["pred"])
                truths.append(r.val["truth"])
        self.transduction_ = out
        self.n_unreachable_ = n_unreach
        self.n_iter_ = n_iter
        self.residual_ = residual
        self.solver_ = results[-1][1].solve.solver
        if preds:
            pr, tr = np.concatenate(preds), np.concatenate(truths)
            self.validation_ = {
                "mse": float(np.mean((pr - tr) ** 2)),
                "pearson": pearson(pr, tr),
                "n": int(pr.size),
                "folds": max(int(r.val.get("folds", 1)) for _, r in results if r.val["n"]),
            }
        first = results[0][1]
        theta_full = np.zeros(len(spec))
        theta_full[layout.kept_factors] = first.theta
        self.factor_weights_ = dict(zip(self.factor_names_, map(float, theta_full), strict=True))
        self.theta_ = first.theta
        self.energy_: Energy = (
            first.fit.energy if first.fit is not None else linear_energy(first.theta)
        )
        self.graph_ = first.graph if len(results) == 1 else None
        self.features_ = X_all
        d = self.diagnostics_
        d["n_slices"] = len(results)
        d["solver"] = self.solver_
        d["max_bound_violation"] = violation
        d["dropped_columns"] = list(layout.dropped_columns)
        if first.fit is not None:
            d["fit_history"] = first.fit.history
            d["fit_mean_max_weight"] = first.fit.mean_max_weight
            d["fit_val_mse_inductive"] = first.fit.val_mse
            d["fit_evaluations"] = first.fit.n_evaluations
            d["fit_search_seconds"] = first.fit.search_seconds

    # ------------------------------------------------------------------------------------
    def _check_fitted(self) -> None:
        if not hasattr(self, "transduction_"):
            raise RuntimeError("this RewardPropagator is not fitted yet: call fit first")

    def predict(
        self,
        observations: np.ndarray,
        actions: np.ndarray,
        next_observations: np.ndarray | None = None,
    ) -> F64:
        """Rewards of new pairs: softmax-weighted mean over their neighbours among the graph's
        nodes, of those nodes' given or inferred rewards."""
        self._check_fitted()
        obs, act = np.asarray(observations), np.asarray(actions)
        for name, arr, width in (
            ("observations", obs, self.obs_dim_),
            ("actions", act, self.act_dim_),
        ):
            if arr.ndim != 2:
                raise InputError(
                    name,
                    f"has shape {arr.shape}",
                    f"give a 2-D array (n, {width}); for one pair use {name}[None]",
                )
            if arr.shape[1] != width:
                raise InputError(
                    name,
                    f"has {arr.shape[1]} columns but the fit saw {width}",
                    "give matching widths",
                )
        if obs.shape[0] != act.shape[0]:
            raise InputError(
                "actions",
                f"has {act.shape[0]} rows but observations has {obs.shape[0]}",
                "give one action per observation",
            )
        if obs.shape[0] == 0:
            return np.empty(0)
        if not hasattr(self, "layout_"):
            # degenerate fit (all given or constant): the constant is the only answer
            value = float(np.nanmean(self.transduction_))
            return np.full(obs.shape[0], value)
        n = obs.shape[0]
        probe = Transitions(
            obs,
            act,
            np.zeros(n),
            np.zeros(n, dtype=bool),
            np.zeros(n, dtype=bool),
            next_observations=next_observations,
        )
        Xq = self.layout_.transform(probe.observations, probe.actions, probe.next_observations)
        p = check_norm(self.norm)
        k = min(self.k, self.features_.shape[0])
        linear_p2 = self.f == "linear" and p == 2.0
        n_cand = k if linear_p2 else min(2 * k, self.features_.shape[0])
        with limited_threads():
            return predict_from(
                Xq,
                self.features_,
                self.transduction_,
                self.layout_,
                p,
                k,
                self.energy_,
                self.theta_,
                n_cand,
                self.neighbours,
                resolve_device(self.device),
                int(self.random_state or 0),
            )

    def transform(self, transitions: Transitions) -> Transitions:
        """The same record with every missing reward filled (given ones unchanged)."""
        self._check_fitted()
        check_same_data(self, transitions)
        given = transitions.labelled_mask
        filled = np.where(given, transitions.rewards, self.transduction_)
        return transitions.with_rewards(filled, labelled=given)


def _edge_weights(e: F64, nb: npt.NDArray[np.int64]) -> sp.csr_matrix:
    """Row-softmax of ``-e`` over each node's candidates as a CSR matrix."""
    Z, k = e.shape
    w = softmax_neg(e)
    # straight to CSR (k entries per row, no COO copy): 12 bytes per edge at 1M nodes
    index_dtype = np.int32 if Z < 2**31 else np.int64
    indptr = np.arange(0, Z * k + 1, k, dtype=index_dtype)
    graph = sp.csr_matrix((w.ravel(), nb.ravel().astype(index_dtype), indptr), shape=(Z, Z))
    graph.eliminate_zeros()  # the episode candidates that were duplicates or missing
    graph.sort_indices()
    return graph


@dataclass
class _BlockResult:
    values: F64
    solve: SolveResult
    theta: F64
    fit: FitResult | None
    val: dict[str, Any]
    graph: sp.csr_matrix | None


def dense_weights(
    X: np.ndarray,
    layout: FeatureLayout,
    p: float,
    energy: Energy,
    linear_theta: F64 | None = None,
) -> F64:
    """The full Z x Z row-softmax W of the paper (W_ii = 0), filled in row chunks in place.

    With the linear energy and p = 2 (``linear_theta`` given) the energies are squared
    distances in the theta-scaled space, computed by matrix products; otherwise factor by
    factor.
    """
    Z = X.shape[0]
    W = np.empty((Z, Z))
    all_nodes = np.arange(Z)
    if linear_theta is not None and p == 2.0:
        Xs = np.asarray(X, dtype=np.float64) * np.sqrt(linear_theta)[layout.owner]
        sq = np.einsum("ij,ij->i", Xs, Xs)
        chunks = [slice(a, min(Z, a + 1024)) for a in range(0, Z, 1024)]
    else:
        chunks = row_chunks(Z, Z, X.shape[1])
    for sl in chunks:
        rows = np.arange(sl.start, sl.stop)
        if linear_theta is not None and p == 2.0:
            e = np.maximum(sq[sl, None] + sq[None, :] - 2.0 * (Xs[sl] @ Xs.T), 0.0)
        else:
            nbrs = np.broadcast_to(all_nodes, (rows.size, Z))
            e = edge_energies(X[sl], X, nbrs, layout.factor_starts, p, energy)
        e[np.arange(rows.size), rows] = np.inf  # no self-loop
        W[sl] = softmax_neg(e)
    return W


def _dense_reaching_nodes(W: F64, targets: BoolArray) -> BoolArray:
    """Nodes with a path of non-zero weights to a target, by frontier expansion on dense W."""
    reach = targets.copy()
    frontier = np.flatnonzero(targets)
    while frontier.size:
        new = ~reach & (W[:, frontier] > 0).any(axis=1)
        reach |= new
        frontier = np.flatnonzero(new)
    return reach


def _dense_solve(
    W: np.ndarray, lab: BoolArray, rewards: F64, fallback: Callable[[BoolArray, BoolArray], F64]
) -> SolveResult:
    """The paper's closed form ``R_U = inv(I - W_UU) W_UL R_L`` on a dense W."""
    # paper-faithful: only exact zeros (exp underflow) cut a path
    reach = _dense_reaching_nodes(W, lab)
    if np.any(~lab & ~reach):
        # exp underflow cut every path: the sparse solver handles such components
        Ws = sp.csr_matrix(W)
        return harmonic_solve(Ws, lab, rewards, fallback, solver="direct")
    u = ~lab
    A = np.eye(int(u.sum())) - W[np.ix_(u, u)]
    b = W[np.ix_(u, lab)] @ rewards[lab]
    x = np.linalg.solve(A, b)
    residual = float(np.linalg.norm(b - A @ x)) / max(float(np.linalg.norm(b)), 1e-300)
    lo, hi = float(rewards[lab].min()), float(rewards[lab].max())
    violation = float(max(0.0, lo - x.min(), x.max() - hi))
    values = np.array(rewards, dtype=np.float64)
    values[u] = np.clip(x, lo, hi)
    return SolveResult(values, "dense", 1, residual, 0, 0, violation)


def _preset_hint(t: Transitions) -> str | None:
    task = t.metadata.get("task")
    if task is None:
        task = t.metadata.get("hdf5_attrs", {}).get("", {}).get("task")
    if task is None and "task" in t.extras and np.ndim(t.extras["task"]) == 0:
        task = t.extras["task"].item()
    if isinstance(task, bytes):
        task = task.decode()
    return str(task) if task else None
