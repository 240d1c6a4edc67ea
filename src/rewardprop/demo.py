"""The embedded default job: a real Meta-World dataset, 90 % of rewards hidden, inferred."""

from __future__ import annotations

import time
from collections.abc import Callable
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table

DEMO_TASK = "metaworld/drawer-open-v3"

ProgressFactory = Callable[[int, str], AbstractContextManager[Callable[[str], None]]]


def run_demo(
    out_dir: str | Path,
    episodes: int = 20,
    ratio: float = 0.1,
    seed: int = 0,
    console: Console | None = None,
    progress: ProgressFactory | None = None,
    max_steps: int | None = None,
) -> dict[str, Any]:
    """Generate, mask, infer with TRAIN and with k-NN regression, score both, plot.

    Writes ``dataset.npz`` (all true rewards), ``masked.npz``, ``truth.npz``,
    ``inferred.npz``, ``report.json`` and ``pred_vs_true.png`` into ``out_dir``.
    """
    from rewardprop.baselines.knn import KNNRewards
    from rewardprop.data.io import write_arrays_npz, write_dataset, write_json
    from rewardprop.data.mask import mask_rewards, score_rewards
    from rewardprop.envs import make_dataset
    from rewardprop.plots import plot_pred_vs_true
    from rewardprop.propagator import RewardPropagator

    console = console or Console()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}

    def stage_ctx(total: int, name: str) -> AbstractContextManager[Callable[[str], None]]:
        if progress is not None:
            return progress(total, name)
        from contextlib import nullcontext

        return nullcontext(lambda _s: None)

    t0 = time.perf_counter()
    with stage_ctx(episodes, f"rolling out {DEMO_TASK}") as stage:
        data = make_dataset(
            DEMO_TASK,
            episodes,
            seed,
            progress=lambda d: stage(f"episode {d}/{episodes}"),
            max_steps=max_steps,
        )
    timings["generate"] = time.perf_counter() - t0
    write_dataset(data, out / "dataset.npz")
    masked, truth = mask_rewards(data, ratio, seed)
    write_dataset(masked, out / "masked.npz")
    write_arrays_npz(truth, out / "truth.npz")

    t0 = time.perf_counter()
    with stage_ctx(7, "TRAIN") as stage:
        model = RewardPropagator(random_state=seed, progress=stage).fit(masked)
    timings["train_infer"] = time.perf_counter() - t0
    inferred = model.transform(masked)
    write_dataset(inferred, out / "inferred.npz")
    t0 = time.perf_counter()
    knn = KNNRewards().fit(masked)
    timings["knn"] = time.perf_counter() - t0

    scores = {
        "TRAIN": score_rewards(model.transduction_, truth),
        "k-NN regression (k=10)": score_rewards(knn.transduction_, truth),
    }
    hidden = truth["hidden"]
    plot = plot_pred_vs_true(
        out / "pred_vs_true.png",
        truth["rewards"][hidden],
        {name: m.transduction_[hidden] for name, m in (("TRAIN", model), ("k-NN", knn))},
        title=f"{DEMO_TASK}: {hidden.sum():,} hidden rewards ({ratio:.0%} kept)",
    )
    success = data.extras.get("success")
    report = {
        "task": DEMO_TASK,
        "episodes": episodes,
        "transitions": len(data),
        "labelled": int(truth["labelled"].sum()),
        "hidden": int(hidden.sum()),
        "episode_success_rate": _episode_success(data, success),
        "scores_on_hidden": scores,
        "train_held_out_estimate": dict(model.validation_),
        "factor_weights": model.factor_weights_,
        "solver": model.solver_,
        "n_iter": model.n_iter_,
        "residual": model.residual_,
        "seconds": timings,
        "plot": str(plot),
    }
    write_json(out / "report.json", report)

    table = Table(
        title=f"rewardprop demo: {DEMO_TASK}, {len(data):,} transitions, "
        f"{ratio:.0%} of rewards kept"
    )
    for col in ("method", "MSE on hidden", "Pearson r", "seconds"):
        table.add_column(col)
    table.add_row(
        "TRAIN (rewardprop)",
        f"{scores['TRAIN']['mse']:.4f}",
        f"{scores['TRAIN']['pearson']:.4f}",
        f"{timings['train_infer']:.1f}",
    )
    k = scores["k-NN regression (k=10)"]
    table.add_row(
        "k-NN regression (k=10)", f"{k['mse']:.4f}", f"{k['pearson']:.4f}", f"{timings['knn']:.1f}"
    )
    console.print(table)
    v = model.validation_
    console.print(
        f"TRAIN's own estimate from {v['n']} held-out labels: MSE {v['mse']:.4f}, "
        f"Pearson r {v['pearson']:.4f} (reward variance {scores['TRAIN']['true_variance']:.4f})"
    )
    console.print(f"plot: {plot}; files in {out}/")
    return report


def _episode_success(data: Any, success: Any) -> float | None:
    if success is None:
        return None
    ids = data.episode_ids()
    per_episode = np.zeros(ids.max() + 1, dtype=bool)
    np.logical_or.at(per_episode, ids, np.asarray(success, dtype=bool))
    return float(per_episode.mean())
