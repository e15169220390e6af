"""``candrive run``: the asyncio shell around the drive core.

One ``asyncio.TaskGroup`` of named tasks, each doing I/O only; every decision belongs to
the sans-IO :class:`~candrive.core.drive.DriveCore`:

* ``receive`` owns the bus: opens it (retrying with backoff while it is absent or lost)
  and reads it through a frame source (:mod:`candrive.shell.sources`: on socketcan the raw
  socket, just before each tick, so that one wake-up serves a whole period of frames;
  another bus with a file descriptor by ``loop.add_reader``; the ``virtual`` bus by a
  reader thread);
* ``tick`` feeds the core every pending frame, calls ``core.tick(time.monotonic())`` at
  ``control.command_rate_hz``, hands the frames to ``send`` with a deadline of one
  period, and pets the systemd watchdog, so a hung loop is detected;
* ``send`` writes frames without blocking; a frame past its deadline, or one the bus
  cannot take now, is dropped and never sent late; the core hears of every outcome and
  decides (SEND_DROPPED, and a BUS_ERROR fault when refusals persist).  A device's
  protocol frame (NMT, SDO, heartbeat: ``OutFrame.expires`` False) is the exception:
  nothing forms it again, so it goes out late, in order, rather than never;
* ``persist`` writes the pose atomically every ``state.interval_s``;
* ``signals`` waits for SIGTERM or SIGINT.

Every way out — a signal, a crash of any task — passes through the ``finally`` of
:meth:`Daemon.run`, which sends the core's stop sequence one period apart (the zero
command three times; CiA 402 drives: target 0, then Disable operation and Shutdown),
reads the frames already queued, tells systemd STOPPING=1 and persists the pose.  With
``drive.sync_s``, SYNC goes out through the bus's periodic sender (the kernel's
broadcast manager on SocketCAN) while the bus is open.
``ExecStopPost=candrive zero`` covers the rest (SIGKILL, the watchdog).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import signal
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import can

from candrive.codec.codec import Codec
from candrive.config import Config
from candrive.core.drive import DriveCore, Received, SendResult, Snapshot
from candrive.core.link import Link
from candrive.devices.j1939_claim import CANNOT_CLAIM_DELAY_MAX_S
from candrive.errors import BusUnavailable, InUseError
from candrive.frames import FrameArrays, OutFrame
from candrive.kinematics import Pose
from candrive.robot import Robot, load_robot
from candrive.shell import posefile
from candrive.shell.bus import (
    LOST_ERRNOS,
    kernel_tx_queue,
    open_bus,
    os_errno,
    to_message,
    why_unavailable,
)
from candrive.shell.sources import FrameSource, open_source
from candrive.shell.systemd import SdNotify, Throttle

__all__ = [
    "BACKOFF_MAX_S",
    "BACKOFF_MIN_S",
    "SEND_QUEUE",
    "STOP_GAP_MAX_S",
    "STOP_STEPS_MAX",
    "Daemon",
    "Totals",
    "zero_once",
]

log = logging.getLogger(__name__)

SEND_QUEUE = 64
BACKOFF_MIN_S = 0.1
BACKOFF_MAX_S = 5.0
STOP_GAP_MAX_S = 0.1  # the stop's zero commands are one period apart, at most this
STOP_STEPS_MAX = 16  # the stop sequence's periods, at most (it is 3 to 6)


class _Stop(Exception):
    """Raised inside the task group to end it (a stop was requested)."""


class Daemon:
    """The daemon for one config.  ``await Daemon(cfg).run()`` returns the exit code."""

    def __init__(
        self,
        cfg: Config,
        *,
        interface: str | None = None,
        channel: str | None = None,
        notifier: SdNotify | None = None,
        restore: bool | None = None,
        handle_signals: bool = True,
    ) -> None:
        self.cfg = cfg
        self.robot = load_robot(cfg)
        if self.robot.devices is not None and cfg.drive.eds:  # fail now, not at bring-up
            from candrive.shell.eds import check_eds

            check_eds(cfg, self.robot.devices)
        self.codec = self.robot.codec
        self.interface = interface or cfg.can.interface
        self.channel = channel or cfg.can.channel
        self.port = _Port(cfg, self.codec, self.interface, self.channel)
        self.notify = notifier if notifier is not None else SdNotify()
        self.restore = cfg.state.restore if restore is None else restore
        self.handle_signals = handle_signals  # False: embedded (the demo handles them)
        self.core: DriveCore | None = None
        self.period_s = 1.0 / cfg.control.command_rate_hz
        self._queue: asyncio.Queue[tuple[float, OutFrame]] | None = None
        self._lost: asyncio.Event | None = None
        self._stop: asyncio.Event | None = None
        self._throttle = Throttle(log)
        self._saving: asyncio.Future[None] | None = None  # a periodic save in its thread
        self._last_motion: OutFrame | None = None  # the last non-zero command sent
        self.totals = Totals()

    @property
    def bus(self) -> Any:
        """The open python-can bus, or None while it is absent or lost."""
        return self.port.bus

    @property
    def kernel_dropped(self) -> int:
        """Frames the kernel dropped because our receive queue was full (SO_RXQ_OVFL)."""
        return self.port.kernel_dropped

    @property
    def frames_filtered(self) -> int:
        """Frames of other ECUs dropped by the software filter (buses the kernel does not
        filter)."""
        return self.port.filtered

    # ------------------------------------------------------------------ lifecycle
    def request_stop(self) -> None:
        """A stop is requested (the loop calls this the moment it handles SIGTERM or
        SIGINT).  The core learns it here, before any other task runs again: from now
        on only the zero command goes out, whatever task holds a frame formed earlier
        (:meth:`DriveCore.may_send`).  The task group ends on a later turn of the loop."""
        if self._stop is None or self._stop.is_set():
            return
        if self.core is not None:
            self.core.stop(time.monotonic())
        last = self._last_motion
        if last is None:
            said = "no non-zero command was sent"
        else:
            said = f"the last non-zero command sent was {last.arbitration_id:03X}#{last.data.hex()}"
            held = kernel_tx_queue(self.interface, self.channel)
            if held:
                said += (
                    f" (it and up to {held - 1} frames before it may still be queued in the kernel)"
                )
        log.info("stop requested: only zero commands from now on; %s", said)
        self._stop.set()

    async def run(self) -> int:
        loop = asyncio.get_running_loop()
        self._queue = asyncio.Queue(SEND_QUEUE)
        self._lost = asyncio.Event()
        self._stop = asyncio.Event()
        held = _hold_state_file(self.cfg)  # before anything is read or sent
        try:
            return await self._run_held(loop)
        finally:
            held.release()

    async def _run_held(self, loop: asyncio.AbstractEventLoop) -> int:
        start = Pose(0.0, 0.0, 0.0)
        counts: tuple[int, int] | None = None
        origin = "not restored (state.restore is false)"
        if self.restore:
            origin = f"none in {self.cfg.state.file}: from the origin"
            saved = posefile.load(self.cfg.state.file)
            if saved is not None:
                start = saved.pose
                counts = saved.counts
                origin = f"restored from {self.cfg.state.file}"
        self.core = DriveCore(
            self.cfg,
            self.robot,
            start,
            saved_counts=counts,
            bus=f"{self.interface}/{self.channel}",
        )
        log.info("%s", self.startup_line(start, origin))
        self.port.open(self.core)  # the first attempt, whether or not it succeeds
        log.info("running: %s; pose file %s", self.status(), self.cfg.state.file)
        self.notify.notify("READY=1", f"STATUS={self.status()}")
        signals = (signal.SIGTERM, signal.SIGINT) if self.handle_signals else ()
        for sig in signals:
            with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                loop.add_signal_handler(sig, self.request_stop)
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._receive_task(), name="receive")
                tg.create_task(self._tick_task(), name="tick")
                tg.create_task(self._send_task(), name="send")
                tg.create_task(self._persist_task(), name="persist")
                tg.create_task(self._signal_task(), name="signals")
        except* _Stop:
            pass
        finally:
            for sig in signals:
                with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                    loop.remove_signal_handler(sig)
            if not self.core.stopping:  # a crash, not a request: the core learns it now
                self.core.stop(time.monotonic())
            await self._safe_stop()
        return 0

    async def _signal_task(self) -> None:
        assert self._stop is not None
        await self._stop.wait()
        raise _Stop

    async def _safe_stop(self) -> None:
        """Zero three times one period apart, STOPPING=1, persist, close the bus.  Each
        step is guarded on its own: whatever fails, the others still happen, and the bus
        is closed."""
        core = self.core
        if self._queue is not None:
            self.totals.left_queued = self._queue.qsize()
        try:
            if core is not None:
                for k in range(STOP_STEPS_MAX):
                    try:
                        frames = core.stop_step(time.monotonic())
                    except Exception:
                        log.exception("stop sequence not formed: the zero command instead")
                        with contextlib.suppress(Exception):  # state-free: quick stop
                            self._send_now(core.zero_command())
                        break
                    if frames is None:
                        break
                    if k:  # one period apart, bounded whatever the configured rate
                        await asyncio.sleep(min(self.period_s, STOP_GAP_MAX_S))
                    self._send_now(frames)
            if self.totals.unsent_at_stop:
                log.error(
                    "bus down at the stop: %d frame(s) of the zero command and the stop "
                    "sequence not sent (drives that watch candrive's heartbeat stop by "
                    "themselves; ExecStopPost's candrive zero tries again)",
                    self.totals.unsent_at_stop,
                )
            self.port.drain_at_stop()
            self.notify.notify("STOPPING=1", f"STATUS=stopping; {self.status()}")
            if core is not None:
                log.info("stopped: %s", self.summary())
                saving = self._saving
                if saving is not None and not saving.done():  # a periodic save under way:
                    with contextlib.suppress(Exception):  # let it land before the last one
                        await asyncio.wait_for(asyncio.shield(saving), 2.0)
                try:
                    snap = core.snapshot(time.monotonic())
                    posefile.save(self.cfg.state.file, snap.pose, snap.raw_counts)
                except OSError as e:
                    log.error("cannot persist the pose to %s: %s", self.cfg.state.file, e)
        finally:
            self.port.close()

    def _send_now(self, frames: list[OutFrame]) -> None:
        if self.port.bus is None:
            self.totals.unsent_at_stop += len(frames)
            return
        for f in frames:
            try:
                self.port.bus.send(to_message(f), timeout=0)
                self.totals.zero_at_stop += 1
            except (can.CanError, OSError, ValueError) as e:
                log.warning("zero command not sent: %s", e)

    # ------------------------------------------------------------------ the bus
    def _bus_lost(self, why: BaseException | str) -> None:
        assert self.core is not None and self._lost is not None
        self.core.link(time.monotonic(), False, str(why))
        self._lost.set()

    async def _receive_task(self) -> None:
        loop = asyncio.get_running_loop()
        assert self._lost is not None and self.core is not None
        backoff = BACKOFF_MIN_S
        port = self.port
        while True:
            if port.bus is None and not port.open(self.core):
                await asyncio.sleep(backoff)
                backoff = min(backoff * 2, BACKOFF_MAX_S)
                continue
            backoff = BACKOFF_MIN_S
            self.core.link(time.monotonic(), True)
            self._lost.clear()
            port.start_sync(self.core)
            port.source = source = open_source(
                port.bus,
                self._deliver,
                self._bus_lost,
                loop,
                interface=self.interface,
                period_s=self.period_s,
                input_ids=self.codec.input_ids | self.codec.output_ids,
                throttle=self._throttle,
                input_masks=self.codec.j1939_filters,
            )
            try:
                await self._lost.wait()
            finally:
                await source.aclose()
            port.close()
            await asyncio.sleep(backoff)

    def _deliver(self, frames: FrameArrays | Sequence[Received]) -> None:
        """A source's frames, to the core."""
        assert self.core is not None
        self.totals.received += len(frames)
        self.core.receive(frames)

    def _read_pending(self) -> int:
        """Every frame still pending on the bus, to the core (before each tick)."""
        src = self.port.source
        return 0 if src is None else src.read_pending()

    # ------------------------------------------------------------------ tick and send
    async def _tick_task(self) -> None:
        loop = asyncio.get_running_loop()
        core = self.core
        q = self._queue
        assert core is not None and q is not None
        wd = self.notify.watchdog_interval_s
        last_wd = -math.inf
        last_status = -math.inf
        early = min(1e-4, self.period_s / 100)  # a timer may fire this much early
        nxt = loop.time()
        while True:
            self._read_pending()  # every pending frame reaches the core before the tick
            now = time.monotonic()
            if now < nxt - early:  # a read between ticks: the period is longer than the hold
                await asyncio.sleep(self._next_wake(nxt) - now)
                continue
            frames = core.tick(now)
            self.totals.formed += len(frames)
            deadline = now + self.period_s
            for f in frames:
                try:
                    q.put_nowait((deadline, f))
                except asyncio.QueueFull:
                    core.sent(now, SendResult.DROPPED, f)
            if wd is not None and now - last_wd >= wd:
                self.notify.notify("WATCHDOG=1")
                last_wd = now
            if now - last_status >= 1.0:
                self.notify.notify(f"STATUS={self.status()}")
                last_status = now
            nxt += self.period_s
            if nxt < loop.time():  # we fell behind: skip the missed ticks, never burst
                nxt = loop.time()
            await asyncio.sleep(max(0.0, self._next_wake(nxt) - loop.time()))

    def _next_wake(self, next_tick: float) -> float:
        """The next tick, or the source's next read if that comes first."""
        src = self.port.source
        return next_tick if src is None else src.next_read(next_tick)

    async def _send_task(self) -> None:
        q = self._queue
        core = self.core
        assert q is not None and core is not None
        while True:
            deadline, frame = await q.get()
            now = time.monotonic()
            if not core.may_send(frame):  # formed before the stop: withheld, not dropped
                continue
            bus = self.port.bus
            if bus is None or (now > deadline and frame.expires):
                # no bus, or stale (a command, a cyclic output): never sent late
                core.sent(now, SendResult.DROPPED, frame)
                continue
            try:
                bus.send(to_message(frame), timeout=0)
            except (can.CanError, OSError, ValueError) as e:
                if os_errno(e) in LOST_ERRNOS or self.port.bus is None:
                    self.totals.lost_with_bus += 1
                    self._bus_lost(e)
                    continue
                core.sent(now, SendResult.REFUSED, frame)
                self._throttle("send", logging.WARNING, "send failed: %s", e)
                continue
            if frame.motion:
                self._last_motion = frame
            self.totals.sent += 1
            core.sent(now, SendResult.SENT, frame)

    async def _persist_task(self) -> None:
        loop = asyncio.get_running_loop()
        core = self.core
        assert core is not None
        while True:
            await asyncio.sleep(self.cfg.state.interval_s)
            what = core.persistable()
            if what is None:
                continue
            pose, counts = what
            try:
                self._saving = loop.run_in_executor(
                    None, posefile.save, self.cfg.state.file, pose, counts
                )
                await self._saving
            except OSError as e:
                self._throttle(
                    "persist",
                    logging.ERROR,
                    "cannot persist the pose to %s: %s",
                    self.cfg.state.file,
                    e,
                )

    def startup_line(self, start: Pose, origin: str) -> str:
        """The one INFO line at start: bus, IDs, rates and the pose it starts from."""
        return startup_line(self.cfg, self.robot, self.port.where, start, origin)

    def summary(self) -> str:
        """One line of totals, in words (:meth:`Totals.line`)."""
        assert self.core is not None
        snap = self.core.snapshot(time.monotonic())
        return self.totals.line(snap, self.frames_filtered, self.kernel_dropped)

    def status(self) -> str:
        """The STATUS= line: the state, faults and pose, and the bus."""
        if self.core is None:
            return f"starting; bus {self.port.where} closed"
        return _status_line(
            self.core.snapshot(time.monotonic()), self.port.where, self.kernel_dropped
        )


@dataclass(slots=True)
class Totals:
    """What became of every frame: received, and each frame the ticks formed (sent, or
    why not: the parts add up to the whole), and the stop's own zero commands."""

    received: int = 0
    formed: int = 0
    sent: int = 0
    lost_with_bus: int = 0  # the send found the interface gone
    left_queued: int = 0  # still queued when the task group ended
    zero_at_stop: int = 0  # the stop's own zero commands, sent
    unsent_at_stop: int = 0  # frames of the stop not sent: the bus was down

    def line(self, snap: Snapshot, filtered: int, kernel_dropped: int) -> str:
        """One line of totals, in words: frames received (by class), filtered out, lost
        in the kernel; the frames formed and what became of each; the stop's zeros."""
        by_class = " ".join(f"{k}={v}" for k, v in snap.frames.items() if v)
        c = snap.counters
        return (
            f"frames received {self.received} ({by_class or 'none'}), "
            f"{filtered} more filtered out (not our input IDs); "
            f"lost because our receive queue was full: dropped by the kernel "
            f"{kernel_dropped}; "
            f"frames formed {self.formed} (commands on {c.commands_sent} control "
            f"ticks, and the outputs): sent {self.sent}, "
            f"not sent {c.send_dropped} (refused by the bus or past their one-period deadline), "
            f"lost with the bus {self.lost_with_bus}, "
            f"withheld at the stop {c.withheld_at_stop} (motion commands formed before it), "
            f"still queued at the stop {self.left_queued}; "
            f"zero commands at the stop {self.zero_at_stop} frames"
        )


def _status_line(snap: Snapshot, where: str, kernel_dropped: int) -> str:
    """The STATUS= line of a running daemon: the state, faults and pose, and the bus."""
    link = snap.link
    bus = f"bus {where} {link.value}"
    if link is Link.DOWN:
        bus += " (retrying)"
    if kernel_dropped:
        bus += f", {kernel_dropped} frames dropped by the kernel"
    p = snap.pose
    return (
        f"{snap.state.name} faults={snap.faults!s} x={p.x:.3f} y={p.y:.3f} "
        f"theta={math.degrees(p.theta):.1f}°; {bus}"
    )


def _hold_state_file(cfg: Config) -> posefile.Hold:
    """The state file's lock: a second daemon on it exits at once (InUseError), and
    so does a daemon that cannot take it (a link or a directory at the lock's name,
    no permission), since it could not tell whether another one drives the wheels
    (on a read-only file system :func:`posefile.hold` locks what is there).  A state
    file path that holds no regular file is refused first (exit 78)."""
    posefile.check(cfg.state.file, cfg.path)
    try:
        return posefile.hold(cfg.state.file)
    except OSError as e:
        raise InUseError(
            f"cannot lock the state file ({e.strerror or e}): refusing to start, since "
            "another daemon might drive the same wheels",
            file=cfg.state.file,
        ) from None


def startup_line(cfg: Config, robot: Robot, where: str, start: Pose, origin: str) -> str:
    """The one INFO line at start: bus, IDs, rates and the pose it starts from."""
    codec = robot.codec

    def ids(s: frozenset[int] | tuple[int, ...]) -> str:
        return ",".join(f"0x{i:03X}" for i in sorted(s)) or "none"

    outs = frozenset(codec.output_ids) - frozenset(codec.command_ids)
    rm = codec.roles
    cyc = ", ".join(f"{k} {v * 1e3:g} ms" for k, v in sorted(rm.output_cycle_s.items()))
    return (
        f"candrive {cfg.kind} on {where}: "
        f"inputs {ids(codec.input_ids)} (feedback {ids(codec.feedback_ids)} every "
        f"{rm.feedback_cycle_s * 1e3:g} ms, stale after {rm.feedback_timeout_s:g} s), "
        f"commands {ids(codec.command_ids)} at {cfg.control.command_rate_hz:g} Hz, "
        f"outputs {ids(outs)} ({cyc}){_j1939_words(robot)}; pose x={start.x:.3f} "
        f"y={start.y:.3f} theta={start.theta:.4f} {origin}"
    )


def _j1939_words(robot: Robot) -> str:
    """The J1939 node in the start-up line: what it claims, whose DM1 it reads."""
    j = robot.j1939
    if j is None:
        return ""
    said = []
    if j.name is not None and j.address is not None:
        then = "".join(f", then 0x{a:02X}" for a in j.address_range)
        said.append(f"claims 0x{j.address:02X}{then} as NAME 0x{j.name:016X}")
    if j.sources:
        said.append(f"reads the DM1 of {', '.join(j.sources.values())}")
    return "; J1939 node: " + " and ".join(said)


class _Port:
    """The bus as the daemon holds it: opened (and opened again after a loss) with the
    codec's filters, read through a frame source (:mod:`candrive.shell.sources`),
    closed; the kernel's and the software filter's counts across every source."""

    def __init__(self, cfg: Config, codec: Codec, interface: str, channel: str) -> None:
        self.cfg = cfg
        self.codec = codec
        self.interface = interface
        self.channel = channel
        self.where = f"{interface}/{channel}"
        self.bus: Any = None
        self.source: FrameSource | None = None  # how the open bus is read
        self._dropped_before = 0  # kernel drops on sources closed since start
        self._filtered_before = 0

    @property
    def kernel_dropped(self) -> int:
        src = self.source
        return self._dropped_before + (src.kernel_dropped if src is not None else 0)

    @property
    def filtered(self) -> int:
        src = self.source
        return self._filtered_before + (src.filtered if src is not None else 0)

    def open(self, core: DriveCore) -> bool:
        """One attempt; a failure is told to ``core`` (the link is down, and why)."""
        try:
            self.bus = open_bus(
                self.interface,
                self.channel,
                bitrate=self.cfg.can.bitrate,
                filter_ids=self.codec.input_ids | self.codec.output_ids,
                filter_masks=self.codec.j1939_filters,
                fd=self.codec.uses_fd,
            )
        except (can.CanError, OSError, ValueError, ImportError) as e:
            self.bus = None
            why = why_unavailable(e, self.interface, self.channel)
            core.link(time.monotonic(), False, why, opening=True)
            return False
        return True

    def start_sync(self, core: DriveCore) -> None:
        """SYNC at ``drive.sync_s`` through the bus's periodic sender (it stops with the
        bus)."""
        sync = core.sync()
        if sync is None or self.bus is None:
            return
        frame, period = sync
        try:
            self.bus.send_periodic(to_message(frame), period)
        except (can.CanError, OSError, ValueError, NotImplementedError) as e:
            log.error("SYNC cannot be sent periodically on %s: %s", self.channel, e)

    def drain_at_stop(self) -> None:
        """On stop, after the zero commands: the frames the kernel has already delivered
        go into the pose (and the counters) before the pose is persisted."""
        if self.source is None:
            return
        try:
            self.source.drain_at_stop()
        except (can.CanError, OSError, ValueError) as e:
            log.warning("pending frames not read at stop: %s", e)

    def close(self) -> None:
        if self.source is not None:
            self._dropped_before += self.source.kernel_dropped
            self._filtered_before += self.source.filtered
            self.source = None
        bus, self.bus = self.bus, None
        if bus is not None:
            with contextlib.suppress(Exception):
                bus.shutdown()


async def zero_once(cfg: Config, interface: str | None, channel: str | None) -> int:
    """``candrive zero``: send the zero command once (for ExecStopPost), formed by a drive
    core of its own (a zero command that needs the measured joint angle, where the
    joint's command has no HOLD value, waits up to 0.5 s for a feedback frame); a
    failure is a :class:`~candrive.errors.BusUnavailable` (exit 1), one line like every
    error."""
    robot = load_robot(cfg)
    codec = robot.codec
    iface, chan = interface or cfg.can.interface, channel or cfg.can.channel
    try:
        bus = open_bus(
            iface,
            chan,
            bitrate=cfg.can.bitrate,
            filter_ids=codec.feedback_ids,
            filter_masks=codec.j1939_filters,
            fd=codec.uses_fd,
        )
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as e:
        raise BusUnavailable(
            f"bus {iface}/{chan} unavailable: {why_unavailable(e, iface, chan)}"
        ) from None
    try:
        core = DriveCore(cfg, robot, bus=f"{iface}/{chan}")
        _claim_for_zero(core, bus, f"{iface}/{chan}")
        frames = core.zero_command()
        deadline = time.monotonic() + 0.5
        while not frames and time.monotonic() < deadline:
            msg = bus.recv(timeout=0.05)
            if msg is None:
                continue
            now = time.monotonic()
            core.receive([(msg, round(msg.timestamp * 1e6), now)])
            frames = core.zero_command()
        if not frames:
            raise BusUnavailable(
                f"bus {iface}/{chan}: no HOLD value and no joint feedback in 0.5 s: "
                "cannot form a zero command"
            )
        failed: list[BaseException] = []
        for f in frames:  # every frame tried: one refused leaves the others their chance
            try:
                bus.send(to_message(f), timeout=0.05)
            except (can.CanError, OSError) as e:
                failed.append(e)
        if failed:
            raise failed[0]
        return 0
    except (can.CanError, OSError) as e:
        raise BusUnavailable(
            f"bus {iface}/{chan}: zero command not sent: {why_unavailable(e, iface, chan)}"
        ) from None
    finally:
        bus.shutdown()


def _claim_for_zero(core: DriveCore, bus: Any, name: str) -> None:
    """``candrive zero`` as a J1939 node with a NAME: its address claimed first, as at
    every start (the claim, then 250 ms in which a competing claim may take it); a
    claim lost with no address left is a :class:`~candrive.errors.BusUnavailable`."""
    node = core.j1939
    if node is None or node.claim is None:
        return
    end = time.monotonic() + 2 * node.claim.claim_wait_s
    lost_until: float | None = None  # once lost: until its Cannot Claim has gone out
    while not node.may_send and time.monotonic() < end:
        now = time.monotonic()
        for f in node.tick(now):
            bus.send(to_message(f), timeout=0.05)
            core.sent(time.monotonic(), SendResult.SENT, f)
        if node.lost:
            lost_until = lost_until or now + CANNOT_CLAIM_DELAY_MAX_S
            if now > lost_until:
                break
        msg = bus.recv(timeout=0.01)
        if msg is not None:
            core.receive([(msg, round(msg.timestamp * 1e6), time.monotonic())])
    for e in node.drain():
        log.log(e.level, "%s", e.text)
    if not node.may_send:
        raise BusUnavailable(
            f"bus {name}: the J1939 address was not claimed ({node.where()}): zero command not sent"
        )
