"""The robot computer: candrive installed as docs/installing.md says and run by systemd (PID 1), on
can0, a real SJA1000 driver (QEMU kvaser_pci); the robot's drive (``candrive sim``) and
the host (``cansend``) are on can1, the other controller on the same virtual CAN bus.

Run through ``tests/systemd_vm/run.sh`` (CI: ``.ci/run``).  The tests share one machine
and run in file order; every bound is a wait on a condition, generous for the emulated
guest (Python runs 15-20x slower there than on the host).
"""

from __future__ import annotations

import itertools
import json
import math
import os
import re
import signal
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.conftest import ROOT
from tests.systemd_vm.conftest import require_systemd_vm
from tests.vcan.tools import (
    CLEAR_FAULT,
    CMD_ID,
    CONTROL_ID,
    FAULT_BUS_ERROR,
    FEEDBACK_ID,
    POSE_ID,
    STATE_ARRIVED,
    STATE_FAULT,
    STATUS_ID,
    Frame,
    Monitor,
    Proc,
    decode,
    encode,
    is_zero_command,
)

# the first test installs (minutes under TCG); each later one waits on the machine
pytestmark = [pytest.mark.systemd_vm, pytest.mark.timeout(1800)]

UNIT = "candrive"
CONFIG = Path("/etc/candrive/robot.yaml")
INSTALLED = Path("/opt/candrive")
CANDRIVE = INSTALLED / ".venv" / "bin" / "candrive"
STATE_DIR = Path("/var/lib/private/candrive")  # where DynamicUser's StateDirectory lands
HOST = "can1"  # the drive and the host live here
WARN_SEND_DROPPED = 1 << 2
START_TIMEOUT_S = 180.0  # a unit start: a cold Python under TCG, ExecStopPost before it
DRIVE_TIMEOUT_S = 120.0
WATCHDOG_S = 2.0  # the unit's WatchdogSec


# ---------------------------------------------------------------- helpers


def sh(*args: str, check: bool = True, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    r = subprocess.run(args, capture_output=True, text=True, timeout=timeout)
    if check and r.returncode != 0:
        raise AssertionError(f"{args} exited {r.returncode}:\n{r.stdout}\n{r.stderr}")
    return r


def show(*props: str) -> dict[str, str]:
    out = sh("systemctl", "show", "-p", ",".join(props), UNIT).stdout
    return dict(line.split("=", 1) for line in out.splitlines() if "=" in line)


def wait_for(
    what: str, pred: Callable[[], bool], timeout: float, why: Callable[[], str] = str
) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}: {why()}")


def journal(since_us: int = 0, unit: str = UNIT) -> list[dict[str, Any]]:
    out = sh("journalctl", "-u", unit, "-o", "json", "--no-pager", "-b").stdout
    entries = [json.loads(line) for line in out.splitlines() if line.strip()]
    return [e for e in entries if int(e["__REALTIME_TIMESTAMP"]) >= since_us]


def messages(entries: list[dict[str, Any]]) -> list[str]:
    return [e["MESSAGE"] for e in entries if isinstance(e.get("MESSAGE"), str)]


def unit_log(n: int = 40) -> str:
    """The unit's last journal lines, for failure messages."""
    return sh("journalctl", "-u", UNIT, "--no-pager", "-b", "-n", str(n), check=False).stdout


def now_us() -> int:
    return time.time_ns() // 1000


def wait_running(n_restarts: int | None = None, timeout: float = START_TIMEOUT_S) -> dict[str, str]:
    """Until the unit is active/running (after restart number ``n_restarts``)."""
    props = ("ActiveState", "SubState", "StatusText", "NRestarts", "MainPID", "Result")
    got: dict[str, str] = {}

    def pred() -> bool:
        got.update(show(*props))
        ok = got["ActiveState"] == "active" and got["SubState"] == "running"
        return ok and (n_restarts is None or int(got["NRestarts"]) >= n_restarts)

    wait_for(f"{UNIT} active/running", pred, timeout, lambda: f"{got}\n{unit_log()}")
    return got


def start_clean() -> dict[str, str]:
    """Start the unit from a clean slate (start-limit and failure state cleared)."""
    sh("systemctl", "reset-failed", UNIT, check=False)
    sh("systemctl", "start", UNIT, timeout=START_TIMEOUT_S)
    return wait_running()


def cansend(frame: str) -> None:
    sh("cansend", HOST, frame)


MOVING = (1, 2, 3)  # ROTATE_TO_TARGET, DRIVE, ROTATE_TO_HEADING
RESEND_S = 2.0


def resend_until(
    what: str, send: Callable[[], None], pred: Callable[[], bool], timeout: float
) -> None:
    """Send an event frame, and again every RESEND_S until ``pred``, as a host does: a
    starved guest's SJA1000 overruns its receive FIFO and loses frames (the daemon
    ignores a resent identical goal, so resending is safe)."""
    deadline = time.monotonic() + timeout
    while True:
        send()
        try:
            wait_for(what, pred, min(RESEND_S, max(0.1, deadline - time.monotonic())))
            return
        except AssertionError:
            if time.monotonic() >= deadline:
                raise


def goal_frame(x: float, y: float, theta: float) -> None:
    cansend(encode("GOAL_POSE", X=x, Y=y, Theta=theta))


def control_frame(command: int) -> None:
    cansend(f"{CONTROL_ID:03X}#{command:02X}")


def goal(mon: Monitor, x: float, y: float, theta: float) -> None:
    """GOAL_POSE, resent until the daemon has taken it (a moving state, or one more goal
    reached)."""
    t = time.time()
    last = mon.status()
    reached = last["GoalsReached"] if last else 0

    def taken() -> bool:
        return any(
            (d := decode(f))["State"] in MOVING or d["GoalsReached"] > reached
            for f in mon.of(STATUS_ID, t)
        )

    resend_until("the goal taken", lambda: goal_frame(x, y, theta), taken, 60)


def control(mon: Monitor, command: int, states: tuple[int, ...]) -> None:
    """DRIVE_CONTROL, resent until DRIVE_STATUS shows one of ``states``."""
    t = time.time()
    resend_until(
        f"State in {states} after command {command}",
        lambda: control_frame(command),
        lambda: any(decode(f)["State"] in states for f in mon.of(STATUS_ID, t)),
        60,
    )


def wait_driving(mon: Monitor, since: float, seconds: float) -> None:
    def pred() -> bool:
        moving = [f for f in mon.of(CMD_ID, since) if not is_zero_command(f.data)]
        return bool(moving) and moving[-1].t - moving[0].t >= seconds

    wait_for("a drive", pred, DRIVE_TIMEOUT_S, lambda: str(mon.status()))


def pose_before(mon: Monitor, t: float) -> dict[str, Any]:
    poses = [f for f in mon.of(POSE_ID) if f.t < t]
    assert poses, "no POSE before"
    return decode(poses[-1])


def commands(mon: Monitor, since: float) -> list[Frame]:
    return mon.of(CMD_ID, since)


def bitrate_of(network_file: Path) -> int:
    """``BitRate=`` of a .network file in bit/s (systemd's K/M suffixes are 1000s)."""
    m = re.search(r"^BitRate=(\d+)([KMG]?)\s*$", network_file.read_text(), flags=re.M)
    assert m, f"no BitRate= in {network_file}"
    return int(m.group(1)) * {"": 1, "K": 1000, "M": 1000**2, "G": 1000**3}[m.group(2)]


BITRATE = bitrate_of(ROOT / "systemd" / "80-can0.network")


def link_details(dev: str) -> str:
    return sh("ip", "-details", "-statistics", "link", "show", dev).stdout


# ---------------------------------------------------------------- the machine


@pytest.fixture(scope="module")
def installed() -> subprocess.CompletedProcess[str]:
    """docs/installing.md's commands, run once by tests/systemd_vm/install.sh."""
    require_systemd_vm()  # a module fixture runs before the autouse check
    if CANDRIVE.exists():
        pytest.fail("/opt/candrive exists already: the tier needs a fresh machine")
    r = subprocess.run(
        ["bash", str(ROOT / "tests" / "systemd_vm" / "install.sh"), str(ROOT)],
        capture_output=True,
        text=True,
        timeout=1800,
    )
    print(r.stdout[-3000:], r.stderr[-3000:])
    return r


@pytest.fixture(scope="module")
def robot(installed: subprocess.CompletedProcess[str]) -> Iterator[Monitor]:
    """The installed daemon with the feedback timeout raised for the emulated guest, can1
    up, the plant (``candrive sim``) on can1, and a monitor of can1."""
    assert installed.returncode == 0, installed.stderr[-3000:]
    text = CONFIG.read_text()
    # The emulated guest can stall a process for longer than the default 0.2 s: a stale
    # feedback fault there says nothing (the vcan tier does the same).
    tuned = re.sub(r"^  # feedback_timeout_s:.*$", "  feedback_timeout_s: 1.0", text, flags=re.M)
    assert tuned != text
    CONFIG.write_text(tuned)
    sh("ip", "link", "set", HOST, "type", "can", "bitrate", str(BITRATE))
    sh("ip", "link", "set", HOST, "up")
    sh("systemctl", "restart", UNIT, timeout=START_TIMEOUT_S)
    wait_running()
    tmp = Path("/tmp/candrive-systemd-vm")
    tmp.mkdir(exist_ok=True)
    with Monitor(channel=HOST) as mon:
        sim = Proc("sim", [str(CANDRIVE), "sim", "--config", str(CONFIG), "--channel", HOST], tmp)
        try:
            wait_for("feedback", lambda: len(mon.of(FEEDBACK_ID)) > 20, START_TIMEOUT_S)
            wait_for("POSE", lambda: len(mon.of(POSE_ID)) > 5, START_TIMEOUT_S)
            yield mon
        finally:
            sim.stop()


def fresh_start(mon: Monitor) -> None:
    """Back to IDLE with feedback (a test may leave a fault or a goal behind)."""
    if show("ActiveState")["ActiveState"] != "active":
        start_clean()
    control(mon, 1, (0, STATE_ARRIVED, STATE_FAULT))  # CANCEL
    control(mon, CLEAR_FAULT, (0, STATE_ARRIVED))


# ---------------------------------------------------------------- 1-3: install, can0, READY


def test_1_install_as_readme_says(installed: subprocess.CompletedProcess[str]) -> None:
    assert installed.returncode == 0, installed.stdout[-3000:] + installed.stderr[-3000:]
    assert (INSTALLED / ".venv" / "bin" / "python3").resolve().is_relative_to("/usr")
    assert (
        Path("/etc/systemd/network/80-can0.network").read_bytes()
        == (ROOT / "systemd" / "80-can0.network").read_bytes()
    )
    # the unit runs as shipped, every directive in place
    assert (
        Path("/etc/systemd/system/candrive.service").read_bytes()
        == (ROOT / "systemd" / "candrive.service").read_bytes()
    )
    for unit in ("systemd-networkd", UNIT):
        assert sh("systemctl", "is-enabled", unit).stdout.strip() == "enabled"
    assert "OK" in installed.stdout  # candrive check


def test_2_networkd_brings_can0_up_at_the_network_files_bitrate(installed: Any) -> None:
    wait_for(
        "networkd: can0 configured",
        lambda: "configured" in sh("networkctl", "list", "--no-pager", "can0").stdout,
        60,
        lambda: sh("networkctl", "list", "--no-pager").stdout,
    )
    details = link_details("can0")
    assert f"bitrate {BITRATE} " in details, details
    assert "state UP" in details and "ERROR-ACTIVE" in details, details
    assert "restart-ms 100" in details, details  # RestartSec=100ms: bus-off auto-restart
    assert "sja1000" in details  # the real controller driver, not vcan
    print(details)


def test_3_ready_and_status_reach_systemd(robot: Monitor) -> None:
    got = wait_running()
    assert "bus socketcan/can0 open" in got["StatusText"], got
    assert re.match(r"(IDLE|ARRIVED) faults=0 ", got["StatusText"]), got
    # the journal has the daemon's start-up line at priority 6 (info) and no traceback;
    # the "<6>" prefix was read by journald, not left in the text
    entries = journal()
    starts = [e for e in entries if "candrive.shell.daemon: running" in str(e.get("MESSAGE"))]
    assert starts, messages(entries)[-20:]
    assert {e["PRIORITY"] for e in starts} == {"6"}, starts
    assert not any(m.startswith("<") for m in messages(entries)), messages(entries)
    assert not any("Traceback" in m for m in messages(entries))
    print(got, starts[0]["MESSAGE"])


# ---------------------------------------------------------------- 4-8: drive, stop, failures


def test_4_a_drive_with_the_plant_on_can1(robot: Monitor) -> None:
    mon = robot
    fresh_start(mon)
    here = decode(mon.of(POSE_ID)[-1])
    gx, gy = round(here["X"] + 0.6, 3), round(here["Y"] + 0.3, 3)
    t = time.time()
    goal(mon, gx, gy, 0.0)
    status = mon.wait_state(STATE_ARRIVED, DRIVE_TIMEOUT_S, since=t)
    arrived_at = next(f.t for f in mon.of(STATUS_ID, t) if decode(f)["State"] == STATE_ARRIVED)
    pose = pose_before(mon, arrived_at)
    assert status["Faults"] == 0
    # within the tolerances (0.01 m, 0.01 rad) and the POSE signals' resolution
    trace = [(round(f.t - t, 3), decode(f)["State"]) for f in mon.of(STATUS_ID, t)]
    poses = [(round(f.t - t, 3), decode(f)) for f in mon.of(POSE_ID, arrived_at - 1.0)][:60]
    err = math.hypot(pose["X"] - gx, pose["Y"] - gy)
    assert err <= 0.01 + 0.0015, (pose, gx, gy, here, trace, poses)
    assert abs(pose["Theta"]) <= 0.01 + 0.0001, pose
    print(f"arrived {err:.4f} m from the goal")


def test_5_systemctl_stop_sends_zero_and_exits_0(robot: Monitor) -> None:
    mon = robot
    fresh_start(mon)
    here = decode(mon.of(POSE_ID)[-1])
    t = time.time()
    goal(mon, round(here["X"] + 3.0, 3), round(here["Y"], 3), 0.0)
    wait_driving(mon, t, 1.0)
    stop_at = time.time()
    sh("systemctl", "stop", UNIT, timeout=START_TIMEOUT_S)
    time.sleep(0.5)
    got = show("ExecMainStatus", "ExecMainCode", "ActiveState", "Result")
    after = [is_zero_command(f.data) for f in commands(mon, stop_at)]
    try:
        assert got["ActiveState"] == "inactive" and got["Result"] == "success", (got, unit_log())
        assert got["ExecMainStatus"] == "0" and got["ExecMainCode"] == "1", got  # exited, 0
        # The drive itself commands zero now and then (between phases), and SIGTERM
        # reaches the daemon a while after `systemctl stop` began: the stop's zeros are
        # the trailing run.  From its "stop requested" line on, the daemon sends only
        # zeros; that line names the last non-zero command it handed to the kernel.  A
        # non-zero command seen after the line (by journald's stamp) can only be one
        # already in the kernel's queue then: that one or one formed before it, which
        # the alive counter (byte 4, one step per tick) tells, whatever the timing.
        req = [e for e in journal(int(stop_at * 1e6)) if "stop requested" in str(e.get("MESSAGE"))]
        assert req, unit_log()
        req_at = int(req[0]["__REALTIME_TIMESTAMP"]) / 1e6
        said = re.search(r"last non-zero command sent was 200#([0-9a-f]{16})", req[0]["MESSAGE"])
        assert said, req[0]["MESSAGE"]
        last_alive = bytes.fromhex(said.group(1))[4]
        queued = re.search(r"up to (\d+) frames before it", req[0]["MESSAGE"])
        bound = int(queued.group(1)) if queued else 0  # can1: txqueuelen 10 (+ 1 in the chip)
        cmds = commands(mon, stop_at)
        late = [f for f in cmds if f.t >= req_at and not is_zero_command(f.data)]
        assert all((last_alive - f.data[4]) % 256 <= bound for f in late), (req[0], late)
        print(f"{len(late)} non-zero commands seen after the stop line (kernel queue ≤ {bound})")
        trailing = len(after) - next(
            (i + 1 for i in range(len(after) - 1, -1, -1) if not after[i]), 0
        )
        assert trailing >= 3, after
        print(f"{trailing} zero commands end the stop; {got}")
    finally:
        start_clean()


def _restarted(
    mon: Monitor, before: dict[str, str], cause_at: float, done_at: float
) -> tuple[Frame, Frame]:
    """After the unit died at about ``cause_at``: wait for the restart; return the old
    daemon's last POSE and the restarted daemon's first, the two sides of the longest
    silence in POSE around then (ExecStopPost, RestartSec=1s and a Python start lie in
    it: seconds, where the daemon publishes every 20 ms)."""
    wait_running(int(before["NRestarts"]) + 1)
    wait_for("POSE from the restarted daemon", lambda: bool(mon.of(POSE_ID, cause_at + 1.0)), 60)
    poses = mon.of(POSE_ID, cause_at - 1.0)
    old, new = max(itertools.pairwise(poses), key=lambda ab: ab[1].t - ab[0].t)
    # the old daemon was dead (or frozen) once the kill returned at ``done_at``
    assert old.t <= done_at + 0.1 and new.t - old.t >= 1.0, (old, new, cause_at, done_at)
    return old, new


def test_6_sigkill_execstoppost_zeroes_and_the_restart_restores_the_pose(robot: Monitor) -> None:
    mon = robot
    fresh_start(mon)
    here = decode(mon.of(POSE_ID)[-1])
    t = time.time()
    goal(mon, round(here["X"] + 4.0, 3), round(here["Y"], 3), 0.0)
    wait_driving(mon, t, 2.0)
    before = show("NRestarts", "MainPID")
    kill_at = time.time()
    sh("systemctl", "kill", "-s", "KILL", UNIT)
    old, new = _restarted(mon, before, kill_at, time.time())
    assert show("MainPID")["MainPID"] != before["MainPID"]
    # ExecStopPost's zero in the silence, and from the kill on only zero commands (the
    # restarted daemon is IDLE; 0.1 s: the old daemon's last tick may end after its POSE)
    cmds = commands(mon, old.t + 0.1)
    assert [f for f in cmds if f.t < new.t], f"no zero command from ExecStopPost\n{unit_log(80)}"
    assert all(is_zero_command(f.data) for f in cmds), cmds[:5]
    # the pose was restored from the state directory
    saved = json.loads((STATE_DIR / "pose.json").read_text())
    assert Path("/var/lib/candrive").resolve() == STATE_DIR
    assert saved, saved
    published, restored = decode(old), decode(new)
    # the contract's bound: max_wheel_speed_mps x (state.interval_s + 0.5 s) = 1.0 x 1.5 m
    err = math.hypot(restored["X"] - published["X"], restored["Y"] - published["Y"])
    assert err <= 1.0 * (1.0 + 0.5), (restored, published)
    print(f"restored {err:.3f} m from the last published pose; silence {new.t - old.t:.1f} s")
    log = messages(journal(int(kill_at * 1e6)))
    # the start-up line says where the pose came from
    assert any("restored from /var/lib/candrive/pose.json" in m for m in log), log


def test_7_a_frozen_daemon_is_killed_by_the_watchdog_zeroed_and_restarted(
    robot: Monitor,
) -> None:
    mon = robot
    fresh_start(mon)
    here = decode(mon.of(POSE_ID)[-1])
    t = time.time()
    goal(mon, round(here["X"] + 4.0, 3), round(here["Y"], 3), 0.0)
    wait_driving(mon, t, 1.0)
    before = show("NRestarts", "MainPID")
    stop_at = time.time()
    os.kill(int(before["MainPID"]), signal.SIGSTOP)
    old, new = _restarted(mon, before, stop_at, time.time())
    entries = journal(int(stop_at * 1e6))
    timeout = [e for e in entries if "Watchdog timeout" in str(e.get("MESSAGE"))]
    assert timeout, unit_log(80)
    # the daemon pets the watchdog every WatchdogSec/2, so the timeout comes between
    # WatchdogSec/2 and WatchdogSec after the freeze (plus the guest's latency)
    waited = int(timeout[0]["__REALTIME_TIMESTAMP"]) / 1e6 - stop_at
    assert WATCHDOG_S / 2 - 0.1 <= waited <= WATCHDOG_S + 10.0, waited
    print(f"watchdog timeout {waited:.2f} s after SIGSTOP; silence {new.t - old.t:.1f} s")
    assert any("Failed with result 'watchdog'" in m for m in messages(entries)), unit_log(80)
    # frozen, it sent nothing; then ExecStopPost's zero, then the new daemon's
    cmds = commands(mon, old.t + 0.1)
    assert [f for f in cmds if f.t < new.t], f"no zero from ExecStopPost\n{unit_log(80)}"
    assert all(is_zero_command(f.data) for f in cmds), cmds[:5]


def test_8_a_bad_config_exits_78_and_is_not_restarted(robot: Monitor) -> None:
    good = CONFIG.read_text()
    bad = good.replace("  wheel_separation_m:", "  wheel_separaton_m:")
    assert bad != good
    t = now_us()
    CONFIG.write_text(bad)
    try:
        r = sh("systemctl", "restart", UNIT, check=False, timeout=START_TIMEOUT_S)
        assert r.returncode != 0
        wait_for("failed", lambda: show("ActiveState")["ActiveState"] == "failed", 60)
        got = show("ExecMainStatus", "Result", "NRestarts", "ActiveState")
        assert got["ExecMainStatus"] == "78" and got["Result"] == "exit-code", got
        # RestartPreventExitStatus=78: still failed several RestartSec later, no restart
        time.sleep(3.0)
        assert show("ActiveState", "NRestarts") == {
            "ActiveState": "failed",
            "NRestarts": got["NRestarts"],
        }
        lines = [m for m in messages(journal(t)) if m.startswith("candrive: ")]
        assert lines and all(
            m.startswith(f"candrive: {CONFIG}: robot.wheel_separaton_m: ") for m in lines
        ), lines
        assert not any("Traceback" in m for m in messages(journal(t)))
        print(got, lines)
    finally:
        CONFIG.write_text(good)
        start_clean()


# ---------------------------------------------------------------- 9: the hardening


SANDBOX_SKIP = {  # [Service] settings of the unit that are not about the sandbox
    "Type", "NotifyAccess", "ExecStart", "ExecStopPost", "WatchdogSec", "Restart",
    "RestartSec", "RestartPreventExitStatus", "TimeoutStopSec", "KillSignal", "Environment",
}  # fmt: skip

PROBE = r"""
import ctypes, errno, json, mmap, os, socket, sys
out = {}
for d in sys.argv[1:]:
    d = os.path.expandvars(d)
    try:
        p = os.path.join(d, "candrive-write-probe")
        with open(p, "w") as f:
            f.write("x")
        os.unlink(p)
        out[d] = "written"
    except OSError as e:
        out[d] = type(e).__name__
# the daemon's raw-socket path under the sandbox: AF_CAN, and libc's recvmmsg through
# ctypes (MemoryDenyWriteExecute forbids writable+executable memory, not a ctypes call)
from candrive.shell.recvmmsg import _RECVMMSG, BatchReader
s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
s.bind(("can0",))
n = _RECVMMSG(s.fileno(), None, 0, socket.MSG_DONTWAIT, None)
out["recvmmsg"] = [BatchReader.available, n, errno.errorcode.get(ctypes.get_errno(), "0")]
try:
    mmap.mmap(-1, 4096, prot=mmap.PROT_READ | mmap.PROT_WRITE | mmap.PROT_EXEC)
    out["wx_mmap"] = "allowed"
except OSError as e:
    out["wx_mmap"] = errno.errorcode[e.errno]
try:
    socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    out["af_inet"] = "allowed"
except OSError as e:
    out["af_inet"] = errno.errorcode[e.errno]
print(json.dumps(out))
"""


def test_9_the_hardening_holds_on_the_running_system(robot: Monitor) -> None:
    got = wait_running()
    # systemd-analyze security on the live unit (not --offline)
    r = sh("systemd-analyze", "security", "--no-pager", UNIT)
    m = re.search(r"Overall exposure level for candrive.service: ([0-9.]+)", r.stdout)
    assert m and float(m.group(1)) <= 1.5, r.stdout[-2000:]
    print(f"systemd-analyze security {UNIT} (live): {m.group(1)}")
    # the running process: no privileges, seccomp on, a dynamic user
    status = Path(f"/proc/{got['MainPID']}/status").read_text()
    assert re.search(r"^NoNewPrivs:\s+1$", status, flags=re.M), status
    assert re.search(r"^Seccomp:\s+2$", status, flags=re.M), status
    assert re.search(r"^CapEff:\s+0+$", status, flags=re.M), status
    uid = int(re.search(r"^Uid:\s+(\d+)", status, flags=re.M).group(1))  # type: ignore[union-attr]
    assert 61184 <= uid <= 65519, uid  # systemd's DynamicUser range
    # a process in the unit's own sandbox (every [Service] hardening line, passed to
    # systemd-run as is) can write to its state directory and nowhere else
    props = []
    section = ""
    for line in Path("/etc/systemd/system/candrive.service").read_text().splitlines():
        if line.startswith("["):
            section = line
        elif section == "[Service]" and "=" in line and not line.startswith("#"):
            key = line.split("=", 1)[0]
            if key not in SANDBOX_SKIP:
                props += ["-p", line]
    dirs = ["$STATE_DIRECTORY", "/etc", "/etc/candrive", "/opt/candrive", "/var/lib",
            "/var/lib/private", "/usr", "/root", "/home", "/run", "/dev/shm", "/var/log",
            ROOT.as_posix()]  # fmt: skip
    r = sh(
        "systemd-run", "--quiet", "--wait", "--pipe", "--unit", "candrive-write-probe",
        *props, str(INSTALLED / ".venv" / "bin" / "python3"), "-c", PROBE, *dirs,
        timeout=START_TIMEOUT_S,
    )  # fmt: skip
    written = json.loads(r.stdout.strip().splitlines()[-1])
    available, n, err = written.pop("recvmmsg")
    assert available and (n >= 0 or err == "EAGAIN"), (n, err)  # not EPERM: not filtered
    assert written.pop("wx_mmap") == "EPERM"  # MemoryDenyWriteExecute holds
    assert written.pop("af_inet") == "EAFNOSUPPORT"  # RestrictAddressFamilies holds
    assert written.pop("/var/lib/candrive") == "written", written  # $STATE_DIRECTORY
    assert all(v != "written" for v in written.values()), written
    print(written, available, n, err)


# ---------------------------------------------------------------- 10-11: the real driver


def tc(*args: str) -> None:
    sh("tc", "qdisc", *args)


def test_10_a_full_tx_queue_drops_sends_then_faults_and_never_sends_late(
    robot: Monitor,
) -> None:
    """QEMU's CAN bus completes every transmission at once (no acknowledgement, no
    arbitration, no errors), so the SJA1000's TX queue never fills by itself.  The
    kernel's queue in front of the driver does fill, as on a saturated bus, when it is
    given a slower bus: a token bucket at 62.5 frames/s (the daemon sends 160/s) holding
    one frame.  Then the driver's queue is plugged (nothing leaves), then restored."""
    mon = robot
    fresh_start(mon)
    here = decode(mon.of(POSE_ID)[-1])
    t = time.time()
    goal(mon, round(here["X"] + 4.0, 3), round(here["Y"], 3), 0.0)
    wait_driving(mon, t, 1.0)
    # 1. a slow, full queue: some sends meet ENOBUFS (SEND_DROPPED), some go out
    slow_at = time.time()
    tc("replace", "dev", "can0", "root", "tbf", "rate", "8kbit", "burst", "80", "limit", "16")
    try:
        wait_for(
            "SEND_DROPPED in DRIVE_STATUS",
            lambda: any(
                decode(f)["Warnings"] & WARN_SEND_DROPPED for f in mon.of(STATUS_ID, slow_at)
            ),
            60,
            lambda: str(mon.status()),
        )
        slow = [decode(f) for f in mon.of(STATUS_ID, slow_at)]
        assert all(d["State"] != STATE_FAULT for d in slow), slow  # intermittent: no fault
        stats = sh("tc", "-s", "qdisc", "show", "dev", "can0").stdout
        assert "dropped" in stats
        print(stats)
        # 2. nothing leaves for 2 s: a persistent send failure is BUS_ERROR
        tc("replace", "dev", "can0", "root", "plug", "limit", "16")
        plugged_at = time.time()
        time.sleep(2.0)
    finally:
        tc("del", "dev", "can0", "root")  # the default queue; the plugged frame is dropped
    freed = time.time()
    status = mon.wait_state(STATE_FAULT, 60, since=freed)
    assert status["Faults"] & FAULT_BUS_ERROR, status
    # never a late command: nothing queued before the plug came out after it, and from
    # the fault on only zero commands; the Alive counter never goes back
    cmds = commands(mon, plugged_at)
    moving = [f for f in cmds if f.t >= freed and not is_zero_command(f.data)]
    assert not moving, moving[:3]
    alive = [decode(f)["Alive"] for f in commands(mon, slow_at)]
    steps = [(b - a) % 256 for a, b in itertools.pairwise(alive)]
    assert all(0 < s < 128 for s in steps), alive
    log = messages(journal(int(slow_at * 1e6)))
    assert any("No buffer space available" in m for m in log), log[-10:]
    # recovery: CLEAR_FAULT, then a goal is driven to again
    control(mon, CLEAR_FAULT, (0,))
    here = decode(mon.of(POSE_ID)[-1])
    t = time.time()
    goal(mon, round(here["X"] + 0.3, 3), round(here["Y"], 3), 0.0)
    mon.wait_state(STATE_ARRIVED, DRIVE_TIMEOUT_S, since=t)


def test_11_link_down_up_on_the_real_driver_during_a_drive(robot: Monitor) -> None:
    """BUS_ERROR latched, zero commands only, receiving again, CLEAR_FAULT, drive again."""
    mon = robot
    fresh_start(mon)
    restarts = show("NRestarts")["NRestarts"]
    here = decode(mon.of(POSE_ID)[-1])
    t = time.time()
    goal(mon, round(here["X"] + 3.0, 3), round(here["Y"], 3), 0.0)
    wait_driving(mon, t, 1.0)
    sh("ip", "link", "set", "can0", "down")
    time.sleep(1.0)
    # up again with its bitrate (as networkd configured it; a CAN link keeps it)
    sh("ip", "link", "set", "can0", "up", "type", "can", "bitrate", str(BITRATE))
    back = time.time()
    status = mon.wait_state(STATE_FAULT, 60, since=back)
    assert status["Faults"] & FAULT_BUS_ERROR, status
    wait_for(
        "feedback and POSE again",
        lambda: len(mon.of(POSE_ID, back)) > 20 and len(mon.of(FEEDBACK_ID, back)) > 20,
        60,
    )
    time.sleep(1.5)
    later = [decode(f) for f in mon.of(STATUS_ID, back)]
    assert later and all(d["State"] == STATE_FAULT for d in later), later[-3:]
    cmds = commands(mon, back)
    assert cmds and all(is_zero_command(f.data) for f in cmds), cmds[:3]
    here = decode(mon.of(POSE_ID, back)[-1])
    control(mon, CLEAR_FAULT, (0,))
    t = time.time()
    goal(mon, round(here["X"] + 0.3, 3), round(here["Y"], 3), 0.0)
    mon.wait_state(STATE_ARRIVED, DRIVE_TIMEOUT_S, since=t)
    assert wait_running()["NRestarts"] == restarts  # the daemon recovered; no restart
    out = messages(journal(int(t * 1e6) - 60_000_000))
    assert any("lost" in m for m in out) and any("back: sending again" in m for m in out), out


# ---------------------------------------------------------------- 12: CiA 402 drives


def both_enabled(since: int) -> bool:
    """The journal since ``since`` shows both drives reaching Operation enabled (the
    line "(node N): in Operation enabled (…)", not "bring-up failed …: not in …")."""
    done = re.compile(r"\(node (\d+)\): in Operation enabled \(")
    return {m.group(1) for line in messages(journal(since)) if (m := done.search(line))} >= {
        "1",
        "2",
    }


def test_12_cia402_drives_on_can1_stop_by_themselves_when_the_daemon_is_killed(
    robot: Monitor,
) -> None:
    """The installed daemon as the CANopen master of two simulated CiA 402 drives
    (``candrive sim`` on can1, python canopen): the drives brought up, a goal driven;
    ``systemctl kill -s KILL`` — candrive's heartbeat stops, and each drive's own watch
    on it (0x1016, written at bring-up) quick-stops it: EMCY 0x8130 within
    drive.master_timeout_s of candrive's last heartbeat, whatever ExecStopPost's
    ``candrive zero`` then adds.  The restarted unit brings the drives up again."""
    import yaml

    from tests.vcan.tools import Wire

    original = CONFIG.read_text()
    data = yaml.safe_load((INSTALLED / "config" / "diffdrive-cia402.yaml").read_text())
    data["can"].update(channel="can0", dbc=str(INSTALLED / "dbc" / "candrive-canopen-host.dbc"))
    data["drive"]["eds"] = str(INSTALLED / "eds" / "cia402-wheel.eds")
    data["control"]["feedback_timeout_s"] = 1.0  # (the emulated guest, as above)
    # a stalled guest (TCG beside a CPU load) outlasts the shipped 0.3 s: 1 s, as on vcan0;
    # and its starved drives answered one SDO of each bring-up later than the shipped
    # 0.5 s on every try for 3 minutes (a real drive answers in milliseconds): 2 s, as on
    # vcan0
    data["drive"].update(heartbeat_timeout_s=1.0, master_timeout_s=1.0, sdo_timeout_s=2.0)
    tmp = Path("/tmp/candrive-systemd-vm")
    CONFIG.write_text(yaml.safe_dump(data, sort_keys=False))
    sim_cfg = tmp / "drives.yaml"
    data["can"]["channel"] = HOST
    sim_cfg.write_text(yaml.safe_dump(data, sort_keys=False))
    wire = Wire(sim_cfg)
    ids = frozenset({0x081, 0x082, 0x181, 0x182, 0x201, 0x202, 0x77F, wire.pose_id})
    with Monitor(ids, channel=HOST, wire=wire) as mon:
        drives = Proc(
            "drives", [str(CANDRIVE), "sim", "--config", str(sim_cfg), "--channel", HOST], tmp
        )
        try:
            since = now_us()
            sh("systemctl", "restart", UNIT, timeout=START_TIMEOUT_S)
            wait_running()

            wait_for(
                "both drives in Operation enabled",
                lambda: both_enabled(since),
                START_TIMEOUT_S,
                unit_log,
            )
            goal = wire.peer.encode_goal(2.0, 0.0, 0.0)[0]
            sent_at = 0.0

            def turning() -> bool:
                nonlocal sent_at
                if any(int.from_bytes(f.data[2:6], "little", signed=True) != 0
                       for f in mon.of(0x201)):  # fmt: skip
                    return True
                if time.monotonic() - sent_at > 5.0:  # a goal refused (a drive fell back
                    sent_at = time.monotonic()  # to bring-up) is sent again
                    cansend(f"{goal.arbitration_id:03X}#{goal.data.hex()}")
                return False

            wait_for("the wheels turning", turning, DRIVE_TIMEOUT_S, unit_log)
            time.sleep(1.0)
            kill_at = time.time()
            sh("systemctl", "kill", "-s", "KILL", UNIT)
            wait_for(
                "both drives' EMCY 0x8130",
                lambda: {f.can_id for f in mon.of(0x081, kill_at) + mon.of(0x082, kill_at)
                         if f.data[:2] == bytes([0x30, 0x81])} == {0x081, 0x082},
                30,
                lambda: drives.output()[-2000:],
            )  # fmt: skip
            beats = [f.t for f in mon.of(0x77F) if f.t <= kill_at + 1.0]
            emcy = [f.t for f in mon.of(0x081, kill_at) + mon.of(0x082, kill_at)
                    if f.data[:2] == bytes([0x30, 0x81])]  # fmt: skip
            reaction = max(emcy) - max(beats)
            # the left drive reports Quick stop active in its TPDO1
            qsa = [
                f
                for f in mon.of(0x181, kill_at)
                if int.from_bytes(f.data[:2], "little") & 0x6F == 0x07
            ]
            assert qsa, "no Quick stop active from the left drive"
            print(f"cia402 under systemd: candrive's last heartbeat to both EMCY 0x8130: "
                  f"{reaction * 1e3:.0f} ms")  # fmt: skip
            assert reaction <= 1.0 + 0.5  # drive.master_timeout_s, and the guest's slack
            # the unit restarts (Restart=on-failure) and brings the drives up again
            again = now_us()
            wait_for(
                "the restarted daemon's drives in Operation enabled",
                lambda: both_enabled(again),
                START_TIMEOUT_S,
                unit_log,
            )
        finally:
            drives.stop()
            CONFIG.write_text(original)
            sh("systemctl", "restart", UNIT, timeout=START_TIMEOUT_S, check=False)
