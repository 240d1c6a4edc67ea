"""Which transitions to label next (`suggest`), and merging the annotator's rewards (`label`)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from helpers import smooth_dataset
from rewardprop.active import (
    STRATEGIES,
    expected_error_reduction,
    greedy_sampling_x,
    suggest,
)
from rewardprop.baselines import make_method
from rewardprop.cli import app
from rewardprop.data.annotations import (
    annotation_arrays,
    merge_labels,
    read_labels,
    write_annotations,
)
from rewardprop.data.io import read_dataset, write_dataset
from rewardprop.data.transitions import Transitions
from rewardprop.errors import InputError
from rewardprop.uncertainty import EXTRA_KEYS, standard_features, with_intervals

runner = CliRunner()


def run(*args: object) -> tuple[int, str]:
    result = runner.invoke(app, [str(a) for a in args])
    return result.exit_code, result.output


@pytest.fixture(scope="module")
def data() -> tuple[Transitions, np.ndarray]:
    return smooth_dataset(n=600, label_ratio=0.1, seed=2)


@pytest.fixture(scope="module")
def knn_model(data: tuple[Transitions, np.ndarray]) -> object:
    return make_method("knn").fit(data[0])


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_suggested_are_unlabelled_and_distinct(
    data: tuple[Transitions, np.ndarray], knn_model: object, strategy: str
) -> None:
    t, _ = data
    picked = suggest(t, 40, strategy, model=knn_model)
    assert picked.index.shape == (40,) and np.unique(picked.index).size == 40
    assert not t.labelled_mask[picked.index].any()
    assert picked.score.shape == (40,)
    again = suggest(t, 40, strategy, model=knn_model)
    np.testing.assert_array_equal(picked.index, again.index)  # seeded: the same picks


def test_every_unlabelled_transition_can_be_asked_for(data: tuple[Transitions, np.ndarray]) -> None:
    t, _ = data
    n_unl = len(t) - t.n_labelled
    X = standard_features(t, False)
    sigma = np.ones(len(t))
    index, _ = expected_error_reduction(X, t.labelled_mask, sigma, n_unl, k=5)
    assert np.array_equal(np.sort(index), np.flatnonzero(~t.labelled_mask))
    index, _, _ = greedy_sampling_x(X, t.labelled_mask, n_unl)
    assert np.array_equal(np.sort(index), np.flatnonzero(~t.labelled_mask))


def test_graph_picks_are_not_neighbours_and_follow_the_error() -> None:
    """Two clusters of unlabelled points, one where the held-out error is large: the picks
    go there first, and no pick is among another pick's nearest neighbours."""
    g = np.random.default_rng(0)
    X = np.concatenate([g.normal(size=(300, 2)), g.normal(size=(300, 2)) + 8.0])
    lab = np.zeros(600, dtype=bool)
    lab[[0, 300]] = True
    sigma = np.where(np.arange(600) < 300, 0.1, 1.0)
    index, score = expected_error_reduction(X, lab, sigma, 20, k=5)
    assert np.all(index >= 300)
    assert np.all(np.diff(score[:3]) <= 1e-12)  # the first round: best first
    d = ((X[index][:, None] - X[None]) ** 2).sum(-1)
    near = np.argsort(d, axis=1)[:, 1:6]  # each pick's 5 nearest neighbours
    assert not np.isin(near, index).any()


def test_gsx_is_farthest_first() -> None:
    X = np.array([[0.0], [1.0], [10.0], [4.5], [6.0]])
    lab = np.array([True, False, False, False, False])
    index, dist, pool = greedy_sampling_x(X, lab, 3)
    # 10 is farthest from the label at 0; then 4.5 (4.5 from 0, 5.5 from 10); then 6
    # (1.5 from 4.5) before 1 (1 from 0)
    assert index.tolist() == [2, 3, 4]
    np.testing.assert_allclose(dist, [10.0, 4.5, 1.5])
    assert pool == 4
    # without labels the first pick is the one nearest the mean (4.3)
    index, dist, _ = greedy_sampling_x(X, np.zeros(5, dtype=bool), 2)
    assert index.tolist() == [3, 2] and np.isnan(dist[0])


def test_bad_budget_is_named(data: tuple[Transitions, np.ndarray]) -> None:
    t, _ = data
    n_unl = len(t) - t.n_labelled
    for bad in (0, -3, n_unl + 1, 2.5, True):
        with pytest.raises(InputError) as exc:
            suggest(t, bad, "random")  # type: ignore[arg-type]
        assert exc.value.field == "budget"
    with pytest.raises(InputError) as exc:
        suggest(t, 5, "bogus")
    assert exc.value.field == "strategy"


# ------------------------------------------------------------------------------------------
# merging labels


def _annotated(t: Transitions, true: np.ndarray, n: int = 10) -> dict[str, np.ndarray]:
    picked = suggest(t, n, "random")
    arrays = annotation_arrays(t, picked.index, picked.score)
    arrays["reward"] = true[arrays["index"]]
    return arrays


def test_merge_sets_only_the_suggested_rewards(
    tmp_path: Path, data: tuple[Transitions, np.ndarray]
) -> None:
    t, true = data
    arrays = _annotated(t, true)
    arrays["reward"][3] = np.nan  # left blank by the annotator
    path = tmp_path / "labels.npz"
    write_annotations(arrays, path)
    merged = merge_labels(t, read_labels(path))
    out = merged.transitions
    assert (merged.n_labelled, merged.n_blank) == (9, 1)
    new = np.setdiff1d(arrays["index"], arrays["index"][3])
    np.testing.assert_array_equal(out.rewards[new], true[new])
    assert out.labelled_mask[new].all() and not out.labelled_mask[arrays["index"][3]]
    old = t.labelled_mask
    np.testing.assert_array_equal(out.rewards[old], t.rewards[old])  # bit for bit
    assert out.n_labelled == t.n_labelled + 9
    untouched = ~old & ~np.isin(np.arange(len(t)), new)
    assert np.all(np.isnan(out.rewards[untouched]))


def test_merge_refuses_what_was_not_suggested(
    tmp_path: Path, data: tuple[Transitions, np.ndarray]
) -> None:
    t, true = data
    arrays = _annotated(t, true)
    given = int(np.flatnonzero(t.labelled_mask)[0])
    cases: dict[str, dict[str, np.ndarray]] = {}
    edited = {k: np.array(v) for k, v in arrays.items()}
    edited["index"][0] = int(np.setdiff1d(np.flatnonzero(~t.labelled_mask), arrays["index"])[0])
    cases["was not suggested"] = edited
    relabel = {k: np.array(v) for k, v in arrays.items()}
    relabel["index"][0] = given
    cases["was not suggested "] = relabel  # the check catches an edited index first
    twice = {k: np.array(v) for k, v in arrays.items()}
    twice["index"][1], twice["check"][1] = twice["index"][0], twice["check"][0]
    cases["repeats an earlier row"] = twice
    moved = {k: np.array(v) for k, v in arrays.items()}
    moved["actions"][2] += 0.5
    cases["other actions"] = moved
    outside = {k: np.array(v) for k, v in arrays.items()}
    outside["index"][0] = len(t) + 5
    cases["outside the dataset"] = outside
    blank = {k: np.array(v) for k, v in arrays.items()}
    blank["reward"][:] = np.nan
    cases["no reward filled in"] = blank
    for problem, bad in cases.items():
        path = tmp_path / "bad.npz"
        write_annotations(bad, path)
        with pytest.raises(InputError, match=problem.strip()) as exc:
            merge_labels(t, read_labels(path))
        assert exc.value.field == "LABELS"


def test_merge_refuses_a_given_reward_even_with_a_valid_check(
    data: tuple[Transitions, np.ndarray],
) -> None:
    """An annotator file for a transition that is labelled by now (its label added outside
    the rows the dataset digest samples) must not overwrite it."""
    t, true = data
    arrays = _annotated(t, true)
    target = int(arrays["index"][0])
    rewards = np.array(t.rewards)
    lab = np.array(t.labelled_mask)
    rewards[target], lab[target] = 123.0, True
    relabelled = t.with_rewards(rewards, labelled=lab)
    labels = read_labels_from(arrays)
    from rewardprop.data import annotations

    # same digest (the change is outside the sampled rows) or not: refused either way
    with pytest.raises(InputError) as exc:
        merge_labels(relabelled, labels)
    assert exc.value.field == "LABELS"
    if annotations.dataset_digest(relabelled) == labels.dataset:
        assert "already has a given reward" in str(exc.value)


def read_labels_from(arrays: dict[str, np.ndarray]) -> object:
    from rewardprop.data.annotations import Labels

    return Labels(
        np.asarray(arrays["index"]),
        np.asarray(arrays["reward"], dtype=float),
        np.asarray(arrays["check"]),
        np.asarray(arrays["actions"], dtype=float).reshape(arrays["index"].size, -1),
        str(arrays["dataset"]),
    )


def test_merge_refuses_another_dataset(
    tmp_path: Path, data: tuple[Transitions, np.ndarray]
) -> None:
    t, true = data
    arrays = _annotated(t, true)
    path = tmp_path / "labels.npz"
    write_annotations(arrays, path)
    other, _ = smooth_dataset(n=600, label_ratio=0.1, seed=3)
    with pytest.raises(InputError, match="another dataset"):
        merge_labels(other, read_labels(path))
    # and the same file twice: the dataset's labels changed, so the second merge is refused
    once = merge_labels(t, read_labels(path)).transitions
    with pytest.raises(InputError, match="another dataset"):
        merge_labels(once, read_labels(path))


def test_merge_drops_stale_intervals(data: tuple[Transitions, np.ndarray]) -> None:
    t, true = data
    from rewardprop.uncertainty import reward_intervals

    model = make_method("knn").fit(t)
    filled = with_intervals(model.transform(t), reward_intervals(model, t))
    arrays = _annotated(filled, true)
    out = merge_labels(filled, read_labels_from(arrays)).transitions  # type: ignore[arg-type]
    assert not set(EXTRA_KEYS) & set(out.extras)


# ------------------------------------------------------------------------------------------
# the command line


def _write(tmp_path: Path, t: Transitions) -> Path:
    path = tmp_path / "in.npz"
    write_dataset(t, path)
    return path


def _fill_csv(path: Path, true: np.ndarray, out: Path) -> None:
    with path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    for r in rows:
        r["reward"] = repr(float(true[int(r["index"])]))
    with out.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def test_cli_suggest_annotate_label_infer(
    tmp_path: Path, data: tuple[Transitions, np.ndarray]
) -> None:
    t, true = data
    source = _write(tmp_path, t)
    picks, rep = tmp_path / "picks.csv", tmp_path / "picks.json"
    code, text = run("suggest", source, picks, "--budget", 12, "--method", "knn")
    assert code == 0, text
    assert "graph on KNNRewards" in text
    report = json.loads(rep.read_text())
    assert report["strategy"] == "graph" and len(report["suggestions"]) == 12
    assert all(isinstance(s["score"], float) for s in report["suggestions"])
    index = [s["index"] for s in report["suggestions"]]
    assert not t.labelled_mask[index].any()
    with picks.open(newline="") as fh:
        header = next(csv.reader(fh))
    assert header[:7] == ["index", "episode", "step", "score", "reward", "check", "dataset"]
    assert f"obs_{t.obs_dim - 1}" in header and "next_obs_0" in header
    filled_csv = tmp_path / "filled.csv"
    _fill_csv(picks, true, filled_csv)
    merged = tmp_path / "merged.h5"
    code, text = run("label", source, filled_csv, merged)
    assert code == 0, text
    assert "merged 12 rewards" in text
    back = read_dataset(merged)
    assert back.n_labelled == t.n_labelled + 12
    np.testing.assert_array_equal(back.rewards[index], true[index])
    out = tmp_path / "out.npz"
    code, text = run("infer", merged, out, "--method", "knn")
    assert code == 0, text
    assert set(EXTRA_KEYS) <= set(read_dataset(out).extras)


@pytest.mark.parametrize("strategy", ["random", "gsx", "uncertainty"])
def test_cli_suggest_strategies_npz(
    tmp_path: Path, data: tuple[Transitions, np.ndarray], strategy: str
) -> None:
    t, _ = data
    source = _write(tmp_path, t)
    picks = tmp_path / "picks.npz"
    rep = tmp_path / "r.json"
    code, text = run(
        "suggest", source, picks, "--budget", 7, "--strategy", strategy, "--method", "knn",
        "--report", rep,
    )  # fmt: skip
    assert code == 0, text
    arrays = dict(np.load(picks))
    assert arrays["observations"].shape == (7, t.obs_dim)
    assert np.all(np.isnan(arrays["reward"]))
    ids = t.episode_ids()
    np.testing.assert_array_equal(arrays["episode"], ids[arrays["index"]])
    assert np.all(arrays["step"] == arrays["index"] - t.episode_starts()[arrays["episode"]])
    assert json.loads(rep.read_text())["strategy"] == strategy


def test_cli_bad_input_is_one_line_and_no_file(
    tmp_path: Path, data: tuple[Transitions, np.ndarray]
) -> None:
    t, true = data
    source = _write(tmp_path, t)
    n_unl = len(t) - t.n_labelled
    picks = tmp_path / "p.npz"
    for budget, problem in ((0, "at least 1"), (n_unl + 1, f"only {n_unl} transitions")):
        code, text = run("suggest", source, picks, "--budget", budget, "--strategy", "random")
        assert code == 2 and "budget" in text and problem in text, text
        assert not picks.exists()
    code, text = run("suggest", source, tmp_path / "p.txt", "--budget", 3)
    assert code == 2 and "OUT" in text
    code, text = run("suggest", source, source, "--budget", 3, "--strategy", "random")
    assert code == 2 and "is the input" in " ".join(text.split())
    # label: an edited row, then OUT = IN
    code, _ = run("suggest", source, picks, "--budget", 3, "--strategy", "random")
    assert code == 0
    arrays = dict(np.load(picks))
    arrays["reward"] = true[arrays["index"]]
    arrays["index"][0] = int(np.setdiff1d(np.flatnonzero(~t.labelled_mask), arrays["index"])[0])
    np.savez(tmp_path / "edited.npz", **arrays)
    out = tmp_path / "o.npz"
    code, text = run("label", source, tmp_path / "edited.npz", out)
    assert code == 2 and "was not suggested" in text and not out.exists(), text
    code, text = run("label", source, picks, source)
    assert code == 2 and "is the input" in " ".join(text.split())
    code, text = run("label", source, picks, picks)
    assert code == 2 and "LABELS" in text


def test_the_graph_strategy_reuses_trains_own_neighbours(
    data: tuple[Transitions, np.ndarray],
) -> None:
    from rewardprop.active import _kept_neighbours, _symmetric_graph
    from rewardprop.graph.neighbours import NEAREST_KEPT, knn
    from rewardprop.uncertainty import model_features

    t, _ = data
    model = make_method("train", random_state=0).fit(t)
    X = model_features(model, t)
    kept = _kept_neighbours(model)
    assert kept is not None and kept.shape == (len(t), NEAREST_KEPT)
    # the graph's own search in the theta-scaled space is an exact k-NN there (600 nodes: flat)
    exact = knn(X, NEAREST_KEPT, backend="flat")
    np.testing.assert_array_equal(np.sort(kept, axis=1), np.sort(exact.indices, axis=1))
    S_kept, h_kept = _symmetric_graph(X, 5, 0, kept)
    S_new, h_new = _symmetric_graph(X, 5, 0, None)
    assert (S_kept != 0).toarray().tolist() == (S_new != 0).toarray().tolist()
    np.testing.assert_allclose(S_kept.toarray(), S_new.toarray(), rtol=1e-4, atol=1e-6)
    assert h_kept == pytest.approx(h_new, rel=1e-4)
    with_kept = suggest(t, 30, "graph", model=model, k=5)
    model.nearest_ = None  # the strategy then searches X itself
    searched = suggest(t, 30, "graph", model=model, k=5)
    np.testing.assert_array_equal(with_kept.index, searched.index)


def test_a_degraded_stack_answers_with_its_member_feature_space() -> None:
    from rewardprop.uncertainty import model_features

    t, _ = smooth_dataset(n=400, label_ratio=0.1, seed=3)
    with pytest.warns(UserWarning, match="degraded"):
        stack = make_method("stack", max_transitions=100).fit(t)
    assert stack.alone_ is not None and stack.alone_.nearest_ is not None
    np.testing.assert_array_equal(model_features(stack, t), model_features(stack.alone_, t))
    np.testing.assert_array_equal(stack.transduction_, stack.alone_.transduction_)
    full = make_method("stack", n_jobs=1).fit(t)
    assert full.alone_ is None


def test_gsx_matches_a_brute_force_farthest_first_traversal() -> None:
    rng = np.random.default_rng(4)
    X = rng.normal(size=(300, 6)) * 3.0 + 10.0  # far from the origin: the centring matters
    lab = np.zeros(300, dtype=bool)
    lab[rng.choice(300, 20, replace=False)] = True
    index, dist, _ = greedy_sampling_x(X, lab, 40)
    d2 = ((X[:, None] - X[None, lab]) ** 2).sum(-1).min(axis=1)
    d2[lab] = -1.0
    want, want_d = [], []
    for _ in range(40):
        i = int(np.argmax(d2))
        want.append(i)
        want_d.append(np.sqrt(d2[i]))
        d2 = np.minimum(d2, ((X - X[i]) ** 2).sum(-1))
        d2[i] = -1.0
    np.testing.assert_array_equal(index, want)
    np.testing.assert_allclose(dist, want_d, rtol=1e-4)
