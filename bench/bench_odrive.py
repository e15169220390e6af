"""ODrive axes: the time from an axis error to velocity 0 on the other wheel.

    .venv/bin/python bench/bench_odrive.py [--trials N]

The daemon and the simulated axes (candrive.sim.odrive_axis, firmware 0.6) share
python-can's virtual bus in one process, as in tests/scenarios/test_odrive_daemon.py.
Each trial drives, injects CURRENT_LIMIT_VIOLATION into the left axis at a random moment
and measures, on a host's receive clock, the time from the injection to the first
Set_Input_Vel with velocity 0 sent to the right axis; then CLEAR_FAULT and the next
trial.  Three ways the error can reach candrive: the heartbeat every 100 ms (ODrive's
default), the heartbeat every 20 ms, and the heartbeat every 100 ms with Get_Error every
10 ms.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import logging
import math
import random
import shutil
import struct
import tempfile
import time
import uuid
from pathlib import Path

import _common
import can
import numpy as np

from candrive.codec.peer import Peer
from candrive.control.supervisor import Fault, State
from candrive.frames import HostCommand
from candrive.robot import load_config, load_robot
from candrive.shell.bus import to_message
from candrive.shell.daemon import Daemon
from candrive.shell.systemd import SdNotify
from candrive.sim.odrive_axis import OdriveSimNode
from candrive.sim.plants import diff_plant_params

CFG = _common.ROOT / "config" / "diffdrive-odrive.yaml"
RIGHT_VEL = 0x02D


async def until(pred: object, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():  # type: ignore[operator]
            return True
        await asyncio.sleep(0.002)
    return bool(pred())  # type: ignore[operator]


async def trials(n: int, heartbeat_s: float, error_rate_s: float, seed: int) -> list[float]:
    cfg = load_config(CFG)
    tmp = Path(tempfile.mkdtemp(prefix="candrive-bench-odrive-"))
    cfg = dataclasses.replace(
        cfg,
        drive=dataclasses.replace(
            cfg.drive, heartbeat_s=heartbeat_s, heartbeat_timeout_s=max(0.3, 3 * heartbeat_s)
        ),
        state=dataclasses.replace(cfg.state, file=tmp / "pose.json"),
        control=dataclasses.replace(cfg.control, feedback_timeout_s=1.0),
    )
    channel = f"bench-odrive-{uuid.uuid4().hex[:8]}"
    daemon = Daemon(cfg, interface="virtual", channel=channel, notifier=SdNotify({}))
    params = diff_plant_params(cfg.robot, latency_s=0.02, tau_s=0.02, max_wheel_accel_mps2=3.0)
    node = OdriveSimNode(
        cfg, params, interface="virtual", channel=channel, error_rate_s=error_rate_s
    )
    host = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    peer = Peer(load_robot(cfg).codec)
    zeros: list[float] = []  # host receive times of a zero velocity to the right axis

    async def listen() -> None:
        while True:
            while (m := host.recv(timeout=0)) is not None:
                if m.arbitration_id == RIGHT_VEL and struct.unpack_from("<f", m.data)[0] == 0:
                    zeros.append(time.monotonic())
            await asyncio.sleep(0.0005)

    stop = asyncio.Event()
    tasks = [
        asyncio.create_task(daemon.run()),
        asyncio.create_task(node.run(stop)),
        asyncio.create_task(listen()),
    ]
    rng = random.Random(seed)
    out: list[float] = []
    try:
        await until(lambda: daemon.core is not None and daemon.core.devices.ready, 10)
        core = daemon.core
        for _ in range(n):
            p = core.pose  # a goal 1.5 m ahead
            x = p.x + 1.5 * math.cos(p.theta)
            y = p.y + 1.5 * math.sin(p.theta)
            for f in peer.encode_goal(x, y, p.theta):
                host.send(to_message(f))
            driving = await until(
                lambda: core.state is State.DRIVE and abs(core.controller.v) > 0.2, 20
            )
            assert driving, (core.state, core.faults)
            await asyncio.sleep(rng.uniform(0.0, 0.5))
            t_err = time.monotonic()
            node.inject("left", "CURRENT_LIMIT_VIOLATION")
            await until(lambda t=t_err: any(z > t for z in zeros), 2)
            out.append(next(z for z in zeros if z > t_err) - t_err)
            assert core.faults & Fault.DRIVE_FAULT, (core.state, core.faults, out)
            for f in peer.encode_control(HostCommand.CLEAR_FAULT):
                host.send(to_message(f))
            await until(lambda: core.state is State.IDLE, 5)
    finally:
        daemon.request_stop()
        await tasks[0]
        stop.set()
        await tasks[1]
        tasks[2].cancel()
        host.shutdown()
        shutil.rmtree(tmp, ignore_errors=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=20)
    args = ap.parse_args()
    logging.basicConfig(level=logging.CRITICAL)
    for hb, err in ((0.1, 0.0), (0.02, 0.0), (0.1, 0.01)):
        ts = np.array(asyncio.run(trials(args.trials, hb, err, seed=1))) * 1e3
        how = f"heartbeat {hb * 1e3:g} ms" + (f", Get_Error {err * 1e3:g} ms" if err else "")
        print(
            f"{how:34s} axis error → 0 on the other wheel: p50 {np.median(ts):.0f} ms, "
            f"p95 {np.percentile(ts, 95):.0f} ms, max {ts.max():.0f} ms ({len(ts)} trials)"
        )


if __name__ == "__main__":
    main()
