"""The device supervision: the drive core's machine for drives that are devices.

Theory of operation
-------------------
One machine per wheel (a :class:`~candrive.devices.profiles.DeviceNode`: for CiA 402
:class:`~candrive.devices.cia402_node.Cia402Node`) does the drive's own work (its
bring-up, its state, its heartbeat); this machine routes the frames to them, produces
candrive's heartbeat, hands each drive its side's speed, and says what the drives are
to the rest of the core:

* :attr:`DeviceSupervisor.ready`: every drive in operation (else ``DRIVE_NOT_READY``:
  goals refused, target 0);
* :meth:`DeviceSupervisor.causes`: the faults whose cause is present (``DRIVE_FAULT``
  while a drive is in fault, ``DRIVE_LOST`` while one is lost), latched by the
  supervisor as persistent;
* :attr:`DeviceSupervisor.warning`: a drive reports a warning;
* its events, for the core to log.

ESTOP quick-stops every drive; CLEAR_FAULT resets, enables or brings up each drive that
needs it and completes (the controller leaves FAULT) only once every drive is in
operation (:attr:`DeviceSupervisor.clear_pending`).  The stop sequence is
:meth:`DeviceSupervisor.stop_step`, one control period per step.  Pure.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from candrive.control.supervisor import Fault
from candrive.devices.canopen import SYNC_ID
from candrive.devices.events import DeviceEvent, Health
from candrive.devices.profiles import DeviceParts
from candrive.frames import OutFrame

__all__ = ["DeviceSupervisor"]

_CAUSE = {Health.FAULT: Fault.DRIVE_FAULT, Health.LOST: Fault.DRIVE_LOST}


class DeviceSupervisor:
    """See the module docstring."""

    def __init__(self, parts: DeviceParts) -> None:
        self.parts = parts
        self.nodes = parts.nodes()  # in the feedback decoder's side order
        self._started = False
        self._heartbeat_due = 0.0
        self.clear_pending = False
        self._stopping = False

    # ------------------------------------------------------------------ state
    @property
    def ready(self) -> bool:
        """Every drive is in operation."""
        return all(n.health is Health.OPERATING for n in self.nodes)

    def causes(self) -> Fault:
        """The drive faults whose cause is present now."""
        f = Fault.NONE
        for n in self.nodes:
            f |= _CAUSE.get(n.health, Fault.NONE)
        return f

    @property
    def warning(self) -> bool:
        return any(n.warning for n in self.nodes)

    def not_ready(self) -> str:
        """Which drives are not in operation, and where they are (``left drive (node
        1) configuring``)."""
        ns = self.nodes
        return ", ".join(f"{n.who} {n.where}" for n in ns if n.health is not Health.OPERATING)

    def drain(self) -> list[DeviceEvent]:
        out: list[DeviceEvent] = []
        for n in self.nodes:
            if n.events:
                out.extend(n.events)
                n.events.clear()
        return out

    # ------------------------------------------------------------------ input
    def frame(self, ident: int, data: bytes | bytearray, t: float) -> None:
        """A frame of class ``device``: one of our drives' own (CiA 402: heartbeats,
        EMCYs, SDO responses, TPDOs without feedback)."""
        hit = self.parts.route(ident)
        if hit is not None:
            self.nodes[hit[0]].frame(hit[1], data, t)

    def statuswords(
        self, message: Sequence[int], statusword: Sequence[int], t: Sequence[float]
    ) -> None:
        """The second value of a run of feedback samples (CiA 402: TPDO1's statusword),
        ``message``: the wheel's index."""
        nodes = self.nodes
        for m, sw, ts in zip(message, statusword, t, strict=True):
            nodes[m].status(int(sw), ts)

    # ------------------------------------------------------------------ commands
    def estop(self, t: float) -> None:
        for n in self.nodes:
            n.quick_stop(t)

    def clear(self, t: float) -> bool:
        """CLEAR_FAULT for the drives; True when every drive is in operation already
        (the controller may clear now), else the clear completes later."""
        for n in self.nodes:
            n.clear(t)
        self.clear_pending = not self.ready
        return not self.clear_pending

    # ------------------------------------------------------------------ tick
    def tick(self, t: float) -> list[OutFrame]:
        """The drives' requests (CiA 402: NMT, SDO) and candrive's heartbeat when due."""
        out: list[OutFrame] = []
        if not self._started:
            self._started = True
            for n in self.nodes:
                n.start(t)
        out.extend(self._heartbeats(t))
        for n in self.nodes:
            out.extend(OutFrame(i, d, expires=False) for i, d in n.tick(t))
        return out

    def _heartbeats(self, t: float) -> list[OutFrame]:
        hb = self.parts.heartbeat
        if hb is None or t < self._heartbeat_due:
            return []
        frame, period = hb
        self._heartbeat_due = max(self._heartbeat_due + period, t + period / 2)
        return [OutFrame(*frame, expires=False)]

    def commands(self, speeds: Mapping[str, float] | None) -> list[OutFrame]:
        """Each drive's command frames: its side's speed while it operates, else zero
        (``speeds`` None: zero to every drive)."""
        out: list[OutFrame] = []
        roles = self.parts.commands
        stopping = self._stopping
        for n in self.nodes:
            v = None
            if speeds is not None and not stopping:
                v = float(speeds.get(roles[n.wheel], 0.0))
            out.extend(n.command(v))
        return out

    def stop_step(self, t: float) -> list[OutFrame] | None:
        """One period of the stop sequence (CiA 402: target 0 for 3 ticks, Disable
        operation, Shutdown), or None when it is done: then candrive's heartbeat
        stops."""
        if not self._stopping:
            self._stopping = True
            for n in self.nodes:
                n.stop(t)
        if all(n.stopped for n in self.nodes):
            return None
        out = self._heartbeats(t) + self.commands(None)
        for n in self.nodes:
            out.extend(OutFrame(i, d, expires=False) for i, d in n.tick(t))
        return out

    def zero_frames(self) -> list[OutFrame]:
        """``candrive zero``: each drive's own stop (CiA 402: Quick stop and target 0 by
        RPDO1 and SDO; with SYNC, one SYNC after them, since a synchronous RPDO takes
        effect at the next SYNC and the daemon that sent SYNC is gone)."""
        frames = [f for n in self.nodes for f in n.zero_frames()]
        if self.parts.sync_s > 0:
            frames.append(OutFrame(SYNC_ID, b""))
        return frames
