"""The stack beyond ``FULL_STACK_MAX``: the members that scale, chosen by held-out error,
with a nested estimate, and the members left out named with the reason."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

import rewardprop.stack.sizes as sizes
from helpers import smooth_dataset
from rewardprop.baselines.semi import PhiGCN
from rewardprop.stack import StackedRewards
from rewardprop.stack.members import settle
from test_ensemble import FAST, fast, masked_infer, spy_builds


def test_beyond_the_full_stack_the_scalable_members_run(monkeypatch: pytest.MonkeyPatch) -> None:
    t, true = smooth_dataset(n=240, label_ratio=0.3, seed=3)
    monkeypatch.setattr(sizes, "FULL_STACK_MAX", 100)
    built: list[tuple[str, int, object]] = []
    spy_builds(monkeypatch, lambda name, seed, est: built.append((name, seed, est)))
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)  # not degraded: no warning of it
        est = fast().fit(t)
    d = est.diagnostics_
    assert "degraded" not in d and est.alone_ is None
    assert d["members"] == ["train/prior", "mlp", "phi_gcn"]
    assert set(d["left_out"]) == {"phi_gcn/graph"}
    assert "240 transitions > 100" in d["left_out"]["phi_gcn/graph"]
    assert "phi_gcn/graph left out" in d["size"] and "mean of their fold fits" in d["size"]
    # Phi_GCN over the trajectory edges: its three fold fits, none over TRAIN's graph
    gcns = [e for _, _, e in built if isinstance(e, PhiGCN)]
    assert len(gcns) == 3 and all(e.graph is None for e in gcns)
    # no refit: the MLP's answer is the mean of its 3 fold fits
    assert sum(name == "mlp" for name, _, _ in built) == 3 and est.final_ == "bag"
    # chosen by held-out error among the members and the stacks, estimated nested
    assert {"train/prior", "mlp", "stack"} <= set(est.cv_mse_)
    assert est.chosen_ != "trivial" and est.choice_
    assert est.validation_["n"] == int(t.labelled_mask.sum()) and est.validation_["folds"] == 3
    assert np.isfinite(est.validation_["mse"])
    miss = ~t.labelled_mask
    assert np.isfinite(est.transduction_[miss]).all()
    assert np.mean((est.transduction_[miss] - true[miss]) ** 2) < np.var(true[miss])


def test_below_the_full_stack_nothing_changes() -> None:
    t, _ = smooth_dataset(n=240, label_ratio=0.3, seed=3)
    est = fast().fit(t)
    assert "left_out" not in est.diagnostics_ and est.refit_seeds_ == 3
    assert est.final_ == "refit"
    assert len(est.diagnostics_["members"]) == 4


def test_the_plan_drops_the_prior_beyond_its_limit(monkeypatch: pytest.MonkeyPatch) -> None:
    members = settle(StackedRewards().members, True, FAST)
    assert sizes.plan(members, 60_000, 3).members[0].params == FAST["train"]  # with its prior
    monkeypatch.setattr(sizes, "FULL_STACK_MAX", 500)
    monkeypatch.setattr(sizes, "ALONE_PRIOR_MAX", 1_000)
    assert "prior_weight" not in sizes.plan(members, 800, 3).members[0].params
    monkeypatch.setattr(sizes, "TRAJECTORY_GCN_MAX", 1_500)
    assert [m.name for m in sizes.plan(members, 1_500, 3).members][-1] == "phi_gcn"
    got = sizes.plan(members, 2_000, 3)
    assert [m.name for m in got.members] == ["train/prior", "mlp"]
    assert "2,000 transitions > 1,500" in got.left_out["phi_gcn"]
    assert got.members[0].params["prior_weight"] == 0.0 and got.refit_seeds == 1
    asked = settle(StackedRewards().members, True, {"train": {"prior_weight": 0.3}})
    assert sizes.plan(asked, 2_000, 3).members[0].params["prior_weight"] == 0.3
    assert "without its prior" in got.note() and got.large
    assert got.final == "bag" and "mean of their fold fits" in got.note()
    # a refit asked for in place of "refit" is kept, with one seed
    mean = sizes.plan(members, 2_000, 3, "mean")
    assert mean.final == "mean" and mean.refit_seeds == 1 and "refits of 1 seed" in mean.note()
    small = sizes.plan(members, 500, 3)
    assert small.members == members and not small.large and small.refit_seeds == 3
    assert small.final == "refit"


def test_infer_says_what_the_size_left_out(
    tmp_path: Path, dataset: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`infer` prints the members the size left out, with the reason, in its summary."""
    monkeypatch.setattr(sizes, "FULL_STACK_MAX", 100)
    monkeypatch.setattr(sizes, "TRAJECTORY_GCN_MAX", 100)
    output, report = masked_infer(tmp_path, dataset)
    text = " ".join(output.split())
    assert "at this size" in text and "phi_gcn left out" in text
    assert report["diagnostics"]["left_out"].keys() == {
        "phi_gcn",
        "phi_gcn/graph",
    }


def test_fits_that_wait_for_memory_give_the_same_answer(monkeypatch: pytest.MonkeyPatch) -> None:
    """Where TRAIN's fold fits would not fit in memory side by side they run one after
    another, the summary says so, and the answer is the same to the bit."""
    import rewardprop.stack.pool as pool

    t, _ = smooth_dataset(n=240, label_ratio=0.3, seed=3)
    free = fast(n_jobs=2).fit(t)
    monkeypatch.setattr(pool, "available_memory", lambda: 1_000)
    tight = fast(n_jobs=2).fit(t)
    assert "memory" not in free.diagnostics_
    assert "fits waited for memory" in tight.diagnostics_["memory"]
    assert tight.diagnostics_["memory"] in tight.diagnostics_["size"]
    np.testing.assert_array_equal(tight.transduction_, free.transduction_)
