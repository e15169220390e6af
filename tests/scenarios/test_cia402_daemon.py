"""The daemon as a CANopen master of simulated CiA 402 drives (python canopen's LocalNode:
an independent stack) on the virtual bus: bring-up, driving, the drives' faults, ESTOP,
CLEAR_FAULT, the stop sequence; and replay of what the host recorded."""

from __future__ import annotations

import asyncio
import json
import logging
import re
import struct
import time
from pathlib import Path
from typing import Any

import pytest

from candrive.cli import main
from candrive.control.supervisor import Fault, State, Warn
from candrive.frames import HostCommand
from candrive.robot import load_robot
from candrive.sim import canopen_drive as cd
from tests.cia402_rig import cia402_config, drive, running, wait_for

BRINGUP_S = 15.0  # two drives' bring-up, on a loaded machine (0.6 s when idle)
DRIVE_S = 40.0
RPDO = {"left": 0x201, "right": 0x202}
OE = cd.State.OPERATION_ENABLED


def ready(daemon: object) -> bool:
    core = daemon.core  # type: ignore[attr-defined]
    return (
        core is not None and core.devices is not None and core.devices.ready and core.has_feedback
    )


async def arrive(daemon: object, host: object, x: float, y: float, th: float) -> bool:
    core = daemon.core  # type: ignore[attr-defined]
    before = core.goals_reached
    host.goal(x, y, th)  # type: ignore[attr-defined]
    return await wait_for(lambda: core.goals_reached > before, DRIVE_S)


def replay_json(cfg_path: Path, log: Path, capsys: pytest.CaptureFixture[str]) -> dict:  # type: ignore[type-arg]
    capsys.readouterr()
    assert main(["replay", "--config", str(cfg_path), str(log), "--json"]) == 0
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


@pytest.mark.slow
def test_bringup_then_a_goal_and_replay_reproduces_the_pose_and_lists_the_events(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = cia402_config(tmp_path)
    caplog.set_level(logging.INFO, logger="candrive")

    async def go() -> tuple[object, float, Path]:
        async with running(cfg) as (daemon, robot, host):
            assert await wait_for(lambda: daemon.core is not None, 5)
            core = daemon.core
            assert core is not None
            # not ready: DRIVE_NOT_READY until both drives are in Operation enabled
            assert core.warnings(time.monotonic()) & Warn.DRIVE_NOT_READY
            t0 = time.monotonic()
            assert await wait_for(lambda: ready(daemon), BRINGUP_S)
            took = time.monotonic() - t0
            assert not core.warnings(time.monotonic()) & Warn.DRIVE_NOT_READY
            assert drive(robot, "left").state is OE and drive(robot, "right").state is OE
            assert await arrive(daemon, host, 0.5, 0.2, 0.0)
            await asyncio.sleep(0.3)
            return core.pose, took, host.write_log(tmp_path / "drive.log")

    pose, took, log = asyncio.run(go())
    with capsys.disabled():
        print(f"\nbring-up of two drives on the virtual bus: {took:.2f} s")
    said = caplog.text
    for wheel, node in (("left", 1), ("right", 2)):
        assert f"{wheel} drive (node {node}): configured, NMT start: enabling" in said
        assert f"{wheel} drive (node {node}): in Operation enabled" in said
    assert "arrived at (0.500, 0.200, 0.000)" in said
    # the candump log the host recorded replays to the daemon's pose, its device events
    # tell the drives' bring-up
    res = replay_json(Path(cfg.path), log, capsys)
    assert res["final_pose"]["x"] == pytest.approx(pose.x, abs=1e-9)  # type: ignore[attr-defined]
    assert res["final_pose"]["y"] == pytest.approx(pose.y, abs=1e-9)  # type: ignore[attr-defined]
    states = [e["text"] for e in res["device_events"] if e["event"] == "state"]
    assert any("(Operation enabled" in t for t in states)
    assert res["frames"]["device"] > 0 and res["frames"]["own_output"] > 0


@pytest.mark.slow
def test_a_drive_fault_stops_the_other_wheel_and_clear_fault_drives_on(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, capsys: pytest.CaptureFixture[str]
) -> None:
    """EMCY 0x2310 (overcurrent) mid-drive: DRIVE_FAULT naming the wheel and the code,
    target 0 to the other wheel within two control ticks; CLEAR_FAULT resets and enables
    the drive; the goal, sent again, is reached.  The recorded log replays to the same
    pose and lists the fault in device_events."""
    cfg = cia402_config(tmp_path)
    caplog.set_level(logging.INFO, logger="candrive")

    async def go() -> tuple[float, object, Path]:
        async with running(cfg) as (daemon, robot, host):
            assert await wait_for(lambda: ready(daemon), BRINGUP_S)
            core = daemon.core
            assert core is not None
            host.goal(2.0, 0.0, 0.0)
            assert await wait_for(lambda: core.state is State.DRIVE, 10)
            await asyncio.sleep(0.5)
            assert robot.drives is not None
            robot.drives.inject("left", cd.Fault(0x2310))
            assert await wait_for(lambda: core.faults & Fault.DRIVE_FAULT, 5)
            # the fault's EMCY, then the first zero target to the right drive after it
            emcy = [m for m in host.of(0x081)]
            assert emcy and struct.unpack_from("<H", bytes(emcy[0].data))[0] == 0x2310
            t_fault = emcy[0].timestamp
            await asyncio.sleep(0.2)
            zeros = [
                m.timestamp
                for m in host.seen
                if m.arbitration_id == RPDO["right"]
                and m.timestamp >= t_fault
                and struct.unpack("<Hi", bytes(m.data))[1] == 0
            ]
            assert zeros
            latency = zeros[0] - t_fault
            # CLEAR_FAULT: the fault clears once both drives are in Operation enabled
            host.control(HostCommand.CLEAR_FAULT)
            assert await wait_for(lambda: core.state is State.IDLE, BRINGUP_S)
            assert drive(robot, "left").state is OE
            assert await arrive(daemon, host, 2.0, 0.0, 0.0)
            await asyncio.sleep(0.3)
            return latency, core.pose, host.write_log(tmp_path / "fault.log")

    latency, pose, log = asyncio.run(go())
    with capsys.disabled():
        print(f"\ndrive fault (EMCY) to zero on the other wheel: {latency * 1e3:.1f} ms")
    assert latency <= 2 * 0.02 + 0.02  # two ticks (and the bus's own latency)
    said = caplog.text
    assert (
        "left drive (node 1): EMCY 0x2310 continuous over current (current), error register"
    ) in said
    assert "left drive (node 1): in Fault" in said and "0x2310" in said
    assert "CLEAR_FAULT completed: every drive is in operation" in said
    res = replay_json(Path(cfg.path), log, capsys)
    assert res["final_pose"]["x"] == pytest.approx(pose.x, abs=1e-9)  # type: ignore[attr-defined]
    assert res["final_pose"]["y"] == pytest.approx(pose.y, abs=1e-9)  # type: ignore[attr-defined]
    assert res["frames"]["device"] > 0
    events = res["device_events"]
    emcys = [e for e in events if e["event"] == "emcy" and e["wheel"] == "left"]
    assert emcys and emcys[0]["code"] == 0x2310
    faults = [e for e in events if e["event"] == "state" and "(Fault" in e["text"]]
    assert faults and faults[0]["wheel"] == "left"


@pytest.mark.slow
def test_a_power_loss_is_a_loss_then_clear_fault_brings_the_drive_up_again(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    cfg = cia402_config(tmp_path)
    caplog.set_level(logging.INFO, logger="candrive")

    async def go() -> None:
        async with running(cfg) as (daemon, robot, host):
            assert await wait_for(lambda: ready(daemon), BRINGUP_S)
            core = daemon.core
            assert core is not None
            assert robot.drives is not None
            robot.drives.inject("right", cd.PowerLoss(1.0))
            assert await wait_for(lambda: core.faults & Fault.DRIVE_LOST, 5)
            # it boots again by itself; the loss stays until CLEAR_FAULT
            assert await wait_for(lambda: drive(robot, "right").nmt_state != "OFF", 5)
            await asyncio.sleep(1.5)
            assert core.state is State.FAULT
            host.control(HostCommand.CLEAR_FAULT)
            assert await wait_for(lambda: core.state is State.IDLE and ready(daemon), BRINGUP_S)
            assert await arrive(daemon, host, 0.4, 0.0, 0.0)

    asyncio.run(go())
    said = caplog.text
    assert "right drive (node 2): lost:" in said
    assert "right drive (node 2): CLEAR_FAULT: bring-up again" in said


@pytest.mark.slow
def test_safe_torque_off_is_a_drive_fault(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    cfg = cia402_config(tmp_path)
    caplog.set_level(logging.INFO, logger="candrive")

    async def go() -> None:
        async with running(cfg) as (daemon, robot, host):
            assert await wait_for(lambda: ready(daemon), BRINGUP_S)
            core = daemon.core
            assert core is not None and robot.drives is not None
            robot.drives.inject("left", cd.SafeTorqueOff(0.5))
            assert await wait_for(lambda: core.faults & Fault.DRIVE_FAULT, 5)
            await asyncio.sleep(1.0)  # the input returns
            host.control(HostCommand.CLEAR_FAULT)
            assert await wait_for(lambda: core.state is State.IDLE and ready(daemon), BRINGUP_S)

    asyncio.run(go())
    assert "left drive (node 1): fell from Operation enabled to Switch on disabled" in caplog.text


@pytest.mark.slow
def test_estop_quick_stops_both_drives_and_clear_fault_enables_them(tmp_path: Path) -> None:
    cfg = cia402_config(tmp_path)

    async def go() -> None:
        async with running(cfg) as (daemon, robot, host):
            assert await wait_for(lambda: ready(daemon), BRINGUP_S)
            core = daemon.core
            assert core is not None
            host.goal(2.0, 0.0, 0.0)
            assert await wait_for(lambda: core.state is State.DRIVE, 10)
            await asyncio.sleep(0.5)
            host.control(HostCommand.ESTOP)
            qsa = cd.State.QUICK_STOP_ACTIVE
            assert await wait_for(
                lambda: drive(robot, "left").state is qsa and drive(robot, "right").state is qsa, 5
            )
            assert core.faults & Fault.ESTOP
            host.control(HostCommand.CLEAR_FAULT)
            assert await wait_for(lambda: core.state is State.IDLE and ready(daemon), BRINGUP_S)
            assert drive(robot, "left").state is OE and drive(robot, "right").state is OE

    asyncio.run(go())


@pytest.mark.slow
@pytest.mark.parametrize(
    ("conditions", "says"),
    [
        ({"left": {"start_fault": 0x3210}}, "left drive (node 1): in Operation enabled"),
        ({"right": {"start_quick_stop": True}}, "right drive (node 2): in Operation enabled"),
    ],
    ids=["in-fault-at-start", "in-quick-stop-at-start"],
)
def test_a_drive_in_fault_or_quick_stop_at_start_is_brought_up(
    tmp_path: Path,
    caplog: pytest.LogCaptureFixture,
    conditions: dict,
    says: str,  # type: ignore[type-arg]
) -> None:
    cfg = cia402_config(tmp_path)
    caplog.set_level(logging.INFO, logger="candrive")

    async def go() -> None:
        async with running(cfg, conditions=conditions) as (daemon, _robot, _host):
            assert await wait_for(lambda: ready(daemon), BRINGUP_S)
            assert await wait_for(lambda: says in caplog.text, 5)

    asyncio.run(go())
    assert says in caplog.text


@pytest.mark.slow
@pytest.mark.parametrize(
    ("abort", "says"),
    [
        (
            ((0x6060, 0), 0x06020000),
            "0x6060:00 (modes of operation) aborted by the drive: 0x06020000 object does not exist",
        ),
        (
            ((0x1017, 0), 0x06010002),
            "0x1017:00 (producer heartbeat time) aborted by the drive: 0x06010002 attempt to "
            "write a read-only object",
        ),
        (
            ((0x6060, 0), 0x06090030),
            "0x6060:00 (modes of operation) aborted by the drive: 0x06090030 invalid value",
        ),
    ],
    ids=["missing", "read-only", "value-range"],
)
def test_bringup_against_an_sdo_abort_is_retried_and_refuses_goals(
    tmp_path: Path,
    caplog: pytest.LogCaptureFixture,
    abort: tuple,
    says: str,  # type: ignore[type-arg]
) -> None:
    cfg = cia402_config(tmp_path)
    caplog.set_level(logging.INFO, logger="candrive")
    where, code = abort
    # the tries that failed on the abort: a boot-up message during the first try starts
    # the bring-up again (the drives boot as the daemon starts), so they may begin at 2
    failed = re.compile(
        r"left drive \(node 1\): bring-up failed \(try (\d+)\): SDO write of " + re.escape(says)
    )

    def tries() -> list[int]:
        return [int(n) for n in failed.findall(caplog.text)]

    async def go() -> None:
        async with running(cfg, conditions={"left": {"aborts": {where: code}}}) as (
            daemon,
            _r,
            host,
        ):
            assert await wait_for(lambda: len(tries()) >= 2, 20)  # failed, and retried
            core = daemon.core
            assert core is not None and not core.devices.ready  # type: ignore[union-attr]
            assert core.warnings(time.monotonic()) & Warn.DRIVE_NOT_READY
            host.goal(1.0, 0.0, 0.0)
            assert await wait_for(lambda: core.counters.goals_refused > 0, 5)

    asyncio.run(go())
    got = tries()
    assert got[0] <= 2 and got == list(range(got[0], got[0] + len(got))), caplog.text
    assert "drives not ready (left drive (node 1)" in caplog.text


@pytest.mark.slow
def test_a_silent_node_is_retried_and_named(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    cfg = cia402_config(tmp_path)
    caplog.set_level(logging.INFO, logger="candrive")

    async def go() -> None:
        async with running(cfg, conditions={"right": {"silent": True}}) as (daemon, _r, _h):
            assert await wait_for(lambda: "try 2" in caplog.text, 20)
            assert daemon.core is not None and not daemon.core.devices.ready  # type: ignore[union-attr]

    asyncio.run(go())
    assert (
        "right drive (node 2): bring-up failed (try 1): no answer to the SDO write of 0x1017:00 "
        "(producer heartbeat time) within 0.5 s"
    ) in caplog.text


@pytest.mark.slow
def test_a_stall_after_each_sdo_request_is_formed_still_brings_the_drives_up(
    tmp_path: Path,
) -> None:
    """A loop that stalls for longer than a period after every tick that formed an NMT
    command or an SDO request (what a starved machine does at random, made
    deterministic): those frames reach the send task past their deadline.  They do not
    expire, so they still go out, in order, and both drives come up; the frames of
    those ticks that do expire (RPDO1, POSE, DRIVE_STATUS) are dropped, not sent late."""
    cfg = cia402_config(tmp_path)
    period = 1.0 / cfg.control.command_rate_hz

    async def go() -> tuple[int, int, int, int]:
        async with running(cfg) as (daemon, _robot, host):
            assert await wait_for(lambda: daemon.core is not None, 5)
            core = daemon.core
            assert core is not None
            tick = core.tick
            stalled = {"protocol": 0, "expiring": 0}

            def stalling_tick(now: float) -> list[Any]:
                frames = tick(now)
                protocol = [
                    f for f in frames if f.arbitration_id == 0 or 0x600 < f.arbitration_id < 0x680
                ]
                if protocol:
                    assert not any(f.expires for f in protocol)
                    stalled["protocol"] += len(protocol)
                    stalled["expiring"] += sum(1 for f in frames if f.expires)
                    time.sleep(1.5 * period)  # the loop stalls: all of them are late now
                return frames

            core.tick = stalling_tick  # type: ignore[method-assign]
            assert await wait_for(lambda: ready(daemon), BRINGUP_S)
            core.tick = tick  # type: ignore[method-assign]
            host.poll()
            sdo_on_bus = sum(len(host.of(0x600 + n)) for n in (1, 2))
            return stalled["protocol"], stalled["expiring"], sdo_on_bus, core.counters.send_dropped

    protocol, expiring, sdo_on_bus, dropped = asyncio.run(go())
    assert protocol > 20 and sdo_on_bus > 20  # every bring-up request was late, and sent
    assert expiring > 0 and dropped >= expiring  # the stale ones were dropped


@pytest.mark.slow
def test_sigterm_sends_the_stop_sequence_then_the_heartbeat_stops(tmp_path: Path) -> None:
    cfg = cia402_config(tmp_path)

    async def go() -> list[tuple[float, int]]:
        async with running(cfg, start_daemon=False) as (daemon, robot, host):
            task = asyncio.create_task(daemon.run())
            assert await wait_for(lambda: ready(daemon), BRINGUP_S)
            t_stop = time.monotonic()
            daemon.request_stop()
            assert await asyncio.wait_for(task, 10) == 0
            await asyncio.sleep(0.6)  # past the drives' watch on candrive (0.3 s)
            host.poll()
            cws = [
                struct.unpack_from("<H", bytes(m.data))[0] for m in host.of(RPDO["left"], t_stop)
            ]
            beats = host.of(0x77F, t_stop)
            last_rpdo = host.of(RPDO["left"], t_stop)[-1].timestamp
            assert all(b.timestamp <= last_rpdo + 0.05 for b in beats)  # then it stops
            # the drives end in Ready to switch on, powered without torque; then their
            # watch on candrive's heartbeat fires (quick stop: on to Switch on disabled)
            left = drive(robot, "left")
            after = [s for t, s, _ in left.transitions if t >= t_stop]
            assert after[:2] == [cd.State.SWITCHED_ON, cd.State.READY_TO_SWITCH_ON], after
            assert left.state in (cd.State.READY_TO_SWITCH_ON, cd.State.SWITCH_ON_DISABLED)
            return [(0.0, c) for c in cws]

    seen = [c for _, c in asyncio.run(go())]
    tail = seen[-5:]
    assert tail == [0x0F, 0x0F, 0x0F, 0x07, 0x06], seen


@pytest.mark.slow
def test_sync_mode_at_10_ms_brings_up_and_drives(tmp_path: Path) -> None:
    """drive.sync_s 0.01: SYNC from the bus's periodic sender, synchronous PDOs."""
    cfg = cia402_config(tmp_path, sync_s=0.01)

    async def go() -> None:
        async with running(cfg) as (daemon, _robot, host):
            assert await wait_for(lambda: ready(daemon), BRINGUP_S)
            assert await arrive(daemon, host, 0.3, 0.0, 0.0)
            syncs = host.of(0x080)
            assert len(syncs) > 50

    asyncio.run(go())


def killed(tmp_path: Path, *, zero: bool, **drive_keys: object) -> tuple[float, Any]:
    """The daemon as a process of its own, the drives and a host in the test's
    (udp_multicast joins them): both drives in Operation enabled, a goal driving, then
    the daemon killed with SIGKILL (and, with ``zero``, ``candrive zero`` run at once, as
    the unit's ExecStopPost).  Returns how long after the kill both drives had left
    Operation enabled, and the robot."""
    import random
    import signal
    import subprocess
    import sys
    import threading

    from candrive.robot import load_config
    from candrive.shell.bus import open_bus
    from candrive.sim.cia402_robot import Cia402Robot, setup_of
    from tests.cia402_rig import IMP, Host
    from tests.conftest import ROOT, write_config

    group = f"239.{random.randrange(1, 255)}.{random.randrange(256)}.{random.randrange(1, 255)}"
    edit: dict[str, object] = {
        "can.interface": "udp_multicast",
        "can.channel": group,
        "state.file": str(tmp_path / "pose.json"),
        "control.feedback_timeout_s": 1.0,
    }
    edit.update({f"drive.{k}": v for k, v in drive_keys.items()})
    path = write_config(tmp_path, "cia402", edit=edit)
    cfg = load_config(path)
    setup = setup_of(cfg)
    assert setup is not None
    robot = Cia402Robot(cfg, setup, IMP, interface="udp_multicast", channel=group)
    stop = threading.Event()
    th = threading.Thread(target=robot.run, args=(stop,), daemon=True)
    th.start()
    out = (tmp_path / "daemon.out").open("wb")
    daemon = subprocess.Popen(
        [sys.executable, "-m", "candrive", "run", "--config", str(path)],
        stdout=out, stderr=subprocess.STDOUT, cwd=ROOT,
    )  # fmt: skip
    host = Host(open_bus("udp_multicast", group), load_robot(cfg).codec)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            if robot.drives is not None and all(
                d.state is OE for d in robot.drives.drives.values()
            ):
                break
            time.sleep(0.05)
        else:
            raise AssertionError((tmp_path / "daemon.out").read_text())
        host.goal(3.0, 0.0, 0.0)
        time.sleep(1.5)  # driving
        t_kill = time.monotonic()
        daemon.send_signal(signal.SIGKILL)
        daemon.wait(10)
        if zero:
            z = subprocess.run(
                [sys.executable, "-m", "candrive", "zero", "--config", str(path)],
                capture_output=True, text=True, cwd=ROOT, timeout=60,
            )  # fmt: skip
            assert z.returncode == 0, z.stderr
        time.sleep(1.5)
        assert robot.drives is not None
        left = [t for t, s, _ in drive(robot, "left").transitions if t > t_kill and s is not OE]
        right = [t for t, s, _ in drive(robot, "right").transitions if t > t_kill and s is not OE]
        assert left and right, (drive(robot, "left").transitions, drive(robot, "right").transitions)
        return max(left[0], right[0]) - t_kill, robot
    finally:
        if daemon.poll() is None:
            daemon.kill()
        stop.set()
        th.join(10)
        host.bus.shutdown()
        out.close()


@pytest.mark.slow
def test_sigkill_the_drives_stop_by_themselves_within_the_master_timeout(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """candrive killed with SIGKILL, no ExecStopPost: its heartbeat stops, and each drive's
    consumer heartbeat (0x1016, written at bring-up) fires within drive.master_timeout_s:
    0x6007 quick_stop, the wheels stop."""
    reaction, robot = killed(tmp_path, zero=False)
    assert drive(robot, "left").state is cd.State.QUICK_STOP_ACTIVE
    assert 0x8130 in [code for _, code, _ in drive(robot, "left").emcys]  # heartbeat error
    with capsys.disabled():
        print(f"\nSIGKILL to the drives' own quick stop: {reaction * 1e3:.0f} ms")
    assert reaction <= 0.3 + 0.25  # drive.master_timeout_s, and a loaded machine's slack


@pytest.mark.slow
def test_candrive_zero_quick_stops_the_drives_by_rpdo_and_sdo(tmp_path: Path) -> None:
    """ExecStopPost's `candrive zero` after a SIGKILL: each drive gets Quick stop and
    target 0 (RPDO1, and the controlword by SDO) at once, long before its own watch on
    candrive (here 10 s) would fire."""
    reaction, robot = killed(tmp_path, zero=True, master_timeout_s=10.0)
    assert drive(robot, "left").state is cd.State.QUICK_STOP_ACTIVE
    assert drive(robot, "right").state is cd.State.QUICK_STOP_ACTIVE
    assert 0x8130 not in [code for _, code, _ in drive(robot, "left").emcys]
    assert reaction < 5.0
