"""bench/runner.py: rows appended as they finish, finished rows skipped on a rerun."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))

from runner import CsvTable, optional_float, run_jobs


def _square(job: int) -> dict[str, object]:
    if job < 0:
        raise ValueError("negative job")
    return {"job": job, "value": job * job / 3, "note": "x"}


def _table(path: Path) -> CsvTable:
    return CsvTable(
        path, ("job", "value"), key=lambda r: r["job"], types={"job": int, "value": float}
    )


def test_rows_are_appended_and_read_back(tmp_path: Path) -> None:
    table = _table(tmp_path / "sub" / "t.csv")
    assert table.read() == []
    assert table.finished_keys() == set()
    table.append({"job": 1, "value": 0.1, "extra": "left out"})
    table.append({"job": 2, "value": 1 / 3})
    text = (tmp_path / "sub" / "t.csv").read_text()
    assert text.splitlines() == ["job,value", "1,0.1", f"2,{1 / 3}"]
    assert table.read() == [{"job": 1, "value": 0.1}, {"job": 2, "value": 1 / 3}]
    assert table.finished_keys() == {1, 2}
    table.rewrite([{"job": 3, "value": 2.0}])
    assert table.read() == [{"job": 3, "value": 2.0}]


def test_float_format_and_line_end(tmp_path: Path) -> None:
    table = CsvTable(tmp_path / "t.csv", ("a", "b"), float_format=".3g", lineterminator="\n")
    table.append({"a": 1 / 3, "b": None})
    assert (tmp_path / "t.csv").read_bytes() == b"a,b\n0.333,\n"
    assert optional_float("") is None
    assert optional_float("None") is None
    assert optional_float("2.5") == 2.5


def test_resume_skips_finished_rows(tmp_path: Path) -> None:
    table = _table(tmp_path / "t.csv")
    calls: list[int] = []

    def done(job: int, row: dict[str, object]) -> None:
        calls.append(job)
        table.append(row)

    jobs = [0, 1, 2, 3]
    assert run_jobs(jobs[:2], _square, done, workers=2) == 2
    todo = [j for j in jobs if j not in table.finished_keys()]
    assert todo == [2, 3]
    assert run_jobs(todo, _square, done, workers=1) == 2
    assert sorted(calls) == jobs
    assert [r["job"] for r in table.read()] == calls
    assert [r["value"] for r in table.read()] == [j * j / 3 for j in calls]


def test_a_failed_job_stops_the_run_unless_told_to_go_on(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rows: list[int] = []
    with pytest.raises(ValueError, match="negative"):
        run_jobs([-1], _square, lambda j, r: rows.append(j), workers=1)
    assert run_jobs([1, -1, 2], _square, lambda j, r: rows.append(j), 1, keep_going=True) == 2
    assert sorted(rows) == [1, 2]
    assert "FAILED -1" in capsys.readouterr().err
