"""The plant node (candrive.sim.node) on python-can's virtual bus: its feedback carries
the time its counts were sampled, not the time the send call ran."""

from __future__ import annotations

import asyncio
import math
import time
from pathlib import Path
from typing import Any

from candrive.odometry.common import glitch_limit
from tests.daemon_harness import daemon_config, running, wait_for

DELAY_S = 0.2  # a send held up this long after the counts were sampled


def test_a_feedback_frame_sent_late_carries_its_sampling_time(tmp_path: Path) -> None:
    """One feedback frame is sent DELAY_S after its counts were sampled (a busy
    interpreter, or a loop stalled between the two).  Stamped at the send, it would pair
    the counts of one instant with a later time: the next frame's travel would exceed
    the daemon's plausibility gate for the interval the stamps show, and the gate would
    drop it (lost travel: the truth ends beyond the odometry).  Stamped at the sampling,
    nothing is rejected and the odometry ends where the truth does."""
    cfg = daemon_config(tmp_path)
    robot = cfg.robot
    cycle_s = 0.02  # the feedback's DBC cycle (config/diffdrive.yaml's DBC)

    async def body() -> None:
        async with running(cfg) as (daemon, node, host):
            assert await wait_for(lambda: daemon.core.has_feedback, 10)
            host.goal(1.0, 0.0, 0.0)
            assert await wait_for(lambda: node.plant.pose.x > 0.3, 30)
            v = 0.5 * (node.plant.wl + node.plant.wr)
            # what makes the test one: the travel over the delay is beyond the gate
            limit = glitch_limit(
                robot.max_wheel_speed_mps, round(cycle_s * 1e6), 0, robot.meters_per_count
            )
            assert v * DELAY_S / robot.meters_per_count > limit, (v, limit)
            real = node.bus.send
            late: dict[str, Any] = {}

            def send_late(msg: Any, timeout: float | None = None) -> None:
                node.bus.send = real
                late["sampled"] = msg.timestamp
                time.sleep(DELAY_S)  # the loop stalls: the daemon waits too
                late["sent"] = time.time()
                real(msg, timeout)

            node.bus.send = send_late
            assert await wait_for(lambda: daemon.core.controller.goals_reached == 1, 30)
            assert late["sent"] - late["sampled"] >= DELAY_S
            snap = daemon.core.snapshot(time.monotonic())
            assert snap.frames["glitch"] == 0 and snap.frames["non_monotonic"] == 0
            assert await wait_for(lambda: abs(node.plant.wl) + abs(node.plant.wr) < 1e-4, 5)
            await asyncio.sleep(0.1)  # the last feedback in
            p, truth = daemon.core.pose, node.plant.pose
            assert math.hypot(truth.x - p.x, truth.y - p.y) < 0.005, (truth, p)

    asyncio.run(asyncio.wait_for(body(), 90))
