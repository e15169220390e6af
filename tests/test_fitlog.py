"""``calibrate fit``'s engine: the logs through replay's reader, the truth's overlap, the
windowed fit on drives of any length, and the refusals of fits that mean nothing."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from candrive.calibration.fitlog import (
    BOUND,
    LogFit,
    fit_log,
    read_logs,
    refusals,
)
from candrive.calibration.solve import FitResult
from candrive.errors import DataError
from candrive.robot import load_config, load_robot
from tests.calibration_rig import (
    ART_TRUE,
    DIFF_TRUE,
    errors_pct,
    ten_minute_drive,
    truth_rows,
    write_truth,
)


def fit(cfg_file: Path, logs: list[Path], truth: Path, **read: int) -> LogFit:
    cfg = load_config(cfg_file)
    robot = load_robot(cfg)
    return fit_log(cfg, robot, read_logs(cfg, robot, logs, **read), truth)


def test_a_ten_minute_drive_gives_steps_and_separation_within_0_05_percent() -> None:
    """The drive on which the undamped Gauss–Newton fit proposed a negative wheel
    separation (an internal error): 11.7 minutes at 100 Hz, RTK-like truth."""
    cfg, log, truth = ten_minute_drive("differential")
    f = fit(cfg, [log], truth)
    assert f.refusals == [] and f.fit.converged
    assert f.log_s > 600 and f.covered_s == pytest.approx(f.log_s, abs=0.2)
    err = errors_pct(f.fitted, DIFF_TRUE)
    assert all(abs(e) < 0.05 for e in err.values()), err
    for k in DIFF_TRUE:  # the 1σ is honest: the error lies within a few of it
        assert abs(f.fitted[k] - DIFF_TRUE[k]) < 4 * f.uncertainty[k], k
    assert f.residual_after_m < min(0.006, f.residual_before_m)  # 2 mm of truth noise
    assert abs(f.time_offset_s) < 1e-3


@pytest.mark.slow
def test_a_ten_minute_articulated_drive_gives_the_speed_scale_and_the_lengths() -> None:
    """The speed scale within 0.01 %; the lengths within 0.5 %: at 50 Hz feedback the
    lengths that make the daemon's zero-order-hold odometry closest to the truth are
    0.1–0.2 % off the true ones (docs/calibrating.md)."""
    cfg, log, truth = ten_minute_drive("articulated")
    f = fit(cfg, [log], truth)
    assert f.refusals == []
    err = errors_pct(f.fitted, ART_TRUE)
    assert abs(err["speed_scale"]) < 0.01, err
    assert abs(err["front_length_m"]) < 0.5 and abs(err["rear_length_m"]) < 0.5, err
    assert f.residual_after_m < 0.2 * f.residual_before_m


def test_a_truth_that_starts_late_and_ends_early_fits_on_the_overlap(tmp_path: Path) -> None:
    """A truth from another device begins after the log's first frame (here 37 ms) and
    ends before its last: the fit uses the overlap and says how much that was."""
    cfg, log, truth = ten_minute_drive("differential")
    header, rows = truth_rows(truth)
    t0 = float(rows[0][0])
    part = [r for r in rows if t0 + 0.037 <= float(r[0]) <= t0 + 400.0]
    f = fit(cfg, [log], write_truth(tmp_path / "part.csv", header, part))
    assert f.refusals == []
    assert f.covered_s == pytest.approx(400.0 - 0.037, abs=0.2) and f.log_s > 600
    err = errors_pct(f.fitted, DIFF_TRUE)
    assert all(abs(e) < 0.05 for e in err.values()), err


@pytest.mark.slow
def test_the_clock_offset_between_the_truth_and_the_log_is_fitted(tmp_path: Path) -> None:
    cfg, log, truth = ten_minute_drive("differential")
    header, rows = truth_rows(truth)
    late = [[repr(float(r[0]) + 0.04), *r[1:]] for r in rows]  # the truth's clock 40 ms ahead
    f = fit(cfg, [log], write_truth(tmp_path / "late.csv", header, late))
    assert f.refusals == []
    assert f.time_offset_s == pytest.approx(-0.04, abs=1e-3)
    err = errors_pct(f.fitted, DIFF_TRUE)
    assert all(abs(e) < 0.05 for e in err.values()), err


def test_memory_is_bounded_by_an_even_sample_of_a_long_log() -> None:
    """Beyond the budget of frames every other cell of them is let go: a quarter of the
    drive, spread over all of it, still gives the geometry."""
    cfg, log, truth = ten_minute_drive("differential")
    cfg_ = load_config(cfg)
    robot = load_robot(cfg_)
    logs = read_logs(cfg_, robot, [log], max_frames=20_000)
    assert logs.stride == 4 and logs.kept <= 20_000 and logs.frames > 70_000
    assert len(logs.runs) > 30  # cells of 5 s each, each from its own baseline
    span = logs.runs[-1].t_us[-1] - logs.runs[0].t_us[0]
    assert span > 0.95 * (logs.spans_us[0][1] - logs.spans_us[0][0])
    f = fit_log(cfg_, robot, logs, truth)
    assert f.refusals == []
    err = errors_pct(f.fitted, DIFF_TRUE)
    assert all(abs(e) < 0.05 for e in err.values()), err


# ---------------------------------------------------------------------- refusals
def test_a_mirrored_truth_is_refused_with_its_reasons(tmp_path: Path) -> None:
    """x and θ negated: no positive geometry explains it.  Gauss–Newton went to the
    iteration cap with steps −71 % and a separation −63 %, and wrote them."""
    cfg, log, truth = ten_minute_drive("differential")
    header, rows = truth_rows(truth)
    mirrored = [[r[0], repr(-float(r[1])), r[2], repr(-float(r[3]))] for r in rows]
    f = fit(cfg, [log], write_truth(tmp_path / "mirror.csv", header, mirrored))
    text = "; ".join(f.refusals)
    assert "ran into its bound" in text and "unexplained" in text
    for k in DIFF_TRUE:
        lo, hi = f.before[k] / BOUND, f.before[k] * BOUND
        assert lo <= f.fitted[k] <= hi and f.fitted[k] > 0


@pytest.mark.slow
def test_a_truth_on_another_time_base_is_refused(tmp_path: Path) -> None:
    cfg, log, truth = ten_minute_drive("differential")
    header, rows = truth_rows(truth)
    shifted = [[repr(float(r[0]) + 2.0), *r[1:]] for r in rows]
    f = fit(cfg, [log], write_truth(tmp_path / "shift.csv", header, shifted))
    assert any("same time base" in r for r in f.refusals), f.refusals


def test_a_straight_drive_cannot_see_the_lengths(tmp_path: Path) -> None:
    """Driving straight the joint barely moves, and the lengths hardly enter the
    odometry: refused as not observable (Gauss–Newton wrote negative lengths)."""
    from candrive.calibration.simulated import simulate_tour
    from tests.calibration_rig import RTK, art_plant, config_copy

    cfg_file = config_copy(tmp_path, "articulated.yaml", phase_timeout_s=300)
    log, truth = tmp_path / "straight.log", tmp_path / "truth.csv"
    goals = [(20.0, 0.0, 0.0), (40.0, 0.0, 0.0)]
    assert simulate_tour(load_config(cfg_file), art_plant(), goals, log, truth, **RTK) == 2
    f = fit(cfg_file, [log], truth)
    for k in ("front_length_m", "rear_length_m"):
        assert any(f"{k} is not observable" in r for r in f.refusals), f.refusals
        assert f.fitted[k] > 0
    assert f.uncertainty["speed_scale"] < 1e-4


def test_the_refusal_rules_each_say_why() -> None:
    res = FitResult(
        params=np.zeros(3),
        uncertainty=np.array([1e-3, math.inf, 1e-9]),
        rms_before=1.0,
        rms_after=0.5,
        iterations=100,
        converged=False,
        at_bound=(True, False, False),
    )
    f = LogFit(
        keys=("a", "b"),
        before={"a": 1.0, "b": 1.0},
        fitted={"a": 2.0, "b": 1.0},
        uncertainty={"a": 0.05, "b": math.inf},
        residual_before_m=1.0,
        residual_after_m=0.5,
        motion_m=1.0,
        points=100,
        windows=10,
        window_span_s=50.0,
        log_s=60.0,
        covered_s=60.0,
        time_offset_s=0.0,
        time_offset_sigma_s=1e-3,
        fit=res,
    )
    out = refusals(f)
    assert out[0] == "the fit did not converge in 100 iterations"
    assert out[1].startswith("robot.a ran into its bound")
    assert "robot.a is not observable from this drive (1σ 2.5%" in out[2]
    assert "robot.b is not observable from this drive (its 1σ is unbounded)" in out[3]
    assert out[4].startswith("the fitted geometry leaves 50% of the truth's motion unexplained")
    ok = dataclasses.replace(
        f,
        fitted={"a": 1.0, "b": 1.0},
        uncertainty={"a": 1e-4, "b": 1e-4},
        residual_after_m=0.01,
        fit=dataclasses.replace(res, converged=True, at_bound=(False, False, False)),
    )
    assert refusals(ok) == []


def test_the_same_log_twice_is_refused() -> None:
    cfg, log, truth = ten_minute_drive("differential")
    with pytest.raises(DataError, match="the logs overlap in time"):
        fit(cfg, [log, log], truth)


def test_a_truth_of_one_update_is_too_short(tmp_path: Path) -> None:
    cfg, log, truth = ten_minute_drive("differential")
    header, rows = truth_rows(truth)
    with pytest.raises(DataError, match="too short to observe"):
        fit(cfg, [log], write_truth(tmp_path / "one.csv", header, rows[100:102]))
    outside = [[repr(float(r[0]) + 5000.0), *r[1:]] for r in rows]
    with pytest.raises(DataError, match="do not overlap: the same time base"):
        fit(cfg, [log], write_truth(tmp_path / "out.csv", header, outside))


# ---------------------------------------------------------------------- reading the logs
def _lines(log: Path, n: int) -> list[str]:
    with log.open() as f:
        return [next(f) for _ in range(n)]


@pytest.mark.parametrize(
    ("name", "bad", "needle"),
    [
        ("garbage.log", "garbage here\n", "line 101: malformed candump line"),
        ("huge.log", "(99999999999999999999.0) can0 100#0102030405060708\n", "line 101"),
        ("big.log", "(1700000001.0) can0 100##0" + "AB" * 100 + "\n", "line 101"),
        ("text.blf", None, "unreadable log"),
    ],
)
def test_logs_are_read_by_replays_reader(
    tmp_path: Path, name: str, bad: str | None, needle: str
) -> None:
    """A garbage line, a timestamp no clock has, a 100-byte payload, a candump text
    named .blf: exit 65 naming the file (and the line), never an internal error."""
    cfg, log, _ = ten_minute_drive("differential")
    head = _lines(log, 200)
    p = tmp_path / name
    p.write_text("".join(head[:100] + ([bad] if bad else []) + head[100:]))
    c = load_config(cfg)
    with pytest.raises(DataError, match=needle) as e:
        read_logs(c, load_robot(c), [p])
    assert str(p) in str(e.value)


def test_another_robots_log_gets_replays_hint() -> None:
    cfg, _, _ = ten_minute_drive("differential")
    _, art_log, _ = ten_minute_drive("articulated")
    c = load_config(cfg)
    with pytest.raises(DataError, match="no feedback frames for this config: no feedback in "):
        read_logs(c, load_robot(c), [art_log])
