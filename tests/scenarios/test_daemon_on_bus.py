"""The asyncio daemon end to end on python-can's virtual bus, with the plant node."""

from __future__ import annotations

import asyncio
import itertools
import json
import math
import os
import re
import socket
import struct
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import pytest

import candrive.shell.daemon as dmod
import candrive.shell.sources as smod
from candrive.control.supervisor import Fault, State
from candrive.core.link import Link
from candrive.frames import FrameClass, HostCommand
from candrive.shell.sources import RawSocketSource, read_interval_s
from candrive.shell.systemd import SdNotify
from candrive.sim.parts import sim_part
from tests.conftest import notify_socket
from tests.daemon_harness import daemon_config, running, wait_for

PERIOD = 0.02


def arun(coro):  # type: ignore[no-untyped-def]
    # above every wait a test makes (at most 60 s), so that wait reports what it saw, and
    # below pytest's own 120 s
    return asyncio.run(asyncio.wait_for(coro, 90), debug=False)


@pytest.mark.slow
def test_goal_is_reached_and_outputs_at_their_rates(tmp_path: Path) -> None:
    async def body() -> None:
        async with running(daemon_config(tmp_path)) as (daemon, _node, host):
            t0 = host.goal(1.0, 0.5, 1.0)
            assert await wait_for(lambda: daemon.core.controller.goals_reached == 1, 30)
            t1 = time.monotonic()
            assert await wait_for(lambda: host.status()["State"] == State.ARRIVED, 0.5)
            assert host.status()["GoalsReached"] == 1
            span = t1 - t0
            for fid, cycle in ((0x180, 0.02), (0x182, 0.02), (0x181, 0.1), (0x200, 0.02)):
                n = len([1 for t, _ in host.frames(fid) if t0 <= t <= t1])
                assert n == pytest.approx(span / cycle, rel=0.2), (hex(fid), n, span / cycle)
            p = daemon.core.pose
            assert abs(p.x - 1.0) < 0.011 and abs(p.y - 0.5) < 0.011

    arun(body())


@pytest.mark.slow
def test_fault_and_deceleration_paths(tmp_path: Path) -> None:
    async def body() -> None:
        async with running(daemon_config(tmp_path)) as (daemon, node, host):
            # goal before the first feedback is covered below; here feedback flows
            host.goal(3.0, 0.0, 0.0)
            assert await wait_for(
                lambda: daemon.core.state is State.DRIVE and daemon.core.controller.v > 0.25, 10
            )
            # ESTOP: zero within 2 command periods
            t = host.control(HostCommand.ESTOP)
            await asyncio.sleep(0.3)
            await wait_for(lambda t=t: host.zero_after(t) is not None, 1.0)
            z = host.zero_after(t)
            assert z is not None and z - t <= 2 * host.tick_s(t - 1.0) + 0.02
            assert daemon.core.faults & Fault.ESTOP
            assert all(bytes(m.data[:4]) == bytes(4) for tt, m in host.frames(0x200, z))
            # CLEAR_FAULT: IDLE; a new goal drives again
            host.control(HostCommand.CLEAR_FAULT)
            assert await wait_for(lambda: daemon.core.state is State.IDLE, 2)
            host.goal(-2.0, 0.0, 0.0)
            assert await wait_for(
                lambda: daemon.core.state is State.DRIVE and abs(daemon.core.controller.v) > 0.25,
                20,
            )
            # CANCEL: decelerate, zero within v/a + 2 periods
            v0 = abs(daemon.core.controller.v)
            t = host.control(HostCommand.CANCEL)
            assert await wait_for(lambda: daemon.core.state is State.IDLE, 3)
            await wait_for(lambda t=t: host.zero_after(t) is not None, 1.0)
            z = host.zero_after(t)
            assert z is not None and z - t <= v0 / 0.5 + 2 * host.tick_s(t - 1.0) + 0.03
            # SET_POSE during a drive: STOPPING → IDLE, the pose replaced
            host.goal(2.0, 2.0, 0.0)
            assert await wait_for(
                lambda: daemon.core.state is State.DRIVE and daemon.core.controller.v > 0.2, 15
            )
            v0 = daemon.core.controller.v
            t = host.send(host.peer.encode_set_pose(5.0, 5.0, 0.0))
            assert await wait_for(lambda: daemon.core.state is State.IDLE, 3)
            await wait_for(lambda t=t: host.zero_after(t) is not None, 1.0)
            z = host.zero_after(t)
            assert z is not None and z - t <= v0 / 0.5 + 2 * host.tick_s(t - 1.0) + 0.03
            assert abs(daemon.core.pose.x - 5.0) < 0.2
            # stale feedback: the plant stops reporting; zero by the deadline + 2 periods
            host.goal(6.0, 5.0, 0.0)
            assert await wait_for(
                lambda: daemon.core.state is State.DRIVE and daemon.core.controller.v > 0.2, 15
            )
            node.feedback_enabled = False
            t_cut = time.monotonic()
            await asyncio.sleep(daemon.core.timeout_s + 0.4)
            assert daemon.core.faults & Fault.STALE_FEEDBACK
            await wait_for(lambda: host.zero_after(t_cut) is not None, 1.0)
            z = host.zero_after(t_cut)
            bound = daemon.core.timeout_s + 2 * host.tick_s(t_cut) + 0.03
            assert z is not None and z - t_cut <= bound
            host.control(HostCommand.CLEAR_FAULT)  # cause present: stays in FAULT
            await asyncio.sleep(0.1)
            assert daemon.core.state is State.FAULT
            node.feedback_enabled = True
            await asyncio.sleep(0.2)
            host.control(HostCommand.CLEAR_FAULT)
            assert await wait_for(lambda: daemon.core.state is State.IDLE, 2)

    arun(body())


@pytest.mark.slow
def test_one_far_future_feedback_frame_costs_that_frame_only(tmp_path: Path) -> None:
    """A bus that keeps sender timestamps delivers one feedback frame stamped now + 1e9 s
    carrying counts 0 (2**31 counts from the plant's: x = −214 748 m if integrated).  It
    is rejected as non_monotonic and forgotten: the frames after it integrate, nothing
    faults, the goal is reached, CLEAR_FAULT works and the pose file holds the pose."""

    async def body() -> None:
        async with running(daemon_config(tmp_path)) as (daemon, _node, host):
            assert await wait_for(lambda: daemon.core.has_feedback, 10)
            host.goal(1.0, 0.0, 0.0)
            assert await wait_for(lambda: daemon.core.state is State.DRIVE, 10)
            sender = can.Bus(
                interface="virtual",
                channel=daemon.channel,
                preserve_timestamps=True,
                ignore_config=True,
            )
            try:
                data = host.peer.pack({"left_count": 0, "right_count": 0})[0].data
                sender.send(
                    can.Message(
                        arbitration_id=0x100,
                        is_extended_id=False,
                        data=data,
                        timestamp=time.time() + 1e9,
                    )
                )
            finally:
                sender.shutdown()

            def frames() -> dict[str, int]:
                return daemon.core.snapshot(time.monotonic()).frames

            assert await wait_for(lambda: frames()["non_monotonic"] == 1, 5)
            fed = frames()["feedback"]
            assert await wait_for(lambda: frames()["feedback"] >= fed + 50, 10)
            assert await wait_for(lambda: daemon.core.controller.goals_reached == 1, 30)
            assert daemon.core.faults == Fault(0)
            p = daemon.core.pose
            assert abs(p.x - 1.0) < 0.011 and abs(p.y) < 0.011
            assert frames()["non_monotonic"] == 1 and daemon.core.snapshot(0.0).gaps == 0
            host.control(HostCommand.ESTOP)
            assert await wait_for(lambda: daemon.core.state is State.FAULT, 2)
            host.control(HostCommand.CLEAR_FAULT)
            assert await wait_for(lambda: daemon.core.state is State.IDLE, 2)
        saved = json.loads((tmp_path / "pose.json").read_text())
        assert abs(saved["x"] - 1.0) < 0.02, saved

    arun(body())


@pytest.mark.slow
def test_goal_before_first_feedback_is_refused(tmp_path: Path) -> None:
    async def body() -> None:
        async with running(daemon_config(tmp_path), sim=False) as (daemon, _node, host):
            host.goal(1.0, 0.0, 0.0)
            await asyncio.sleep(0.3)
            assert daemon.core.counters.goals_refused == 1
            assert daemon.core.state is State.IDLE
            cmds = host.frames(0x200)
            assert cmds and all(bytes(m.data[:4]) == bytes(4) for _, m in cmds)
            assert host.status()["Warnings"] & 1  # NO_FEEDBACK_YET

    arun(body())


@pytest.mark.slow
def test_sigterm_path_zero_three_times_and_persist(tmp_path: Path) -> None:
    cfg = daemon_config(tmp_path)

    async def body() -> None:
        async with running(cfg) as (daemon, _node, host):
            host.goal(5.0, 0.0, 0.0)
            assert await wait_for(lambda: daemon.core.controller.v > 0.25, 10)
            t_stop = time.monotonic()
            daemon.request_stop()
            await asyncio.sleep(0.2)
            after = host.frames(0x200, t_stop)
            zeros = [t for t, m in after if bytes(m.data[:4]) == bytes(4)]
            assert len(zeros) >= 3
            assert all(bytes(m.data[:4]) == bytes(4) for t, m in after if t >= zeros[0])
            saved = json.loads(cfg.state.file.read_text())
            assert abs(saved["x"] - daemon.core.pose.x) < 1e-9
        assert_totals_add_up(daemon)

    arun(body())


@pytest.mark.slow
def test_a_stop_between_a_commands_forming_and_its_send_lets_only_zeros_out(
    tmp_path: Path,
) -> None:
    """The interleaving of issue 31, made deterministic: the stop is requested (what the
    loop does when it handles SIGTERM) right after a tick has formed a non-zero command,
    before the send task has taken it from the queue.  That command never reaches the
    bus, and every command after the one formed before it is a zero (alive counters, in
    the order the bus carried them: no timing involved)."""
    cfg = daemon_config(tmp_path)
    victim: list[bytes] = []

    async def body() -> None:
        async with running(cfg) as (daemon, _node, host):
            core = daemon.core
            tick = core.tick
            armed = asyncio.Event()

            def tick_then_stop(now: float) -> list[Any]:
                frames = tick(now)
                cmd = next(f for f in frames if f.arbitration_id == 0x200)
                if armed.is_set() and not victim and bytes(cmd.data[:4]) != bytes(4):
                    victim.append(bytes(cmd.data))
                    daemon.request_stop()  # the frame is in the send queue: a stop now
                return frames

            core.tick = tick_then_stop  # type: ignore[method-assign]
            host.goal(5.0, 0.0, 0.0)
            assert await wait_for(lambda: core.controller.v > 0.25, 10)
            armed.set()
            assert await wait_for(lambda: bool(victim), 5)
            await asyncio.sleep(0.2)
        seen = [bytes(m.data) for _, m in host.frames(0x200)]
        alive = victim[0][4]
        assert victim[0] not in seen, "the command formed before the stop was sent"
        assert all(d[4] != alive for d in seen[-20:]), seen[-20:]
        before = max(i for i, d in enumerate(seen) if 1 <= (alive - d[4]) % 256 <= 50)
        after = seen[before + 1 :]
        assert len(after) >= 3 and all(d[:4] == bytes(4) for d in after), (victim, after)
        assert daemon.core.counters.withheld_at_stop >= 1
        assert_totals_add_up(daemon)

    arun(body())


@pytest.mark.slow
def test_a_stop_sequence_that_cannot_be_formed_still_sends_the_zero_command(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """A defect in a machine (its stop step raises) is logged, and the state-free zero
    command goes out instead: the wheels are not left on their last command."""
    cfg = daemon_config(tmp_path)

    async def body() -> None:
        async with running(cfg) as (daemon, _node, host):
            core = daemon.core

            def broken(now: float) -> Any:
                raise RuntimeError("a defect in a machine")

            host.goal(5.0, 0.0, 0.0)
            assert await wait_for(lambda: core.controller.v > 0.25, 10)
            core.stop_step = broken  # type: ignore[method-assign]
            t_stop = time.monotonic()
            daemon.request_stop()
            await asyncio.sleep(0.2)
            after = host.frames(0x200, t_stop)
            assert after and bytes(after[-1][1].data[:4]) == bytes(4), after

    arun(body())
    assert "stop sequence not formed: the zero command instead" in caplog.text


@pytest.mark.slow
def test_the_stop_is_bounded_at_the_slowest_command_rate(tmp_path: Path) -> None:
    """Issue 29, item 6: the stop's zero commands are one period apart, but never more
    than ``STOP_GAP_MAX_S``.  At the slowest rate ``check`` accepts (1 Hz) the stop ends
    in a fraction of a second, not after two periods (at 1e-300 Hz it never ended).
    Without the bound its two waits of one period each alone take 2 s."""
    cfg = daemon_config(tmp_path, command_rate_hz=1.0)
    took: list[float] = []

    async def body() -> None:
        async with running(cfg) as (daemon, _node, host):
            assert await wait_for(lambda: bool(host.frames(0x200)), 10)
            t0 = time.monotonic()
            daemon.request_stop()
            assert await wait_for(lambda: daemon.port.bus is None, 10)
            took.append(time.monotonic() - t0)
            assert daemon.totals.zero_at_stop >= 3
            assert_totals_add_up(daemon)

    arun(body())
    assert dmod.STOP_GAP_MAX_S < 0.5
    assert took[0] < 2.0 - 0.1, took


def assert_totals_add_up(daemon: Any) -> None:
    """The stop's totals: every frame the ticks formed was sent, not sent, lost with
    the bus, withheld at the stop or still queued ("built 217 … not sent 695" did not
    add up: the frames not sent counted the outputs, the built ones only commands)."""
    line = daemon.summary()
    formed = int(re.search(r"frames formed (\d+)", line).group(1))  # type: ignore[union-attr]
    parts = [
        int(re.search(rf"{what} (\d+)", line).group(1))  # type: ignore[union-attr]
        for what in ("sent", "not sent", "lost with the bus", "withheld at the stop",
                     "still queued at the stop")
    ]  # fmt: skip
    assert formed > 0 and formed == sum(parts), line
    c = daemon.core.counters
    assert parts == [
        daemon.totals.sent,
        c.send_dropped,
        daemon.totals.lost_with_bus,
        c.withheld_at_stop,
        daemon.totals.left_queued,
    ]
    assert daemon.totals.zero_at_stop == 3  # one command frame per zero, three times


@pytest.mark.parametrize("abstract", [False, True])
@pytest.mark.slow
def test_sd_notify_sequence(tmp_path: Path, abstract: bool) -> None:
    sock, addr = notify_socket(tmp_path, abstract)
    sock.setblocking(False)
    env = {"NOTIFY_SOCKET": addr, "WATCHDOG_USEC": "200000", "WATCHDOG_PID": str(os.getpid())}
    got: list[tuple[float, str]] = []

    async def body() -> None:
        async def drain() -> None:
            while True:
                try:
                    while True:
                        got.append((time.monotonic(), sock.recv(4096).decode()))
                except BlockingIOError:
                    pass
                await asyncio.sleep(0.005)

        d = asyncio.create_task(drain())
        async with running(daemon_config(tmp_path), notifier=SdNotify(env)):
            await asyncio.sleep(1.5)
        await asyncio.sleep(0.1)
        d.cancel()

    arun(body())
    sock.close()
    texts = [m for _, m in got]
    assert texts[0].startswith("READY=1")
    wd = [t for t, m in got if m == "WATCHDOG=1"]
    assert len(wd) >= 10
    gaps = [b - a for a, b in itertools.pairwise(wd)]
    assert max(gaps) < 0.2 and min(gaps) > 0.05  # every half of WATCHDOG_USEC
    assert any(m.startswith("STATUS=") for m in texts[1:])
    assert texts[-1].startswith("STOPPING=1")
    assert all(not m.startswith("STOPPING") for m in texts[:-1])


@pytest.mark.slow
def test_a_notify_socket_nobody_reads_never_stalls_the_loop(tmp_path: Path) -> None:
    """Its queue fills after ~10 datagrams; WATCHDOG=1 is then dropped, never waited on."""
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    addr = str(tmp_path / "notify.sock")
    sock.bind(addr)
    env = {"NOTIFY_SOCKET": addr, "WATCHDOG_USEC": "20000", "WATCHDOG_PID": str(os.getpid())}
    notifier = SdNotify(env)

    async def body() -> None:
        async with running(daemon_config(tmp_path), notifier=notifier) as (daemon, _n, host):
            t0 = host.goal(0.5, 0.0, 0.0)
            assert await wait_for(lambda: daemon.core.controller.goals_reached == 1, 20)
            cmds = host.frames(0x200, t0)
            span = cmds[-1][0] - cmds[0][0]
            assert len(cmds) == pytest.approx(span / PERIOD, rel=0.2)

    arun(body())
    sock.close()
    assert notifier.dropped > 50  # WATCHDOG=1 every 10 ms, nobody reading


@pytest.mark.parametrize(
    "content",
    [
        "",
        "{",
        "garbage\x00",
        '{"version": 1, "x": 1}',
        '{"version": 1, "x": "nan", "y": 0, "theta": 0}',
    ],
)
@pytest.mark.slow
def test_corrupt_state_file_does_not_stop_the_daemon(tmp_path: Path, content: str) -> None:
    cfg = daemon_config(tmp_path)
    cfg.state.file.write_text(content)

    async def body() -> None:
        async with running(cfg) as (daemon, _node, host):
            assert daemon.core.pose.x == 0.0
            host.goal(0.3, 0.0, 0.0)
            assert await wait_for(lambda: daemon.core.controller.goals_reached == 1, 20)

    arun(body())
    assert list(tmp_path.glob("pose.json.corrupt-*"))


@pytest.mark.slow
def test_bus_closing_under_the_daemon(tmp_path: Path) -> None:
    async def body() -> None:
        async with running(daemon_config(tmp_path)) as (daemon, _node, host):
            host.goal(2.0, 0.0, 0.0)
            assert await wait_for(lambda: daemon.core.controller.v > 0.2, 10)
            daemon.bus.shutdown()  # closed under it
            assert await wait_for(lambda: daemon.core.faults & Fault.BUS_ERROR, 2)
            reopened = (Link.REOPENED, Link.UP)
            assert await wait_for(lambda: daemon.core.link_state in reopened, 3)
            # it reopened, receives again, and sends only zero until CLEAR_FAULT
            t = time.monotonic()
            await asyncio.sleep(0.3)
            cmds = host.frames(0x200, t)
            assert cmds and all(bytes(m.data[:4]) == bytes(4) for _, m in cmds)
            host.control(HostCommand.CLEAR_FAULT)
            assert await wait_for(lambda: daemon.core.state is State.IDLE, 2)
            host.goal(0.0, 0.0, 0.0)
            assert await wait_for(lambda: daemon.core.controller.goals_reached >= 1, 20)

    arun(body())


@pytest.mark.timeout(300)
@pytest.mark.slow
def test_sigkill_then_restore(tmp_path: Path) -> None:
    """Killed with SIGKILL after ≥ 3 m of driving; the restart restores the saved pose."""
    import signal
    import subprocess
    import sys

    from tests.conftest import ROOT

    state = tmp_path / "pose.json"
    out = tmp_path / "last_pose.txt"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.Popen(
        [sys.executable, "-m", "tests.proc_drive", "--state", str(state), "--pose-out", str(out)],
        cwd=ROOT,
        env=env,
    )
    try:
        end = time.monotonic() + 120  # 3 m at 0.3 m/s: 10 s idle, much longer starved
        x = 0.0
        while time.monotonic() < end:
            time.sleep(0.05)
            if out.exists():
                try:
                    x = float(out.read_text().split(",")[0])
                except (ValueError, IndexError):
                    continue
                if x >= 3.0:
                    break
        assert x >= 3.0, "did not drive 3 m"
        p.send_signal(signal.SIGKILL)
        p.wait(10)
    finally:
        if p.poll() is None:
            p.kill()
    last = [float(v) for v in out.read_text().split(",")]
    rep = tmp_path / "restored.txt"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "tests.proc_drive",
            "--state",
            str(state),
            "--pose-out",
            str(rep),
            "--report",
        ],
        cwd=ROOT,
        env=env,
        check=True,
        timeout=30,
    )
    restored = [float(v) for v in rep.read_text().split(",")]
    bound = 1.0 * (1.0 + 0.5)  # max_wheel_speed_mps × (state.interval_s + 0.5 s)
    err = ((restored[0] - last[0]) ** 2 + (restored[1] - last[1]) ** 2) ** 0.5
    assert err <= bound, (restored, last)
    assert restored[0] > 1.0  # without persistence it would start at the origin


@pytest.mark.timeout(400)
@pytest.mark.slow
def test_fault_injection(tmp_path: Path) -> None:
    """10,000 frames of every rejected class among good feedback; ignored classes filtered."""
    import random

    import can

    from candrive.codec.peer import Peer
    from candrive.odometry import DiffGeometry, DiffOdometry
    from candrive.robot import load_config, load_robot
    from tests.conftest import ROOT, to_raw

    cfg = daemon_config(tmp_path)
    codec = Peer(load_robot(load_config(ROOT / "config" / "diffdrive.yaml")).codec)
    rng = random.Random(42)
    n_each = 10_000
    classes = [
        "empty",
        "wrong_dlc",
        "out_of_range",
        "non_monotonic",
        "glitch",
        "remote",
        "fd_unexpected",
        "extended_collision",
    ]
    plan = [c for c in classes for _ in range(n_each)]
    rng.shuffle(plan)

    async def body() -> None:
        async with running(cfg, sim=False) as (daemon, _node, host):
            cl = cr = 2**31 - 1_000_000
            expect = DiffOdometry(
                DiffGeometry(0.4, 1e-4, 1.0), cycle_us=10_000, feedback_timeout_us=200_000
            )
            t_fake = 0
            last_good = None

            def good() -> can.Message:
                nonlocal cl, cr, t_fake, last_good
                cl += rng.randrange(20, 60)
                cr += rng.randrange(20, 60)
                t_fake += 10_000
                expect.feed(t_fake, to_raw(cl, 32, True), to_raw(cr, 32, True))
                f = codec.pack(
                    {"left_count": to_raw(cl, 32, True), "right_count": to_raw(cr, 32, True)}
                )[0]
                last_good = f.data
                return can.Message(arbitration_id=0x100, is_extended_id=False, data=f.data)

            def bad(kind: str) -> can.Message | None:
                if kind == "empty":
                    return can.Message(arbitration_id=0x100, is_extended_id=False, data=b"")
                if kind == "wrong_dlc":
                    return can.Message(
                        arbitration_id=0x100, is_extended_id=False, data=bytes(rng.randrange(1, 8))
                    )
                if kind == "out_of_range":
                    return can.Message(
                        arbitration_id=0x301,
                        is_extended_id=False,
                        data=bytes([rng.randrange(5, 256)]),
                    )
                if kind == "glitch":
                    data = codec.pack(
                        {
                            "left_count": to_raw(cl + rng.randrange(10**6, 10**9), 32, True),
                            "right_count": to_raw(cr, 32, True),
                        }
                    )[0].data
                    return can.Message(arbitration_id=0x100, is_extended_id=False, data=data)
                if kind == "remote":
                    return can.Message(
                        arbitration_id=0x100, is_extended_id=False, is_remote_frame=True, dlc=8
                    )
                if kind == "fd_unexpected":
                    return can.Message(
                        arbitration_id=0x100, is_extended_id=False, is_fd=True, data=bytes(16)
                    )
                if kind == "extended_collision":
                    return can.Message(arbitration_id=0x100, is_extended_id=True, data=bytes(8))
                return None  # non_monotonic: injected below, with an old timestamp

            sent = 0
            ignored = 0
            own = 0
            baseline_seen = False
            for k, kind in enumerate(plan):
                host.bus.send(good())
                m = bad(kind)
                if m is None:
                    # the virtual bus stamps frames itself, so time going backwards is fed
                    # to the daemon's own receive handler, with a timestamp older than any
                    # accepted frame (after the baseline, so order does not matter)
                    old = can.Message(
                        arbitration_id=0x100, is_extended_id=False, data=last_good, timestamp=1.0
                    )
                    if not baseline_seen:
                        assert await wait_for(lambda: daemon.core.has_feedback, 10)
                        baseline_seen = True
                    daemon._deliver([(old, 1_000_000, time.monotonic())])  # as a source would
                else:
                    host.bus.send(m)
                sent += 2 if m is not None else 1
                if k % 7 == 0:  # ignored classes: other ECUs (filtered) and our own outputs
                    host.bus.send(
                        can.Message(arbitration_id=0x123, is_extended_id=False, data=bytes(8))
                    )
                    host.bus.send(
                        can.Message(arbitration_id=0x180, is_extended_id=False, data=bytes(8))
                    )
                    ignored += 1
                    own += 1
                    sent += 2
                if k % 200 == 0:
                    await asyncio.sleep(0.001)
            assert await wait_for(
                lambda: daemon.totals.received + daemon.frames_filtered >= sent + n_each, 120
            )
            await asyncio.sleep(0.2)
            frames = daemon.core.snapshot(0.0).frames
            for c in classes:
                assert frames[c] == n_each, (c, frames[c])
            assert frames["feedback"] == len(plan)
            # another node's frames on our IDs pass the filter, to be noticed (a warning)
            assert frames["unknown_id"] == 0 and frames["own_output"] == own
            assert daemon.frames_filtered == ignored
            p = daemon.core.pose
            assert (p.x, p.y, p.theta) == tuple(expect.pose)
            assert daemon.core.snapshot(0.0).rejected == 8 * n_each

    asyncio.run(asyncio.wait_for(body(), 180))


@pytest.mark.slow
def test_send_failures_become_a_bus_error(tmp_path: Path) -> None:
    import errno

    import can

    async def body() -> None:
        async with running(daemon_config(tmp_path)) as (daemon, _node, host):
            real_send = daemon.bus.send

            def failing(msg: can.Message, timeout: float | None = None) -> None:
                raise can.CanOperationError("No buffer space available", errno.ENOBUFS)

            daemon.bus.send = failing
            await asyncio.sleep(0.25)
            assert daemon.core.counters.send_dropped > 5  # counted, SEND_DROPPED
            assert not daemon.core.faults
            await asyncio.sleep(0.6)  # persistent: a BUS_ERROR fault
            assert daemon.core.faults & Fault.BUS_ERROR
            daemon.bus.send = real_send
            await asyncio.sleep(0.2)
            host.control(HostCommand.CLEAR_FAULT)
            assert await wait_for(lambda: daemon.core.state is State.IDLE, 2)

    arun(body())


class PairBus(can.BusABC):
    """A bus whose ``socket`` is one end of a Unix datagram pair, standing in for the raw
    CAN socket (this kernel has none; the vcan tier runs the real one).  It records what
    the daemon sends, with the monotonic time."""

    def __init__(self, sock: socket.socket) -> None:
        super().__init__(channel="pair")
        self.socket = sock
        self.sent: list[tuple[float, can.Message]] = []

    def _recv_internal(self, timeout: float | None) -> tuple[None, bool]:
        return None, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append((time.monotonic(), msg))


@pytest.fixture
def pair(monkeypatch: pytest.MonkeyPatch) -> Iterator[tuple[socket.socket, PairBus]]:
    """(the writing end, the bus the daemon opens), the daemon reading as on socketcan;
    both ends closed afterwards."""
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    a.setblocking(False)
    b.setsockopt(socket.SOL_SOCKET, 35, 1)  # SO_TIMESTAMPNS
    bus = PairBus(b)
    monkeypatch.setattr(dmod, "open_bus", lambda *a, **k: bus)
    monkeypatch.setattr(smod, "raw_can_socket", lambda bus: bus.socket)
    yield a, bus
    a.close()
    b.close()


def test_frames_queued_at_stop_go_into_the_persisted_pose(
    tmp_path: Path, pair: tuple[socket.socket, PairBus]
) -> None:
    """SIGTERM while frames wait in the socket: they are read (after the zero commands)
    before the pose is persisted.  A Unix datagram pair stands in for the raw CAN socket
    (this kernel has none; the vcan tier runs the real one)."""
    a, _bus = pair
    cfg = daemon_config(tmp_path)

    async def body() -> dmod.Daemon:
        d = dmod.Daemon(cfg, interface="socketcan", notifier=SdNotify({}), restore=False)
        task = asyncio.create_task(d.run())
        await asyncio.sleep(0.2)
        # sent and stopped with no await between: no tick reads them, only the stop does
        for k in range(8):
            a.send(struct.pack("=IB3xii", 0x100, 8, 100 * k, 110 * k))
            time.sleep(0.001)  # distinct kernel timestamps
        d.request_stop()
        await task
        return d

    d = arun(body())
    assert d.core is not None and d.core.snapshot(0.0).frames["feedback"] == 8
    saved = json.loads(cfg.state.file.read_text())
    assert saved["counts"] == [700, 770]
    assert saved["x"] == pytest.approx(0.0735, abs=1e-3)  # (700 + 770) / 2 counts


@pytest.mark.parametrize("rate_hz", [50.0, 10.0])
@pytest.mark.slow
def test_the_raw_socket_is_read_at_the_ticks(
    tmp_path: Path,
    rate_hz: float,
    pair: tuple[socket.socket, PairBus],
) -> None:
    """On socketcan the daemon reads the socket just before each tick (every 20 ms at
    most, when the command period is longer), not once per frame.  200 Hz feedback
    arrives; every frame is counted, the reads follow the ticks, and when the feedback
    stops, stale feedback is declared by the deadline (from the last frame's receipt) plus
    two periods, as with a read per frame."""
    a, bus = pair
    cfg = daemon_config(tmp_path, command_rate_hz=rate_hz, feedback_timeout_s=0.2)
    period = 1.0 / rate_hz
    reads: list[float] = []

    async def body() -> tuple[dmod.Daemon, float, float | None]:
        d = dmod.Daemon(cfg, interface="socketcan", notifier=SdNotify({}), restore=False)
        real = d._read_pending

        def counted() -> int:
            reads.append(time.monotonic())
            return real()

        d._read_pending = counted  # type: ignore[method-assign]
        task = asyncio.create_task(d.run())
        await asyncio.sleep(0.2)
        t_last = 0.0
        t_end = time.monotonic() + 1.5
        k = 0
        while time.monotonic() < t_end:
            a.send(struct.pack("=IB3xii", 0x100, 8, 3 * k, 4 * k))
            t_last = time.monotonic()
            k += 1
            await asyncio.sleep(0.005)
        sent = k
        stale_at = None
        while time.monotonic() < t_last + 1.0:
            assert d.core is not None
            if stale_at is None and d.core.faults & Fault.STALE_FEEDBACK:
                stale_at = time.monotonic()
            await asyncio.sleep(0.002)
        assert d.core is not None and d.core.snapshot(0.0).frames["feedback"] == sent
        d.request_stop()
        await task
        return d, t_last, stale_at

    d, t_last, stale_at = arun(body())
    assert d.core is not None
    spans = [r for r in reads if r < t_last]
    rate = (len(spans) - 1) / (spans[-1] - spans[0])
    interval = read_interval_s(period)
    assert rate == pytest.approx(1.0 / interval, rel=0.2), rate
    assert interval == pytest.approx(min(period, 0.02))
    assert stale_at is not None
    assert stale_at - t_last <= d.core.timeout_s + 2 * period + 0.02
    assert stale_at - t_last >= d.core.timeout_s - 0.01
    # the zero command follows at once (no goal here, so every command is zero)
    assert all(bytes(m.data[:4]) == bytes(4) for t, m in bus.sent if m.arbitration_id == 0x200)


def test_a_backlog_is_read_at_once_and_equals_frame_by_frame(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, pair: tuple[socket.socket, PairBus]
) -> None:
    """3000 frames queue at once (a stalled loop, a full bus): the tick reads the first
    64 with recvmsg and the rest with recvmmsg as arrays, and the next reads go straight
    to arrays.  Every frame counts, and the pose is what a core fed frame by frame gets."""
    from candrive.core.drive import DriveCore
    from candrive.frames import FrameArrays, RawFrame
    from candrive.robot import load_robot
    from candrive.shell.recvmmsg import BatchReader

    a, _bus = pair
    a.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 << 20)
    cfg = daemon_config(tmp_path)
    reads: list[int] = []
    real_read = BatchReader.read

    def counted(self: BatchReader, limit: int, fallback_us: int):  # type: ignore[no-untyped-def]
        got = real_read(self, limit, fallback_us)
        reads.append(len(got[0]))
        return got

    monkeypatch.setattr(BatchReader, "read", counted)
    seen: list[tuple[RawFrame, int]] = []  # what reached the core, with the kernel's stamps
    receive = DriveCore.receive

    def recorded(self: DriveCore, frames):  # type: ignore[no-untyped-def]
        if isinstance(frames, FrameArrays):
            seen.extend((frames.frame(i), int(frames.t_us[i])) for i in range(len(frames)))
        else:
            seen.extend((f, t) for f, t, _ in frames)
        receive(self, frames)

    monkeypatch.setattr(DriveCore, "receive", recorded)
    n = 3000
    payloads = [struct.pack("=IB3xii", 0x100, 8, 3 * k, 4 * k + (k % 7)) for k in range(n)]

    async def body() -> dmod.Daemon:
        d = dmod.Daemon(cfg, interface="socketcan", notifier=SdNotify({}), restore=False)
        task = asyncio.create_task(d.run())
        await asyncio.sleep(0.2)
        for p in payloads[:2000]:  # no await: all of it queues before the next tick
            a.send(p)
        await asyncio.sleep(0.1)
        for p in payloads[2000:]:
            a.send(p)
        await asyncio.sleep(0.1)
        d.request_stop()
        await task
        return d

    d = arun(body())
    assert d.core is not None
    counts = d.core.snapshot(0.0).frames
    # (frames sent back to back can share a microsecond: those are non_monotonic)
    assert counts["feedback"] + counts["non_monotonic"] == n == d.totals.received
    assert counts["feedback"] > n // 2
    # the first 64 of a burst by recvmsg, the rest as arrays (after an empty read, the
    # next burst starts with recvmsg again)
    assert reads[0] == 2000 - 64 and sum(reads) in (n - 64, n - 128), reads
    assert [bytes(f.data) for f, _ in seen] == [p[8:] for p in payloads]
    ref = DriveCore(cfg, load_robot(cfg))
    ref.receive([(f, t, 1.0) for f, t in seen])
    assert ref.snapshot(1.0).frames == counts
    for x, y in zip(ref.pose, d.core.pose, strict=True):
        assert x == pytest.approx(y, abs=1e-9)


@pytest.mark.slow
def test_without_kernel_timestamps_frames_are_read_as_they_come(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, pair: tuple[socket.socket, PairBus]
) -> None:
    """If the kernel gave no receive timestamps, frames waiting for the tick would lose
    their times; the daemon then reads each frame as it arrives (``loop.add_reader``)
    and stamps it with the wall clock.  Every frame counts, the pose integrates, and the
    reads follow the frames, not the ticks."""
    from candrive.shell.recvmmsg import SocketReader

    a, bus = pair
    bus.socket.setsockopt(socket.SOL_SOCKET, 35, 0)  # no SO_TIMESTAMPNS on this socket
    real_init = SocketReader.__init__

    def unstamped(self: SocketReader, sock: socket.socket) -> None:
        real_init(self, sock)
        sock.setsockopt(socket.SOL_SOCKET, 35, 0)
        self.timestamped = False  # as when the kernel refuses the option

    monkeypatch.setattr(SocketReader, "__init__", unstamped)
    cfg = daemon_config(tmp_path)
    reads: list[int] = []

    async def body() -> dmod.Daemon:
        d = dmod.Daemon(cfg, interface="socketcan", notifier=SdNotify({}), restore=False)
        real = RawSocketSource.read_pending

        def counted(self: RawSocketSource) -> int:
            n = real(self)
            reads.append(n)
            return n

        monkeypatch.setattr(RawSocketSource, "read_pending", counted)
        task = asyncio.create_task(d.run())
        await asyncio.sleep(0.2)
        for k in range(100):  # 500 Hz for 0.2 s
            a.send(struct.pack("=IB3xii", 0x100, 8, 3 * k, 4 * k))
            await asyncio.sleep(0.002)
        await asyncio.sleep(0.1)
        d.request_stop()
        await task
        return d

    d = arun(body())
    assert d.core is not None
    assert d.core.snapshot(0.0).frames["feedback"] == 100
    assert d.core.pose.x > 0.0
    # read on arrival: most reads found one frame (at the ticks alone, they would be 10)
    assert sum(1 for n in reads if n == 1) >= 60, reads


@pytest.mark.slow
def test_j1939_machine_reaches_a_goal(tmp_path: Path) -> None:
    """``candrive run`` and ``candrive sim`` on J1939: feedback with the machine ECU's ID
    from the DBC, our commands with our source address, a goal addressed to us."""
    import dataclasses

    from candrive.robot import load_config, load_robot
    from tests.conftest import ROOT

    cfg = load_config(ROOT / "tests" / "data" / "j1939-articulated.yaml")
    cfg = dataclasses.replace(
        cfg,
        state=dataclasses.replace(cfg.state, file=tmp_path / "pose.json"),
        control=dataclasses.replace(cfg.control, feedback_timeout_s=1.0),
    )
    robot = load_robot(cfg)
    sim = sim_part(robot.facts.name)
    plant = sim.plant_params(cfg, robot.roles, sim.demo_imperfections)

    async def body() -> None:
        async with running(cfg, plant=plant) as (daemon, _node, host):

            def seen(c: str) -> int:
                return int(daemon.core.snapshot(time.monotonic()).frames[c])

            assert await wait_for(lambda: seen("feedback") > 5, 10)
            host.goal(3.0, 0.0, 0.0)
            assert await wait_for(lambda: daemon.core.controller.goals_reached == 1, 45)
            assert abs(daemon.core.pose.x - 3.0) < 0.11
            cmds = host.frames(0x0CEF2780)  # PGN 0xEF00 to DA 0x27, SA 0x80, priority 3
            assert cmds and all(m.is_extended_id for _, m in cmds)
            assert host.frames(0x0CFF1027)  # the machine's feedback, the DBC's ID
            assert seen("command_input") >= 1

    arun(body())


@pytest.mark.slow
def test_articulated_feedback_from_two_messages_reaches_a_goal(tmp_path: Path) -> None:
    """Speed (20 ms) and joint angle (50 ms) in two messages from the sim node, each at
    its own cycle: the daemon integrates both and drives the machine to a goal."""
    import dataclasses

    from candrive.robot import load_config, load_robot
    from candrive.sim.parts import Imperfections
    from tests.conftest import ROOT

    cfg = load_config(ROOT / "tests" / "data" / "articulated-split.yaml")
    cfg = dataclasses.replace(
        cfg,
        state=dataclasses.replace(cfg.state, file=tmp_path / "pose.json", interval_s=0.2),
        control=dataclasses.replace(cfg.control, feedback_timeout_s=1.0),  # a loaded machine
    )
    robot = load_robot(cfg)
    imp = Imperfections(latency_s=0.02, tau_s=0.1, max_accel_mps2=1.0)
    plant = sim_part(robot.facts.name).plant_params(cfg, robot.roles, imp)

    async def body() -> None:
        async with running(cfg, plant=plant) as (daemon, node, host):
            assert await wait_for(lambda: daemon.core.has_feedback, 10)
            t0 = host.goal(8.0, 1.0, 0.2)
            reached = await wait_for(lambda: daemon.core.controller.goals_reached == 1, 60)
            # a run beside a CPU load once saw no arrival in the test's 60 s: say why
            assert reached, daemon.core.snapshot(time.monotonic())
            t1 = time.monotonic()
            n_speed = len(host.frames(0x110, t0)) - len(host.frames(0x110, t1))
            n_joint = len(host.frames(0x118, t0)) - len(host.frames(0x118, t1))
            # each message at its own cycle (20 ms, 50 ms): judged by their ratio, which a
            # loaded machine's late wake-ups leave alone, not by the wall time
            assert n_joint > 20 and n_speed / n_joint == pytest.approx(0.05 / 0.02, rel=0.2)
            snap = daemon.core.snapshot(time.monotonic())
            assert snap.frames["non_monotonic"] == 0 and snap.faults == Fault.NONE
            p = daemon.core.pose
            assert math.hypot(p.x - 8.0, p.y - 1.0) < cfg.control.position_tolerance_m + 0.01
            truth = node.plant.pose
            assert math.hypot(truth.x - p.x, truth.y - p.y) < 0.2

    arun(body())


@pytest.mark.slow
def test_the_fd_robot_reaches_a_goal_with_fd_frames_both_ways(tmp_path: Path) -> None:
    """config/diffdrive-fd.yaml: the sim's feedback and the daemon's wheel commands are
    CAN FD frames (the commands with BRS), the host's classic frames still work."""
    import dataclasses

    from candrive.robot import load_config
    from tests.conftest import ROOT

    base = daemon_config(tmp_path)
    cfg = load_config(ROOT / "config" / "diffdrive-fd.yaml")
    cfg = dataclasses.replace(cfg, state=base.state, control=base.control)

    async def body() -> None:
        async with running(cfg) as (daemon, _node, host):
            host.goal(0.5, 0.2, 0.5)
            assert await wait_for(lambda: daemon.core.controller.goals_reached == 1, 30)
            fb = host.frames(0x100)
            cmd = host.frames(0x200)
            assert fb and all(m.is_fd and len(m.data) == 16 for _, m in fb)
            assert cmd and all(m.is_fd and m.bitrate_switch and len(m.data) == 12 for _, m in cmd)
            assert all(not m.is_fd for _, m in host.frames(0x180))
            snap = daemon.core.snapshot(time.monotonic())
            assert snap.frames[FrameClass.FD_UNEXPECTED.value] == 0 and snap.rejected == 0
            assert snap.frames[FrameClass.FEEDBACK.value] > 50
            p = daemon.core.pose
            assert abs(p.x - 0.5) < 0.011 and abs(p.y - 0.2) < 0.011

    arun(body())
