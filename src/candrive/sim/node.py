"""The plant simulator as a node on a real bus: it plays the robot's drive electronics.

It listens for the command frames, integrates the true motion with
:mod:`candrive.sim.plants` (the robot kind's plant) in real time, sends the feedback
frames at the DBC cycle time and stops its wheels when commands stop (the plant's
watchdog).  Optionally it writes its true pose over time (``truth_log``: CSV ``t,x,y,theta``),
and plays J1939 ECUs beside the machine (``ecus``: a DM1 source, address clashes;
:mod:`candrive.sim.j1939_ecu`).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from pathlib import Path
from typing import Any

import can

from candrive.codec.peer import Peer
from candrive.config import Config
from candrive.frames import OutFrame
from candrive.kinematics import Pose
from candrive.robot import load_robot
from candrive.shell.bus import LOST_ERRNOS, open_bus, os_errno, to_message
from candrive.sim.j1939_ecu import J1939Ecus
from candrive.sim.parts import Plant, sim_part
from candrive.sim.recording import TruthLog

__all__ = ["SimNode"]

log = logging.getLogger(__name__)


class SimNode:
    """A robot of the config's kind (its sim part's plant) on a bus (interface and channel)."""

    def __init__(
        self,
        cfg: Config,
        params: Any,
        *,
        interface: str,
        channel: str,
        start: Pose = Pose(0.0, 0.0, 0.0),
        truth_log: Path | None = None,
        ecus: J1939Ecus | None = None,
    ) -> None:
        self.cfg = cfg
        self.ecus = ecus
        self.robot = load_robot(cfg)
        self.codec = self.robot.codec
        self.sim = sim_part(self.robot.facts.name)
        self.peer = Peer(self.codec)
        self.params = params
        self.plant: Plant = self.sim.plant(params, start)
        self.path: list[tuple[float, float, float]] = []  # true pose samples (x, y, θ)
        self.interface = interface
        self.channel = channel
        self.truth_log = truth_log
        self.sent = 0
        self.sent_by_id: dict[int, int] = {}  # feedback frames sent, per frame ID
        # at the end, per feedback cycle (s): the frames due and not yet sent (a node
        # starved of CPU falls behind its schedule)
        self.behind: dict[float, int] = {}
        self.feedback_enabled = True
        self.bus: Any = None
        self.t0: float | None = None  # the monotonic time the simulation's clock started
        self._down = False

    async def run(self, stop: asyncio.Event) -> int:
        """Run until ``stop`` is set; returns the number of feedback frames sent.

        Like real drive electronics, the node outlives its bus: if the interface goes
        down or disappears it closes the bus and re-opens it every 0.1 s (its plant's
        watchdog stops the wheels meanwhile, since no command arrives).
        """
        cmd_ids = set(self.peer.command_ids)
        fd = self.peer.codec.uses_fd
        masks = frozenset() if self.ecus is None else self.ecus.filters

        def open_() -> Any:
            return open_bus(
                self.interface,
                self.channel,
                filter_ids=frozenset(cmd_ids),
                filter_masks=masks,
                fd=fd,
                stamped=True,
            )

        self.bus = open_()
        t0 = time.monotonic()
        self.t0 = t0
        truth = TruthLog(self.truth_log)
        self.path = truth.path
        retry_at = 0.0
        try:
            while not stop.is_set():
                now = time.monotonic() - t0
                sampled = time.time()  # the feedback below is the plant's state at ``now``
                if self.bus is None and now >= retry_at:
                    try:
                        self.bus = open_()
                    except (can.CanError, OSError, ValueError):
                        retry_at = now + 0.1
                if self.bus is not None:
                    try:
                        self._receive(now, cmd_ids)
                    except (can.CanError, OSError, ValueError) as e:
                        self._lost(e)
                        retry_at = now + 0.1
                self.plant.advance(now)
                if self.ecus is not None and self.bus is not None:
                    self._send_ecus(now)
                fb = self.plant.feedback_due()
                if fb is not None and self.feedback_enabled and self.bus is not None:
                    _, values = fb
                    for f in self.sim.frames(self.peer, values):
                        try:
                            self.bus.send(to_message(f, sampled), timeout=0)
                            self.sent += 1
                            fid = f.arbitration_id
                            self.sent_by_id[fid] = self.sent_by_id.get(fid, 0) + 1
                            if self._down:
                                self._down = False
                                log.info("bus %s/%s back", self.interface, self.channel)
                        except (can.CanError, OSError) as e:
                            if os_errno(e) in LOST_ERRNOS:
                                self._lost(e)
                                retry_at = now + 0.1
                                break
                            log.warning("feedback not sent: %s", e)
                truth.sample(now, self.plant.pose)
                wait = max(0.0, self.plant.next_feedback_t - (time.monotonic() - t0))
                await self._wait(wait)
        finally:
            end = time.monotonic() - t0
            self.behind = {sch.period_s: sch.behind(end) for sch in self.plant.schedules}
            truth.close()
            if self.bus is not None:
                with contextlib.suppress(Exception):
                    self.bus.shutdown()
        return self.sent

    async def _wait(self, seconds: float) -> None:
        """Until the next feedback is due or a frame arrives.  A bus with a file
        descriptor (SocketCAN) wakes the loop when a command arrives; another is polled
        every 2 ms.  (Polling a socket that often was most of the sim's CPU: on an
        emulated machine, enough to starve its own feedback.)"""
        bus = self.bus
        fd = -1
        if bus is not None:
            with contextlib.suppress(NotImplementedError, AttributeError, OSError):
                fd = int(bus.fileno())
        if fd < 0:
            await asyncio.sleep(min(seconds, 0.002))
            return
        loop = asyncio.get_running_loop()
        ready = asyncio.Event()
        loop.add_reader(fd, ready.set)
        try:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(ready.wait(), seconds)
        finally:
            loop.remove_reader(fd)

    def _receive(self, now: float, cmd_ids: set[int]) -> None:
        while True:
            msg = self.bus.recv(timeout=0)
            if msg is None:
                return
            if msg.is_error_frame:
                continue
            if msg.arbitration_id in cmd_ids:
                d = self.peer.decode_command(msg.arbitration_id, bytes(msg.data), bool(msg.is_fd))
                if d is not None:
                    self.sim.command(self.plant, now, d)
            elif self.ecus is not None and msg.is_extended_id:
                self.ecus.receive(msg.arbitration_id, bytes(msg.data), now)

    def _send_ecus(self, now: float) -> None:
        """The simulated J1939 ECUs' frames due now (a failure is logged; the bus's
        loss is the feedback's to notice)."""
        assert self.ecus is not None
        for ident, data in self.ecus.tick(now):
            try:
                msg = to_message(OutFrame(ident, data, True), time.time())
                self.bus.send(msg, timeout=0)
            except (can.CanError, OSError) as e:
                log.warning("J1939 ECU frame not sent: %s", e)

    def _lost(self, e: BaseException) -> None:
        if not self._down:
            log.warning("bus %s/%s lost: %s; re-opening", self.interface, self.channel, e)
        self._down = True
        bus, self.bus = self.bus, None
        with contextlib.suppress(Exception):
            bus.shutdown()
