"""Shared by the benchmark scripts: the machine's facts and Markdown tables."""

from __future__ import annotations

import argparse
import os
import platform
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rewardprop.data.transitions import Transitions


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), or what ``platform`` knows."""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def code_version() -> str:
    """The commit the measured code is at (``git rev-parse --short HEAD``), with ``+changes``
    when ``src/`` differs from it: a cost row names the code it timed."""
    import subprocess

    root = Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            cwd=root, capture_output=True, text=True, check=True,
        ).stdout.strip()  # fmt: skip
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--", "src"],
            cwd=root, capture_output=True, text=True, check=True,
        ).stdout.strip()  # fmt: skip
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+changes" if dirty else "")


def machines_line(rows: Iterable[Mapping[str, Any]]) -> str:
    """The report line that counts a study's rows per ``machine`` and names this one."""
    counts = Counter(str(r["machine"]) for r in rows)
    return (
        "Machines (the CSV's `machine` column; the seconds and the last digits of the MSE "
        "depend on it): "
        + ", ".join(f"{m} ({n} rows)" for m, n in counts.items())
        + f". This report was written on: {machine_facts()}."
    )


def machine_facts(threads: int = 1) -> str:
    """One line: CPU, cores, memory, Python, thread settings."""
    mem = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    return (
        f"{cpu_model()}, {os.cpu_count()} cores, {mem:.0f} GiB, "
        f"Python {platform.python_version()}; "
        f"torch/BLAS threads {threads}, FAISS on every core"
    )


def fmt(v: object) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return "" if v is None else str(v)


def markdown_table(rows: Sequence[dict[str, Any]], cols: Sequence[str]) -> list[str]:
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(fmt(r.get(c)) for c in cols) + " |" for r in rows]
    return lines


DATA = Path(__file__).parent / "data"


def add_study_options(
    ap: argparse.ArgumentParser, tasks: Sequence[str], transitions: int, results: Path
) -> argparse.ArgumentParser:
    """The options every resumable study over the study tasks takes: ``--tasks``,
    ``--seeds``, ``--workers``, ``--transitions``, ``--results``, ``--data``, ``--plot-only``."""
    ap.add_argument("--tasks", nargs="+", default=list(tasks))
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--transitions", type=int, default=transitions)
    ap.add_argument("--results", type=Path, default=results)
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--plot-only", action="store_true", help="only the Markdown and the plots")
    return ap


#: Transitions per benchmark dataset (40 Meta-World episodes of 500 steps, 20 dm_control
#: episodes of 1000): small enough that every method runs in seconds on two cores.
STUDY_TRANSITIONS = 20_000


def episode_steps(task: str) -> int:
    """Steps per episode of ``make_dataset``'s behaviour on a task (Meta-World 500,
    dm_control 1000), without making the environment."""
    from rewardprop.envs import parse_task_id

    return 500 if parse_task_id(task).suite == "metaworld" else 1000


def study_dataset(
    task: str,
    transitions: int = STUDY_TRANSITIONS,
    seed: int = 0,
    folder: Path = DATA,
    behaviour: str = "mixture",
) -> Transitions:
    """The benchmark dataset of a task, generated once with ``make_dataset`` and cached as NPZ
    in ``folder`` (bench/data/ unless a smoke test asks for another).

    Shared by the accuracy and policy studies so both see the same transitions;
    ``behaviour`` names ``make_dataset``'s behaviour mixture (the policy study uses
    ``replay``), and any but the default ``mixture`` is part of the file name.
    """
    from rewardprop.data.io import read_dataset, write_dataset
    from rewardprop.envs import make_dataset

    episodes = max(1, transitions // episode_steps(task))
    kind = "" if behaviour == "mixture" else f"_{behaviour}"
    path = folder / f"study_{task.replace('/', '_')}{kind}_{episodes}ep_seed{seed}.npz"
    if not path.exists():
        folder.mkdir(parents=True, exist_ok=True)
        write_dataset(make_dataset(task, episodes, seed=seed, behaviour=behaviour), path)
    return read_dataset(path)


def reset_peak_rss() -> None:
    """Start a new peak-RSS window for this process (Linux: ``clear_refs`` 5 resets
    VmHWM), so each job of a long-lived worker reports its own peak."""
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
    except OSError:
        pass


def peak_rss_gib() -> float:
    """This process's peak resident set since the last :func:`reset_peak_rss`, GiB.

    VmHWM, not ``getrusage``'s ``ru_maxrss``: Linux carries ``ru_maxrss`` over an exec, so a
    row run in a process forked from a parent that held a 1M-transition pool reported the
    parent's 1.5 GiB as its own (bench/scale.py, humanoid-run 100k: 1.54 against 0.82 GiB).
    """
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 2**20
    raise RuntimeError("no VmHWM in /proc/self/status")
