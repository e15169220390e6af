"""Calibration's files: the truth CSV and UMBmark's errors CSV read as streams (a BOM
accepted, anything else a data error with its line), and files replaced safely."""

from __future__ import annotations

import math
import os
import stat
from pathlib import Path

import numpy as np
import pytest

from candrive.calibration.files import read_errors, read_truth, write_errors
from candrive.calibration.solve import CCW, CW, UmbRun
from candrive.errors import DataError, InputMissingError

ALL = [(-math.inf, math.inf)]


def truth_file(
    tmp: Path, n: int, *, bom: bool = False, header: str = "timestamp,x,y,theta"
) -> Path:
    p = tmp / "truth.csv"
    rows = "".join(f"{100 + 0.1 * k!r},{0.01 * k},{-0.02 * k},{0.001 * k}\n" for k in range(n))
    p.write_bytes((b"\xef\xbb\xbf" if bom else b"") + (header + "\n" + rows).encode())
    return p


def test_the_truth_is_read_with_its_columns_in_any_order_and_a_bom(tmp_path: Path) -> None:
    """Excel and vendor tools write a UTF-8 byte order mark: it was refused as a bad
    header."""
    t = read_truth(truth_file(tmp_path, 50, bom=True), ALL)
    assert (
        t.rows == 50 and t.stride == 1 and t.t[0] == 100.0 and t.theta[-1] == pytest.approx(0.049)
    )
    p = tmp_path / "cols.csv"
    p.write_text("theta, x ,y,t\n0.5,1,2,10\n0.6,3,4,11\n")  # sim --truth-log's "t" too
    t = read_truth(p, ALL)
    assert list(t.x) == [1.0, 3.0] and list(t.theta) == [0.5, 0.6] and t.first_t == 10.0


def test_the_truth_keeps_rows_within_the_spans_thinned_to_its_budget(tmp_path: Path) -> None:
    p = truth_file(tmp_path, 10_000)  # t = 100 … 1099.9 s
    t = read_truth(p, [(500.0, 550.0), (200.0, 300.0), (540.0, 600.0)])  # in any order
    assert t.rows == 10_000 and t.first_t == 100.0 and t.last_t == pytest.approx(1099.9)
    assert t.t.shape[0] == 2002 and t.t.min() >= 200.0 and t.t.max() <= 600.0
    t = read_truth(p, ALL, max_rows=1000)
    assert t.stride == 16 and t.t.shape[0] <= 1000
    assert np.all(np.diff(t.t) == pytest.approx(1.6)) and t.t[0] == 100.0  # evenly thinned


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        (b"timestamp,x,y\n1,2,3\n", "line 1: the header must name timestamp,x,y,theta"),
        (b"timestamp,x,y,theta\n1,2,3,4\n1,2,3,4\n", "line 3: timestamps must increase"),
        (b"timestamp,x,y,theta\n1,2,3,4\n2,a,3,4\n", "line 3: not four numbers"),
        (b"timestamp,x,y,theta\n1,2,3,4\n2,nan,3,4\n", "line 3: values must be finite"),
        (b"timestamp,x,y,theta\n1,2,3,4\n", "fewer than two rows"),
        (b"timestamp,x,y,theta\n1,2,3,4\n2," + b"9" * 140_000 + b",3,4\n", "line 3: field larger"),
        (
            b"timestamp,x,y,theta\n1,2,3,4\n2,\x002,3,4\n",
            "line 3: ",
        ),  # csv reads NUL bytes (3.13) or refuses them
        (b"\x1f\x8b\x08\x00\xff\xfe\x00\x01binary", "not UTF-8 text"),
    ],
)
def test_a_bad_truth_is_a_data_error_with_its_line(
    tmp_path: Path, content: bytes, needle: str
) -> None:
    """A field over csv's 128 KiB limit, a NUL, binary bytes: internal errors before."""
    p = tmp_path / "bad.csv"
    p.write_bytes(content)
    with pytest.raises(DataError, match=needle) as e:
        read_truth(p, ALL)
    assert e.value.exit_code == 65 and str(p) in str(e.value)


def test_missing_files_and_directories(tmp_path: Path) -> None:
    with pytest.raises(InputMissingError):
        read_truth(tmp_path / "none.csv", ALL)
    with pytest.raises(DataError, match="not a regular file"):
        read_errors(tmp_path)


def test_the_errors_file_records_the_side_and_reads_back(tmp_path: Path) -> None:
    runs = [UmbRun(CW, 0.5, 0.25), UmbRun(CCW, -0.5, 1.0), UmbRun(CW, 0.7, 0.35)]
    p = tmp_path / "errors.csv"
    write_errors(p, runs, 3.5)
    assert p.read_text().splitlines()[1] == "cw,0.5,0.25,3.5"
    ef = read_errors(p)
    assert ef.side_m == 3.5 and ef.first == tuple(runs)
    assert ef.stats.cw.n == 2 and ef.stats.cw.mean_x == pytest.approx(0.6)
    p.write_bytes(b"\xef\xbb\xbfdirection,error_x_m,error_y_m\r\nCW,1,2\r\nccw,3,4\r\n")
    ef = read_errors(p)  # a BOM, CRLF, capitals, no side_m column (older files)
    assert ef.side_m is None and ef.stats.runs == 2


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        (b"direction,error_x_m,error_y_m,side_m\nsideways,1,2,4\n", "line 2: expected cw|ccw"),
        (b"direction,error_x_m,error_y_m,side_m\ncw,1,2\n", "line 2: expected cw|ccw,number"),
        (b"direction,error_x_m,error_y_m,side_m\ncw,1,2,4\nccw,1,2,5\n", "line 3: side_m 5"),
        (b"direction,error_x_m,error_y_m,side_m\ncw,1,2,0\n", "line 2: side_m must be > 0"),
        (b"direction,error_x_m,error_y_m,side_m\ncw,1,2,4\n", "no ccw run"),
        (b"\x00\x01\x02\xff\xfe binary", "not UTF-8 text|line contains NUL"),
    ],
)
def test_a_bad_errors_file_is_a_data_error(tmp_path: Path, content: bytes, needle: str) -> None:
    p = tmp_path / "bad.csv"
    p.write_bytes(content)
    with pytest.raises(DataError, match=needle):
        read_errors(p)


@pytest.mark.slow
def test_a_long_errors_file_is_read_in_constant_memory(tmp_path: Path) -> None:
    p = tmp_path / "many.csv"
    with p.open("w") as f:
        f.write("direction,error_x_m,error_y_m,side_m\n")
        for k in range(200_000):
            f.write(f"{'cw' if k % 2 else 'ccw'},{k % 7 * 0.01},{k % 5 * 0.01},4\n")
    ef = read_errors(p)
    assert ef.stats.runs == 200_000 and len(ef.first) == 20
    assert ef.stats.ccw.mean_x == pytest.approx(
        np.mean([k % 7 * 0.01 for k in range(0, 200_000, 2)])
    )


def test_the_errors_file_is_not_written_over_what_is_not_a_regular_file(
    tmp_path: Path,
) -> None:
    """Written by the one atomic replacement (:func:`candrive.shell.outfile.replace`);
    anything but a regular file there is a data error naming the file."""
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    with pytest.raises(DataError, match="not a regular file") as e:
        write_errors(fifo, [UmbRun(CW, 0.01, 0.02), UmbRun(CCW, -0.01, 0.0)], 4.0)
    assert str(fifo) in str(e.value)
    assert stat.S_ISFIFO(fifo.stat().st_mode)
