"""``candrive calibrate``: the acceptance tests, in simulation where the truth is known.

The plant has +1 % left wheel radius and +2 % wheelbase error.  UMBmark on the lockstep
harness cuts E_max,syst and the drift bench's 100 m tour drift at least tenfold; the fit
recovers the parameters within 0.05 % (differential) and 1 % (articulated lengths)."""

from __future__ import annotations

import dataclasses
import json
import math
import random
import sys
from pathlib import Path
from typing import Any

import pytest

from candrive.calibration.simulated import simulate_tour
from candrive.cli import main
from candrive.config import Config
from candrive.robot import load_config
from candrive.sim.lockstep import Lockstep
from candrive.sim.plants import DiffPlantParams
from tests.calibration_rig import (
    DIFF_TRUE,
    RADIUS_L,
    WHEELBASE,
    art_plant,
    config_copy,
    diff_plant,
    last_json,
    ten_minute_drive,
    truth_rows,
    write_truth,
)
from tests.conftest import ROOT


def umbmark_json(cfg: Path, capsys: pytest.CaptureFixture[str], *extra: str) -> dict:
    errors = ["--radius-error-left", str(RADIUS_L), "--wheelbase-error", str(WHEELBASE)]
    rc = main(
        [
            "calibrate",
            "umbmark",
            "--config",
            str(cfg),
            "--sim",
            "--runs",
            "2",
            "--json",
            *errors,
            *extra,
        ]
    )
    assert rc == 0
    return last_json(capsys)


@pytest.mark.slow
def test_umbmark_reduces_e_max_syst_tenfold_and_writes_the_config(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = config_copy(tmp_path)
    before_text = cfg.read_text()
    j = umbmark_json(cfg, capsys, "--write")
    assert set(j["fitted"]) == {
        "meters_per_count_left",
        "meters_per_count_right",
        "wheel_separation_m",
    }
    assert {"e_d", "e_b", "e_max_syst_before_m", "e_max_syst_after_m"} <= set(j)
    assert j["e_d"] < 1  # the left wheel is the larger: D_R/D_L < 1
    assert j["e_b"] > 1
    assert j["e_max_syst_before_m"] > 1.0
    assert j["e_max_syst_before_m"] >= 10 * j["e_max_syst_after_m"]  # predicted
    # --write: the values are in the file, every comment kept
    written = load_config(cfg)
    assert written.robot.steps_m == pytest.approx(
        (j["fitted"]["meters_per_count_left"], j["fitted"]["meters_per_count_right"]), rel=1e-9
    )
    comments = [ln for ln in before_text.splitlines() if ln.strip().startswith("#")]
    new_lines = cfg.read_text().splitlines()
    assert all(c in new_lines for c in comments if "meters_per_count_" not in c)
    # measured again with the corrected config, on the same plant: at least tenfold less
    j2 = umbmark_json(cfg, capsys, "--plant-wheel-separation", "0.4")
    assert j["e_max_syst_before_m"] >= 10 * j2["e_max_syst_before_m"]
    assert j2["e_max_syst_before_m"] < 0.05


def tour_drift(cfg: Config, plant: DiffPlantParams, side: float = 25.0) -> float:
    """bench/bench_drift.py's 100 m square tour: odometry vs truth at the end."""
    cfg = dataclasses.replace(cfg, control=dataclasses.replace(cfg.control, phase_timeout_s=300))
    h = Lockstep(cfg, plant, record=False)
    h.run(0.2)
    for goal in (
        (side, 0.0, math.pi / 2),
        (side, side, math.pi),
        (0.0, side, -math.pi / 2),
        (0, 0, 0),
    ):
        assert h.drive_to(*goal, timeout_s=400.0)
    o, t = h.core.pose, h.plant.pose
    return math.hypot(o.x - t.x, o.y - t.y)


@pytest.mark.slow
def test_umbmark_reduces_the_drift_benchs_100m_tour_drift_tenfold(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sys.path.insert(0, str(ROOT / "bench"))
    cfg_file = config_copy(tmp_path)
    before_cfg = load_config(cfg_file)
    umbmark_json(cfg_file, capsys, "--write")
    after_cfg = load_config(cfg_file)
    plant = diff_plant(step_s=0.002)
    before = tour_drift(before_cfg, plant)
    after = tour_drift(after_cfg, plant)
    assert before > 10.0
    assert before >= 10 * after, (before, after)


@pytest.mark.slow
def test_fit_recovers_the_differential_geometry_within_0_05_percent(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg_file = config_copy(tmp_path)
    cfg = load_config(cfg_file)
    plant = diff_plant()
    rng = random.Random(1)
    goals = [(rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-3, 3)) for _ in range(8)]
    log, truth = tmp_path / "tour.log", tmp_path / "truth.csv"
    assert simulate_tour(cfg, plant, goals, log, truth) == len(goals)
    base = ["calibrate", "fit", "--config", str(cfg_file), str(log), "--truth", str(truth)]
    rc = main([*base, "--json", "--write"])
    assert rc == 0
    j = last_json(capsys)
    assert {"fitted", "uncertainty", "residual_before_m", "residual_after_m"} <= set(j)
    assert j["refused"] is None and j["unobservable"] == [] and j["converged"] is True
    keys = {"meters_per_count_left", "meters_per_count_right", "wheel_separation_m"}
    assert set(j["fitted"]) == keys == set(j["uncertainty"])
    for k, v in DIFF_TRUE.items():
        assert j["fitted"][k] == pytest.approx(v, rel=5e-4), k
    assert j["residual_after_m"] < 0.1 * j["residual_before_m"]
    written = load_config(cfg_file).robot.wheel_separation_m
    assert written == pytest.approx(j["fitted"]["wheel_separation_m"], rel=1e-9)


@pytest.mark.slow
def test_fit_recovers_the_articulated_geometry_within_1_percent(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg_file = config_copy(tmp_path, "articulated.yaml")
    text = cfg_file.read_text()
    text = text.replace("front_length_m: 1.5 ", "front_length_m: 1.45").replace(
        "rear_length_m: 2.0 ", "rear_length_m: 2.1 "
    )
    text = text.replace("phase_timeout_s: 60", "phase_timeout_s: 300")
    cfg_file.write_text(text)
    cfg = load_config(cfg_file)
    assert (cfg.robot.front_length_m, cfg.robot.rear_length_m) == (1.45, 2.1)
    plant = art_plant(front_length_m=1.5, rear_length_m=2.0)  # its speed reported 2 % low
    rng = random.Random(2)
    goals = [(rng.uniform(-30, 30), rng.uniform(-30, 30), rng.uniform(-3, 3)) for _ in range(6)]
    log, truth = tmp_path / "tour.log", tmp_path / "truth.csv"
    assert simulate_tour(cfg, plant, goals, log, truth) == len(goals)
    assert (
        main(
            [
                "calibrate",
                "fit",
                "--config",
                str(cfg_file),
                str(log),
                "--truth",
                str(truth),
                "--json",
            ]
        )
        == 0
    )
    j = last_json(capsys)
    assert set(j["fitted"]) == {"front_length_m", "rear_length_m", "speed_scale"}
    assert j["fitted"]["front_length_m"] == pytest.approx(1.5, rel=0.01)
    assert j["fitted"]["rear_length_m"] == pytest.approx(2.0, rel=0.01)
    assert j["fitted"]["speed_scale"] == pytest.approx(1.02, rel=0.002)
    assert j["residual_after_m"] < 0.1 * j["residual_before_m"]


@pytest.mark.slow
def test_umbmark_from_an_errors_file_and_the_usage_errors(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = config_copy(tmp_path)
    errors = tmp_path / "errors.csv"
    umbmark_json(cfg, capsys, "--save-errors", str(errors), "--side", "3")
    assert errors.read_text().startswith("direction,error_x_m,error_y_m,side_m\ncw,")
    # the file records its square's side: read back without --side, it is 3 m
    rc = main(["calibrate", "umbmark", "--config", str(cfg), "--errors", str(errors), "--json"])
    assert rc == 0
    j = last_json(capsys)
    assert j["side_m"] == 3.0
    assert j["e_max_syst_before_m"] > 0.5 and j["e_max_syst_after_m"] < 0.01
    old = tmp_path / "old.csv"  # a file from before the side_m column
    old.write_text("".join(ln.rsplit(",", 1)[0] + "\n" for ln in errors.read_text().splitlines()))
    # usage: exit 2, one line
    for argv, code, needle in (
        (["--side", "0"], 2, "--side must be a number in (0, 100]"),
        (["--side", "1e308"], 2, "--side must be a number in (0, 100]"),
        (["--side", "nan"], 2, "--side must be"),
        (["--runs", "0"], 2, "--runs must be"),
        (["--sim", "--slip", "nan"], 2, "--slip must be a number in [0, 0.5]"),
        (["--sim", "--radius-error-left", "inf"], 2, "--radius-error-left must be"),
        (["--sim", "--wheelbase-error", "-0.9"], 2, "--wheelbase-error must be"),
        (["--sim", "--plant-wheel-separation", "0"], 2, "--plant-wheel-separation must be"),
        (["--errors", str(errors), "--sim"], 2, "not with --sim"),
        (["--errors", str(errors), "--save-errors", "x.csv"], 2, "not with --errors"),
        (["--errors", str(errors), "--side", "4"], 2, "differs from the side 3 m"),
        (["--errors", str(old)], 2, "does not record the square's side"),
        (["--errors", str(tmp_path / "none.csv")], 66, "no such file"),
        (["--sim", "--save-errors", str(tmp_path / "no" / "e.csv")], 2, "cannot write in"),
        (["--sim", "--save-errors", str(tmp_path)], 2, "not a regular file"),
    ):
        assert main(["calibrate", "umbmark", "--config", str(cfg), *argv]) == code
        err = capsys.readouterr().err.strip()
        assert needle in err and len(err.splitlines()) == 1
    bad = tmp_path / "bad.csv"
    bad.write_text("direction,error_x_m,error_y_m\nsideways,1,2\n")
    assert main(["calibrate", "umbmark", "--config", str(cfg), "--errors", str(bad)]) == 65
    assert "line 2" in capsys.readouterr().err
    art = config_copy(tmp_path, "articulated.yaml")
    assert main(["calibrate", "umbmark", "--config", str(art), "--sim"]) == 2
    assert "calibrate fit" in capsys.readouterr().err


def test_fit_exit_codes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = config_copy(tmp_path)
    log = ROOT / "tests" / "data" / "diffdrive_wrap.log"
    truth = tmp_path / "truth.csv"
    truth.write_text("timestamp,x,y\n1,2,3\n")
    base = ["calibrate", "fit", "--config", str(cfg)]
    assert main([*base, str(tmp_path / "no.log"), "--truth", str(truth)]) == 66
    assert main([*base, str(log), "--truth", str(tmp_path / "no.csv")]) == 66
    assert main([*base, str(log), "--truth", str(truth)]) == 65
    assert "header" in capsys.readouterr().err
    truth.write_text("timestamp,x,y,theta\n1,0,0,0\n2,1,0,0\n")
    assert main([*base, str(log), "--truth", str(truth)]) == 65
    assert "do not overlap: the same time base?" in capsys.readouterr().err
    badcfg = tmp_path / "bad.yaml"
    badcfg.write_text("robot: {kind: differential, speed_scale: -1}\n")
    assert (
        main(["calibrate", "fit", "--config", str(badcfg), str(log), "--truth", str(truth)]) == 78
    )
    with pytest.raises(SystemExit) as e:
        main([*base, str(log)])  # --truth missing
    assert e.value.code == 2


# ---------------------------------------------------------------------- refusals
@pytest.mark.slow
def test_a_refused_fit_exits_65_says_why_and_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A mirrored truth (x and θ negated): Gauss–Newton went to its iteration cap and
    wrote steps −71 % and a separation −63 % into the config, with exit 0."""
    cfg, log, truth = ten_minute_drive("differential")
    cfg_file = tmp_path / "robot.yaml"
    cfg_file.write_text(cfg.read_text())
    before = cfg_file.read_text()
    header, rows = truth_rows(truth)
    mirrored = [[r[0], repr(-float(r[1])), r[2], repr(-float(r[3]))] for r in rows]
    bad = write_truth(tmp_path / "mirror.csv", header, mirrored)
    argv = ["calibrate", "fit", "--config", str(cfg_file), str(log), "--truth", str(bad)]
    assert main([*argv, "--write", "--json"]) == 65
    out = capsys.readouterr()
    j = json.loads(out.out.strip().splitlines()[-1])
    assert j["refused"] and any("unexplained" in r for r in j["refused"])
    err = out.err.strip().splitlines()[-1]
    assert err.startswith(f"candrive: {bad}: not written: ") and "ran into its bound" in err
    assert cfg_file.read_text() == before


def test_json_says_null_and_unobservable_for_what_the_drive_cannot_see(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """An articulated machine driving dead straight (the joint at exactly 0): the
    lengths do not enter its odometry.  Their uncertainty was printed as ``Infinity``
    (not JSON) and the lengths written; now null, named, refused."""
    cfg_file = config_copy(tmp_path, "articulated.yaml")
    t0 = 1_700_000_000.0
    lines = [f"({t0 + 0.02 * k:.6f}) can0 110#E803000000000000\n" for k in range(3000)]
    (tmp_path / "straight.log").write_text("".join(lines))  # 1 m/s, φ = 0, for 60 s
    rng = random.Random(4)
    rows = [
        [
            repr(t0 + 0.1 * k),
            repr(1.02 * 0.1 * k + rng.gauss(0, 0.002)),
            repr(rng.gauss(0, 0.002)),
            "0.0",
        ]
        for k in range(1, 590)
    ]
    truth = write_truth(tmp_path / "truth.csv", "timestamp,x,y,theta", rows)
    argv = ["calibrate", "fit", "--config", str(cfg_file), str(tmp_path / "straight.log")]
    assert main([*argv, "--truth", str(truth), "--json"]) == 65
    text = capsys.readouterr().out.strip().splitlines()[-1]
    assert "Infinity" not in text
    j = json.loads(text)
    assert j["unobservable"] == ["front_length_m", "rear_length_m"]
    assert j["uncertainty"]["front_length_m"] is None
    assert j["uncertainty"]["speed_scale"] > 0
    assert j["fitted"]["speed_scale"] == pytest.approx(1.02, rel=1e-3)
    assert any("its 1σ is unbounded" in r for r in j["refused"])


def test_write_updates_a_symlinked_config_in_place_and_keeps_its_mode(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``--write`` wrote ``<config>.tmp`` by name (following a link planted there),
    reset a 0600 config to 0644, and replaced a symlinked config by a file."""
    cfg, log, truth = ten_minute_drive("differential")
    real = tmp_path / "real.yaml"
    real.write_text(cfg.read_text())
    real.chmod(0o600)
    link = tmp_path / "robot.yaml"
    link.symlink_to(real)
    victim = tmp_path / "victim"
    victim.write_text("keep me\n")
    for planted in (tmp_path / "robot.yaml.tmp", tmp_path / "real.yaml.tmp"):
        planted.symlink_to(victim)
    argv = ["calibrate", "fit", "--config", str(link), str(log), "--truth", str(truth)]
    assert main([*argv, "--write"]) == 0
    assert "wrote" in capsys.readouterr().out
    assert link.is_symlink() and link.resolve() == real
    assert (real.stat().st_mode & 0o777) == 0o600
    assert load_config(link).robot.steps_m[0] == pytest.approx(
        DIFF_TRUE["meters_per_count_left"], rel=5e-4
    )
    assert victim.read_text() == "keep me\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "real.yaml",
        "real.yaml.tmp",
        "robot.yaml",
        "robot.yaml.tmp",
        "victim",
    ]


def test_umbmark_refuses_errors_beyond_its_model(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """100 m of error on a 4 m square was written as +366 % separation."""
    cfg = config_copy(tmp_path)
    before = cfg.read_text()
    huge = tmp_path / "huge.csv"
    huge.write_text("direction,error_x_m,error_y_m,side_m\ncw,100,0,4\nccw,100,0,4\n")
    base = ["calibrate", "umbmark", "--config", str(cfg), "--write"]
    assert main([*base, "--errors", str(huge)]) == 65
    assert "more than the square's perimeter" in capsys.readouterr().err
    large = tmp_path / "large.csv"  # within the perimeter, but no small systematic error
    large.write_text("direction,error_x_m,error_y_m,side_m\ncw,6,-6,4\nccw,6,6,4\n")
    assert main([*base, "--errors", str(large), "--json"]) == 65
    out = capsys.readouterr()
    assert last_json_of(out.out)["refused"]
    assert "beyond UMBmark's model" in out.err and "not written" in out.err
    assert cfg.read_text() == before


def last_json_of(out: str) -> dict:  # type: ignore[type-arg]
    return json.loads(out.strip().splitlines()[-1])


def test_umbmark_with_no_error_says_so(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = config_copy(tmp_path)
    zero = tmp_path / "zero.csv"
    zero.write_text("direction,error_x_m,error_y_m,side_m\ncw,0,0,4\nccw,0,0,4\n")
    assert main(["calibrate", "umbmark", "--config", str(cfg), "--errors", str(zero)]) == 0
    out = capsys.readouterr().out
    assert "no systematic error measured" in out and "0.0×" not in out


@pytest.mark.slow
def test_umbmark_sim_shows_its_progress(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = config_copy(tmp_path)
    argv = ["calibrate", "umbmark", "--config", str(cfg), "--sim", "--runs", "1", "--side", "1"]
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert "candrive calibrate: run 1/2 (cw): error (" in err and "run 2/2 (ccw)" in err


def test_a_typed_stop_beyond_the_square_is_asked_again(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import io

    from candrive.commands.calibrate import _ask_xy

    monkeypatch.setattr("sys.stdin", io.StringIO("1e308,0\nnan,1\n0.25,-0.5\n"))
    assert _ask_xy("where? ", 16.0) == (0.25, -0.5)
    assert capsys.readouterr().err.count("not a place the robot can have stopped") == 2


def test_the_prediction_re_integrates_a_sides_summed_counts_at_a_wheels_step() -> None:
    """A side's count that sums its two wheels' counters (skid-steer) runs twice a
    wheel's: re-integrated at half the step, it predicts what one wheel's counts do."""
    from types import SimpleNamespace

    from candrive.calibration.solve import CW, RunStats, UmbRun
    from candrive.calibration.umbmark_drive import RunRecord
    from candrive.commands.calibrate import predict_after

    # a 1 m leg, then a quarter turn in place (l = 0.4 m, 0.1 mm per count)
    n_l, n_r = [0, 10_000, 6_858], [0, 10_000, 13_142]
    runs = [UmbRun(CW, 0.01, 0.02)]
    res: Any = SimpleNamespace(
        meters_per_count_left=1.01e-4, meters_per_count_right=0.99e-4, wheel_separation_m=0.41
    )

    def after(k: int) -> tuple[float, float]:
        rec = RunRecord(CW, True, counts_l=[k * n for n in n_l], counts_r=[k * n for n in n_r])
        st = predict_after(RunStats.of(runs), runs, [rec], res, 1e-4, 1e-4, 0.4, k)
        return st.cw.mean_x, st.cw.mean_y

    one, two = after(1), after(2)
    assert two == pytest.approx(one, abs=1e-12)
    assert one != pytest.approx((0.01, 0.02), abs=1e-4)  # the correction moved it
