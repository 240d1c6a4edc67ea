"""Many masked runs on a real local Ray instance equal the same runs done one by one."""

from __future__ import annotations

import csv
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from rewardprop.cli import app
from rewardprop.data.io import read_dataset
from rewardprop.distributed import mask_runs, run_all, run_one
from rewardprop.errors import InputError

ray = pytest.importorskip("ray")


@pytest.fixture(scope="module")
def local_ray() -> object:
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield ray
    ray.shutdown()


def test_ray_runs_equal_serial_runs(local_ray: object, tmp_path: Path, dataset: Path) -> None:
    runs = mask_runs([dataset], tmp_path / "ray", [0.2], [0, 1], ["train", "knn"], {})
    runs = [replace(r, params={"k": 8}) if r.method == "train" else r for r in runs]
    seen: list[str] = []
    rows = run_all(runs, progress=lambda row: seen.append(row["target"]))
    assert sorted(seen) == sorted(r.target for r in runs)
    assert [row["target"] for row in rows] == [r.target for r in runs]
    for run, row in zip(runs, rows, strict=True):
        serial = replace(run, target=str(tmp_path / ("serial_" + Path(run.target).name)))
        ref = run_one(serial)
        assert row["mse"] == ref["mse"] and np.isfinite(row["mse"])
        a, b = read_dataset(run.target), read_dataset(serial.target)
        np.testing.assert_array_equal(a.rewards, b.rewards)
        assert row["n_labelled"] == 60
    # different masks give different results
    assert rows[0]["mse"] != rows[1]["mse"]
    # the input is untouched: every reward is still given
    assert read_dataset(dataset).labelled_mask.all()


def test_sweep_command(local_ray: object, tmp_path: Path, dataset: Path) -> None:
    result = CliRunner().invoke(
        app,
        [
            "sweep",
            str(dataset),
            "--out",
            str(tmp_path / "o"),
            "--ratio",
            "0.1",
            "--ratio",
            "0.3",
            "--seeds",
            "1",
            "--method",
            "knn",
        ],
    )
    assert result.exit_code == 0, result.output
    with (tmp_path / "o" / "sweep.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [float(r["ratio"]) for r in rows] == [0.1, 0.3]
    assert all(float(r["mse"]) > 0 for r in rows)
    assert (tmp_path / "o" / "full_knn_r0.1_s0.npz").exists()


def test_no_dataset_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="DATA"):
        mask_runs([], tmp_path, [0.1], [0])
