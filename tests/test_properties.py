"""Hypothesis properties of the estimator on random data drawn from seeds."""

from __future__ import annotations

import warnings

import numpy as np
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from rewardprop.data.transitions import Transitions
from rewardprop.errors import DegenerateInputWarning
from rewardprop.propagator import RewardPropagator

SETTINGS = settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def draw(seed: int, n: int, ratio: float) -> Transitions:
    g = np.random.default_rng(seed)
    obs = g.normal(size=(n, 3))
    act = g.uniform(-1, 1, size=(n, 2))
    reward = np.sin(2 * obs[:, 0]) + obs[:, 1] * act[:, 0] + 0.1 * g.normal(size=n)
    lab = g.random(n) < ratio
    lab[:2] = True
    z = np.zeros(n, dtype=bool)
    return Transitions(obs, act, np.where(lab, reward, np.nan), z, z)


def fit(t: Transitions, **kw: object) -> RewardPropagator:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DegenerateInputWarning)
        return RewardPropagator(k=8, fit_rounds=1, **kw).fit(t)  # type: ignore[arg-type]


seeds = st.integers(0, 2**31 - 1)
sizes = st.integers(30, 120)
ratios = st.floats(0.05, 0.6)


@SETTINGS
@given(seeds, sizes, ratios)
def test_given_rewards_come_back_bit_for_bit(seed: int, n: int, ratio: float) -> None:
    t = draw(seed, n, ratio)
    out = fit(t).transform(t)
    lab = t.labelled_mask
    assert np.array_equal(out.rewards[lab].view(np.uint64), t.rewards[lab].view(np.uint64))
    assert np.array_equal(out.labelled_mask, lab)
    assert np.all(np.isfinite(out.rewards))


@SETTINGS
@given(seeds, sizes, ratios)
def test_maximum_principle(seed: int, n: int, ratio: float) -> None:
    t = draw(seed, n, ratio)
    m = fit(t)
    given_r = t.rewards[t.labelled_mask]
    assert m.transduction_.min() >= given_r.min()
    assert m.transduction_.max() <= given_r.max()


@SETTINGS
@given(seeds, sizes, ratios)
@example(108, 30, 0.05078125)  # found by a CI run: theta at its bound, cond(L_uu) 2e13
def test_permutation_equivariance(seed: int, n: int, ratio: float) -> None:
    t = draw(seed, n, ratio)
    perm = np.random.default_rng(seed + 1).permutation(n)
    z = np.zeros(n, dtype=bool)
    tp = Transitions(t.observations[perm], t.actions[perm], t.rewards[perm], z, z)
    # the graph and the solve, with the factor weights fixed: equal to rounding
    weights = fit(t, validation_fraction=0.0).factor_weights_
    ma = fit(t, validation_fraction=0.0, factor_weights=weights)
    mb = fit(tp, validation_fraction=0.0, factor_weights=weights)
    wa, wb = ma.graph_.toarray(), mb.graph_.toarray()
    np.testing.assert_allclose(wb, wa[np.ix_(perm, perm)], rtol=1e-12, atol=1e-15)
    # the same system in another order: the answers agree to the solve's forward error,
    # cond(L_uu) x eps x |r| (theta at its bound makes weights of 1e-34 beside 1, and
    # cond 2e13 on 30 nodes: the answers then differ by 6e-5 with residuals of 1e-16)
    u = ~t.labelled_mask
    lap = np.diag(wa.sum(axis=1)) - wa
    cond = np.linalg.cond(lap[np.ix_(u, u)])
    scale = np.abs(t.rewards[t.labelled_mask]).max()
    tol = max(1e-9, 10 * cond * np.finfo(float).eps * scale)
    np.testing.assert_allclose(mb.transduction_, ma.transduction_[perm], rtol=0, atol=tol)
    # (the whole fit is checked on a well-posed dataset in test_propagator: on 30-120 nodes
    # with a handful of labels, L-BFGS summing in another order can stop elsewhere along the
    # loss's flat directions, and the rewards move with it)


@SETTINGS
@given(
    seeds, sizes, ratios, st.floats(-50, 50).filter(lambda x: abs(x) > 1e-2), st.floats(-100, 100)
)
def test_affine_equivariance_with_weights_fixed(
    seed: int, n: int, ratio: float, scale: float, shift: float
) -> None:
    t = draw(seed, n, ratio)
    weights = fit(t).factor_weights_
    moved = t.with_rewards(scale * t.rewards + shift)
    a = fit(t, factor_weights=weights).transduction_
    b = fit(moved, factor_weights=weights).transduction_
    # equal up to the solve's accuracy: near-disconnected graphs of 30 nodes and 2 labels
    # reach condition numbers of 1e9, so rounding alone moves values by ~1e-7
    tol = 1e-6 * (abs(shift) + abs(scale) + 1)
    np.testing.assert_allclose(b, scale * a + shift, rtol=1e-6, atol=tol)


@SETTINGS
@given(seeds, sizes, ratios, st.floats(-1e3, 1e3))
def test_constant_rewards_give_a_constant(seed: int, n: int, ratio: float, c: float) -> None:
    t = draw(seed, n, ratio)
    const = t.with_rewards(np.where(t.labelled_mask, c, np.nan))
    assert np.all(fit(const).transduction_ == c)


@SETTINGS
@given(seeds, sizes, ratios, st.sampled_from([0.01, 0.3, 0.9, "auto"]))
def test_a_prior_keeps_given_rewards_and_the_range(
    seed: int, n: int, ratio: float, prior: float | str
) -> None:
    t = draw(seed, n, ratio)
    m = fit(t, prior_weight=prior)
    lab = t.labelled_mask
    out = m.transform(t).rewards
    assert np.array_equal(out[lab].view(np.uint64), t.rewards[lab].view(np.uint64))
    given_r = t.rewards[lab]
    assert np.all(np.isfinite(m.transduction_))
    assert m.transduction_.min() >= given_r.min() and m.transduction_.max() <= given_r.max()
    assert m.n_unreachable_ == 0
