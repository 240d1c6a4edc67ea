"""Calibrated intervals of the inferred rewards: coverage where the truth is known, adaptivity,
every method, the round trip through every format, and `infer`'s columns."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from helpers import smooth_dataset
from rewardprop.baselines import make_method
from rewardprop.cli import app
from rewardprop.data.io import read_dataset, write_dataset
from rewardprop.data.transitions import Transitions
from rewardprop.errors import DegenerateInputWarning, InputError
from rewardprop.uncertainty import (
    EXTRA_KEYS,
    attach_intervals,
    coverage,
    neighbour_mean,
    refit_shrink,
    reward_intervals,
    with_intervals,
)
from test_ensemble import FAST

runner = CliRunner()


def two_regions(n: int, seed: int, ratio: float = 0.3) -> tuple[Transitions, np.ndarray]:
    """A smooth reward everywhere, plus noise of sd 0.5 where observation[1] > 0: the easy
    half (observation[1] <= 0) is predictable, the hard half is not."""
    g = np.random.default_rng(seed)
    obs = g.normal(size=(n, 3))
    act = g.uniform(-1, 1, size=(n, 1))
    true = np.sin(obs[:, 0]) + np.where(obs[:, 1] > 0, 0.5 * g.normal(size=n), 0.0)
    lab = g.random(n) < ratio
    lab[:2] = True
    ends = np.zeros(n, dtype=bool)
    ends[49::50] = True
    ends[-1] = True
    t = Transitions(obs, act, np.where(lab, true, np.nan), np.zeros(n, bool), ends)
    return t, true


def test_coverage_near_the_confidence_over_seeds() -> None:
    covers = []
    for seed in range(6):
        t, true = two_regions(1500, seed)
        model = make_method("knn").fit(t)
        iv = reward_intervals(model, t, confidence=0.9)
        covers.append(coverage(iv.lower, iv.upper, true, ~t.labelled_mask))
    assert 0.85 <= float(np.mean(covers)) <= 0.95, covers
    assert min(covers) >= 0.8 and max(covers) <= 0.97, covers


def test_narrower_where_rewards_are_easier() -> None:
    t, true = two_regions(1500, 0)
    iv = reward_intervals(make_method("knn").fit(t), t)
    inferred = ~t.labelled_mask
    easy = inferred & (t.observations[:, 1] <= 0)
    hard = inferred & (t.observations[:, 1] > 0)
    assert iv.width[easy].mean() < 0.6 * iv.width[hard].mean()
    # each region still covered: the hard one is not paid for by the easy one
    assert coverage(iv.lower, iv.upper, true, easy) >= 0.8
    assert coverage(iv.lower, iv.upper, true, hard) >= 0.8


def test_higher_confidence_gives_wider_intervals() -> None:
    t, _ = two_regions(800, 1)
    model = make_method("knn").fit(t)
    w80 = reward_intervals(model, t, 0.8).width
    w95 = reward_intervals(model, t, 0.95).width
    assert np.all(w95 >= w80) and w95.mean() > w80.mean()


@pytest.mark.parametrize("method", ["train", "knn", "zero", "stack"])
def test_every_method_gets_intervals(method: str) -> None:
    t, _ = smooth_dataset(n=240, label_ratio=0.3, seed=4)
    params = {"member_params": FAST, "next_observations": False} if method == "stack" else {}
    if method == "train":
        params = {"k": 8}
    model = make_method(method, **params).fit(t)
    iv = attach_intervals(model, t)
    lab = t.labelled_mask
    assert model.reward_lower_ is iv.lower and model.intervals_ is iv
    # given rewards: zero width, bit for bit
    np.testing.assert_array_equal(iv.lower[lab], t.rewards[lab])
    np.testing.assert_array_equal(iv.upper[lab], t.rewards[lab])
    assert np.all(iv.std[lab] == 0)
    pred = model.transduction_
    assert np.all(iv.lower <= iv.upper)
    assert np.all(np.isfinite(iv.std[~lab])) and np.all(iv.std[~lab] > 0)
    if method != "zero":  # bounded: inside the given range, and around the prediction
        assert np.all(iv.lower >= t.rewards[lab].min()) and np.all(iv.upper <= t.rewards[lab].max())
        assert np.all((iv.lower <= pred) & (pred <= iv.upper))
    assert iv.n_calibration == len(model.heldout_) > 0


def test_a_refit_corrected_estimate_shrinks_the_intervals_by_its_ratio() -> None:
    """Where validation_ reports the raw fold error beside a corrected estimate (the stack),
    the residuals are scaled by sqrt(mse / mse_folds) before calibrating; else nothing moves."""
    t, _ = two_regions(1000, 3)
    model = make_method("knn").fit(t)
    assert refit_shrink(model) == 1.0  # a plain Validation has no mse_folds
    plain = reward_intervals(model, t)
    raw = float(model.validation_["mse"])
    model.validation_ = {"mse": 0.25 * raw, "mse_folds": raw}
    assert refit_shrink(model) == pytest.approx(0.5)
    shrunk = reward_intervals(model, t)
    inferred = ~t.labelled_mask
    lo, hi = t.rewards[~inferred].min(), t.rewards[~inferred].max()
    inside = inferred & (plain.lower > lo) & (plain.upper < hi)
    np.testing.assert_allclose(shrunk.width[inside], 0.5 * plain.width[inside], rtol=1e-12)
    np.testing.assert_allclose(shrunk.std[inferred], 0.5 * plain.std[inferred], rtol=1e-12)
    assert shrunk.quantile == pytest.approx(plain.quantile)  # the same scores, in sigma units
    # an estimate above the raw error (never made by the stack) does not widen them
    model.validation_ = {"mse": 2.0 * raw, "mse_folds": raw}
    assert refit_shrink(model) == 1.0


def test_std_gives_the_held_out_residuals_unit_variance() -> None:
    t, _ = two_regions(1500, 2)
    model = make_method("knn").fit(t)
    iv = reward_intervals(model, t)
    held = model.heldout_
    z = (t.rewards[held.index] - held.pred) / iv.sigma[held.index]
    inferred = ~t.labelled_mask
    np.testing.assert_allclose(iv.std[inferred] / iv.sigma[inferred], np.sqrt(np.mean(z**2)))
    # and the interval is the conformal quantile of |z| in units of sigma
    half = (iv.upper - iv.lower)[inferred] / 2
    unclipped = (iv.lower[inferred] > t.rewards[~inferred].min()) & (
        iv.upper[inferred] < t.rewards[~inferred].max()
    )
    np.testing.assert_allclose(half[unclipped], iv.quantile * iv.sigma[inferred][unclipped])
    n = z.size
    assert iv.quantile == np.sort(np.abs(z))[int(np.ceil(0.9 * (n + 1))) - 1]


def test_too_few_held_out_labels_span_the_range() -> None:
    t, _ = smooth_dataset(n=100, label_ratio=0.06, seed=1)  # 8 labels: none held out
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DegenerateInputWarning)
        model = make_method("knn").fit(t)
    assert len(model.heldout_) == 0
    with pytest.warns(DegenerateInputWarning, match="too few to calibrate"):
        iv = reward_intervals(model, t)
    lab = t.labelled_mask
    assert np.all(iv.lower[~lab] == t.rewards[lab].min())
    assert np.all(iv.upper[~lab] == t.rewards[lab].max())
    assert np.all(np.isnan(iv.std[~lab])) and iv.quantile == np.inf


def test_neighbour_mean_leaves_each_base_row_out() -> None:
    g = np.random.default_rng(0)
    X = g.normal(size=(50, 2))
    base = np.arange(0, 50, 2)
    values = np.zeros(base.size)
    values[3] = 100.0  # only base row 6 carries a value
    out = neighbour_mean(X, base, values, k=1)
    assert out[6] == 0.0  # its own value is left out
    d = ((X[:, None] - X[base][None]) ** 2).sum(-1)
    d[base, np.arange(base.size)] = np.inf
    expect = np.where(np.argmin(d, axis=1) == 3, 100.0, 0.0)
    np.testing.assert_array_equal(out, expect)


def test_bad_confidence_is_named() -> None:
    t, _ = smooth_dataset()
    model = make_method("knn").fit(t)
    for bad in (0.0, 1.0, 1.5, "0.9"):
        with pytest.raises(InputError) as exc:
            reward_intervals(model, t, confidence=bad)  # type: ignore[arg-type]
        assert exc.value.field == "confidence"


def test_intervals_of_another_dataset_are_refused() -> None:
    t, _ = smooth_dataset(seed=0)
    other, _ = smooth_dataset(seed=1)
    model = make_method("knn").fit(t)
    with pytest.raises(InputError):
        reward_intervals(model, other)


@pytest.mark.parametrize("suffix", [".npz", ".h5", "minari"])
def test_infer_writes_interval_columns_that_survive_each_format(
    tmp_path: Path, suffix: str
) -> None:
    if suffix == "minari":
        pytest.importorskip("minari")
    t, _ = smooth_dataset(n=300, label_ratio=0.3, seed=3)
    masked = tmp_path / "m.npz"
    write_dataset(t, masked)
    target = "minari:toy/filled-v0" if suffix == "minari" else str(tmp_path / f"o{suffix}")
    rep = tmp_path / "r.json"
    res = runner.invoke(
        app, ["infer", str(masked), target, "--method", "knn", "--report", str(rep)]
    )
    assert res.exit_code == 0, res.output
    assert "intervals" in res.output and "mean width" in res.output
    report = json.loads(rep.read_text())
    assert report["intervals"]["n_calibration"] > 0 and report["intervals"]["confidence"] == 0.9
    back = read_dataset(target)
    lab = back.labelled_mask
    for key in EXTRA_KEYS:
        assert back.extras[key].shape == (300,)
    lo, hi = back.extras["reward_lower"], back.extras["reward_upper"]
    np.testing.assert_array_equal(lo[lab], back.rewards[lab])
    assert np.all(lo <= back.rewards) and np.all(back.rewards <= hi)
    assert np.all(back.extras["reward_std"][lab] == 0)
    assert report["intervals"]["mean_width"] == pytest.approx(float(np.mean((hi - lo)[~lab])))
    if suffix != "minari":
        # infer again without intervals: the stale columns are dropped, not carried over
        again = tmp_path / f"again{suffix}"
        res = runner.invoke(app, ["infer", target, str(again), "--method", "knn", "--no-intervals"])
        assert res.exit_code == 0, res.output
        assert not set(EXTRA_KEYS) & set(read_dataset(again).extras)


def test_with_intervals_refuses_another_length() -> None:
    t, _ = smooth_dataset(n=200)
    small, _ = smooth_dataset(n=150, label_ratio=0.5)
    iv = reward_intervals(make_method("knn").fit(small), small)
    with pytest.raises(InputError):
        with_intervals(t, iv)
