"""The PNG writers: files appear, are PNGs, and NaN cells or a log scale do not break them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rewardprop.plots import plot_heatmap, plot_pred_vs_true

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("log", [False, True])
def test_heatmap_writes_a_png(tmp_path: Path, log: bool) -> None:
    values = np.array([[1e-4, 0.5], [np.nan, 2.0]])
    out = plot_heatmap(tmp_path / "h.png", values, ["a", "b"], ["1%", "5%"], "t", "x", log=log)
    assert out.read_bytes()[:8] == PNG


def test_pred_vs_true_writes_a_png(tmp_path: Path) -> None:
    y = np.linspace(0, 1, 50)
    out = plot_pred_vs_true(tmp_path / "s.png", y, {"a": y + 0.1, "b": y[::-1]}, title="t")
    assert out.read_bytes()[:8] == PNG
