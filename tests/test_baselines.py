from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import pytest

from helpers import smooth_dataset
from rewardprop.baselines import KNNRewards, make_method
from rewardprop.data.transitions import Transitions
from rewardprop.errors import DegenerateInputWarning, InputError


def test_knn_beats_zero_fill_and_keeps_given_rewards() -> None:
    t, true = smooth_dataset(n=800, seed=1, label_ratio=0.2)
    m = KNNRewards(k=5).fit(t)
    hidden = ~t.labelled_mask
    mse = np.mean((m.transduction_[hidden] - true[hidden]) ** 2)
    assert mse < np.mean(true[hidden] ** 2)
    np.testing.assert_array_equal(m.transduction_[~hidden], t.rewards[~hidden])
    d = KNNRewards(k=5, weights="distance").fit(t)
    assert np.mean((d.transduction_[hidden] - true[hidden]) ** 2) < np.mean(true[hidden] ** 2)
    out = m.transform(t)
    assert np.isfinite(out.rewards).all()


def test_knn_rejects_bad_input() -> None:
    t, _ = smooth_dataset(n=50, seed=1)
    with pytest.raises(InputError):
        KNNRewards().fit(t.with_rewards(np.full(50, np.nan)))
    with pytest.raises(InputError):
        KNNRewards(weights="gaussian").fit(t)


@pytest.mark.parametrize("name", ["knn", "mlp", "gaussian_lp", "tgr", "phi_gcn", "train"])
def test_each_method_beats_zero_fill_on_a_smooth_reward(name: str) -> None:
    t, true = smooth_dataset(n=1000, seed=2, label_ratio=0.2, episode_len=20)
    hidden = ~t.labelled_mask
    zero = np.mean(true[hidden] ** 2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DegenerateInputWarning)
        m = make_method(name, random_state=0).fit(t)
    mse = np.mean((m.transduction_[hidden] - true[hidden]) ** 2)
    assert mse < zero, (name, mse, zero)
    np.testing.assert_array_equal(m.transduction_[~hidden], t.rewards[~hidden])
    assert m.validation_["n"] > 0
    again = make_method(name, random_state=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DegenerateInputWarning)
        np.testing.assert_array_equal(again.fit(t).transduction_, m.transduction_)


def test_zero_fill_and_unknown_method() -> None:
    t, _ = smooth_dataset(n=100, seed=3)
    m = make_method("zero").fit(t)
    assert np.all(m.transduction_[~t.labelled_mask] == 0.0)
    with pytest.raises(InputError, match="unknown method"):
        make_method("magic")


def test_every_method_can_see_the_next_state() -> None:
    """Meta-World and dm_control compute a reward on the state after the step: with
    ``next_observations`` a method sees it, without it cannot."""
    g = np.random.default_rng(0)
    n = 600
    obs = g.normal(size=(n, 3))
    act = g.uniform(-1, 1, size=(n, 2))
    nxt = obs + 0.8 * np.c_[act, np.zeros(n)]
    true = np.sin(nxt[:, 0]) + nxt[:, 1] ** 2
    lab = g.random(n) < 0.3
    z = np.zeros(n, dtype=bool)
    z[-1] = True
    t = Transitions(obs, act, np.where(lab, true, np.nan), np.zeros(n, bool), z, nxt)
    for method in ("knn", "mlp"):
        errs = []
        for flag in (False, True):
            est = make_method(method, next_observations=flag, validation_fraction=0.0).fit(t)
            errs.append(float(np.mean((est.transduction_[~lab] - true[~lab]) ** 2)))
        assert errs[1] < errs[0], (method, errs)
    no_next = Transitions(obs, act, np.where(lab, true, np.nan), np.zeros(n, bool), z)
    with pytest.raises(InputError) as info:
        make_method("mlp", next_observations=True).fit(no_next)
    assert info.value.field == "next_observations"


@pytest.mark.parametrize("name", ["train", "knn", "mlp", "phi_gcn", "stack"])
def test_held_out_predictions_match_the_estimate(name: str) -> None:
    """``heldout_`` holds the given rewards behind ``validation_``: labelled, distinct, and
    their predictions score exactly the reported MSE."""
    from rewardprop.baselines.nets import MLPConfig

    t, _ = smooth_dataset(n=240, label_ratio=0.3, seed=2)
    params: dict[str, Any] = {
        "train": {"k": 8},
        "mlp": {"config": MLPConfig(hidden=16, epochs=20, patience=5)},
        "phi_gcn": {"epochs": 30},
        "knn": {},
        "stack": {
            "next_observations": False,
            "member_params": {"train": {"k": 8}, "phi_gcn": {"epochs": 30}},
        },
    }[name]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        est = make_method(name, random_state=0, **params).fit(t)
    held = est.heldout_
    assert len(held) == est.validation_["n"] > 0
    assert np.all(t.labelled_mask[held.index])
    assert np.unique(held.index).size == held.index.size
    mse = float(np.mean((held.pred - np.asarray(t.rewards)[held.index]) ** 2))
    # the stack's estimate is their error corrected for its refit; the raw error is reported
    raw = est.validation_.get("mse_folds", est.validation_["mse"])
    assert mse == pytest.approx(raw, rel=1e-12)


@pytest.mark.parametrize("with_graph", [False, True])
def test_phi_gcn_potential_matches_a_dense_textbook_gcn(with_graph: bool) -> None:
    """The fit propagates the inputs once and the output by a scatter-add; a dense A applied
    forwards each epoch must train to the same potential (float32 rounding apart). With a
    graph, A is the normalisation of the trajectory edges, the self-loops and the graph's
    edges scaled to the trajectory edges' total weight."""
    import scipy.sparse
    import torch

    from rewardprop.baselines.semi import gcn_potential

    rng = np.random.default_rng(0)
    n, d = 60, 5
    ids = np.repeat(np.arange(3), 20)
    X = rng.normal(size=(n, d))
    lab = np.zeros(n, dtype=bool)
    lab[::4] = True
    y = rng.normal(size=int(lab.sum()))
    S = np.eye(n)
    same = np.flatnonzero(ids[1:] == ids[:-1])
    S[same, same + 1] = S[same + 1, same] = 1.0
    A = S.copy()
    graph = None
    if with_graph:
        # an asymmetric weighted graph with a diagonal: the fit symmetrises it and drops it
        W = rng.random((n, n)) * (rng.random((n, n)) < 0.1) * 7.0
        graph = scipy.sparse.csr_matrix(W)
        Wd = 0.5 * (W + W.T)
        np.fill_diagonal(Wd, 0.0)
        A = S + Wd * (2 * same.size / Wd.sum())
    got = gcn_potential(X, ids, lab, y, hidden=8, lam=0.5, epochs=25, lr=1e-2, seed=3, graph=graph)

    deg = A.sum(1)
    A_t = torch.as_tensor(A / np.sqrt(np.outer(deg, deg)), dtype=torch.float32)
    # the smoothness term is on the trajectory graph alone
    L = torch.as_tensor(np.diag(S.sum(1) - 1) - (S - np.eye(n)), dtype=torch.float32)
    torch.manual_seed(3)
    w1, w2 = torch.nn.Linear(d, 8), torch.nn.Linear(8, 1)
    opt = torch.optim.Adam([*w1.parameters(), *w2.parameters()], lr=1e-2)
    Xt = torch.as_tensor(X, dtype=torch.float32)
    yt = torch.as_tensor(y, dtype=torch.float32)
    for _ in range(25):
        opt.zero_grad()
        phi = (A_t @ w2(torch.relu(A_t @ w1(Xt)))).squeeze(-1)
        loss = ((phi[torch.as_tensor(lab)] - yt) ** 2).mean() + 0.5 * (phi @ L @ phi) / n
        loss.backward()
        opt.step()
    with torch.no_grad():
        want = (A_t @ w2(torch.relu(A_t @ w1(Xt)))).squeeze(-1).numpy()
    np.testing.assert_allclose(got, want, atol=2e-5)


def test_gcn_sparse_product_and_its_gradient_match_the_dense_ones() -> None:
    """The GCN's output-layer propagation (scipy's CSR product, forwards and backwards) on a
    non-symmetric matrix with repeated entries: A v and A^T g as the dense products give
    them, and each row summed in the entries' given order (the scatter-add's), so the result
    equals torch's scatter-add to the bit."""
    import torch

    from rewardprop.baselines.semi import sparse_product

    rng = np.random.default_rng(3)
    n, nnz = 30, 200
    rows, cols = rng.integers(0, n, nnz), rng.integers(0, n, nnz)
    vals = rng.random(nnz)
    dense = np.zeros((n, n), dtype=np.float32)
    np.add.at(dense, (rows, cols), vals.astype(np.float32))
    v = torch.tensor(rng.standard_normal(n), dtype=torch.float32, requires_grad=True)
    g = torch.tensor(rng.standard_normal(n), dtype=torch.float32)
    out = sparse_product(rows, cols, vals, n)(v)
    (out * g).sum().backward()
    np.testing.assert_allclose(out.detach().numpy(), dense @ v.detach().numpy(), rtol=1e-5)
    assert v.grad is not None
    np.testing.assert_allclose(v.grad.numpy(), dense.T @ g.numpy(), rtol=1e-5, atol=1e-6)
    a_v = torch.as_tensor(vals.astype(np.float32))
    scatter = torch.zeros(n).index_add_(0, torch.as_tensor(rows), a_v * v.detach()[cols])
    np.testing.assert_array_equal(out.detach().numpy(), scatter.numpy())


def test_phi_gcn_refuses_a_graph_over_other_transitions() -> None:
    import scipy.sparse

    t, _ = smooth_dataset(n=50, seed=1)
    with pytest.raises(InputError) as info:
        make_method("phi_gcn", graph=scipy.sparse.eye(40, format="csr"), epochs=2).fit(t)
    assert info.value.field == "graph"
