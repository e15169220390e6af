"""candrive demo: the whole job on the embedded default, as a subprocess."""

from __future__ import annotations

import itertools
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import ROOT, write_config


def demo(
    *args: str, timeout: float = 120, env: dict[str, str] | None = None
) -> tuple[int, dict, str]:
    r = subprocess.run(
        [sys.executable, "-m", "candrive", "demo", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
        cwd="/",
        env={**os.environ, **(env or {})},
    )
    data = json.loads(r.stdout.strip().splitlines()[-1]) if "--json" in args else {}
    return r.returncode, data, r.stdout + r.stderr


def path_length(goals: list[dict]) -> float:
    pts = [(0.0, 0.0)] + [(g["goal"]["x"], g["goal"]["y"]) for g in goals]
    return sum(math.dist(a, b) for a, b in itertools.pairwise(pts))


def true_bound(kind: str, goals: list[dict]) -> float:
    """What the plant's imperfections allow the truth to differ from the odometry by.

    Differential: a 0.2 % left-radius error turns the robot by ε·d/l per metre driven and
    by ε·Δθ/2 per in-place turn; over a path of length D with turns Θ the heading error
    stays below ε(D/l + Θ/2), and the position error below D times that, plus ε·D along
    the track.  Articulated: the seed's odometry ignores the b·φ̇ term; every radian the
    joint swings turns the front body by up to b/(a·cos φ + b) < 0.6 rad unseen.  A
    Dubins tour swings the joint by at most ~4·φ_max per goal; bound the error by that
    heading error times the distance.
    """
    d = 1.2 * path_length(goals)  # the driven path is longer than the straight legs
    if kind == "differential":
        eps, l = 0.002, 0.40
        turns = 2 * math.pi * len(goals)
        return eps * (d / l + turns / 2) * d + eps * d + 0.02
    return 0.6 * 4 * 0.75 * len(goals) * 0.1 * d + 0.5


@pytest.mark.slow
@pytest.mark.parametrize(
    ("kind", "args"),
    [
        ("differential", ["--goal=-1,2,0", "--goal", "0.5,-0.5,-2", "--goal", "0,0,3"]),
        (
            "articulated",
            [
                "--config",
                str(ROOT / "config" / "articulated.yaml"),
                "--goal=12,-4,-0.6",
                "--goal=-2,-16,-2.8",
            ],
        ),
    ],
)
def test_demo_fast_json(kind: str, args: list[str]) -> None:
    rc, data, out = demo("--fast", "--json", *args)
    assert rc == 0, out
    assert set(data) == {"goals", "final_pose", "true_pose"}
    tol = 0.01 if kind == "differential" else 0.10
    htol = 0.01 if kind == "differential" else 0.05
    bound = true_bound(kind, data["goals"])
    for g in data["goals"]:
        assert set(g) == {
            "goal",
            "reached",
            "attempted",  # an addition: goals after a failure are listed, not attempted
            "fault",  # an addition: the fault that ended a goal not reached (else null)
            "elapsed_s",
            "odometry_error_m",
            "heading_error_rad",
            "true_error_m",
        }
        assert g["reached"] and g["odometry_error_m"] <= tol and g["heading_error_rad"] <= htol
        assert g["fault"] is None
        assert g["true_error_m"] <= bound, (g, bound)
    assert data["goals"][0]["goal"] == {"x": -1.0, "y": 2.0, "theta": 0.0} or kind != "differential"


@pytest.mark.slow
def test_demo_default_tours_fast() -> None:
    split = ROOT / "tests" / "data" / "articulated-split.yaml"  # speed and joint: two messages
    for extra in (
        [],
        ["--config", str(ROOT / "config" / "articulated.yaml")],
        ["--config", str(split)],
        # the J1939 wheel loader: speed and joint angle from two ECUs at 100 and 20 ms
        ["--config", str(ROOT / "config" / "wheel-loader-j1939.yaml")],
    ):
        rc, data, out = demo("--fast", "--json", *extra)
        assert rc == 0, out
        assert 3 <= len(data["goals"]) <= 4
        assert all(g["reached"] for g in data["goals"]), data
        assert sum(g["elapsed_s"] for g in data["goals"]) < 60  # a short tour


@pytest.mark.timeout(60)
@pytest.mark.slow
def test_demo_realtime(tmp_path: Path) -> None:
    """The real daemon on the virtual bus; it persists its pose into a file of its own,
    never into the user's state file (here, a scratch XDG_STATE_HOME watched for it)."""
    home = tmp_path / "state-home"
    # the shipped config, with a feedback timeout a starved machine can keep (the plant
    # and the daemon share one process here; staleness is tested elsewhere)
    cfg = write_config(tmp_path, edit={"control.feedback_timeout_s": 1.0})
    rc, data, out = demo(
        "--realtime",
        "--json",
        "--config",
        str(cfg),
        "--goal",
        "1,0,0",
        timeout=60,
        env={"XDG_STATE_HOME": str(home)},
    )
    assert rc == 0, out
    assert not home.exists(), list(home.rglob("*"))
    (g,) = data["goals"]
    # "reached" is the daemon's verdict (within 0.01 m); the demo reads the pose up to a
    # poll (50 ms) later, while the wheels stop through the plant's latency: on a loaded
    # machine that adds up to about as much again
    assert g["reached"] and g["odometry_error_m"] <= 2 * 0.01 and g["elapsed_s"] < 20
    assert g["true_error_m"] <= true_bound("differential", data["goals"])


@pytest.mark.timeout(90)
@pytest.mark.slow
def test_demo_with_cia402_drives(tmp_path: Path) -> None:
    """The shipped CiA 402 config: the daemon brings up two simulated CANopen drives
    (python canopen) and drives the goal; --fast (the DBC plant's lockstep) refuses."""
    home = tmp_path / "state-home"
    cfg = write_config(tmp_path, "cia402", edit={"control.feedback_timeout_s": 1.0})
    rc, data, out = demo(
        "--json", "--config", str(cfg), "--goal", "0.5,0.5,0", timeout=80,
        env={"XDG_STATE_HOME": str(home)},
    )  # fmt: skip
    assert rc == 0, out
    (g,) = data["goals"]
    assert g["reached"] and g["odometry_error_m"] <= 2 * 0.01 and g["true_error_m"] <= 0.03
    assert not home.exists()
    rc, _, out = demo("--fast", "--config", str(cfg), timeout=30)
    assert rc == 2 and "drop --fast" in out, out


@pytest.mark.timeout(90)
@pytest.mark.slow
def test_demo_with_odrive_axes(tmp_path: Path) -> None:
    """The shipped ODrive config: the daemon takes two simulated axes to closed-loop
    control and drives the goal on their encoder estimates."""
    home = tmp_path / "state-home"
    cfg = write_config(tmp_path, "odrive", edit={"control.feedback_timeout_s": 1.0})
    rc, data, out = demo(
        "--json", "--config", str(cfg), "--goal", "0.5,0.5,0", timeout=80,
        env={"XDG_STATE_HOME": str(home)},
    )  # fmt: skip
    assert rc == 0, out
    (g,) = data["goals"]
    assert g["reached"] and g["odometry_error_m"] <= 2 * 0.01 and g["true_error_m"] <= 0.03
    assert not home.exists()


@pytest.mark.slow
def test_demo_plot_writes_a_png(tmp_path: Path) -> None:
    png = tmp_path / "demo.png"
    rc, _, out = demo("--fast", "--goal", "1,1,0", "--plot", str(png))
    assert rc == 0, out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    assert f"candrive demo: wrote the plot to {png}" in out


def test_unreached_goal_exits_1(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import candrive.sim.tour
    from candrive.cli import main

    # 5 m cannot be driven in 1 s
    monkeypatch.setattr(candrive.sim.tour, "GOAL_TIMEOUT_S", 1.0)
    rc = main(["demo", "--fast", "--json", "--goal", "5,0,0"])
    data = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 1 and data["goals"][0]["reached"] is False


@pytest.mark.slow
@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["--goal", "1,2"], "--goal: expected X,Y,THETA in metres and radians"),
        (["--goal", "1,0,90"], "THETA 90 rad is outside [-π, π]; for 90° give --deg"),
        (["--goal", "1,0,nan"], "--goal: expected finite numbers"),
        (["--goal", "-1,-1,0"], "(for a negative X write --goal=-1,2,0)"),
        (["--goal", "1,0,0", "--plot", "/nonexistent/x.png"], "--plot: no such directory"),
        (["--goal", "1e6,0,0"], "--goal: X = 1e+06 m is outside what GOAL_POSE.X can carry"),
        (["--goal", "1,0,0", "--plot", "/tmp"], "--plot: /tmp is a directory, not a file"),
        (["--goal", "1,0,0", "--plot", "/tmp/x.txt"], "--plot: x.txt: .txt is not an image"),
    ],
)
def test_bad_arguments_are_one_clear_line_and_exit_2(args: list[str], says: str) -> None:
    rc, _, out = demo("--fast", *args, timeout=30)
    assert rc == 2 and says in out and "Traceback" not in out, out


def test_degrees_with_deg() -> None:
    rc, data, out = demo("--fast", "--json", "--deg", "--goal", "1,0,90")
    assert rc == 0, out
    assert data["goals"][0]["goal"]["theta"] == pytest.approx(math.pi / 2)


def test_a_repeated_goal_is_reached_at_once() -> None:
    """The daemon ignores a goal equal to the one just reached (hosts resend goals):
    the robot is already there, and the demo says so."""
    rc, data, out = demo("--fast", "--json", "--goal", "1,0,0", "--goal", "1,0,0")
    assert rc == 0, out
    first, again = data["goals"]
    assert first["reached"] and again["reached"] and again["elapsed_s"] == 0.0


def test_goals_after_a_failure_are_listed_as_skipped(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import candrive.sim.tour
    from candrive.cli import main

    monkeypatch.setattr(candrive.sim.tour, "GOAL_TIMEOUT_S", 1.0)
    rc = main(["demo", "--fast", "--json", "--goal", "5,0,0", "--goal", "0,0,0"])
    captured = capsys.readouterr()
    data = json.loads(captured.out.strip().splitlines()[-1])
    assert rc == 1
    assert [g["attempted"] for g in data["goals"]] == [True, False]
    assert "skipped" in captured.err  # the table goes to stderr with --json


def test_the_fault_that_ended_a_goal_is_named_in_the_table_and_json(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """A 1 s phase timeout ends a 5 m goal in TIMEOUT: named, not a bare "NO"; a goal
    the demo gave up on without a fault says that instead."""
    import dataclasses

    import candrive.sim.tour
    from candrive.cli import main
    from candrive.robot import load_config
    from candrive.sim.tour import run_fast, table

    cfg = load_config(ROOT / "config" / "diffdrive.yaml")
    cfg = dataclasses.replace(cfg, control=dataclasses.replace(cfg.control, phase_timeout_s=1.0))
    tour, *_ = run_fast(cfg, [(5.0, 0.0, 0.0)])
    (r,) = tour.results
    assert not r.reached and r.fault == "TIMEOUT" and r.as_json()["fault"] == "TIMEOUT"
    assert table(tour.results)[1].endswith("  NO: TIMEOUT")
    monkeypatch.setattr(candrive.sim.tour, "GOAL_TIMEOUT_S", 0.5)
    rc = main(["demo", "--fast", "--json", "--goal", "5,0,0"])
    captured = capsys.readouterr()
    (goal,) = json.loads(captured.out.strip().splitlines()[-1])["goals"]
    assert rc == 1 and goal["fault"] is None and "NO: not in 0.5 s" in captured.err


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["--fast", "--realtime"])
def test_one_command_message_per_wheel_drives_the_simulated_robot(
    mode: str, tmp_path: Path
) -> None:
    """tests/data/exotic.yaml (README's bring-up example: one command message per
    wheel, ODrive-style) passed check but never moved in the demo: the plant applied a
    command only when both wheel speeds were in one frame.  Each wheel holds its own.
    (Its copy here has a feedback timeout a starved machine can keep, as above.)"""
    cfg = write_config(tmp_path, "exotic", edit={"control.feedback_timeout_s": 1.0})
    rc, data, out = demo(
        mode, "--json", "--config", str(cfg),
        "--goal", "0.5,0,0", "--goal", "0.5,0.5,90", "--deg",
    )  # fmt: skip
    assert rc == 0, out
    assert all(g["reached"] and g["true_error_m"] < 0.05 for g in data["goals"]), data


def test_json_times_carry_no_float_noise() -> None:
    rc, data, _ = demo("--fast", "--json", "--goal", "1,0,0")
    assert rc == 0
    for g in data["goals"]:
        for key in ("elapsed_s", "odometry_error_m", "true_error_m"):
            assert g[key] == round(g[key], 6)


@pytest.mark.timeout(120)
@pytest.mark.slow
def test_ctrl_c_stops_the_tour_prints_the_table_and_exits_130(tmp_path: Path) -> None:
    """SIGINT in the middle of a real-time tour: the tour ends at once (the daemon stops
    the wheels as on any stop), the table so far is printed, exit 130."""
    import signal
    import threading
    import time

    # a feedback timeout a starved machine can keep: a STALE_FEEDBACK would end the
    # goal before the signal (as in test_demo_realtime)
    cfg = write_config(tmp_path, edit={"control.feedback_timeout_s": 1.0})
    argv = ["demo", "-v", "--realtime", "--config", str(cfg), "--goal", "20,0,0"]
    p = subprocess.Popen(
        [sys.executable, "-m", "candrive", *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd="/",
    )
    err_lines: list[str] = []
    reader = threading.Thread(target=lambda: err_lines.extend(p.stderr or ()), daemon=True)
    reader.start()
    # wait on the tour's start (the daemon's "goal accepted" line), not on wall time: on a
    # loaded machine the start alone can take seconds
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not any("goal accepted" in ln for ln in err_lines):
        time.sleep(0.05)
    time.sleep(1.0)  # well into the 20 m goal (it takes over a minute)
    t0 = time.monotonic()
    p.send_signal(signal.SIGINT)
    out = p.stdout.read() if p.stdout else ""
    p.wait(timeout=60)
    reader.join(10)
    err = "".join(err_lines)
    assert p.returncode == 130, (out, err)
    assert time.monotonic() - t0 < 15  # not the 90 s goal timeout
    assert "skipped" in out and "interrupted" in out
    assert "Traceback" not in err and "not properly shut down" not in err


@pytest.mark.parametrize("width", [40, 80, 100, 200])
def test_the_live_line_fits_the_terminal(width: int) -> None:
    """It was 105 characters, rewritten with a carriage return: on an 80- or 100-column
    terminal each update wrapped into a new line."""
    from candrive.kinematics import Pose
    from candrive.sim.tour import live_line

    far = Pose(-1234.567, 8388.607, -3.14)
    line = live_line("ROTATE_TO_HEADING", far, far, (-1234.5, 8388.6, -3.14), width)
    assert len(line) == width - 1 and "\n" not in line
    assert line.startswith("ROTATE_TO_HEADING odo -1234.567, 8388.607"[: width - 1])
