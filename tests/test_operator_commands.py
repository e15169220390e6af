"""``candrive goal``, ``control`` and ``set-pose`` against the real daemon and the plant
on the virtual bus (the daemon in a background thread, the command in the foreground)."""

from __future__ import annotations

import math
import re
import time
from pathlib import Path

import pytest

from candrive.cli import main
from candrive.control.supervisor import Fault, State
from tests.bus_rig import background, rig_config
from tests.conftest import ROOT

CFG_FILE = ROOT / "config" / "diffdrive.yaml"


def cli(*args: str, channel: str) -> int:
    """The subcommand with the bus options first, so that ``--`` can end the options."""
    opts = ["--config", str(CFG_FILE), "--interface", "virtual", "--channel", channel]
    return main([args[0], *opts, *args[1:]])


def wait_until(pred, timeout: float = 10.0) -> bool:  # type: ignore[no-untyped-def]
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.01)
    return bool(pred())


@pytest.mark.slow
def test_goal_wait_arrives_then_estop_faults_and_clear_recovers(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with background(rig_config(tmp_path)) as box:
        ch = box["daemon"].channel
        core = box["daemon"].core
        assert wait_until(lambda: core.has_feedback)
        assert cli("goal", "0.3,0.2,90", "--deg", "--wait", "--timeout", "30", channel=ch) == 0
        out = capsys.readouterr().out
        m = re.search(r"arrived in [\d.]+ s \(pose [-\d.]+, [-\d.]+, [-\d.]+ rad; ([\d.]+) m", out)
        assert m, out
        assert float(m.group(1)) <= 0.02  # the POSE seen with the ARRIVED status
        # (and the robot still there; a loaded machine lets the in-process plant coast)
        p = core.pose
        assert math.hypot(p.x - 0.3, p.y - 0.2) <= 0.05
        assert abs(math.remainder(p.theta - math.pi / 2, math.tau)) <= 0.05
        # the same goal again: ignored by the daemon, and we are there
        assert cli("goal", "0.3,0.2,90", "--deg", "--wait", "--timeout", "5", channel=ch) == 0
        assert "already reached" in capsys.readouterr().out
        # estop while a goal drives: --wait reports the fault by name, exit 1
        assert cli("goal", "--", "-1,0.2,0", channel=ch) == 0
        assert wait_until(lambda: core.state is not State.ARRIVED)
        assert cli("control", "estop", channel=ch) == 0
        assert wait_until(lambda: core.state is State.FAULT)
        assert core.faults & Fault.ESTOP
        assert cli("goal", "0,0,0", "--wait", "--timeout", "5", channel=ch) == 1
        assert "fault: ESTOP" in capsys.readouterr().out
        assert cli("control", "clear", channel=ch) == 0
        assert wait_until(lambda: core.state is State.IDLE)


@pytest.mark.slow
def test_set_pose_and_reset_pose_and_timeout(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with background(rig_config(tmp_path)) as box:
        ch = box["daemon"].channel
        core = box["daemon"].core
        assert wait_until(lambda: core.has_feedback)
        # --deg may also follow the pose after -- (everything there is an argument)
        assert cli("set-pose", "--", "-2.5,1.25,-45", "--deg", channel=ch) == 0
        assert wait_until(lambda: abs(core.pose.x + 2.5) < 1e-3)
        assert core.pose.y == pytest.approx(1.25, abs=1e-3)
        assert core.pose.theta == pytest.approx(-math.pi / 4, abs=1e-3)
        assert cli("control", "reset-pose", channel=ch) == 0
        assert wait_until(lambda: abs(core.pose.x) < 1e-3 and abs(core.pose.y) < 1e-3)
        capsys.readouterr()
        assert cli("goal", "5,0,0", "--wait", "--timeout", "0.6", channel=ch) == 1
        assert "timeout" in capsys.readouterr().out
        assert cli("control", "cancel", channel=ch) == 0
        assert wait_until(lambda: core.state is State.IDLE)


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["goal", "1,2"], "expected X,Y,THETA in metres and radians"),
        (["goal", "1,x,0"], "expected X,Y,THETA"),
        (["goal", "1,2,nan"], "expected finite numbers"),
        (["goal", "1,2,90"], "THETA 90 rad is outside [-π, π]; for 90° give --deg"),
        (["goal", "1,2,0", "--timeout", "3"], "--timeout needs --wait"),
        (["goal", "1,2,0", "--wait", "--timeout", "-1"], "--timeout must be > 0"),
        (["control", "stop"], "invalid choice"),
        (["set-pose", "1,2"], "expected X,Y,THETA"),
        (["monitor", "--duration", "0"], "--duration must be > 0"),
        # beyond the signals' range: would be clamped and sent as another pose
        (["goal", "1e6,0,0"], "X = 1e+06 m is outside what GOAL_POSE.X can carry"),
        (["goal", "0,8388.7,0"], "[-8388.608, 8388.607] m"),
        (["set-pose", "0,9000,0"], "Y = 9000 m is outside what SET_POSE.Y can carry"),
        (["goal", "1,0,0", "--interface", "nosuch"], "not a python-can interface: 'nosuch'"),
        (["goal", "1,0,0", "--channel", ""], "--channel: must name a channel"),
        (["goal", "-1,2,0"], "a pose that starts with '-' goes after --: candrive goal -- -1,2,0"),
        (["set-pose", "-1,2,0"], "goes after --: candrive set-pose -- -1,2,0"),
    ],
)
def test_bad_usage_is_one_line_and_exit_2(
    argv: list[str], needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    try:  # argparse's own errors exit; ours return
        rc = main([*argv, "--config", str(CFG_FILE), "--interface", "virtual", "--channel", "x"])
    except SystemExit as e:
        rc = e.code  # type: ignore[assignment]
    assert rc == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1


def test_pose_help_names_only_what_exists(capsys: pytest.CaptureFixture[str]) -> None:
    for cmd in ("goal", "set-pose"):
        with pytest.raises(SystemExit):
            main([cmd, "--help"])
        out = " ".join(capsys.readouterr().out.split())  # as wrapped at any width
        assert "--pose" not in out and f"candrive {cmd} -- -1,2,0" in out


def test_stop_choice_exit_code(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main(["control", "stop", "--config", str(CFG_FILE)])
    assert e.value.code == 2


def test_bad_config_is_78_and_missing_bus_is_1(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("robot: {kind: tank}\n")
    for argv in (["goal", "1,2,0"], ["control", "cancel"], ["set-pose", "0,0,0"], ["monitor"]):
        assert main([*argv, "--config", str(bad)]) == 78
        err = capsys.readouterr().err
        assert "robot.kind" in err and len(err.strip().splitlines()) == 1
    # a bus that cannot be opened: 1, in words (AF_CAN, a missing interface), no errno
    rc = main(["control", "cancel", "--config", str(CFG_FILE), "--channel", "nosuchcan"])
    assert rc == 1
    err = capsys.readouterr().err
    assert "unavailable" in err and "[Errno" not in err, err


@pytest.mark.slow
def test_goal_wait_counts_a_drive_status_that_came_in_time_however_late_it_reads(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """A `goal --wait` process starved past its wait for the first DRIVE_STATUS (what a
    loaded computer does; made deterministic: it stalls 0.5 s after opening the bus,
    and its wait ended 0.2 s before it reads) still finds the statuses its socket
    received in time, instead of saying the daemon is not running."""
    import candrive.commands.goal as goal_cmd
    from candrive.host import busclient

    with background(rig_config(tmp_path)) as box:
        ch = box["daemon"].channel
        core = box["daemon"].core
        assert wait_until(lambda: core.has_feedback)
        real = busclient.Telemetry

        def starved(*args: object) -> busclient.Telemetry:
            time.sleep(0.5)
            return real(*args)  # type: ignore[arg-type]

        monkeypatch.setattr(busclient, "Telemetry", starved)
        monkeypatch.setattr(goal_cmd, "STATUS_WAIT_S", -0.2)
        assert cli("goal", "0.2,0,0", "--wait", "--timeout", "30", channel=ch) == 0
        out, err = capsys.readouterr()
        assert "is the daemon running?" not in err and "arrived in" in out, (out, err)


@pytest.mark.slow
def test_goal_wait_without_a_daemon_says_so_on_stderr(
    capsys: pytest.CaptureFixture[str],
) -> None:
    import uuid

    assert cli("goal", "1,0,0", "--wait", channel=f"t-{uuid.uuid4().hex[:8]}") == 1
    out, err = capsys.readouterr()
    assert "is the daemon running?" in err and out == ""
