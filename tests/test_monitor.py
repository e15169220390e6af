"""``candrive monitor``: the plain form in-process, and the curses view in a real 80×24
terminal (tmux ``send-keys`` / ``capture-pane``) against the daemon and the plant on the
virtual bus."""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from candrive.cli import main
from tests.bus_rig import background, rig_config
from tests.conftest import ROOT

CFG_FILE = ROOT / "config" / "diffdrive.yaml"


@pytest.mark.slow
def test_plain_prints_a_line_per_second_with_names_and_rates(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with background(rig_config(tmp_path)) as box:
        ch = box["daemon"].channel
        args = ["--config", str(CFG_FILE), "--interface", "virtual", "--channel", ch]
        rc = main(["monitor", *args, "--duration", "2.6"])
    assert rc == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 2
    last = lines[-1]
    # names, not bits (on a loaded machine the simulated drive may lag into STALE_FEEDBACK)
    assert re.match(
        r"(IDLE|FAULT) faults=(none|STALE_FEEDBACK) warnings=[A-Z_,a-z]+ x=0\.000 y=0\.000 "
        r"theta=0\.0deg v=0\.000 w=0\.000 goals=0 rejected=0 feedback=\d+Hz commands=\d+Hz"
        r"( stale=[a-z,]+)?$",  # a starved machine may go quiet for over half a second
        last,
    ), last
    rates = dict(f.split("=") for f in last.split() if f.startswith(("feedback=", "commands=")))
    assert 50 <= float(rates["feedback"].removesuffix("Hz")) <= 120  # 10 ms cycle
    assert 20 <= float(rates["commands"].removesuffix("Hz")) <= 60  # 50 Hz


@pytest.mark.slow
def test_plain_marks_stale_values_when_nothing_arrives(
    capsys: pytest.CaptureFixture[str],
) -> None:
    ch = f"candrive-test-{uuid.uuid4().hex[:8]}"  # nobody on it
    args = ["--config", str(CFG_FILE), "--interface", "virtual", "--channel", ch]
    assert main(["monitor", *args, "--plain", "--duration", "1.3"]) == 0
    line = capsys.readouterr().out.strip()
    assert line.startswith("? faults=? warnings=? x=— y=—")
    assert "stale=pose,status,feedback,command" in line


def _tmux() -> str:
    exe = shutil.which("tmux")
    if exe is None:
        if os.environ.get("CANDRIVE_REQUIRE_TMUX"):
            pytest.fail("tmux is required here (CANDRIVE_REQUIRE_TMUX=1; .ci/run installs it)")
        pytest.skip("tmux is not installed (apt-get install tmux); .ci/run installs it")
    return exe


class Pane:
    def __init__(self, tmux: str, socket: str) -> None:
        self.tmux, self.socket = tmux, socket

    def run(self, *args: str) -> str:
        return subprocess.run(
            [self.tmux, "-L", self.socket, *args], check=True, capture_output=True, text=True
        ).stdout

    def text(self) -> str:
        return self.run("capture-pane", "-p", "-t", "mon")

    def wait(self, needle: str, timeout: float = 15.0) -> str:
        end = time.monotonic() + timeout
        screen = ""
        while time.monotonic() < end:
            screen = self.text()
            if needle in screen:
                return screen
            time.sleep(0.1)
        raise AssertionError(f"{needle!r} not on the screen:\n{screen}")

    def keys(self, *keys: str) -> None:
        self.run("send-keys", "-t", "mon", *keys)


@pytest.mark.slow
def test_curses_view_in_a_real_80x24_terminal(tmp_path: Path) -> None:
    tmux = _tmux()
    pane = Pane(tmux, f"candrive-test-{uuid.uuid4().hex[:8]}")
    cmd = f"cd {ROOT} && {sys.executable} -m tests.monitor_rig {tmp_path}; sleep 30"
    pane.run("new-session", "-d", "-x", "80", "-y", "24", "-s", "mon", cmd)
    try:
        screen = pane.wait("Feedback")
        assert len(screen.splitlines()[0]) <= 80
        screen = pane.wait("State    IDLE")
        assert "Faults   none" in screen and "Pose     x" in screen
        pane.wait("Counters      left")
        # g: the goal prompt; the goal is sent and driven to arrival
        pane.keys("g")
        pane.wait("goal X,Y,THETA (degrees):")
        pane.keys("0.4,0,0", "Enter")
        pane.wait("sent goal 0.400, 0.000, 0.0°")
        pane.wait("Goals reached 1", timeout=30.0)
        assert "State    ARRIVED" in pane.text()
        # e: estop → FAULT with its name; x: clear → IDLE
        pane.keys("e")
        screen = pane.wait("Faults   ESTOP")
        assert "State    FAULT" in screen and "sent ESTOP" in screen
        pane.keys("x")
        pane.wait("State    IDLE")
        # c: cancel is sent (nothing to cancel: stays IDLE)
        pane.keys("c")
        pane.wait("sent CANCEL")
        pane.keys("q")
        end = time.monotonic() + 15
        result = tmp_path / "result.json"
        while not result.exists() and time.monotonic() < end:
            time.sleep(0.1)
        r = json.loads(result.read_text())
        assert r["rc"] == 0 and r["goals_reached"] == 1 and r["state"] == "IDLE"
        assert abs(r["pose"][0] - 0.4) <= 0.03  # arrived (a loaded machine lags the plant)
    finally:
        subprocess.run([tmux, "-L", pane.socket, "kill-server"], check=False, capture_output=True)


def test_articulated_view_shows_the_machine_command_hold_by_name_and_fault_names() -> None:
    import time as _time

    from candrive.commands.monitor import View
    from candrive.host.busclient import BusClient
    from candrive.robot import load_config

    cfg = load_config(ROOT / "config" / "articulated.yaml")
    with BusClient(cfg, interface="virtual", channel=f"t-{uuid.uuid4().hex[:8]}") as client:
        view = View(client)
        codec, peer = client.codec, client.peer
        now = _time.monotonic()
        zero = client.robot.drivetrain().zero()  # speed 0, the joint HOLD
        assert zero is not None
        frames = [
            *codec.encode_pose(12.5, -3.25, math.pi / 2),
            *codec.encode_status(6, 0b1100, 0b10, 7, 3),  # FAULT, ESTOP|TIMEOUT, GLITCH
            *codec.pack(zero),
            *peer.encode({"speed": 1.5, "joint_angle": 0.1}),
        ]
        for f in frames:
            view.tel.feed(f.arbitration_id, f.data, now)
        screen = view.lines(now + 0.01)
    assert all(len(line) <= 80 for line in screen) and len(screen) <= 24
    text = "\n".join(screen)
    assert "State    FAULT" in text and "Faults   ESTOP,TIMEOUT" in text
    assert "Warnings GLITCH" in text and "Goals reached 7" in text and "Rejected frames 3" in text
    assert "x    12.500 m  y    -3.250 m  θ   90.00°" in text
    assert "joint HOLD rad" in text and "Measured      speed  1.500 m/s  joint  0.1000 rad" in text
    (vel,) = [line for line in screen if line.startswith("Velocity")]
    assert vel.endswith("age never")  # no VELOCITY frame seen


def test_goal_prompt_refuses_what_the_frame_cannot_carry_and_speaks_degrees() -> None:
    from candrive.commands.monitor import View
    from candrive.host.busclient import BusClient
    from candrive.robot import load_config

    cfg = load_config(CFG_FILE)
    ch = f"t-{uuid.uuid4().hex[:8]}"
    with (
        BusClient(cfg, interface="virtual", channel=ch) as client,
        BusClient(cfg, interface="virtual", channel=ch) as listener,
    ):
        view = View(client)
        view.send_goal("1e6,0,0")  # would go out clamped, as x = 8388.607 m
        assert "X = 1e+06 m is outside what GOAL_POSE.X can carry" in view.message
        view.send_goal("1,2")  # the prompt takes degrees, and says so
        assert "X,Y,THETA in metres and degrees" in view.message
        assert "radians" not in view.message
        assert listener.recv(0.05) is None  # nothing was sent
        view.send_goal("1,2,90")
        assert view.message == "sent goal 1.000, 2.000, 90.0°"
        assert listener.recv(1.0) is not None


@pytest.mark.slow
def test_goal_wait_shows_its_progress_on_a_terminal(tmp_path: Path) -> None:
    tmux = _tmux()
    pane = Pane(tmux, f"candrive-test-{uuid.uuid4().hex[:8]}")
    cmd = (
        f"cd {ROOT} && {sys.executable} -m tests.monitor_rig {tmp_path} goal 1.2,0,0 --wait; "
        "sleep 30"
    )
    pane.run("new-session", "-d", "-x", "80", "-y", "24", "-s", "mon", cmd)
    try:
        screen = pane.wait("m to the goal", timeout=20.0)
        assert "DRIVE" in screen or "ROTATE_TO" in screen  # the state, live
        screen = pane.wait("arrived in", timeout=30.0)
        end = time.monotonic() + 15
        result = tmp_path / "result.json"
        while not result.exists() and time.monotonic() < end:
            time.sleep(0.1)
        assert json.loads(result.read_text())["rc"] == 0
    finally:
        subprocess.run([tmux, "-L", pane.socket, "kill-server"], check=False, capture_output=True)


def test_the_j1939_node_lines_follow_the_claim_and_show_the_dm1() -> None:
    """The shipped wheel loader: our NAME claims 0x82 (a move), POSE comes from there,
    and the transmission's DM1 over BAM shows its lamps and codes, in both forms."""
    import can

    from candrive.commands.monitor import View
    from candrive.host.busclient import BusClient
    from candrive.robot import load_config

    cfg = load_config(ROOT / "config" / "wheel-loader-j1939.yaml")
    name = cfg.can.j1939.name
    assert name is not None
    ch = f"candrive-test-{uuid.uuid4().hex[:8]}"
    other = can.Bus(interface="virtual", channel=ch, ignore_config=True)
    with BusClient(cfg, interface="virtual", channel=ch) as client:
        view = View(client)
        assert view.j1939_lines(0.0) == [
            f"J1939    address no claim seen yet  NAME 0x{name.value:016X}",
            "DM1      TCU (0x03): none seen",
        ]
        pose = client.codec.encode_pose(1.5, 0.0, 0.0)[0]  # as from 0x80
        frames = [
            (0x18EEFF82, name.value.to_bytes(8, "little")),
            (pose.arbitration_id & ~0xFF | 0x82, pose.data),
            (0x1CECFF03, bytes.fromhex("200A0002FFCAFE00")),
            (0x1CEBFF03, bytes.fromhex("0110FF7F000302B1")),
            (0x1CEBFF03, bytes.fromhex("02000001FFFFFFFF")),
        ]
        for ident, data in frames:
            other.send(can.Message(arbitration_id=ident, data=data, is_extended_id=True))
        end = time.monotonic() + 5
        while view.tel.get("pose_x") is None and time.monotonic() < end:
            view.poll()
            time.sleep(0.01)
        other.shutdown()
        now = time.monotonic()
        lines = view.j1939_lines(now)
        assert lines[0].startswith("J1939    address 0x82 claimed")
        assert lines[1].startswith("DM1      TCU (0x03): red; SPN 127 FMI 3, SPN 177 FMI 0  (")
        assert view.tel.get("pose_x") == pytest.approx(1.5)
        assert all(len(ln) < 80 for ln in view.lines(now))
        assert view.line(now).endswith(" address=0x82 dm1=TCU(0x03):red:127/3,177/0")


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_ends_the_monitor_at_once(sig: signal.Signals) -> None:
    """SIGINT (Ctrl-C) or SIGTERM ends `monitor --plain` within a second, exit 0: the
    loop sees the signal at its next turn, never an exception in the middle of a read
    nor a lock the handler waits on (tests/test_signals.py fires it at every line)."""
    p = subprocess.Popen(
        [sys.executable, "-m", "candrive", "monitor", "--plain", "--config",
         str(ROOT / "config" / "diffdrive.yaml"), "--interface", "virtual",
         "--channel", f"mon-signal-{sig.value}"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, cwd=ROOT,
    )  # fmt: skip
    assert p.stdout is not None
    first = p.stdout.readline()  # running: its first line
    assert b"faults=" in first, first
    p.send_signal(sig)
    t0 = time.monotonic()
    out, _ = p.communicate(timeout=30)
    assert p.returncode == 0, out
    assert time.monotonic() - t0 < 5.0
