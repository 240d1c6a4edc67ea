"""Shared fixtures: a seeded generator, tiny datasets, and isolated dataset folders."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from helpers import smooth_dataset
from rewardprop.data.transitions import Transitions


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture
def tiny() -> tuple[Transitions, np.ndarray]:
    return smooth_dataset()


@pytest.fixture
def dataset(tmp_path: Path) -> Path:
    """A 300-transition NPZ with every reward given (for mask / infer / sweep)."""
    from rewardprop.data.io import write_dataset

    t, _ = smooth_dataset(n=300, label_ratio=1.0, seed=3)
    path = tmp_path / "full.npz"
    write_dataset(t, path)
    return path


@pytest.fixture(autouse=True)
def _isolated_minari(
    tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch
) -> Path:
    root = tmp_path_factory.mktemp("minari")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return root
