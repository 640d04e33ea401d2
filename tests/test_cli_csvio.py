"""Trajectory and waypoint CSV files: read exactly, every problem named by file, line and column."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from harness.errors import EXIT_ERROR, CliError
from station.csvio import read_trajectory_csv, read_waypoints_csv

GOOD = "t,x,y,theta,v,omega\n0,0,0,0,0.2,0\n0.5,0.1,0,0,0.2,0\n"


def write(tmp_path: Path, text: str, name: str = "run.csv") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def refusal(path: Path, reader=read_trajectory_csv) -> str:
    with pytest.raises(CliError) as info:
        reader(path)
    assert info.value.code == EXIT_ERROR
    message = str(info.value)
    assert "\n" not in message and message.startswith(str(path))
    return message


def test_columns_in_any_order_with_comments_and_blank_lines(tmp_path: Path) -> None:
    path = write(tmp_path, "# a line\nomega,v,theta,y,x,t\n\n0,0.2,0,0,0,0\n"
                           "# pause\n0.1,0.25,0.05,0.01,0.1,0.5\n")
    columns = read_trajectory_csv(path)
    assert columns == {"t": [0.0, 0.5], "x": [0.0, 0.1], "y": [0.0, 0.01], "theta": [0.0, 0.05],
                       "v": [0.2, 0.25], "omega": [0.0, 0.1]}


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(*(st.floats(-1e6, 1e6) for _ in range(6))), min_size=1, max_size=20))
def test_every_finite_value_reads_back_exactly(tmp_path_factory: pytest.TempPathFactory,
                                               rows: list[tuple[float, ...]]) -> None:
    text = "t,x,y,theta,v,omega\n" + "".join(",".join(repr(v) for v in row) + "\n" for row in rows)
    columns = read_trajectory_csv(write(tmp_path_factory.mktemp("csv"), text))
    names = ("t", "x", "y", "theta", "v", "omega")
    assert [tuple(columns[k][i] for k in names) for i in range(len(rows))] == rows


@pytest.mark.parametrize(("text", "expected"), [
    ("t,x,y,theta,v\n0,0,0,0,0.2\n", "line 1: header lacks column(s) omega"),
    ("t,x,y,theta,v,omega,speed\n0,0,0,0,0.2,0,1\n", "unknown column(s) 'speed'"),
    ("t,x,y,theta,v,omega,x\n0,0,0,0,0.2,0,1\n", "column(s) x appear twice"),
    ("t,x,y,theta,v,omega\n0,0,0,0,0.2,0\n0.5,0.1,abc,0,0.2,0\n", "line 3, column y: not a number: 'abc'"),
    ("t,x,y,theta,v,omega\n0,0,0,0,0.2,0\n0.5,0.1,0,0,,0\n", "line 3, column v: not a number: ''"),
    ("t,x,y,theta,v,omega\n0,0,0,0,nan,0\n", "line 2, column v: not finite: 'nan'"),
    ("t,x,y,theta,v,omega\n0,0,0,0,0.2,-inf\n", "line 2, column omega: not finite: '-inf'"),
    ("t,x,y,theta,v,omega\n0,0,0,0,0.2\n", "line 2: 5 cells, the header has 6"),
    ("t,x,y,theta,v,omega\n", "no data rows after the header"),
    ("", "empty, expected a header t,x,y,theta,v,omega"),
])
def test_bad_trajectory_files_are_refused_naming_line_and_column(tmp_path: Path, text: str,
                                                                 expected: str) -> None:
    assert expected in refusal(write(tmp_path, text))


def test_missing_and_unreadable_files(tmp_path: Path) -> None:
    assert "no such file" in refusal(tmp_path / "absent.csv")
    assert "is a directory" in refusal(tmp_path)
    binary = tmp_path / "binary.csv"
    binary.write_bytes(b"t,x\n\xff\xfe\n")
    assert "not UTF-8 text" in refusal(binary)


def test_waypoints(tmp_path: Path) -> None:
    points = read_waypoints_csv(write(tmp_path, "x,y\n0,0\n1,0\n1,1.5\n"))
    assert points == [[0.0, 0.0], [1.0, 0.0], [1.0, 1.5]]
    assert "header lacks column(s) y" in refusal(write(tmp_path, "x\n0\n"), read_waypoints_csv)
    assert "line 3, column x: not a number: 'one'" in refusal(write(tmp_path, "x,y\n0,0\none,0\n"),
                                                              read_waypoints_csv)
