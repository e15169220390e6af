"""The SocketCAN tier: separate processes on a real kernel vcan0.

Run on a machine with vcan0 (``pytest -m vcan``) or through the VM runner
(``tests/vcan/run-in-vm.sh .venv/bin/python -m pytest -m vcan``).  Every test skips,
with the reason, where vcan0 is absent, and fails instead under CANDRIVE_REQUIRE_VCAN=1.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import re
import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.conftest import ROOT, write_config
from tests.vcan.tools import (
    CLEAR_FAULT,
    CMD_ID,
    FAULT_BUS_ERROR,
    FEEDBACK_ID,
    INPUT_IDS,
    POSE_ID,
    START_TIMEOUT_S,
    STATE_ARRIVED,
    STATE_FAULT,
    VCAN,
    Candump,
    Daemon,
    Monitor,
    Proc,
    Sim,
    Wire,
    assert_pose_equal,
    candrive,
    cansend,
    control,
    decode,
    goal,
    ip,
    is_zero_command,
    replay,
    require_vcan,
    vcan_config,
)

# a test's own waits (DRIVE_TIMEOUT_S, START_TIMEOUT_S) say what they waited for; the
# suite's 120 s per-test timeout would kill a slow test on a starved guest before they can
pytestmark = [pytest.mark.vcan, pytest.mark.timeout(400)]

DRIVE_TIMEOUT_S = 120.0


def wait_feedback(mon: Monitor, n: int = 20) -> None:
    """Until the plant's feedback is on the bus and the daemon has taken it (a goal sent
    before that is refused, NO_FEEDBACK_YET: on a slow guest the daemon may still be
    starting when the sim's first frames go out)."""
    mon.wait("the plant's feedback", lambda: len(mon.of(FEEDBACK_ID)) >= n, START_TIMEOUT_S)
    wait_fed(mon)


@contextlib.contextmanager
def run_and_sim(
    cfg: Path, tmp: Path, wire: Wire | None = None, sim_args: tuple[str, ...] = ()
) -> Iterator[tuple[Monitor, Daemon, Sim, Candump]]:
    """`candrive run` and `candrive sim` (with ``sim_args``) as processes on vcan0,
    beside candump and a monitor.  On the way out the sim stops first, then (its last
    frames read) the daemon, then candump; both processes must exit 0."""
    dump = Candump(tmp)
    with Monitor(wire=wire) as mon:
        daemon = Daemon(cfg, tmp)
        sim = Sim(cfg, tmp, *sim_args)
        try:
            yield mon, daemon, sim, dump
        finally:
            assert sim.stop() == 0, sim.output()
            time.sleep(0.5)  # (the daemon also reads what is queued when it stops)
            assert daemon.stop() == 0, daemon.output()
            dump.stop(signal.SIGINT)


def wait_fed(mon: Monitor) -> None:
    """Until the daemon has taken feedback: NO_FEEDBACK_YET (warning bit 0) has cleared."""

    def fed() -> bool:
        s = mon.status()
        return s is not None and not int(s["Warnings"]) & 1

    mon.wait("the daemon's first feedback", fed, START_TIMEOUT_S)


def wait_driving(mon: Monitor, since: float, seconds: float) -> None:
    """Until non-zero commands have gone out for ``seconds``."""

    def pred() -> bool:
        moving = [f for f in mon.of(CMD_ID, since) if not is_zero_command(f.data)]
        return bool(moving) and moving[-1].t - moving[0].t >= seconds

    mon.wait("a drive", pred, DRIVE_TIMEOUT_S)


def last_pose(frames: list[tuple[float, int, bytes]], wire: Wire | None = None) -> dict[str, Any]:
    pose_id = POSE_ID if wire is None else wire.pose_id
    poses = [f for f in frames if f[1] == pose_id]
    assert poses, "no POSE frame in the log"
    return decode(poses[-1], wire)


FEEDBACK_CLASSES = ("feedback", "glitch", "non_monotonic")


def fed_frames(counts: dict[str, int]) -> int:
    """Feedback frames read, accepted or not (the classes a feedback frame can get)."""
    return sum(counts.get(c, 0) for c in FEEDBACK_CLASSES)


def out_of_order(frames: list[tuple[float, int, bytes]], messages: list[set[int]]) -> int:
    """Feedback frames of two messages (each a set of IDs) whose timestamps in a candump
    log are out of order, as docs/protocol.md's ``non_monotonic`` judges two messages:
    not later than its own message's last accepted frame, or earlier than the other's.
    On a loaded guest two senders' frames can be stamped in one order and queued in the
    other; a bus's controller stamps them in bus order."""
    last: list[int | None] = [None, None]
    n = 0
    for t_s, ident, _ in frames:
        k = next((i for i, ids in enumerate(messages) if ident in ids), None)
        if k is None:
            continue
        t = round(t_s * 1e6)
        own, other = last[k], last[1 - k]
        if (own is not None and t <= own) or (other is not None and t < other):
            n += 1
            continue
        last[k] = t
    return n


def decided_error(daemon: Daemon) -> tuple[float, float]:
    """A differential robot's arrival as its controller decides it (docs/go-to-pose.md):
    the distance (m) from the goal at which it stopped driving for the final rotation
    (its last "→ ROTATE_TO_HEADING at" line before the first arrival), and the heading
    error (rad) at which it then arrived.  What the wheels roll on after the zero command
    (the command latency, more on a starved guest) is the plant's, and the arrival line
    names it too."""
    out = daemon.output()
    end = out.index("arrived at (")
    moves = re.findall(r"→ ROTATE_TO_HEADING at \([^)]*\), ([\d.]+) m from the goal", out[:end])
    assert moves, out
    _, dth = arrival_error(daemon)
    return float(moves[-1]), dth


def arrival_error(daemon: Daemon) -> tuple[float, float]:
    """The distance (m) and heading error (rad) from the goal at which the daemon
    decided it had arrived, from its "arrived at" line (the first one)."""
    said = re.search(r"arrived at \([^)]*\) in [\d.]+ s: ([\d.]+) m, ([\d.]+) rad", daemon.output())
    assert said, daemon.output()
    return float(said.group(1)), float(said.group(2))


def test_two_processes_drive_to_a_goal_and_replay_reproduces_the_pose(tmp_path: Path) -> None:
    """`candrive run` and `candrive sim` as processes; the goal comes from cansend."""
    cfg = vcan_config(tmp_path)
    with run_and_sim(cfg, tmp_path) as (mon, daemon, sim, dump):
        wait_feedback(mon)
        t = time.time()
        goal(1.0, 0.5, 0.0)
        status = mon.wait_state(STATE_ARRIVED, DRIVE_TIMEOUT_S, since=t)
        assert status["GoalsReached"] == 1
        time.sleep(0.5)
    frames = dump.frames()
    # arrival as the daemon decided it (its journal line, the pose it judged by), within
    # the tolerances; the POSE frames on the bus are sampled every 20 ms and, on a
    # starved guest, a frame or two late, so they are not the judge of that instant ...
    dist, dth = decided_error(daemon)
    assert dist <= 0.01 and dth <= 0.01, daemon.output()
    # ... and the robot stays where it arrived (the arrival line names how far from the
    # goal that was: past the tolerance by what it rolled on after the zero command, on a
    # starved guest; at rest it settles by a few mm, mrad more)
    pose = last_pose(frames)
    settled = min(0.02, arrival_error(daemon)[0] + 0.005)  # never looser than the 2 cm
    assert math.hypot(pose["X"] - 1.0, pose["Y"] - 0.5) <= settled
    assert abs(pose["Theta"]) <= 0.02
    # candrive replay of the candump log reproduces the daemon's final POSE
    res = replay(cfg, dump.path)
    assert_pose_equal(pose, res["final_pose"])
    # every feedback frame on the bus reached the daemon
    n_fb = sum(1 for f in frames if f[1] == FEEDBACK_ID)
    assert daemon.summary()["feedback"] == n_fb == res["frames"]["feedback"] == sim.sent()


@pytest.mark.timeout(400)
def test_the_readme_tour_as_a_new_user_runs_it(tmp_path: Path) -> None:
    """README's two-process tour as printed, with the shipped config's own feedback
    timeout (0.2 s): `run`, `sim`, `monitor --plain`, then `goal 1,0.5,0 --wait` and
    `control clear` as commands.  The goal arrives (exit 0), with no STALE_FEEDBACK on the
    way, beside whatever else the machine runs."""
    cfg = write_config(
        tmp_path,
        edit={
            "can.interface": "socketcan",
            "can.channel": VCAN,
            "state.file": str(tmp_path / "state.json"),
        },
    )
    common = ["--config", str(cfg), "--channel", VCAN]
    wire = Wire(cfg)
    dump = Candump(tmp_path)
    daemon = Daemon(cfg, tmp_path)
    sim = Sim(cfg, tmp_path)
    mon = Proc("monitor", candrive("monitor", "--plain", *common), tmp_path)
    tries: list[subprocess.CompletedProcess[str]] = []
    try:
        # as the user does: the goal once the monitor shows the drive's feedback
        deadline = time.monotonic() + 120
        while not re.search(r"IDLE .* feedback=[1-9]", mon.output()):
            assert time.monotonic() < deadline, mon.output()
            time.sleep(0.2)
        t0 = time.monotonic()
        for _ in range(3):  # a STALE_FEEDBACK fault: clear it and send the goal again
            try:
                waited = subprocess.run(
                    candrive("goal", "1,0.5,0", "--wait", "--timeout", "120", *common),
                    capture_output=True,
                    text=True,
                    cwd=ROOT,
                    timeout=240,
                )
            except subprocess.TimeoutExpired as e:
                raise AssertionError(
                    f"goal --wait did not return: {e.stdout!r} {e.stderr!r}\n{daemon.output()}"
                    f"\n{sim.output()}\n{mon.output()[-3000:]}"
                ) from None
            tries.append(waited)
            cleared = subprocess.run(
                candrive("control", "clear", *common), capture_output=True, text=True, cwd=ROOT
            )
            if waited.returncode == 0 or "STALE_FEEDBACK" not in waited.stdout:
                break
        took = time.monotonic() - t0
    finally:
        mon.stop(signal.SIGINT)
        assert daemon.stop() == 0, daemon.output()  # first: a stopped sim is stale feedback
        assert sim.stop() == 0, sim.output()
        dump.stop(signal.SIGINT)
    # judged by what the run measured: the longest pause on the bus (kernel timestamps)
    # of the feedback, and of the daemon's own commands, one every tick.  Where the guest
    # paused neither past control.feedback_timeout_s (0.2 s), no STALE_FEEDBACK; where
    # it paused the sim's feedback, or the daemon between reading the socket and its
    # tick, by that much (an emulated guest beside a CPU load), the daemon may say so,
    # and the user's CLEAR_FAULT and goal again arrive
    frames = dump.frames()

    def longest_pause(ids: set[int]) -> float:
        return max(
            (b - a
             for fid in ids
             for a, b in itertools.pairwise([t for t, i, _ in frames if i == fid])),
            default=0.0,
        )  # fmt: skip

    pause = longest_pause(set(wire.feedback_ids))
    cmd_pause = longest_pause({wire.cmd_id})
    # the daemon stalled past the timeout, less the age its last frame may have had (one
    # feedback cycle, 10 ms)
    paused = pause > 0.2 or cmd_pause > 0.2 - 0.01
    said_stale = "STALE_FEEDBACK" in daemon.output() or "feedback stale" in daemon.output()
    print(
        f"readme tour: goal --wait exit {[w.returncode for w in tries]} after {took:.1f} s; "
        f"the longest pause on the bus of the feedback {pause * 1e3:.0f} ms, of the "
        f"commands {cmd_pause * 1e3:.0f} ms"
    )
    assert tries[-1].returncode == 0, (tries[-1].stdout, tries[-1].stderr, daemon.output())
    assert cleared.returncode == 0, cleared.stderr
    stale_lines = [ln for ln in daemon.output().splitlines() if "stale" in ln.lower()]
    assert paused or not said_stale, (pause, cmd_pause, stale_lines)
    assert len(tries) == 1 or paused, [w.stdout for w in tries]
    dist, dth = decided_error(daemon)
    assert dist <= 0.01 and dth <= 0.01


def field_log(tmp: Path) -> Path:
    """Six seconds of the recorded field log around the left counter's wrap (t = 20 s)."""
    lines = (ROOT / "tests" / "data" / "diffdrive_wrap.log").read_text().splitlines()
    t0 = float(lines[0].split()[0].strip("()"))
    keep = [ln for ln in lines if 17.0 <= float(ln.split()[0].strip("()")) - t0 < 23.0]
    out = tmp / "field.log"
    out.write_text("\n".join(keep) + "\n")
    return out


def test_canplayer_field_log_through_the_daemon_equals_replay(tmp_path: Path) -> None:
    """canplayer plays a field log onto vcan0; the daemon's final POSE equals replay's."""
    cfg = vcan_config(tmp_path)
    log = field_log(tmp_path)
    expected = replay(cfg, log)
    assert expected["frames"]["feedback"] == 600 and expected["frames"]["unknown_id"] > 0
    with Monitor() as mon:
        daemon = Daemon(cfg, tmp_path)
        try:
            r = subprocess.run(
                ["canplayer", "-I", str(log), f"{VCAN}=can0"], timeout=120, capture_output=True
            )
            assert r.returncode == 0, r.stderr
            t = time.time()
            mon.wait("POSE after the log", lambda: len(mon.of(POSE_ID, t + 0.3)) > 0, 60)
            last = mon.last(POSE_ID)
            assert last is not None
            published = decode(last)
        finally:
            assert daemon.stop() == 0, daemon.output()
    assert_pose_equal(published, expected["final_pose"])
    counts = daemon.summary()
    assert counts["feedback"] == 600
    assert "unknown_id" not in counts  # the kernel filters kept the foreign IDs out


def test_sigterm_during_a_drive_stops_the_wheels_before_exit(tmp_path: Path) -> None:
    cfg = vcan_config(tmp_path)
    dump = Candump(tmp_path)
    with Monitor() as mon:
        daemon = Daemon(cfg, tmp_path)
        sim = Sim(cfg, tmp_path)
        try:
            wait_feedback(mon)
            t = time.time()
            goal(3.0, 0.0, 0.0)
            wait_driving(mon, t, 1.0)
            sig_at = time.time()
            assert daemon.stop(signal.SIGTERM) == 0, daemon.output()
            exited_at = daemon.exited_at
            assert exited_at is not None
            time.sleep(0.5)
        finally:
            sim.stop()
            daemon.stop(signal.SIGKILL)
            dump.stop(signal.SIGINT)
    cmds = [(t, is_zero_command(d)) for t, i, d in dump.frames() if i == CMD_ID]
    before = [z for t, z in cmds if t < sig_at]
    assert before and not before[-1], "the robot was not driving when SIGTERM came"
    after = [(t, z) for t, z in cmds if t >= sig_at]
    zeros = [t for t, z in after if z]
    assert len(zeros) >= 3, after
    first_zero = zeros[0]
    assert all(z for t, z in after if t >= first_zero), "a non-zero command after the zeros"
    assert all(t <= exited_at for t, _ in after), "a command after the process exited"
    assert "stopped: frames received" in daemon.output()


def test_sigkill_then_candrive_zero_and_the_restart_restores_the_pose(tmp_path: Path) -> None:
    cfg = vcan_config(tmp_path)
    dump = Candump(tmp_path)
    with Monitor() as mon:
        daemon = Daemon(cfg, tmp_path)
        sim = Sim(cfg, tmp_path)
        try:
            wait_feedback(mon)
            t = time.time()
            goal(4.0, 0.0, 0.0)
            wait_driving(mon, t, 2.0)
            daemon.stop(signal.SIGKILL)
            killed = time.time()
            last = mon.last(POSE_ID)
            assert last is not None and decode(last)["X"] > 0.3
            published = decode(last)
            # what the unit's ExecStopPost runs
            z = subprocess.run(
                candrive("zero", "--config", str(cfg), "--channel", VCAN),
                timeout=START_TIMEOUT_S,
                capture_output=True,
                text=True,
            )
            assert z.returncode == 0, z.stderr
            time.sleep(0.2)
            after = mon.of(CMD_ID, killed)
            assert after and all(is_zero_command(f.data) for f in after), after
            # the restart restores the persisted pose
            restart_t = time.time()
            daemon2 = Daemon(cfg, tmp_path, name="daemon2")
            try:
                mon.wait("POSE after restart", lambda: bool(mon.of(POSE_ID, restart_t)), 60)
                restored = decode(mon.of(POSE_ID, restart_t)[0])
            finally:
                assert daemon2.stop() == 0, daemon2.output()
        finally:
            sim.stop()
            daemon.kill()
            dump.stop(signal.SIGINT)
    # docs/protocol.md, "Restoring the pose": at most state.interval_s old, so within
    # max_wheel_speed_mps × (state.interval_s + 0.5 s for the write) = 1.0 m
    err = math.hypot(restored["X"] - published["X"], restored["Y"] - published["Y"])
    assert err <= 1.0 * (0.5 + 0.5), (restored, published)
    assert restored["X"] > 0.2  # not the origin: without persistence this would be metres off


def test_link_down_up_and_delete_recreate_during_a_drive(tmp_path: Path) -> None:
    """BUS_ERROR latched, zero commands only, receiving again, CLEAR_FAULT, drive again."""
    cfg = vcan_config(tmp_path)
    with Monitor() as mon:
        daemon = Daemon(cfg, tmp_path)
        sim = Sim(cfg, tmp_path)
        try:
            wait_feedback(mon)
            t = time.time()
            goal(3.0, 0.0, 0.0)
            wait_driving(mon, t, 1.0)
            for how in ("down", "delete"):
                if how == "down":
                    ip("link", "set", VCAN, "down")
                    time.sleep(1.0)
                    ip("link", "set", VCAN, "up")
                else:
                    ip("link", "del", VCAN)
                    time.sleep(1.0)
                    ip("link", "add", "dev", VCAN, "type", "vcan")
                    ip("link", "set", VCAN, "up")
                back = time.time()
                status = mon.wait_state(STATE_FAULT, 60, since=back)
                assert status["Faults"] & FAULT_BUS_ERROR, status
                # receiving and publishing again: POSE follows the feedback after recovery
                mon.wait(
                    "feedback and POSE again",
                    lambda back=back: (
                        len(mon.of(POSE_ID, back)) > 20 and len(mon.of(FEEDBACK_ID, back)) > 20
                    ),
                    60,
                )
                # latched: still FAULT 1.5 s later, and never a stale (non-zero) command
                time.sleep(1.5)
                later = [decode(f) for f in mon.of(0x181, back)]
                assert later and all(d["State"] == STATE_FAULT for d in later), later[-3:]
                # (from `back`: until the link went down the drive went on, legitimately)
                cmds = mon.of(CMD_ID, back)
                assert cmds and all(is_zero_command(f.data) for f in cmds), (how, cmds[:3])
                # CLEAR_FAULT, then a new goal drives again
                here = decode(mon.of(POSE_ID, back)[-1])
                cleared = time.time()
                control(CLEAR_FAULT)
                try:
                    mon.wait(
                        "IDLE after CLEAR_FAULT",
                        lambda c=cleared: any(decode(f)["State"] == 0 for f in mon.of(0x181, c)),
                        30,
                    )
                except AssertionError as e:
                    raise AssertionError(
                        f"{e} ({how}); status {mon.status()}\n--- daemon:\n{daemon.output()}"
                        f"\n--- sim:\n{sim.output()}"
                    ) from None
                t = time.time()
                goal(round(here["X"] + 0.3, 3), round(here["Y"], 3), 0.0)
                mon.wait_state(STATE_ARRIVED, DRIVE_TIMEOUT_S, since=t)
                if how == "down":  # the next round cuts a drive again
                    t = time.time()
                    goal(round(here["X"] + 3.0, 3), round(here["Y"], 3), 0.0)
                    wait_driving(mon, t, 1.0)
        finally:
            sim.stop()
            assert daemon.stop() == 0, daemon.output()
    out = daemon.output()
    assert "lost" in out and "back: sending again" in out


FLOOD_FEEDBACK = 600  # feedback frames the flood lasts for at least (the premise: > 500)
FLOOD_MAX_S = 120.0


@pytest.fixture(scope="module")
def flood_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """cangen on a foreign ID beside 100 Hz feedback and a drive, all logged: 10 s, and
    as long as it takes the guest's sim to send FLOOD_FEEDBACK frames meanwhile."""
    require_vcan()  # a module fixture runs before the autouse check
    tmp = tmp_path_factory.mktemp("flood")
    # The flood can fill the emulated guest's vcan queue for seconds on a slow host: our
    # commands are then refused (SEND_DROPPED) and the robot stands still, which the
    # default 2 s stall timeout ends in a TIMEOUT fault (seen once on a host 1.6x slower
    # than usual).  That says nothing about the filters under test, so the drive may
    # wait out the flood, however long it lasts.
    cfg = vcan_config(tmp, control__stall_timeout_s=FLOOD_MAX_S + 15.0)
    dump = Candump(tmp)
    with Monitor() as mon:
        daemon = Daemon(cfg, tmp)  # READY first, so it sees every feedback frame
        sim = Sim(cfg, tmp)
        flood: subprocess.Popen[bytes] | None = None
        try:
            wait_feedback(mon)
            # 0x101 sits next to our feedback ID 0x100: the kernel filter must be exact.
            # cangen is asked for one frame every 0.5 ms; under TCG, beside the two Python
            # processes, the guest delivers ~800 frames/s of it (measured).
            flood = subprocess.Popen(
                ["cangen", VCAN, "-I", "101", "-L", "8", "-D", "r", "-g", "0.5"]
            )
            started = time.time()
            goal(1.5, -0.5, 1.0)
            time.sleep(10.0)
            # and on until the feedback sent meanwhile makes the premise (assert_a_flood),
            # however slowly a loaded host's guest runs the sim (it sent 399 frames in
            # these 10 s once, where it sends ~1000)
            mon.wait(
                f"{FLOOD_FEEDBACK} feedback frames during the flood",
                lambda: len(mon.of(FEEDBACK_ID, started)) >= FLOOD_FEEDBACK,
                FLOOD_MAX_S,
            )
            flood.send_signal(signal.SIGINT)
            flood.wait(30)
            flooded_s = time.time() - started
            mon.wait_state(STATE_ARRIVED, DRIVE_TIMEOUT_S, since=started)
            time.sleep(0.3)
        finally:
            if flood is not None and flood.poll() is None:  # (a wait above failed)
                flood.send_signal(signal.SIGINT)
                flood.wait(30)
            sent_rc = sim.stop()
            time.sleep(0.5)  # (the daemon also reads what is queued when it stops)
            daemon_rc = daemon.stop()
            dump.stop(signal.SIGINT)
    frames = dump.frames()
    return {
        "cfg": cfg,
        "dump": dump,
        "frames": frames,
        "daemon": daemon,
        "sim": sim,
        "rcs": (sent_rc, daemon_rc),
        "flooded_s": flooded_s,
    }


def assert_a_flood(frames: list[Any]) -> None:
    """The test's premise: the foreign frames outnumber our feedback.  Judged against
    the feedback over the same time, not per wall-clock second: the guest delivered ~800
    flood frames/s on an idle host and ~230/s beside a CPU load of 2x the cores, while
    the 100 Hz feedback slows with the same load."""
    flood = [f for f in frames if f[1] == 0x101]
    t0, t1 = flood[0][0], flood[-1][0]
    feedback = [f for f in frames if f[1] == 0x100 and t0 <= f[0] <= t1]
    assert len(flood) > len(feedback) > 500, (len(flood), len(feedback))


def test_flood_of_foreign_frames_loses_no_feedback(
    flood_run: dict[str, Any], capsys: pytest.CaptureFixture[str]
) -> None:
    assert flood_run["rcs"] == (0, 0)
    frames = flood_run["frames"]
    flood = [f for f in frames if f[1] == 0x101]
    t0, t1 = flood[0][0], flood[-1][0]
    during = [f for f in frames if t0 <= f[0] <= t1]
    rate = len(during) / (t1 - t0)
    with capsys.disabled():  # the figure the closing note quotes
        print(
            f"\nflood: {len(flood)} frames at {len(flood) / (t1 - t0):.0f}/s on 0x101; "
            f"{len(during)} frames on the bus meanwhile, {rate:.0f}/s sustained"
        )
    assert_a_flood(frames)
    counts = flood_run["daemon"].summary()
    # every frame the sim sent was read, and classified as replay classifies the log: a
    # sim stalled between sampling its counters and sending (the guest is emulated and
    # busy) can make a rare frame implausible for its kernel time, i.e. a glitch
    assert fed_frames(counts) == flood_run["sim"].sent(), counts
    assert counts["kernel_dropped"] == 0  # the frames waiting for the tick all fitted
    res = replay(flood_run["cfg"], flood_run["dump"].path)
    assert fed_frames(counts) == fed_frames(res["frames"])
    for cls in FEEDBACK_CLASSES:
        assert counts.get(cls, 0) == res["frames"][cls], cls
    assert_pose_equal(last_pose(frames), res["final_pose"])


def test_kernel_filters_keep_foreign_ids_out_of_the_process(flood_run: dict[str, Any]) -> None:
    frames = flood_run["frames"]
    # (our outputs pass the filter too, but a socket never receives its own frames)
    ours = sum(1 for f in frames if f[1] in INPUT_IDS)
    counts = flood_run["daemon"].summary()
    # everything the daemon read was ours: the flood never reached the process
    assert counts["received"] == ours
    assert "unknown_id" not in counts
    assert_a_flood(frames)


def test_socket_reader_equals_python_can_on_a_real_socket() -> None:
    """The daemon's hot path reads the raw socket itself; on real vcan0 sockets it gives
    what python-can's bus.recv() gives, frame for frame (IDs, flags, data, timestamp)."""
    import can

    from candrive.shell.recvmmsg import BatchReader, SocketReader

    theirs_bus = can.Bus(interface="socketcan", channel=VCAN, ignore_config=True, fd=True)
    drain_bus = can.Bus(interface="socketcan", channel=VCAN, ignore_config=True, fd=True)
    batch_bus = can.Bus(interface="socketcan", channel=VCAN, ignore_config=True, fd=True)
    try:
        drainer = SocketReader(drain_bus.socket)  # what the daemon's tick does
        batcher = BatchReader(SocketReader(batch_bus.socket))  # ... on a long queue
        sent = [
            "100#0102030405060708",
            "7FF#",
            "123#R",
            "1ABCDEF0#DEAD",
            "12345678#R",
            "321##1" + "11" * 12,
        ]
        for f in sent:
            cansend(f)
        drained: list[tuple[Any, int]] = []
        deadline = time.time() + 10
        while len(drained) < len(sent) and time.time() < deadline:
            assert drainer.drain(drained, 4096, 0) is None
            time.sleep(0.01)
        assert len(drained) == len(sent)
        rows, error = batcher.read(4096, 0)
        assert error is None
        # the kernel stamps a frame once: every socket sees the same microsecond
        assert rows.frames() == drained
        for ours, t_us in drained:
            theirs = theirs_bus.recv(timeout=10)
            assert theirs is not None
            assert (ours.arbitration_id, ours.is_extended_id, ours.is_remote_frame) == (
                theirs.arbitration_id,
                theirs.is_extended_id,
                theirs.is_remote_frame,
            )
            assert (ours.is_error_frame, ours.is_fd) == (theirs.is_error_frame, theirs.is_fd)
            assert bytes(ours.data) == bytes(theirs.data)
            assert t_us == round(theirs.timestamp * 1e6)
        rest: list[tuple[Any, int]] = []
        assert drainer.drain(rest, 4096, 0) is None and rest == []
    finally:
        theirs_bus.shutdown()
        drain_bus.shutdown()
        batch_bus.shutdown()


def test_frames_the_kernel_drops_are_counted() -> None:
    """The daemon lets frames wait in the socket until its tick, so it must know when the
    queue overflowed: SO_RXQ_OVFL on a real socket with a tiny receive buffer.  The
    frames read are the first ones, in order, and once the next frame arrives (it carries
    the kernel's count) every frame sent is either read or counted as dropped."""
    import socket

    import can

    from candrive.shell.recvmmsg import BatchReader, SocketReader

    bus = can.Bus(interface="socketcan", channel=VCAN, ignore_config=True)
    tx = can.Bus(interface="socketcan", channel=VCAN, ignore_config=True)
    try:
        reader = SocketReader(bus.socket)
        assert reader.rcvbuf_bytes >= 200_000  # raised (or already large)
        bus.socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # a few frames
        n = 300
        for k in range(n):
            tx.send(can.Message(arbitration_id=0x100, data=k.to_bytes(2, "little") * 4))
        time.sleep(0.5)
        got: list[tuple[Any, int]] = []
        assert reader.drain(got, 4096, 0) is None
        assert 0 < len(got) < n
        assert [int.from_bytes(f.data[:2], "little") for f, _ in got] == list(range(len(got)))
        # the kernel reports the count with the first frame queued after the drops
        assert reader.kernel_dropped == 0
        tx.send(can.Message(arbitration_id=0x100, data=bytes(8)))
        time.sleep(0.2)
        more, error = BatchReader(reader).read(4096, 0)  # the recvmmsg path parses it too
        assert error is None
        assert len(more) == 1 and reader.kernel_dropped == n - len(got)
        assert more.frames()[0][1] > got[-1][1]  # its stamp, parsed beside the count
    finally:
        bus.shutdown()
        tx.shutdown()


def shipped_vcan_config(tmp: Path, name: str, drive: dict[str, Any] | None = None) -> Path:
    """config/NAME.yaml on socketcan vcan0, as :func:`vcan_config` edits it: the state
    file in ``tmp``, the feedback timeout 1 s; its DBC file(s) where they ship; ``drive``:
    drive.* keys to set."""
    import yaml

    src = ROOT / "config" / f"{name}.yaml"
    data = yaml.safe_load(src.read_text())
    dbc = data["can"]["dbc"]
    where = [str((src.parent / d).resolve()) for d in (dbc if isinstance(dbc, list) else [dbc])]
    data["can"].update(
        interface="socketcan", channel=VCAN, dbc=where if isinstance(dbc, list) else where[0]
    )
    data["state"].update(file=str(tmp / "state.json"), interval_s=0.5)
    data["control"]["feedback_timeout_s"] = 1.0
    if "eds" in data.get("drive", {}):
        data["drive"]["eds"] = str((src.parent / data["drive"]["eds"]).resolve())
    data.get("drive", {}).update(drive or {})
    path = tmp / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def fd_vcan_config(tmp: Path) -> Path:
    """config/diffdrive-fd.yaml on socketcan vcan0."""
    return shipped_vcan_config(tmp, "diffdrive-fd")


def j1939_vcan_config(tmp: Path) -> Path:
    """config/wheel-loader-j1939.yaml on socketcan vcan0."""
    return shipped_vcan_config(tmp, "wheel-loader-j1939")


def test_the_fd_robot_drives_to_a_goal_on_vcan0_at_mtu_72(tmp_path: Path) -> None:
    """`candrive run` and `candrive sim` for the CAN FD robot on vcan0 with `mtu 72`: FD
    feedback in, FD commands with BRS out, the host's classic goal, a goal reached; the
    candump -L log (``##`` lines) replays to the daemon's final POSE."""
    require_vcan()
    cfg = fd_vcan_config(tmp_path)
    ip("link", "set", VCAN, "down")
    ip("link", "set", VCAN, "mtu", "72")
    ip("link", "set", VCAN, "up")
    try:
        # the monitor's socket is classic: it sees the classic host messages only
        with run_and_sim(cfg, tmp_path) as (mon, daemon, sim, dump):
            wait_fed(mon)
            t = time.time()
            goal(0.5, 0.2, 0.0)
            status = mon.wait_state(STATE_ARRIVED, DRIVE_TIMEOUT_S, since=t)
            assert status["GoalsReached"] == 1 and status["Faults"] == 0
            time.sleep(0.5)
        text = dump.path.read_text().splitlines()
        fb = [ln for ln in text if " 100##" in ln]
        cmd = [ln for ln in text if " 200##" in ln]
        assert fb and all(len(ln.split("##")[1]) == 1 + 32 for ln in fb)  # 16 bytes
        # the flags nibble: 1 BRS, 2 ESI, 4 FDF (this kernel marks FD frames so)
        assert cmd and all(int(ln.split("##")[1][0], 16) & 1 for ln in cmd)  # BRS on
        assert all(len(ln.split("##")[1]) == 1 + 24 for ln in cmd)  # 12 bytes: DLC 9
        assert not any(" 100#" in ln and "##" not in ln for ln in text)
        pose = last_pose(dump.frames())  # POSE stays classic
        # where it arrived (the arrival line's distance), and a few mm of settling at rest
        settled = min(0.02, arrival_error(daemon)[0] + 0.005)  # never looser than the 2 cm
        assert math.hypot(pose["X"] - 0.5, pose["Y"] - 0.2) <= settled
        res = replay(cfg, dump.path)
        assert_pose_equal(pose, res["final_pose"])
        assert res["frames"]["fd_unexpected"] == 0
        summary = daemon.summary()
        assert summary["feedback"] == len(fb) == res["frames"]["feedback"] == sim.sent()
        assert summary.get("fd_unexpected", 0) == 0
    finally:
        ip("link", "set", VCAN, "down")
        ip("link", "set", VCAN, "mtu", "16")
        ip("link", "set", VCAN, "up")


# the wheel loader's J1939 IDs (dbc/wheel-loader-j1939.dbc, dbc/candrive-j1939.dbc)
CCVS1_ID = 0x18FEF103  # priority 6, PGN 65265 (0xFEF1), from the transmission (SA 0x03)
ARTICULATION_ID = 0x0CFF108C  # priority 3, PGN 0xFF10, from the angle sensor (SA 0x8C)
MACHINE_CMD_ID = 0x0CEF2780  # priority 3, PGN 0xEF00 to the machine (DA 0x27), SA 0x80
# POSE, DRIVE_STATUS, VELOCITY and the address claim (SA 0x80)
J1939_OURS = {0x18FF2080, 0x18FF2180, 0x18FF2280, 0x18EEFF80}
J1939_GOAL_ID = 0x18FF3081  # GOAL_POSE from the host (SA 0x81)
PRIORITY_7 = 0x1C000000  # (the priority bits 26-28 all set)
CCVS1_AT_REST = "FF0000FFFFFFFFFF"  # wheel-based speed 0 km/h, the rest not available


@pytest.mark.timeout(300)  # 49 s in the TCG guest on a loaded 2-core host (measured)
def test_the_j1939_wheel_loader_drives_to_a_goal_on_vcan0(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`candrive run` and `candrive sim` for config/wheel-loader-j1939.yaml on vcan0: the
    transmission's CCVS1 every 100 ms and the angle sensor's ARTICULATION every 20 ms
    (two ECUs, two messages at their own rates), MACHINE_CMD out as PDU1 to the machine
    controller, a goal from the host's address reached; the candump log replays to the
    daemon's final POSE.  CCVS1's PGN from another source address is another ECU's
    traffic, the transmission's at another priority is still its speed."""
    cfg = j1939_vcan_config(tmp_path)
    wire = Wire(cfg)  # the config's own codec: the IDs as the daemon and the sim use them
    assert wire.feedback_ids == {CCVS1_ID, ARTICULATION_ID} and wire.cmd_id == MACHINE_CMD_ID
    gx, gy, gth = 8.0, 1.0, 0.2  # a reverse-free S-bend: the joint steers both ways
    with run_and_sim(cfg, tmp_path, wire) as (mon, daemon, sim, dump):
        wait_fed(mon)
        t = time.time()
        wire.goal(gx, gy, gth)
        status = mon.wait_state(STATE_ARRIVED, DRIVE_TIMEOUT_S, since=t)
        assert status["GoalsReached"] == 1 and status["Faults"] == 0, status
        time.sleep(0.5)
        # at rest: CCVS1 from SA 0x04 (not the transmission), then the transmission's
        # CCVS1 at priority 7 (its PGN and SA: the same message)
        cansend(f"{CCVS1_ID & ~0xFF | 0x04:08X}#{CCVS1_AT_REST}")
        cansend(f"{CCVS1_ID | PRIORITY_7:08X}#{CCVS1_AT_REST}")
        time.sleep(0.5)
    lines = dump.path.read_text().splitlines()
    ids = [ln.split()[2].split("#")[0] for ln in lines]
    # every frame on the bus is a 29-bit one (candump -L writes those in 8 digits), and
    # these are all the IDs there were
    assert ids and all(len(i) == 8 for i in ids), sorted(set(i for i in ids if len(i) != 8))
    seen = {int(i, 16) for i in ids}
    foreign, prio7 = CCVS1_ID & ~0xFF | 0x04, CCVS1_ID | PRIORITY_7
    expected = {CCVS1_ID, ARTICULATION_ID, MACHINE_CMD_ID, J1939_GOAL_ID, foreign, prio7}
    assert seen == expected | J1939_OURS, sorted(hex(i) for i in seen ^ (expected | J1939_OURS))
    frames = dump.frames()
    # each ECU at its own rate, judged by what the run measured: the bus carried every
    # frame the sim says it sent, per ID; and the sim keeps each message's schedule (a
    # frame due while it was starved goes out as soon as it runs again, so the frames'
    # bus times bunch after a stall and neither their median interval nor their mean is
    # the cycle on a loaded guest), so the counts, with the frames the sim says were due
    # and not yet sent when it stopped (a guest starved so far that the sim could not
    # catch up), are in the ratio of the cycles, 100 ms to 20 ms, within a frame of each
    # schedule, wherever the run ends
    n_speed = sum(1 for f in frames if f[1] == CCVS1_ID)
    n_joint = sum(1 for f in frames if f[1] == ARTICULATION_ID)
    sent = sim.sent_by_id()
    assert n_speed > 20 and (n_speed, n_joint) == (sent[CCVS1_ID], sent[ARTICULATION_ID])
    behind = sim.behind()
    assert set(behind) <= {0.1, 0.02}, behind
    due_speed, due_joint = n_speed + behind.get(0.1, 0), n_joint + behind.get(0.02, 0)
    assert abs(due_joint - 5 * due_speed) <= 1 + 5, (n_speed, n_joint, behind)
    # our commands: PDU1 to the machine controller, the joint steered (not HOLD) on the way
    cmds = [wire.decode(f) for f in frames if f[1] == MACHINE_CMD_ID]
    moving = [d for d in cmds if d["SpeedSetpoint"] > 0]
    assert moving and any(d["JointAngleSetpoint"] for d in moving)
    assert wire.is_zero_command(next(f[2] for f in reversed(frames) if f[1] == MACHINE_CMD_ID))
    # the POSE frames show arrival (within the tolerances and the signals' resolution),
    # and the machine stays there (a few mm, mrad as its speed decays after the stop)
    at = next(
        i
        for i, f in enumerate(frames)
        if f[1] == wire.status_id and wire.decode(f)["State"] == STATE_ARRIVED
    )
    with capsys.disabled():  # the figures the closing note quotes
        print(
            f"\nj1939: {n_speed} CCVS1, {n_joint} ARTICULATION frames "
            f"({n_joint / n_speed:.3f} per CCVS1), {len(cmds)} MACHINE_CMD; "
            f"goal reached {frames[at][0] - t:.1f} s after it was sent; the sim behind its "
            f"schedules at its end by {behind or 'nothing'}"
        )
    # arrival as the daemon decided it (its line names the pose it judged by)
    dist, dth = arrival_error(daemon)
    assert dist <= 0.10 and dth <= 0.05, daemon.output()
    pose = last_pose(frames, wire)
    assert math.hypot(pose["X"] - gx, pose["Y"] - gy) <= 0.10 + 0.02, pose
    assert abs(pose["Theta"] - gth) <= 0.05 + 0.01, pose
    # candrive replay of the candump log reproduces the daemon's final POSE
    res = replay(cfg, dump.path)
    assert_pose_equal(pose, res["final_pose"])
    # every feedback frame on the bus reached the daemon, the priority-7 one among them;
    # the foreign one did not even reach the process (the kernel filters pass CCVS1's
    # PGN from SA 0x03 only), while replay, reading the whole log, calls it unknown_id
    counts = daemon.summary()
    n_fb = n_speed + n_joint + 1
    assert fed_frames(counts) == n_fb == sim.sent() + 1, (counts, sim.sent())
    for cls in FEEDBACK_CLASSES:
        assert counts.get(cls, 0) == res["frames"][cls], (cls, counts, res["frames"])
    # none rejected but the frames the log itself shows out of order (a loaded guest's
    # stamps, see out_of_order); a glitch none
    late = out_of_order(frames, [{CCVS1_ID, prio7}, {ARTICULATION_ID}])
    assert counts.get("non_monotonic", 0) == late and counts.get("glitch", 0) == 0, (late, counts)
    assert counts["feedback"] == n_fb - late, counts
    assert counts["command_input"] == 1 and counts["received"] == n_fb + 1, counts
    assert "unknown_id" not in counts and counts["kernel_dropped"] == 0, counts
    assert res["frames"]["unknown_id"] == 1, res["frames"]


# the wheel loader as a J1939 node (docs/protocol.md, "J1939 as a node")
CLAIM_80 = 0x18EEFF80  # Address Claimed from candrive (priority 6, to all)
TCU_IDS = {0x18EEFF03, 0x18FECA03, 0x1CECFF03, 0x1CEBFF03}  # the TCU's claim, DM1, TP
FAULT_DRIVE_FAULT = 32


@pytest.mark.timeout(300)
def test_the_j1939_wheel_loader_claims_its_address_and_reads_a_dm1_on_vcan0(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`candrive run` and `candrive sim --dm1` for config/wheel-loader-j1939.yaml on
    vcan0: candrive's first frame is its Address Claimed with the config's NAME and its
    next one 250 ms later; the transmission ECU's DM1 with a red stop lamp and two codes
    (over BAM) passes the kernel filters into the daemon: DRIVE_FAULT in DRIVE_STATUS,
    refused CLEAR_FAULT while the lamp is on, cleared once a DM1 shows it off; replay of
    the candump log lists the three DM1s as the daemon read them."""
    from candrive.robot import load_config

    cfg = j1939_vcan_config(tmp_path)
    name = load_config(cfg).can.j1939.name
    assert name is not None
    wire = Wire(cfg)
    sim_args = ("--dm1", "3,red,127:3,177:0", "--dm1", "9,off")
    with run_and_sim(cfg, tmp_path, wire, sim_args) as (mon, daemon, _sim, dump):

        def faults() -> int:
            s = mon.status()
            return -1 if s is None else int(s["Faults"])

        mon.wait("DRIVE_FAULT", lambda: faults() > 0 and bool(faults() & FAULT_DRIVE_FAULT), 60)
        control(CLEAR_FAULT, wire)  # the lamp is still on: refused
        time.sleep(0.5)
        assert faults() & FAULT_DRIVE_FAULT
        # the lamp goes off at 9 s of the sim's clock; CLEAR_FAULT until it takes
        deadline = time.monotonic() + 60
        while faults() != 0 and time.monotonic() < deadline:
            control(CLEAR_FAULT, wire)
            time.sleep(1.0)
        assert faults() == 0, daemon.output()
    frames = dump.frames()
    ours = [f for f in frames if f[1] & 0xFF == 0x80]
    assert ours[0][1] == CLAIM_80 and ours[0][2] == name.value.to_bytes(8, "little")
    claim_s = ours[1][0] - ours[0][0]
    assert claim_s >= 0.25 - 0.005, claim_s
    assert sum(1 for f in ours if f[1] == CLAIM_80) == 1
    bam = [f for f in frames if f[1] == 0x1CECFF03]
    assert bam and all(f[2].hex().upper() == "200A0002FFCAFE00" for f in bam)
    # every frame of the TCU's node traffic reached the daemon (kernel filters), as
    # replay of the whole log reads them
    n_tcu = sum(1 for f in frames if f[1] in TCU_IDS)
    counts = daemon.summary()
    res = replay(cfg, dump.path)
    assert counts.get("device", 0) == n_tcu == res["frames"]["device"], (counts, n_tcu)
    ev = res["device_events"]
    assert [(e["wheel"], e["event"], e["code"]) for e in ev] == [
        ("TCU (0x03)", "dm1", 0),
        ("TCU (0x03)", "dm1", 127),
        ("TCU (0x03)", "dm1", 0),
    ], ev
    assert "red stop lamp on; 2 active codes" in ev[1]["text"]
    assert "DM1 from TCU (0x03): red stop lamp on" in daemon.output()
    with capsys.disabled():
        print(f"\nj1939 node: address claim to the next frame {claim_s * 1e3:.1f} ms on vcan0")


def wait_output(proc: Proc, what: str, timeout: float, count: int = 1) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if proc.output().count(what) >= count:
            return
        time.sleep(0.1)
    raise AssertionError(f"{proc.name} never said {what!r}:\n{proc.output()}")


def journal_times(text: str, what: str) -> list[float]:
    """The wall-clock times (s) of the daemon's journal lines that say ``what``."""
    import datetime

    out = []
    for line in text.splitlines():
        if what in line:
            stamp = datetime.datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f")
            out.append(stamp.timestamp())
    return out


@pytest.mark.timeout(400)
def test_cia402_drives_on_vcan0_bring_up_drive_replay_and_stop_by_themselves(
    tmp_path: Path,
) -> None:
    """`candrive run` and `candrive sim` for the CiA 402 robot as processes on vcan0: both
    drives brought up, a goal reached, SIGTERM's stop sequence; the candump log replays
    to the daemon's last POSE and lists the drives' events.  Then a second daemon brings
    the drives up again and is killed with SIGKILL: the drives' own watch on candrive
    stops them (EMCY 0x8130, Quick stop active) within drive.master_timeout_s."""
    require_vcan()
    # the emulated guest (TCG, beside a CPU load) can stall for longer than the shipped
    # 0.3 s heartbeat and master timeouts: 1 s here, as for the feedback timeout; and the
    # simulated drives, starved there, answer an SDO later than the shipped 0.5 s (a real
    # drive answers in milliseconds): 2 s
    cfg = shipped_vcan_config(
        tmp_path,
        "diffdrive-cia402",
        drive={"heartbeat_timeout_s": 1.0, "master_timeout_s": 1.0, "sdo_timeout_s": 2.0},
    )
    wire = Wire(cfg)
    dump = Candump(tmp_path)
    sim = Sim(cfg, tmp_path)
    try:
        daemon = Daemon(cfg, tmp_path)
        wait_output(daemon, "): in Operation enabled (", 60, count=2)
        start = journal_times(daemon.output(), "candrive differential on")[0]
        enabled = journal_times(daemon.output(), "): in Operation enabled (")
        bringup = max(enabled[:2]) - start
        wire.goal(0.8, 0.0, 0.0)
        wait_output(daemon, "arrived at", DRIVE_TIMEOUT_S)
        dist, dth = decided_error(daemon)
        assert dist <= 0.01 and dth <= 0.01
        time.sleep(0.5)
        assert daemon.stop() == 0, daemon.output()
        t_first = time.time()
        # the second daemon brings the drives up again, then dies without a word
        second = Daemon(cfg, tmp_path, name="daemon2")
        wait_output(second, "): in Operation enabled (", 60, count=2)
        t_kill = time.time()
        second.kill()
        time.sleep(2.0)
    finally:
        assert sim.stop() == 0, sim.output()
        dump.stop(signal.SIGINT)
    frames = dump.frames()
    # SIGTERM's stop sequence on the bus: target 0 for 3 ticks, Disable operation, Shutdown
    first = [f for f in frames if f[0] < t_first]
    cws = [int.from_bytes(d[:2], "little") for _, i, d in first if i == 0x201]
    assert cws[-5:] == [0x0F, 0x0F, 0x0F, 0x07, 0x06], cws[-10:]
    # replay of the first daemon's part reproduces its last POSE, and lists the drives' story
    part = tmp_path / "first.log"
    part.write_text(
        "".join(ln + "\n" for ln in dump.path.read_text().splitlines() if float(ln[1:18]) < t_first)
    )
    res = replay(cfg, part)
    assert_pose_equal(last_pose(first, wire), res["final_pose"])
    assert any("(Operation enabled" in e["text"] for e in res["device_events"])
    # after the SIGKILL: candrive's heartbeat stops, each drive's EMCY 0x8130 follows
    beats = [t for t, i, _ in frames if i == 0x77F and t >= t_first]
    last_beat = max(t for t in beats if t <= t_kill + 0.5)
    emcy = {
        i: t
        for t, i, d in frames
        if i in (0x081, 0x082) and t > last_beat and d[:2] == bytes([0x30, 0x81])
    }
    assert set(emcy) == {0x081, 0x082}, [f for f in frames if f[1] in (0x081, 0x082)]
    reaction = max(emcy.values()) - last_beat
    qsa = [
        t for t, i, d in frames
        if i == 0x181 and t > last_beat and int.from_bytes(d[:2], "little") & 0x6F == 0x07
    ]  # fmt: skip
    assert qsa, "the left drive never reported Quick stop active"
    print(
        f"cia402 on vcan0: bring-up of two drives {bringup:.2f} s after start; "
        f"candrive's last heartbeat to both drives' EMCY 0x8130 {reaction * 1e3:.0f} ms"
    )
    assert reaction <= 1.0 + 0.5  # drive.master_timeout_s (1 s here), and the guest's slack
