"""The command line as a demanding user meets it: sweep outputs that never overwrite each
other, SIGTERM and SIGHUP treated as Ctrl-C, errors of one line in logs, truth files that must
belong to the scored dataset, broken Minari datasets named as reads, and Minari datasets made
here that recover their environment."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from helpers import smooth_dataset
from rewardprop.cli import app
from rewardprop.data.io import read_dataset, write_dataset

runner = CliRunner()
RP = [sys.executable, "-c", "from rewardprop._entry import main; main()"]


def run(*args: object) -> tuple[int, str]:
    result = runner.invoke(app, [str(a) for a in args])
    return result.exit_code, " ".join(result.output.split())  # rich wraps long lines


def _write(path: Path, n: int, seed: int, label_ratio: float = 1.0) -> Path:
    t, _ = smooth_dataset(n=n, label_ratio=label_ratio, seed=seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_dataset(t, path)
    return path


# -- sweep ---------------------------------------------------------------------------------


def test_sweep_of_two_datasets_with_one_name_writes_two_files(tmp_path: Path) -> None:
    a = _write(tmp_path / "a" / "x.npz", 300, 3)
    b = _write(tmp_path / "b" / "x.npz", 200, 4)
    code, text = run("sweep", a, b, "--out", tmp_path / "sw", "--ratio", "0.5", "--seeds", "1",
                     "--method", "zero")  # fmt: skip
    assert code == 0, text
    files = sorted(p.name for p in (tmp_path / "sw").glob("*.npz"))
    assert files == ["x-data1_zero_r0.5_s0.npz", "x-data2_zero_r0.5_s0.npz"]
    assert len(read_dataset(tmp_path / "sw" / files[0])) == 300
    assert len(read_dataset(tmp_path / "sw" / files[1])) == 200
    rows = (tmp_path / "sw" / "sweep.csv").read_text().splitlines()
    assert len(rows) == 3 and rows[1] != rows[2]


def test_sweep_refuses_one_dataset_twice_and_a_file_as_out(tmp_path: Path) -> None:
    a = _write(tmp_path / "a" / "x.npz", 300, 3)
    code, text = run("sweep", a, f"{tmp_path}/a/../a/x.npz", "--out", tmp_path / "sw",
                     "--ratio", "0.5")  # fmt: skip
    assert code == 2 and "DATA 2:" in text and "also DATA 1" in text, text
    code, text = run("sweep", a, "--out", a, "--ratio", "0.5")
    assert code == 2 and text.startswith("error: --out:") and "is a file" in text, text
    code, text = run("sweep", a, "--out", tmp_path / "m.npz", "--ratio", "0.5")
    assert code == 2 and "--out:" in text and "named like a file" in text, text
    assert not (tmp_path / "sw").exists() and not (tmp_path / "m.npz").exists()


# -- signals and one-line errors in a log ---------------------------------------------------


def _spawn(args: list[str], cwd: Path, **kw: object) -> subprocess.Popen[bytes]:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen([*RP, *args], cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=env, **kw)  # type: ignore[call-overload]  # fmt: skip


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_sigterm_and_sighup_while_staged_leave_nothing(tmp_path: Path, sig: int) -> None:
    """The signal lands the instant the staged output appears (the moment the issue met):
    one line, exit 128 + the signal, no OUT, no report, no temporary folder. On a loaded
    machine the run can finish its outputs between the test seeing the staged file and the
    signal: then it must have exited 0 with both outputs whole, and the test tries again,
    until the signal lands while staged (at most ``tries`` runs)."""
    t, _ = smooth_dataset(n=20_000, obs_dim=12, label_ratio=0.1, seed=5)
    write_dataset(t, tmp_path / "big.npz")
    tries = 5
    for _ in range(tries):
        proc = _spawn(["infer", "big.npz", "o.npz", "--k", "8", "--report", "r.json"], tmp_path)
        deadline = time.monotonic() + 240
        while not any(p.name.startswith(".o.npz.") for p in tmp_path.iterdir()):
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.001)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=120)
        text = err.decode()
        if proc.returncode == 0:  # the signal came after the run had finished
            assert sorted(p.name for p in tmp_path.iterdir()) == ["big.npz", "o.npz", "r.json"]
            assert len(read_dataset(tmp_path / "o.npz")) == len(t)
            (tmp_path / "o.npz").unlink()
            (tmp_path / "r.json").unlink()
            continue
        assert proc.returncode == 128 + sig, text
        assert "Traceback" not in text
        assert f"terminated by {signal.Signals(sig).name}" in text
        assert sorted(p.name for p in tmp_path.iterdir()) == ["big.npz"]
        return
    pytest.fail(f"the signal never landed while the output was staged in {tries} runs")


def test_an_error_in_a_log_is_one_line(tmp_path: Path) -> None:
    """stderr a pipe: no stale progress frame before the error, and no wrapping."""
    _write(tmp_path / "in.npz", 50, 1, label_ratio=0.5)
    proc = _spawn(["infer", "in.npz", "o.npz", "--method", "no-such-method"], tmp_path)
    _, err = proc.communicate(timeout=120)
    lines = err.decode().splitlines()
    assert proc.returncode == 2
    assert len(lines) == 1 and lines[0].startswith("error: "), lines
    assert not (tmp_path / "o.npz").exists()


# -- score ---------------------------------------------------------------------------------


def test_score_refuses_the_truth_of_another_dataset(tmp_path: Path) -> None:
    a = _write(tmp_path / "a.npz", 300, 3)
    c = _write(tmp_path / "c.npz", 300, 9)
    assert (
        run("mask", a, tmp_path / "am.npz", "--ratio", "0.3", "--truth", tmp_path / "at.npz")[0]
        == 0
    )
    assert (
        run("mask", c, tmp_path / "cm.npz", "--ratio", "0.3", "--truth", tmp_path / "ct.npz")[0]
        == 0
    )
    assert run("infer", tmp_path / "am.npz", tmp_path / "ao.npz", "--method", "knn")[0] == 0
    code, text = run("score", tmp_path / "ao.npz", tmp_path / "ct.npz")
    assert code == 2 and "TRUTH:" in text and "another dataset" in text, text
    # a truth file without the digest (written before it existed) is still checked by its
    # kept rewards
    with np.load(tmp_path / "ct.npz") as f:
        truth = dict(f)
    del truth["dataset"]
    np.savez(tmp_path / "old.npz", **truth)
    code, text = run("score", tmp_path / "ao.npz", tmp_path / "old.npz")
    assert code == 2 and "does not belong to OUT" in text, text
    code, text = run("score", tmp_path / "ao.npz", tmp_path / "at.npz")
    assert code == 0 and "on 210 hidden rewards" in text, text


def test_score_leaves_out_rewards_labelled_after_mask(tmp_path: Path) -> None:
    a = _write(tmp_path / "a.npz", 300, 3)
    assert (
        run("mask", a, tmp_path / "m.npz", "--ratio", "0.3", "--truth", tmp_path / "t.npz")[0] == 0
    )
    with np.load(tmp_path / "t.npz") as f:
        truth = dict(f)
    masked = read_dataset(tmp_path / "m.npz")
    # an annotator labels 10 hidden transitions with their true rewards
    picked = np.flatnonzero(truth["hidden"])[:10]
    rewards = np.array(masked.rewards)
    rewards[picked] = truth["rewards"][picked]
    lab = masked.labelled_mask.copy()
    lab[picked] = True
    write_dataset(masked.with_rewards(rewards, labelled=lab), tmp_path / "m2.npz")
    assert run("infer", tmp_path / "m2.npz", tmp_path / "o.npz", "--method", "knn")[0] == 0
    code, text = run("score", tmp_path / "o.npz", tmp_path / "t.npz")
    assert code == 0, text
    assert "on 200 hidden rewards" in text and "10 labelled after `mask` not scored" in text


# -- input notes, fully labelled data --------------------------------------------------------


def test_a_fully_labelled_dataset_says_nothing_was_inferred(tmp_path: Path) -> None:
    a = _write(tmp_path / "a.npz", 100, 3)
    code, text = run("infer", a, tmp_path / "o.npz", "--method", "knn")
    assert code == 0, text
    assert "not needed: every reward is given, none inferred" in text
    assert "too few given rewards" not in text


def test_image_like_observations_are_named_and_int_flags_keep_their_dtype(tmp_path: Path) -> None:
    g = np.random.default_rng(0)
    lab = (np.arange(300) % 3 == 0).astype(np.int64)
    obs = g.normal(size=(300, 4, 4))
    np.savez(tmp_path / "in.npz", observations=obs, actions=g.normal(size=(300, 2)),
             rewards=np.where(lab == 1, obs[:, 0, 0], np.nan), labelled=lab)  # fmt: skip
    code, text = run("infer", tmp_path / "in.npz", tmp_path / "o.npz", "--method", "knn",
                     "--report", tmp_path / "r.json")  # fmt: skip
    assert code == 0, text
    assert "observations of shape (300, 4, 4)" in text  # the summary's "input" row
    notes = json.loads((tmp_path / "r.json").read_text())["input_notes"]
    assert notes == [
        "observations of shape (300, 4, 4) read as 16 columns per transition "
        "(written back in that shape)"
    ]
    with np.load(tmp_path / "o.npz") as back:
        assert back["observations"].shape == (300, 4, 4)
        assert back["labelled"].dtype == np.int64 and np.array_equal(back["labelled"], lab)


# -- Minari --------------------------------------------------------------------------------


def test_a_truncated_minari_dataset_is_a_read_error_of_in(tmp_path: Path) -> None:
    a = _write(tmp_path / "a.npz", 100, 3, label_ratio=0.5)
    assert run("infer", a, "minari:tests/trunc-v0", "--method", "knn")[0] == 0
    # the folder under the isolated MINARI_DATASETS_PATH (see conftest)
    main = Path(os.environ["MINARI_DATASETS_PATH"]) / "tests" / "trunc-v0" / "data"
    data_file = main / "main_data.hdf5"
    data_file.write_bytes(data_file.read_bytes()[:5000])
    code, text = run("infer", "minari:tests/trunc-v0", tmp_path / "o.npz")
    assert code == 2, text
    assert text.startswith("error: IN: cannot read the Minari dataset") and "truncated" in text
    assert "cannot write" not in text and not (tmp_path / "o.npz").exists()


def test_a_minari_id_minari_cannot_read_back_is_refused_before_writing(tmp_path: Path) -> None:
    a = _write(tmp_path / "a.npz", 100, 3, label_ratio=0.5)
    code, text = run("infer", a, "minari:t/x-v0", "--method", "knn")
    assert code == 2 and "OUT: minari:t/x-v0 is not a Minari dataset id" in text, text
    assert not (Path(os.environ["MINARI_DATASETS_PATH"]) / "t").exists()


@pytest.mark.sim
@pytest.mark.parametrize("task", ["metaworld/drawer-open-v3", "dmc/cheetah-run"])
def test_make_dataset_to_minari_recovers_its_environment(tmp_path: Path, task: str) -> None:
    import minari

    dataset_id = f"made/{task.split('/')[1].split('-')[0]}-v0"
    code, text = run("make-dataset", task, f"minari:{dataset_id}", "--episodes", "2",
                     "--max-steps", "20")  # fmt: skip
    assert code == 0, text
    ds = minari.load_dataset(dataset_id)
    space = ds.spec.action_space
    assert np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))
    env = ds.recover_environment()
    assert env.observation_space == ds.spec.observation_space
    assert env.action_space == space
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    episode = next(iter(ds.iterate_episodes()))
    assert len(episode.rewards) == 20
    # the recovered environment steps like the one the data came from
    obs, reward, *_ = env.step(space.sample())
    assert np.isfinite(reward) and env.observation_space.contains(obs)
    env.close()


# -- --k reaches every method that has a neighbour count -------------------------------------


def test_k_reaches_the_baselines_that_have_one_and_is_refused_elsewhere(tmp_path: Path) -> None:
    a = _write(tmp_path / "a.npz", 300, 3, label_ratio=0.3)
    code, text = run("infer", a, tmp_path / "o.npz", "--method", "gaussian_lp", "--k", "500")
    assert code == 2 and text.startswith("error: k:") and "k <= 299" in text, text
    code, text = run("infer", a, tmp_path / "o.npz", "--method", "knn", "--k", "5",
                     "--report", tmp_path / "r.json")  # fmt: skip
    assert code == 0, text
    assert json.loads((tmp_path / "r.json").read_text())["params"]["k"] == 5
    code, text = run("infer", a, tmp_path / "o2.npz", "--method", "mlp", "--k", "5")
    assert code == 2 and "--k: --method mlp has no neighbour count" in text, text
    assert not (tmp_path / "o2.npz").exists()


def test_an_mse_beyond_float64_says_why(tmp_path: Path) -> None:
    t, _ = smooth_dataset(n=300, label_ratio=0.3, seed=3)
    write_dataset(t.with_rewards(np.asarray(t.rewards) * 1e160), tmp_path / "big.npz")
    code, text = run("infer", tmp_path / "big.npz", tmp_path / "o.npz", "--method", "knn")
    assert code == 0, text
    assert "MSE inf (beyond float64" in text and "Pearson r nan" not in text
