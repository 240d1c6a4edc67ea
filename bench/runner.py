"""The one resumable runner of the studies: a CSV of finished rows, and a worker pool.

A study is a list of jobs, each giving one row (or a few, in several tables). Each finished row
is appended to its CSV at once (flushed and synced), so a stopped study loses only the runs in
flight; a rerun reads the CSV back and skips every job whose key is already there.

    table = CsvTable(path, COLUMNS, key=lambda r: (r["task"], int(r["seed"])))
    todo = [j for j in jobs if job_key(j) not in table.finished_keys()]
    run_jobs(todo, work, lambda job, row: table.append(row), workers=2)
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import traceback
from collections.abc import Callable, Hashable, Iterable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from multiprocessing.context import BaseContext
from pathlib import Path
from typing import Any, TypeVar

J = TypeVar("J")
R = TypeVar("R")
Row = dict[str, Any]


@dataclass(frozen=True)
class CsvTable:
    """One results CSV: its columns, the key of a row, and how its text cells are read.

    Attributes
    ----------
    path : the CSV file (absent until the first row is appended)
    columns : the header, in order; other keys of an appended row are left out
    key : a row's identity (from the row as read back, so it must parse its own cells)
    types : cell parsers by column for :meth:`read` (other columns stay text)
    float_format : how floats are written (None: Python's ``str``, every digit kept)
    lineterminator : the line end (the csv module's default is ``\\r\\n``)
    """

    path: Path
    columns: Sequence[str]
    key: Callable[[Mapping[str, Any]], Hashable] | None = None
    types: Mapping[str, Callable[[str], Any]] = field(default_factory=dict)
    float_format: str | None = None
    lineterminator: str = "\r\n"

    def read(self) -> list[Row]:
        """Every row so far, each cell parsed by ``types``."""
        if not self.path.exists():
            return []
        with self.path.open(newline="") as fh:
            rows: list[Row] = list(csv.DictReader(fh))
        for r in rows:
            for col, parse in self.types.items():
                if col in r:
                    r[col] = parse(r[col])
        return rows

    def finished_keys(self) -> set[Hashable]:
        """The keys of the finished rows."""
        if self.key is None:
            raise ValueError(f"{self.path.name} has no row key")
        return {self.key(r) for r in self.read()}

    def append(self, row: Mapping[str, Any]) -> None:
        """Add one row at the end (the header first, for a new file), flushed to disk."""
        self._write([row], "a")

    def rewrite(self, rows: Iterable[Mapping[str, Any]]) -> None:
        """Replace the whole file by these rows."""
        self._write(list(rows), "w")

    def _write(self, rows: Sequence[Mapping[str, Any]], mode: str) -> None:
        new = mode == "w" or not self.path.exists() or self.path.stat().st_size == 0
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with self.path.open(mode, newline="") as fh:
            writer = csv.DictWriter(
                fh,
                fieldnames=list(self.columns),
                extrasaction="ignore",
                lineterminator=self.lineterminator,
            )
            if new:
                writer.writeheader()
            for row in rows:
                writer.writerow({k: self._cell(v) for k, v in row.items()})
            fh.flush()
            os.fsync(fh.fileno())

    def _cell(self, value: Any) -> Any:
        if self.float_format is not None and isinstance(value, float):
            return format(value, self.float_format)
        return value


def optional_float(text: str) -> float | None:
    """A float cell that may be empty (or ``None``, as older CSVs wrote it)."""
    return float(text) if text not in ("", "None") else None


def run_jobs(
    jobs: Sequence[J],
    work: Callable[[J], R],
    done: Callable[[J, R], None],
    workers: int,
    *,
    initializer: Callable[[], None] | None = None,
    mp_context: BaseContext | None = None,
    keep_going: bool = False,
) -> int:
    """Run ``work(job)`` for every job in a pool of worker processes, in order, calling
    ``done(job, result)`` in this process as each one finishes (append its row there).

    At most two jobs per worker are queued at a time. ``keep_going``: a job that raises is
    reported on stderr and skipped; otherwise its error ends the run. Returns the number of
    jobs that finished.
    """
    finished_count = 0
    todo = iter(jobs)
    with ProcessPoolExecutor(
        max_workers=max(1, workers), mp_context=mp_context, initializer=initializer
    ) as pool:
        pending: dict[Future[R], J] = {}

        def submit_next() -> None:
            for job in todo:
                pending[pool.submit(work, job)] = job
                return

        for _ in range(2 * max(1, workers)):
            submit_next()
        while pending:
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in finished:
                job = pending.pop(fut)
                try:
                    result = fut.result()
                except Exception:
                    if not keep_going:
                        raise
                    print(f"FAILED {job}:\n{traceback.format_exc()}", file=sys.stderr, flush=True)
                else:
                    done(job, result)
                    finished_count += 1
                submit_next()
    return finished_count


#: the line a benchmark's child process prints its result on (one JSON value)
RESULT_PREFIX = "RESULT "


def emit_result(value: Any) -> None:
    """Print ``value`` as the child's result line (read back by :func:`result_of`)."""
    print(RESULT_PREFIX + json.dumps(value), flush=True)


def result_of(cmd: Sequence[str], what: str) -> tuple[Any, str]:
    """Run a child process that measures one thing in its own memory (peak RSS is then its
    own) and return its last result line's value and its stdout; a failure prints the
    child's output tails and ends the run, naming ``what``."""
    proc = subprocess.run(list(cmd), capture_output=True, text=True, check=False)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith(RESULT_PREFIX)]
    if proc.returncode != 0 or not lines:
        print(proc.stdout[-2000:], proc.stderr[-4000:], file=sys.stderr)
        raise SystemExit(f"{what} failed")
    return json.loads(lines[-1].removeprefix(RESULT_PREFIX)), proc.stdout
