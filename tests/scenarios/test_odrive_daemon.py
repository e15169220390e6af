"""The daemon with ODrive axes (drive.profile: odrive) on python-can's virtual bus, the axes
played by the independent simulator (candrive.sim.odrive_axis): bring-up, an over-current
mid-drive (DRIVE_FAULT naming the error, zero to the other wheel), CLEAR_FAULT, the goal
reached; a heartbeat that stops (DRIVE_LOST); the stop; and replay of the recorded log."""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import itertools
import logging
import struct
import time
import uuid
from collections.abc import AsyncIterator
from pathlib import Path

import can
import pytest

from candrive.config import Config
from candrive.control.supervisor import Fault, State
from candrive.frames import REJECTED as REJECTED_CLASSES
from candrive.frames import HostCommand
from candrive.robot import load_config
from candrive.shell.daemon import Daemon, zero_once
from candrive.sim.odrive_axis import OdriveSimNode
from candrive.sim.plants import diff_plant_params
from tests import daemon_harness as harness
from tests.conftest import ROOT
from tests.daemon_harness import Host, wait_for
from tests.replay_rig import assert_paths_agree

PERIOD = 0.02
REJECTED = {c.value for c in REJECTED_CLASSES}
CONFIGS = {
    "0.6": ROOT / "config" / "diffdrive-odrive.yaml",
    "0.5": ROOT / "tests" / "data" / "odrive-0.5.yaml",
}
# the axes' IDs (nodes 0 and 1)
LEFT_VEL, RIGHT_VEL, LEFT_STATE, RIGHT_STATE = 0x00D, 0x02D, 0x007, 0x027


def arun(coro):  # type: ignore[no-untyped-def]
    return asyncio.run(asyncio.wait_for(coro, 90), debug=False)


def odrive_config(tmp: Path, firmware: str) -> Config:
    """The shipped ODrive config (0.6) or the 0.5.6 one, on the virtual bus, the state in
    ``tmp``, the feedback timeout 1 s (the plant shares the process: see
    tests/daemon_harness.py)."""
    cfg = load_config(CONFIGS[firmware])
    return dataclasses.replace(
        cfg,
        state=dataclasses.replace(cfg.state, file=tmp / "pose.json", interval_s=0.2),
        control=dataclasses.replace(cfg.control, feedback_timeout_s=1.0),
    )


@contextlib.asynccontextmanager
async def running(
    cfg: Config, *, error_rate_s: float = 0.0
) -> AsyncIterator[tuple[Daemon, OdriveSimNode, Host]]:
    """The daemon, the simulated axes and a host (tests/daemon_harness.py's)."""
    params = diff_plant_params(
        cfg.robot,
        latency_s=0.02,
        tau_s=0.02,
        max_wheel_accel_mps2=3.0,
        feedback_period_s=cfg.control.feedback_cycle_s or 0.01,
        counter_start=12_345,
        seed=1,
    )

    def axes(channel: str) -> OdriveSimNode:
        return OdriveSimNode(
            cfg, params, interface="virtual", channel=channel, error_rate_s=error_rate_s
        )

    async with harness.running(cfg, node_on=axes) as (daemon, node, host):
        assert await wait_for(lambda: getattr(daemon, "core", None) is not None, 5)
        yield daemon, node, host


def tick_s(host: Host, since: float) -> float:
    """The command period as it was since ``since``: the longest gap between two of the
    left axis' Set_Input_Vel (a starved machine ticks late; bounds are derived from it)."""
    ts = [t for t, _ in host.frames(LEFT_VEL, since)]
    return max([PERIOD, *(b - a for a, b in itertools.pairwise(ts))])


def velocity(m: can.Message) -> float:
    return float(struct.unpack_from("<f", m.data)[0])


def write_log(host: Host, path: Path) -> None:
    """What the host saw, as ``candump -L`` (the frames' own timestamps)."""
    with path.open("w") as f:
        for _, m in host.seen:
            f.write(
                f"({m.timestamp:.6f}) can0 {m.arbitration_id:03X}#{bytes(m.data).hex().upper()}\n"
            )


def messages(caplog: pytest.LogCaptureFixture, level: int = logging.INFO) -> str:
    return "\n".join(r.getMessage() for r in caplog.records if r.levelno >= level)


@pytest.mark.slow
def test_an_over_current_mid_drive_is_a_fault_cleared_and_the_goal_reached(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = odrive_config(tmp_path, "0.6")
    figures: dict[str, float] = {}

    async def body() -> tuple[float, float, float]:
        async with running(cfg) as (daemon, node, host):
            core = daemon.core
            assert core.devices is not None
            assert await wait_for(lambda: core.devices is not None and core.devices.ready, 10)
            assert {a.state for a in node.axes.values()} == {8}  # closed-loop control
            assert all(a.control_mode == 2 and a.input_mode == 1 for a in node.axes.values())
            host.goal(1.5, 0.0, 0.0)
            assert await wait_for(
                lambda: core.state is State.DRIVE and core.controller.v > 0.25, 15
            )
            # the over-current: the left axis disarms (idle) with CURRENT_LIMIT_VIOLATION
            t_err = time.monotonic()
            node.inject("left", "CURRENT_LIMIT_VIOLATION")
            assert await wait_for(lambda: bool(core.faults & Fault.DRIVE_FAULT), 2)
            assert core.state is State.FAULT
            await wait_for(
                lambda: any(velocity(m) == 0 for _, m in host.frames(RIGHT_VEL, t_err)), 1.0
            )
            t_zero = next(t for t, m in host.frames(RIGHT_VEL, t_err) if velocity(m) == 0.0)
            figures["error to zero on the other wheel"] = t_zero - t_err
            # the heartbeat carries the error: at most a heartbeat period, and a tick
            assert t_zero - t_err <= cfg.drive.heartbeat_s + 2 * tick_s(host, t_err - 1.0) + 0.05
            assert all(velocity(m) == 0 for t, m in host.frames(RIGHT_VEL) if t > t_zero)
            # DRIVE_STATUS says it: DRIVE_FAULT (bit 5)
            await wait_for(lambda: host.status()["Faults"] & 0x20 != 0, 1.0)
            # CLEAR_FAULT: Clear_Errors and closed-loop control again, then IDLE
            t_clear = host.control(HostCommand.CLEAR_FAULT)
            assert await wait_for(lambda: core.state is State.IDLE, 3)
            assert core.faults == Fault.NONE and node.axes["left"].state == 8
            figures["CLEAR_FAULT to IDLE"] = time.monotonic() - t_clear
            host.goal(1.5, 0.0, 0.0)
            assert await wait_for(lambda: core.goals_reached == 1, 30)
            p = core.pose
            assert abs(p.x - 1.5) < 0.011 and abs(p.y) < 0.011
            # the wheels lag the zero command (the plant's time constant): stop at rest,
            # so that no frame after the daemon's last one moves the pose replay ends at
            plant = node.plant
            assert await wait_for(lambda: abs(plant.wl) + abs(plant.wr) < 1e-6, 5)
            t_stop = time.monotonic()
            daemon.request_stop()
            await asyncio.sleep(0.3)
            # the stop: velocity 0, then idle
            idle = bytes([1, 0, 0, 0])
            for vel_id, state_id, wheel in (
                (LEFT_VEL, LEFT_STATE, "left"),
                (RIGHT_VEL, RIGHT_STATE, "right"),
            ):
                after = host.frames(vel_id, t_stop)
                assert len(after) >= 3 and all(velocity(m) == 0 for _, m in after)
                (t_idle,) = [t for t, m in host.frames(state_id, t_stop) if bytes(m.data) == idle]
                assert t_idle >= after[2][0] and node.axes[wheel].state == 1
        write_log(host, tmp_path / "odrive.log")
        end = core.pose  # the daemon's pose at its stop, every frame it read in it
        return end.x, end.y, end.theta

    with caplog.at_level(logging.INFO, logger="candrive"):
        x, y, theta = arun(body())
    text = messages(caplog)
    assert "left axis (node 0): in closed-loop control (" in text
    assert "left axis (node 0): fault: IDLE, axis error 0x00001000 CURRENT_LIMIT_VIOLATION" in text
    assert (
        "fault: DRIVE_FAULT" in text
        and "CLEAR_FAULT completed: every drive is in operation" in text
    )
    assert "left axis (node 0): in closed-loop control after CLEAR_FAULT" in text
    # replay of the log the host recorded: the same trajectory, the axes' story
    fast, _ = assert_paths_agree(cfg, tmp_path / "odrive.log", chunk=1 << 14)
    assert abs(fast.final_pose.x - x) < 1e-3 and abs(fast.final_pose.y - y) < 1e-3
    assert abs(fast.final_pose.theta - theta) < 1e-3
    assert fast.frames["device"] > 0 and fast.frames["own_output"] > 0
    assert fast.frames["unknown_id"] == 0
    assert not {c: n for c, n in fast.frames.items() if n and c in REJECTED}
    events = fast.device_events or []
    assert {e["event"] for e in events} <= {"state", "lost"}
    errors = [e for e in events if e["wheel"] == "left" and e["code"] == 0x1000]
    assert errors and "CURRENT_LIMIT_VIOLATION" in str(errors[0]["text"])
    states = [str(e["text"]) for e in events if e["wheel"] == "left"]
    assert any(t.endswith("CLOSED_LOOP_CONTROL (was IDLE)") for t in states)
    with capsys.disabled():
        for what, s in figures.items():
            print(f"\nodrive 0.6: {what}: {s * 1e3:.0f} ms")


@pytest.mark.slow
def test_05_counts_name_the_motor_error_and_a_silent_heartbeat_is_a_loss(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, capsys: pytest.CaptureFixture[str]
) -> None:
    """Firmware 0.5.6: integer counts (Get_Encoder_Count), the over-current a motor error
    (the heartbeat's MOTOR_FAILED, Get_Motor_Error's CURRENT_LIMIT_VIOLATION, sent every
    10 ms here: the fault comes before the next heartbeat); then a heartbeat that stops."""
    cfg = odrive_config(tmp_path, "0.5")
    figures: dict[str, float] = {}

    async def body() -> None:
        async with running(cfg, error_rate_s=0.01) as (daemon, node, host):
            core = daemon.core
            assert await wait_for(lambda: core.devices is not None and core.devices.ready, 10)
            host.goal(1.0, 0.0, 0.0)
            assert await wait_for(
                lambda: core.state is State.DRIVE and core.controller.v > 0.25, 15
            )
            t_err = time.monotonic()
            node.inject("left", "CURRENT_LIMIT_VIOLATION")
            assert await wait_for(lambda: bool(core.faults & Fault.DRIVE_FAULT), 2)
            await wait_for(
                lambda: any(velocity(m) == 0 for _, m in host.frames(RIGHT_VEL, t_err)), 1.0
            )
            t_zero = next(t for t, m in host.frames(RIGHT_VEL, t_err) if velocity(m) == 0.0)
            figures["error to zero on the other wheel, Get_Motor_Error every 10 ms"] = (
                t_zero - t_err
            )
            host.control(HostCommand.CLEAR_FAULT)
            assert await wait_for(lambda: core.state is State.IDLE, 3)
            host.goal(1.0, 0.0, 0.0)
            assert await wait_for(lambda: core.state is State.DRIVE and core.controller.v > 0.2, 15)
            t_cut = time.monotonic()
            node.stop_heartbeat("right")
            assert await wait_for(lambda: bool(core.faults & Fault.DRIVE_LOST), 2)
            lost = time.monotonic() - t_cut
            assert (
                cfg.drive.heartbeat_timeout_s - 0.1 <= lost <= cfg.drive.heartbeat_timeout_s + 0.5
            )
            await wait_for(
                lambda: any(velocity(m) == 0 for _, m in host.frames(LEFT_VEL, t_cut)), 1.0
            )
            figures["heartbeat stop to DRIVE_LOST"] = lost
        write_log(host, tmp_path / "odrive05.log")

    with caplog.at_level(logging.INFO, logger="candrive"):
        arun(body())
    text = messages(caplog)
    assert "motor error 0x0000000000001000 CURRENT_LIMIT_VIOLATION" in text
    assert "fault: DRIVE_FAULT" in text and "fault: DRIVE_LOST" in text
    assert "right axis (node 1): lost: no heartbeat for " in text
    fast, _ = assert_paths_agree(cfg, tmp_path / "odrive05.log", chunk=1 << 14)
    assert fast.frames["device"] > 0
    assert not {c: n for c, n in fast.frames.items() if n and c in REJECTED}
    events = fast.device_events or []
    assert any(e["event"] == "lost" and e["wheel"] == "right" for e in events)
    # (cleared before the next heartbeat could show MOTOR_FAILED: the motor error names it)
    motor = [e for e in events if e["wheel"] == "left" and e["code"] == 0x1000]
    assert motor and "motor error 0x0000000000001000 CURRENT_LIMIT_VIOLATION" in str(
        motor[0]["text"]
    )
    with capsys.disabled():
        for what, s in figures.items():
            print(f"\nodrive 0.5: {what}: {s * 1e3:.0f} ms")


def test_zero_sends_each_axis_velocity_0_then_idle() -> None:
    """``candrive zero`` (the unit's ExecStopPost): every axis, velocity 0 then idle."""
    channel = f"candrive-odrive-zero-{uuid.uuid4().hex[:8]}"
    bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    try:
        assert asyncio.run(zero_once(load_config(CONFIGS["0.6"]), "virtual", channel)) == 0
        got = []
        while (m := bus.recv(timeout=0.05)) is not None:
            got.append((m.arbitration_id, bytes(m.data)))
    finally:
        bus.shutdown()
    zero, idle = bytes(8), bytes([1, 0, 0, 0])
    assert got == [(LEFT_VEL, zero), (LEFT_STATE, idle), (RIGHT_VEL, zero), (RIGHT_STATE, idle)]
