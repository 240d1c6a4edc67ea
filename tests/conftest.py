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


@pytest.fixture(autouse=True)
def _isolated_minari(
    tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch
) -> Path:
    root = tmp_path_factory.mktemp("minari")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return root
