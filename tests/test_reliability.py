"""No input ever destroyed, no traceback for a user's mistake, nothing silently changed.

Regression tests for the defects of issue 10, through the CLI (in-process and as a real
subprocess, for signals) and the Python API.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import signal
import subprocess
import sys
import time
import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from helpers import smooth_dataset
from rewardprop.baselines import METHODS, make_method
from rewardprop.cli import app
from rewardprop.data.io import read_dataset, write_dataset
from rewardprop.data.transitions import Transitions
from rewardprop.errors import DegenerateInputWarning, InputError
from rewardprop.propagator import RewardPropagator

runner = CliRunner()
RP = [sys.executable, "-c", "from rewardprop._entry import main; main()"]


def run(*args: object) -> tuple[int, str]:
    result = runner.invoke(app, [str(a) for a in args])
    return result.exit_code, " ".join(result.output.split())  # rich wraps long lines


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


@pytest.fixture
def small(tmp_path: Path) -> Path:
    t, _ = smooth_dataset(n=300, label_ratio=0.2, seed=4)
    path = tmp_path / "in.npz"
    write_dataset(t, path)
    return path


# -- 1. the README's typical session, on a real simulator --------------------------------


@pytest.mark.sim
def test_readme_typical_session_to_every_format(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    code, text = run("make-dataset", "metaworld/hammer-v3", "hammer.npz", "--episodes", "2",
                     "--max-steps", "100")  # fmt: skip
    assert code == 0, text
    code, text = run("mask", "hammer.npz", "hammer_10pc.npz", "--ratio", "0.1",
                     "--truth", "hammer_truth.npz")  # fmt: skip
    assert code == 0, text
    given = read_dataset("hammer_10pc.npz")
    for out in ("hammer_filled.h5", "hammer_filled.npz", "minari:hammer/filled-v0"):
        report = f"fit_{out.replace(':', '_').replace('/', '_')}.json"
        code, text = run("infer", "hammer_10pc.npz", out, "--factors", "preset", "--k", "8",
                         "--report", report)  # fmt: skip
        assert code == 0, text
        code, text = run("score", out, "hammer_truth.npz")
        assert code == 0 and "MSE" in text, text
        back = read_dataset(out)
        lab = given.labelled_mask
        assert np.array_equal(back.rewards[lab], given.rewards[lab])  # bit for bit
    # and back from HDF5 (a variable-length string) to NPZ: the task id survives
    code, text = run("infer", "hammer_filled.h5", "again.npz", "--method", "knn")
    assert code == 0, text
    assert str(np.load("again.npz")["task"]) == "metaworld/hammer-v3"
    assert str(read_dataset("minari:hammer/filled-v0").extras["task"]) == "metaworld/hammer-v3"


# -- 2, 3. no output is an input, or another output, in any spelling ---------------------


@pytest.mark.parametrize(
    "args",
    [
        ["infer", "{in}", "{o}", "--report", "{in}"],
        ["infer", "{in}", "{o}", "--report", "{o}"],
        ["infer", "{in}", "./{in}"],
        ["mask", "{in}", "{o}", "--ratio", "0.5", "--truth", "{in}"],
        ["mask", "{in}", "{o}", "--ratio", "0.5", "--truth", "{o}"],
        ["mask", "{in}", "{in}", "--ratio", "0.5", "--truth", "t.npz"],
    ],
)
def test_no_output_may_be_an_input_or_another_output(
    tmp_path: Path, small: Path, args: list[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    before = small.read_bytes()
    code, text = run(*(a.format(**{"in": small.name, "o": "o.npz"}) for a in args))
    assert code == 2, text
    assert "Fix:" in text
    assert small.read_bytes() == before
    assert not Path("o.npz").exists() and not Path("t.npz").exists()


def test_minari_input_is_not_overwritten_through_another_spelling(
    tmp_path: Path,
    small: Path,
    _isolated_minari: Path,  # noqa: PT019
) -> None:
    write_dataset(read_dataset(small), "minari:pend/alias-v0")
    folder = _isolated_minari / "pend" / "alias-v0"
    before = {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()}
    for spelling in (f"minari:{folder}", f"minari:{folder}/data", str(folder)):
        code, text = run("infer", "minari:pend/alias-v0", spelling, "--k", "4")
        assert code == 2, (spelling, text)
        assert "is the input" in text
    assert {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()} == before


# -- 4. failures a user can cause: one line, exit 2, nothing left ------------------------


@contextlib.contextmanager
def _tmpfs(path: Path, size: str, read_only: bool = False) -> Iterator[Path]:
    path.mkdir()
    opts = f"size={size}" + (",ro" if read_only else "")
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(path)],
                          capture_output=True)  # fmt: skip
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.decode().strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", str(path)], check=False)


def test_read_only_folder_full_disk_and_folders_in_the_way(tmp_path: Path, small: Path) -> None:
    with _tmpfs(tmp_path / "ro", "1m", read_only=True) as ro:
        code, text = run("infer", small, ro / "o.npz", "--k", "4")
        assert code == 2, text
        assert "OUT:" in text and "Read-only" in text
    (tmp_path / "dir.npz").mkdir()
    code, text = run("infer", small, tmp_path / "dir.npz", "--k", "4")
    assert code == 2 and "is a folder" in text, text
    code, text = run("infer", small, tmp_path / "o.npz", "--k", "4", "--report", tmp_path)
    assert code == 2 and "report:" in text, text
    assert not (tmp_path / "o.npz").exists()  # OUT is not left behind when --report fails
    with _tmpfs(tmp_path / "full", "16k") as full:
        code, text = run("infer", small, full / "o.npz", "--k", "4")
        assert code == 2, text
        assert (
            "OUT: cannot write" in text
            and "No space left" in text
            and "free some disk space" in text
        )
        assert list(full.iterdir()) == []
    with _tmpfs(tmp_path / "tight", "64k") as tight:
        # OUT can be written, the report cannot (its disk is full): neither is left
        with contextlib.suppress(OSError), (tight / "filler").open("wb") as fh:
            while True:
                fh.write(b"x" * 4096)
                fh.flush()
        code, text = run("infer", small, tmp_path / "o2.npz", "--k", "4", "--report",
                         tight / "r.json")  # fmt: skip
        assert code == 2, text
        assert "report:" in text and "No space left" in text
        assert not (tmp_path / "o2.npz").exists()
        assert sorted(p.name for p in tight.iterdir()) == ["filler"]
    assert _leftovers(tmp_path) == []


def _default_sigint() -> None:
    # a test suite started in the background of a non-interactive shell inherits an ignored
    # SIGINT, and Python keeps it ignored: the child must get the default disposition, so
    # that its interpreter installs the KeyboardInterrupt handler these tests exercise
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _spawn(args: list[str], cwd: Path) -> subprocess.Popen[bytes]:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen([*RP, *args], cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=env,
                            preexec_fn=_default_sigint)  # fmt: skip


@pytest.fixture
def big(tmp_path: Path) -> Path:
    """Large enough that infer runs for a few seconds (so a signal lands mid-run)."""
    t, _ = smooth_dataset(n=20_000, obs_dim=12, label_ratio=0.1, seed=5)
    path = tmp_path / "big.npz"
    write_dataset(t, path)
    return path


@pytest.mark.slow
@pytest.mark.parametrize("delay", [0.05, 0.4, 2.5])
def test_ctrl_c_at_any_moment_is_one_line_and_leaves_nothing(
    tmp_path: Path, big: Path, delay: float
) -> None:
    proc = _spawn(["infer", big.name, "o.npz", "--report", "r.json"], tmp_path)
    time.sleep(delay)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    text = err.decode()
    if proc.returncode in (-signal.SIGINT, 1) and "_entry.py" not in text:
        # on a loaded machine the signal can land before the entry point's handler runs:
        # before Python has installed its own (the process ends at once, silently), or while
        # Python still starts (site imports, or the import statement that finds the entry
        # point: a traceback of those frames only, then exit 1 or, since Python 3.8, death by
        # the re-raised SIGINT)
        assert text == "" or text.rstrip().endswith("KeyboardInterrupt"), text
    else:
        assert "Traceback" not in text
        assert proc.returncode == 130, text
        assert "interrupted" in text
    assert not (tmp_path / "o.npz").exists() and not (tmp_path / "r.json").exists()
    assert _leftovers(tmp_path) == []


def test_a_ctrl_c_swallowed_by_a_callback_is_delivered_again() -> None:
    """A SIGINT landing in a weakref callback (as in the import system's module-lock callback
    during start-up) is swallowed by Python: the entry point's hook raises it again, silently."""
    code = (
        "import time, weakref\n"
        "from rewardprop._entry import _keep_interrupts\n"
        "_keep_interrupts()\n"
        "class A: pass\n"
        "def cb(_):\n"
        "    raise KeyboardInterrupt\n"
        "a = A(); r = weakref.ref(a, cb); del a\n"
        "try:\n"
        "    for _ in range(500):\n"
        "        time.sleep(0.01)\n"
        "    print('lost')\n"
        "except KeyboardInterrupt:\n"
        "    print('delivered')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, preexec_fn=_default_sigint)  # fmt: skip
    assert out.stdout.strip() == "delivered", (out.stdout, out.stderr)
    assert "Exception ignored" not in out.stderr, out.stderr


@pytest.mark.slow
def test_killed_runs_leave_no_output_and_a_rerun_cleans_up(tmp_path: Path, big: Path) -> None:
    """SIGKILL at several moments (start-up, mid-fit, the instant the temporary output
    appears): no OUT; after a rerun, OUT is complete and no temporary folder remains."""
    for moment in ("start-up", "mid-run", "temporary"):
        proc = _spawn(["infer", big.name, "o.npz", "--k", "8"], tmp_path)
        if moment == "temporary":
            deadline = time.monotonic() + 120
            while not any(p.name.startswith(".o.npz.") for p in tmp_path.iterdir()):
                assert proc.poll() is None and time.monotonic() < deadline
                time.sleep(0.001)
        else:
            time.sleep(0.1 if moment == "start-up" else 2.0)
        proc.kill()
        proc.communicate(timeout=60)
        assert not (tmp_path / "o.npz").exists(), moment
    proc = _spawn(["infer", big.name, "o.npz", "--k", "8"], tmp_path)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err.decode()
    assert read_dataset(tmp_path / "o.npz").n_labelled == read_dataset(big).n_labelled
    assert _leftovers(tmp_path) == []


# -- 5. nothing silently changed ----------------------------------------------------------


def test_flags_other_than_0_and_1_are_refused(tmp_path: Path, small: Path) -> None:
    arrays = dict(np.load(small))
    arrays["terminals"] = np.zeros(300, dtype=np.int64)
    arrays["terminals"][[5, 9]] = [2, -1]
    np.savez(tmp_path / "flags.npz", **arrays)
    code, text = run("infer", tmp_path / "flags.npz", tmp_path / "o.npz", "--k", "4")
    assert code == 2 and "terminals:" in text and "other than 0 and 1" in text, text
    arrays["terminals"][[5, 9]] = 1  # 0/1 integers are fine and keep their dtype
    np.savez(tmp_path / "ok.npz", **arrays)
    code, text = run("infer", tmp_path / "ok.npz", tmp_path / "o.npz", "--k", "4")
    assert code == 0, text
    assert np.load(tmp_path / "o.npz")["terminals"].dtype == np.int64


def test_hdf5_strings_attributes_and_compression_survive(tmp_path: Path, small: Path) -> None:
    import h5py

    t = read_dataset(small)
    src = tmp_path / "in.h5"
    with h5py.File(src, "w") as f:
        for key in ("observations", "actions", "rewards", "terminals", "timeouts"):
            f.create_dataset(key, data=np.asarray(getattr(t, key)), compression="gzip",
                             compression_opts=4, shuffle=True)  # fmt: skip
        f.create_dataset("env_name", data="walker-v2", dtype=h5py.string_dtype())
        f.create_dataset("infos/qpos", data=np.arange(300.0), compression="lzf")
        f.attrs["source"] = "a lab"
    for out in ("out.h5", "out.npz"):
        code, text = run("infer", src, tmp_path / out, "--k", "4")
        assert code == 0, text
    with h5py.File(tmp_path / "out.h5", "r") as f:
        assert h5py.check_string_dtype(f["env_name"].dtype).length is None
        assert f["env_name"].asstr()[()] == "walker-v2"
        assert f["observations"].compression == "gzip"
        assert f["observations"].compression_opts == 4 and f["observations"].shuffle
        assert f["infos/qpos"].compression == "lzf"
        assert f.attrs["source"] == "a lab"
    with np.load(tmp_path / "out.npz") as z:
        assert str(z["env_name"]) == "walker-v2"


def _minari_with_env_spec(dataset_id: str) -> None:
    """Sixty random Pendulum steps in two episodes, stored with the env's spec."""
    import gymnasium as gym
    import minari
    from minari.data_collector import EpisodeBuffer

    env = gym.make("Pendulum-v1")
    env.action_space.seed(0)
    buffers = []
    for episode in range(2):
        obs, _ = env.reset(seed=episode)
        rows, acts, rews = [obs], [], []
        for _ in range(30):
            act = env.action_space.sample()
            obs, rew, *_ = env.step(act)
            rows.append(obs)
            acts.append(act)
            rews.append(rew)
        buffers.append(
            EpisodeBuffer(
                observations=np.array(rows),
                actions=np.array(acts),
                rewards=np.array(rews),
                terminations=np.zeros(30, dtype=bool),
                truncations=np.r_[np.zeros(29, dtype=bool), True],
                infos={"step": np.arange(31)},
            )
        )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        minari.create_dataset_from_buffers(dataset_id, buffers, env="Pendulum-v1",
                                           algorithm_name="random", author="A. Person",
                                           author_email="a@example.org",
                                           description="sixty random steps",
                                           code_permalink="https://example.org/code")  # fmt: skip


def test_minari_output_keeps_env_spec_metadata_and_extras(tmp_path: Path, small: Path) -> None:
    import minari

    _minari_with_env_spec("pend/src-v0")
    masked = "minari:pend/masked-v0"
    code, text = run("mask", "minari:pend/src-v0", masked, "--ratio", "0.5",
                     "--truth", tmp_path / "t.npz")  # fmt: skip
    assert code == 0, text
    code, text = run("infer", masked, "minari:pend/out-v0", "--k", "4")
    assert code == 0, text
    src, out = minari.load_dataset("pend/src-v0"), minari.load_dataset("pend/out-v0")
    assert out.spec.env_spec == src.spec.env_spec
    out.recover_environment().close()
    for key in ("algorithm_name", "author", "author_email", "description", "code_permalink"):
        assert out.storage.metadata[key] == src.storage.metadata[key], key
    # NPZ extras without an infos/ prefix and a 0-d task string travel through Minari
    t = read_dataset(small)
    from dataclasses import replace

    tagged = replace(t, extras={"qpos": np.arange(300.0), "task": np.array("dmc/walker-walk")})
    write_dataset(tagged, "minari:npz/extras-v0")
    back = read_dataset("minari:npz/extras-v0")
    np.testing.assert_array_equal(back.extras["qpos"], np.arange(300.0))
    assert str(back.extras["task"]) == "dmc/walker-walk"


# -- 6. numerics: the units of a column do not matter ------------------------------------


@pytest.mark.parametrize("scale", [1e200, 1e-200, 1e6])
def test_answer_does_not_depend_on_the_units_of_a_column(scale: float) -> None:
    t, _ = smooth_dataset(n=300, label_ratio=0.3, seed=6)
    obs = np.array(t.observations)
    obs[:, 1] *= scale
    scaled = Transitions(obs, t.actions, t.rewards, t.terminals, t.timeouts)
    plain = Transitions(t.observations, t.actions, t.rewards, t.terminals, t.timeouts)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no overflow warning
        a = RewardPropagator(k=8, fit_rounds=1).fit(plain).transduction_
        b = RewardPropagator(k=8, fit_rounds=1).fit(scaled).transduction_
    np.testing.assert_allclose(b, a, atol=1e-6)


# -- 7. the estimator API -----------------------------------------------------------------


@pytest.mark.parametrize("method", METHODS)
def test_clone_and_pickle_every_method(method: str) -> None:
    from sklearn.base import clone

    est = make_method(method, random_state=3)
    twin = clone(est)
    assert type(twin) is type(est)
    ours, theirs = est.get_params(deep=False), twin.get_params(deep=False)
    assert ours.keys() == theirs.keys()
    for name, value in ours.items():
        assert repr(theirs[name]) == repr(value), name  # equal values (configs by value)
    assert repr(twin) == repr(est)
    t, _ = smooth_dataset(n=150, label_ratio=0.3, seed=7)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DegenerateInputWarning)
        if method == "train":
            est.set_params(k=8, progress=lambda _s: None)
        est.fit(t)
    back = pickle.loads(pickle.dumps(est))
    np.testing.assert_array_equal(back.transduction_, est.transduction_)
    np.testing.assert_array_equal(back.transform(t).rewards, est.transform(t).rewards)


def test_numpy_integers_are_accepted_as_ints() -> None:
    t, _ = smooth_dataset(n=150, label_ratio=0.3, seed=8)
    model = RewardPropagator(k=np.int64(8), fit_rounds=np.int32(1)).fit(t)
    assert np.all(np.isfinite(model.transduction_))
    with pytest.raises(InputError) as info:
        RewardPropagator(k=np.float64(8.0)).fit(t)
    assert info.value.field == "k" and "an int >= 1" in info.value.fix


# -- 8. degenerate input gives the only possible answer, for every method ----------------


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("case", ["one_given", "all_equal", "two_transitions"])
def test_every_method_keeps_the_degenerate_promises(method: str, case: str) -> None:
    n = 2 if case == "two_transitions" else 60
    t, _ = smooth_dataset(n=max(n, 2), label_ratio=0.3, seed=9)
    rewards = np.full(n, np.nan)
    if case == "one_given" or case == "two_transitions":
        rewards[0] = 0.7
    else:
        rewards[::4] = 0.7
    z = np.zeros(n, dtype=bool)
    data = Transitions(np.asarray(t.observations)[:n], np.asarray(t.actions)[:n], rewards, z, z)
    est = make_method(method)
    if method == "train":
        est.set_params(k=1)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        est.fit(data)
    # zero fill is a fixed fill, not an inference: only too few labels for an estimate warn
    warned = any(issubclass(w.category, DegenerateInputWarning) for w in caught)
    assert warned or method == "zero"
    expected = 0.0 if method == "zero" else 0.7
    out = est.transform(data).rewards
    assert out[0] == 0.7
    np.testing.assert_array_equal(out[~data.labelled_mask], expected)


# -- 9, 10. messages ------------------------------------------------------------------------


def test_messages_name_the_field_and_keep_their_words(tmp_path: Path, small: Path) -> None:
    import json

    spec = tmp_path / "f.json"
    spec.write_text(json.dumps({"state": {"hand": "zero"}}))
    code, text = run("infer", small, tmp_path / "o.npz", "--factors", spec)
    assert code == 2
    assert "give [start, stop] or a list of ints" in text
    t, _ = smooth_dataset(n=150, label_ratio=0.3, seed=10)
    model = RewardPropagator(k=8, fit_rounds=1).fit(t)
    with pytest.raises(InputError) as info:
        model.predict(np.zeros(4), np.zeros((1, 2)))
    assert info.value.field == "observations" and "[None]" in info.value.fix
    assert model.predict(np.zeros((0, 4)), np.zeros((0, 2))).shape == (0,)
    assert model.predict(np.zeros((1, 4)), np.zeros((1, 2))).shape == (1,)
    other, _ = smooth_dataset(n=150, label_ratio=0.3, seed=11)
    with pytest.raises(InputError) as info:
        model.transform(other)
    assert info.value.field == "transitions" and "fitted" in info.value.problem


def test_train_policy_prints_no_gym_banner() -> None:
    done = subprocess.run(
        [sys.executable, "-c", "import rewardprop.rl.training, d3rlpy"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "unmaintained" not in done.stderr and "Gymnasium" not in done.stderr


def test_constant_columns_are_named_by_factor_in_column_order() -> None:
    from rewardprop.factors import FactorSpec, parse_factor_spec
    from rewardprop.graph.features import build_layout

    g = np.random.default_rng(0)
    obs = g.normal(size=(50, 9 * 4 * 4))  # 3 stacked RGB frames of 4 x 4 pixels
    obs[:, [0, 17, 136]] = 1.0
    act = g.normal(size=(50, 2))
    with pytest.warns(DegenerateInputWarning, match=r"frame0_r\[row 0, col 0\], frame0_g"):
        pixels = build_layout(parse_factor_spec("pixels", obs.shape[1], 2), obs, act, None)
    assert pixels.dropped_columns == (
        "frame0_r[row 0, col 0]",
        "frame0_g[row 0, col 1]",
        "frame2_b[row 2, col 0]",
    )
    with pytest.warns(DegenerateInputWarning, match=r"state\[0\], state\[17\], state\[136\]"):
        columns = build_layout(FactorSpec.per_column(obs.shape[1], 2), obs, act, None)
    assert columns.dropped_columns == ("state[0]", "state[17]", "state[136]")  # not as text
