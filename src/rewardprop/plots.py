"""PNG plots: predicted against true rewards, heatmaps, learning curves."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: str | Path) -> Path:
    """Lay out, write as PNG (creating the folder) and close a figure."""
    plt = _pyplot()
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_pred_vs_true(
    path: str | Path,
    truth: np.ndarray,
    predictions: Mapping[str, np.ndarray],
    title: str = "",
    max_points: int = 20_000,
    seed: int = 0,
) -> Path:
    """One scatter panel per method of predicted against true reward, with MSE and r."""
    from rewardprop.metrics import pearson

    plt = _pyplot()
    n = len(predictions)
    fig, axes = plt.subplots(1, n, figsize=(4.2 * n, 4.2), squeeze=False)
    y = np.asarray(truth, dtype=np.float64)
    idx = np.arange(y.size)
    if y.size > max_points:
        idx = np.random.default_rng(seed).choice(y.size, max_points, replace=False)
    lo, hi = float(np.min(y)), float(np.max(y))
    for ax, (name, pred) in zip(axes[0], predictions.items(), strict=True):
        p = np.asarray(pred, dtype=np.float64)
        mse = float(np.mean((p - y) ** 2))
        ax.scatter(y[idx], p[idx], s=3, alpha=0.3, linewidths=0)
        ax.plot([lo, hi], [lo, hi], color="black", lw=0.8, ls="--")
        ax.set_title(f"{name}\nMSE {mse:.4g}, r {pearson(p, y):.3f}")
        ax.set_xlabel("true reward")
        ax.set_ylabel("predicted reward")
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)


def plot_heatmap(
    path: str | Path,
    values: np.ndarray,
    rows: Sequence[str],
    cols: Sequence[str],
    title: str,
    xlabel: str,
    ylabel: str = "",
    log: bool = False,
) -> Path:
    """A labelled heatmap (e.g. MSE by task and label ratio); ``log`` colours on a log scale
    (for errors spanning decades)."""
    from matplotlib.colors import LogNorm

    plt = _pyplot()
    v = np.asarray(values, dtype=np.float64)
    fig, ax = plt.subplots(figsize=(1.1 * len(cols) + 3, 0.45 * len(rows) + 1.8))
    positive = v[np.isfinite(v) & (v > 0)]
    norm = LogNorm(positive.min(), positive.max()) if log and positive.size else None
    im = ax.imshow(v, aspect="auto", cmap="viridis", norm=norm)
    ax.set_xticks(range(len(cols)), labels=list(cols))
    ax.set_yticks(range(len(rows)), labels=list(rows))
    for i in range(v.shape[0]):
        for j in range(v.shape[1]):
            if np.isfinite(v[i, j]):
                ax.text(j, i, f"{v[i, j]:.3g}", ha="center", va="center", color="white", fontsize=7)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    fig.colorbar(im, ax=ax)
    return save_figure(fig, path)


def plot_learning_curves(
    path: str | Path,
    steps: np.ndarray,
    returns: Mapping[str, tuple[np.ndarray, np.ndarray]],
    title: str,
    success: Mapping[str, np.ndarray] | None = None,
) -> Path:
    """Return against gradient steps, one line per series with a ±std band; a second panel
    of success rates when ``success`` is given (Meta-World)."""
    plt = _pyplot()
    n_panels = 2 if success else 1
    fig, axes = plt.subplots(1, n_panels, figsize=(5.2 * n_panels, 3.8), squeeze=False)
    x = np.asarray(steps, dtype=np.float64)
    ax = axes[0][0]
    for name, (mean, std) in returns.items():
        m, s = np.asarray(mean, dtype=np.float64), np.asarray(std, dtype=np.float64)
        ax.plot(x, m, marker="o", ms=3, label=name)
        ax.fill_between(x, m - s, m + s, alpha=0.15)
    ax.set_xlabel("gradient steps")
    ax.set_ylabel("evaluation return")
    ax.set_title(title)
    if len(returns) > 1:
        ax.legend(fontsize=7)
    if success:
        ax2 = axes[0][1]
        for name, rate in success.items():
            ax2.plot(x, np.asarray(rate, dtype=np.float64), marker="o", ms=3, label=name)
        ax2.set_ylim(-0.05, 1.05)
        ax2.set_xlabel("gradient steps")
        ax2.set_ylabel("success rate")
        if len(success) > 1:
            ax2.legend(fontsize=7)
    return save_figure(fig, path)
