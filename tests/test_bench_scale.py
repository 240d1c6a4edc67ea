"""bench/scale.py's pools: names of the committed pools kept, chunked pools for any task, the
default mode's parameters, and the report's 10M and exponent lines."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))

import scale
from rewardprop.ensemble import ALONE_PRIOR, ALONE_PRIOR_MAX
from scale_report import _span, targets


def test_pool_names_keep_the_committed_ones_and_chunk_any_task() -> None:
    data = scale.HERE / "data"
    assert scale.pool_path() == data / "scale_pool_2000ep.npz"
    assert scale.big_pool_path(scale.TASK, 10) == data / "scale_pool_20000ep.npz"
    assert scale.chunk_path(scale.TASK, 0) == scale.pool_path()
    assert scale.chunk_path(scale.TASK, 3).name == "drawer-open-v3_2000ep_seed3.npz"
    task = "dmc/humanoid-run"
    assert scale.chunk_episodes(task) == 1000 and scale.pool_chunks(task, 10_000_000) == 10
    assert scale.chunk_path(task, 0) == data / "scale_pool_dmc_humanoid-run_1000ep.npz"
    assert scale.chunk_path(task, 9).name == "humanoid-run_1000ep_seed9.npz"
    assert scale.big_pool_path(task, 10).name == "scale_pool_dmc_humanoid-run_10000ep.npz"
    assert scale.pool_chunks(task, 1_000_000) == 1


def test_the_default_mode_is_the_default_methods_fit_alone() -> None:
    assert scale.default_params(1_000_000) == {"prior_weight": ALONE_PRIOR}
    assert scale.default_params(ALONE_PRIOR_MAX + 1) == {"prior_weight": 0.0}


def test_the_report_checks_a_hard_10m_row_against_16_gib() -> None:
    row = {
        "task": "dmc/humanoid-run", "Z": 10_000_000, "mode": "default", "varying_columns": 88,
        "total_s": 1649.6, "peak_rss_gib": 20.29, "backend": "nndescent", "recall": 0.973,
        "solver": "gmres", "n_iter": 66, "residual": 8.3e-9,
    }  # fmt: skip
    lines = targets([row])
    assert any("10,000,000" in line and "not met" in line for line in lines)
    assert _span([{**row, "Z": 10_000}, row], "dmc/humanoid-run") == "10k-10M"
