"""Frame sources: how received frames get from a bus to the drive core.

One interface, three implementations, chosen once per bus by :func:`open_source` (the
way python-can's ``Notifier.add_bus`` chooses between ``loop.add_reader`` and a thread):

* :class:`RawSocketSource` — socketcan, the hot path.  The raw CAN socket is read without
  building ``can.Message``, just before each tick (:meth:`FrameSource.read_pending`): the
  frames wait in the kernel's queue, stamped by the kernel, and one wake-up serves a
  whole period of them.  A long queue is read with ``recvmmsg`` as arrays.  Without
  kernel timestamps it reads each frame as it arrives instead;
* :class:`FdSource` — another bus with a file descriptor, read by ``loop.add_reader``;
* :class:`ThreadSource` — a bus without one (python-can's ``virtual`` bus), read by a
  thread into a bounded inbox that the loop drains.

Every source hands frames to its ``sink`` with each frame's own timestamp (integer µs)
and its monotonic receive time, reports a lost bus to ``on_lost``, and counts what it
filtered in software (``filtered``) and what the kernel dropped (``kernel_dropped``).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

import can
import numpy as np
import numpy.typing as npt

from candrive.core.dispatch import VECTOR_MIN, Received
from candrive.frames import FrameArrays, RawFrame, RxBatch
from candrive.shell.bus import Masked, bus_fileno, kernel_filtered, passes_filters
from candrive.shell.recvmmsg import BatchReader, SocketReader, raw_can_socket
from candrive.shell.systemd import Throttle

__all__ = [
    "RAW_READ_LIMIT",
    "READ_BATCH",
    "RX_HOLD_MAX_S",
    "RX_INBOX",
    "FdSource",
    "FrameSource",
    "OnLost",
    "RawSocketSource",
    "Sink",
    "ThreadSource",
    "open_source",
    "read_interval_s",
    "received_at",
    "received_at_arrays",
]

log = logging.getLogger(__name__)


def received_at(t_us: int, now: float, wall_us: int | None, earliest: float | None) -> float:
    """The monotonic time a frame stamped ``t_us`` (wall clock, µs) was received, for a
    read at monotonic ``now`` when the wall clock read ``wall_us``; within
    ``[earliest, now]``, so that a step of the wall clock shifts it by at most the wait.
    Without ``wall_us``: ``now``."""
    if wall_us is None:
        return now
    t = now - (wall_us - t_us) * 1e-6
    if t > now:
        return now
    if earliest is not None and t < earliest:
        return earliest
    return t


def received_at_arrays(
    t_us: npt.NDArray[np.int64], now: float, wall_us: int, earliest: float
) -> npt.NDArray[np.float64]:
    """:func:`received_at` over arrays."""
    t = np.asarray(now - (wall_us - t_us) * 1e-6, dtype=np.float64)
    out: npt.NDArray[np.float64] = np.minimum(np.maximum(t, earliest), now)
    return out


READ_BATCH = 512  # frames read per readiness callback at most (python-can buses)
RAW_READ_LIMIT = 4096  # frames read per read at most (raw socket; the kernel holds fewer)
RX_HOLD_MAX_S = 0.02  # frames wait in the socket at most this long (≈ 150 on a full bus)
RX_INBOX = 4096  # frames waiting for the loop (reader thread only)


def read_interval_s(period_s: float) -> float:
    """How often the raw socket is read: every tick, or a whole fraction of the period
    that keeps frames waiting at most :data:`RX_HOLD_MAX_S`."""
    hold = min(period_s, RX_HOLD_MAX_S)
    return period_s / math.ceil(period_s / hold - 1e-9)


Sink = Callable[[FrameArrays | Sequence[Received]], None]
OnLost = Callable[[BaseException | str], None]


class FrameSource:
    """Reads one bus for the daemon (see the module docstring)."""

    kernel_dropped = 0  # frames the kernel dropped: our receive queue was full
    filtered = 0  # frames dropped by the software filter (other ECUs' traffic)
    _loop: asyncio.AbstractEventLoop
    _fd: int | None = None  # watched by the loop

    def __init__(self, sink: Sink, on_lost: OnLost) -> None:
        self.sink = sink
        self.on_lost = on_lost

    @property
    def already_filtered(self) -> bool:
        """The kernel filters this bus: only our input IDs (and error frames) arrive."""
        return False

    def read_pending(self) -> int:
        """Hand every frame still pending to the sink (called before each tick);
        returns how many were read from the bus."""
        return 0

    def next_read(self, next_tick: float) -> float:
        """When the source wants :meth:`read_pending` called next (monotonic s)."""
        return next_tick

    def drain_at_stop(self) -> None:
        """Read what the kernel has already delivered (on stop, before persisting)."""
        self.read_pending()

    async def aclose(self) -> None:
        """Stop reading (the bus itself is closed by its owner)."""
        self._stop_watching()

    def _watch(self, loop: asyncio.AbstractEventLoop, fd: int, callback: Callable[[], Any]) -> None:
        """Have the loop call ``callback`` whenever ``fd`` is readable."""
        self._loop, self._fd = loop, fd
        loop.add_reader(fd, callback)

    def _stop_watching(self) -> None:
        fd, self._fd = self._fd, None
        if fd is not None:
            with contextlib.suppress(Exception):
                self._loop.remove_reader(fd)


class RawSocketSource(FrameSource):
    """socketcan's raw socket, read at the ticks (see the module docstring)."""

    def __init__(
        self,
        sock: Any,
        sink: Sink,
        on_lost: OnLost,
        loop: asyncio.AbstractEventLoop,
        *,
        period_s: float,
        throttle: Throttle,
    ) -> None:
        super().__init__(sink, on_lost)
        self.reader = SocketReader(sock)
        self.batch = BatchReader(self.reader) if BatchReader.available else None
        self._throttle = throttle
        self._big_reads = False  # the last read was large: read the next one at once
        self._last_read = time.monotonic()
        self.read_interval_s = read_interval_s(period_s)
        if not self.reader.timestamped:  # deferred reads need the kernel's timestamps
            log.warning("no kernel timestamps on %s: reading frames as they come", sock)
            self._watch(loop, sock.fileno(), self.read_pending)

    @property
    def already_filtered(self) -> bool:
        return True

    @property
    def kernel_dropped(self) -> int:  # type: ignore[override]
        return self.reader.kernel_dropped

    def next_read(self, next_tick: float) -> float:
        return min(next_tick, self._last_read + self.read_interval_s)

    def read_pending(self) -> int:
        """Every frame queued on the raw socket, to the sink in one go.

        The first :data:`~candrive.core.dispatch.VECTOR_MIN` are read with ``recvmsg``
        (:meth:`SocketReader.drain`); if more are queued (a full bus, a backlog), the
        rest, and the next read whole, with ``recvmmsg`` as arrays
        (:class:`~candrive.shell.recvmmsg.BatchReader`), which the core classifies and decodes as
        arrays.  Both give the same frames (``tests/test_bus.py``, ``tests/vcan``).

        Nothing is lost by the wait: nothing leaves the core before the tick; each frame
        carries the kernel's receive time for integration; and for deadlines its
        monotonic receive time is recovered from that stamp
        (:func:`received_at`).  Frames the kernel could not queue are
        counted (:attr:`kernel_dropped`), never silently lost.
        """
        reader = self.reader
        items: list[tuple[RawFrame, int]] = []
        batch: RxBatch | None = None
        dropped, runts = reader.kernel_dropped, reader.runts
        now = time.monotonic()
        wall_us = round(time.time() * 1e6)
        many = self.batch
        if many is not None and self._big_reads:  # a full bus or a backlog: all at once
            batch, lost = many.read(RAW_READ_LIMIT, wall_us)
        else:
            lost = reader.drain(items, VECTOR_MIN, wall_us)
            if lost is None and len(items) == VECTOR_MIN:  # more queued than usual
                if many is not None:
                    batch, lost = many.read(RAW_READ_LIMIT - VECTOR_MIN, wall_us)
                else:
                    lost = reader.drain(items, RAW_READ_LIMIT - VECTOR_MIN, wall_us)
        earliest, self._last_read = self._last_read, now
        if items:
            self.sink([(f, t, received_at(t, now, wall_us, earliest)) for f, t in items])
        if batch is not None and len(batch):
            self.sink(batch.arrays(received_at_arrays(batch.t_us, now, wall_us, earliest)))
        n = len(items) + (len(batch) if batch is not None else 0)
        self._big_reads = n >= VECTOR_MIN
        if reader.runts > runts:
            self._throttle(
                "runts",
                logging.WARNING,
                "ignored %d datagrams too short to be CAN frames",
                reader.runts - runts,
            )
        if reader.kernel_dropped > dropped:
            self._throttle(
                "kernel_dropped",
                logging.WARNING,
                "the kernel dropped %d frames: the receive queue (%d bytes) was full",
                reader.kernel_dropped - dropped,
                reader.rcvbuf_bytes,
            )
        if lost is not None:
            self.on_lost(lost)
        return n

    def drain_at_stop(self) -> None:
        for _ in range(8):  # at most 8 × RAW_READ_LIMIT frames
            if self.read_pending() < RAW_READ_LIMIT:
                break


class _MessageSource(FrameSource):
    """A python-can bus read as ``can.Message``: the software filter and the stamps."""

    def __init__(
        self,
        bus: Any,
        sink: Sink,
        on_lost: OnLost,
        filter_ids: frozenset[int] | None,
        filter_masks: Masked = frozenset(),
    ) -> None:
        super().__init__(sink, on_lost)
        self.bus = bus
        self._ids = filter_ids or frozenset()
        self._masks = filter_masks
        self._soft = filter_ids is not None  # None: the kernel filters this bus

    @property
    def already_filtered(self) -> bool:
        return not self._soft

    def _one(self, msg: Any, now: float) -> Received | None:
        if self._soft and not passes_filters(msg, self._ids, self._masks):
            self.filtered += 1
            return None
        ts = msg.timestamp
        t_us = round(ts * 1e6) if ts is not None and math.isfinite(ts) else round(now * 1e6)
        return (msg, t_us, now)

    def drain_at_stop(self) -> None:
        got: list[Received] = []
        for _ in range(RX_INBOX):
            msg = self.bus.recv(timeout=0)
            if msg is None:
                break
            r = self._one(msg, time.monotonic())
            if r is not None:
                got.append(r)
        if got:
            self.sink(got)


class FdSource(_MessageSource):
    """A bus with a file descriptor, read when the loop says it is readable."""

    def __init__(
        self,
        bus: Any,
        fd: int,
        sink: Sink,
        on_lost: OnLost,
        loop: asyncio.AbstractEventLoop,
        filter_ids: frozenset[int] | None,
        filter_masks: Masked = frozenset(),
    ) -> None:
        super().__init__(bus, sink, on_lost, filter_ids, filter_masks)
        self._watch(loop, fd, self._on_readable)

    def _on_readable(self) -> None:
        got: list[Received] = []
        lost: BaseException | None = None
        for _ in range(READ_BATCH):
            try:
                msg = self.bus.recv(timeout=0)
            except (can.CanError, OSError, ValueError) as e:
                lost = e
                break
            if msg is None:
                break
            r = self._one(msg, time.monotonic())
            if r is not None:
                got.append(r)
        if got:
            self.sink(got)  # the frames read together go to the core together
        if lost is not None:
            self.on_lost(lost)


class ThreadSource(_MessageSource):
    """A bus without a file descriptor: a reader thread fills a bounded inbox, which the
    loop drains when its first frame arrives and before every tick."""

    def __init__(
        self,
        bus: Any,
        sink: Sink,
        on_lost: OnLost,
        loop: asyncio.AbstractEventLoop,
        filter_ids: frozenset[int] | None,
        filter_masks: Masked = frozenset(),
    ) -> None:
        super().__init__(bus, sink, on_lost, filter_ids, filter_masks)
        self._loop = loop
        self._inbox: deque[tuple[Any, float]] = deque()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="candrive-rx", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        inbox, stop, loop = self._inbox, self._stop, self._loop
        while not stop.is_set():
            try:
                msg = self.bus.recv(timeout=0.05)
            except Exception as e:  # closed under us, or broken: report it to the loop
                if not stop.is_set():
                    with contextlib.suppress(RuntimeError):
                        loop.call_soon_threadsafe(self.on_lost, e)
                return
            if msg is None:
                continue
            while len(inbox) >= RX_INBOX and not stop.is_set():
                # the loop is behind: stop reading (backpressure; the bus buffers, and a
                # real socket's overflow is the kernel's to count) rather than drop here
                time.sleep(0.001)
            was_empty = not inbox
            inbox.append((msg, time.monotonic()))
            if was_empty:
                with contextlib.suppress(RuntimeError):
                    loop.call_soon_threadsafe(self.read_pending)

    def read_pending(self) -> int:
        inbox = self._inbox
        got: list[Received] = []
        n = 0
        while inbox:
            msg, now = inbox.popleft()
            r = self._one(msg, now)
            if r is not None:
                got.append(r)
            n += 1
        if got:
            self.sink(got)  # the frames waiting together go to the core together
        return n

    def drain_at_stop(self) -> None:
        self.read_pending()
        super().drain_at_stop()

    async def aclose(self) -> None:
        self._stop.set()
        await asyncio.to_thread(self._thread.join, 1.0)
        self._inbox.clear()


def open_source(
    bus: Any,
    sink: Sink,
    on_lost: OnLost,
    loop: asyncio.AbstractEventLoop,
    *,
    interface: str,
    period_s: float,
    input_ids: frozenset[int],
    throttle: Throttle,
    input_masks: Masked = frozenset(),
) -> FrameSource:
    """The source for a bus, chosen once: its raw CAN socket, its file descriptor, or a
    thread.  Buses whose interface the kernel does not filter are filtered in software
    to ``input_ids`` and ``input_masks`` (and error frames)."""
    raw = raw_can_socket(bus)
    if raw is not None:
        return RawSocketSource(raw, sink, on_lost, loop, period_s=period_s, throttle=throttle)
    soft = None if kernel_filtered(interface) else input_ids
    fd = bus_fileno(bus)
    if fd is not None:
        return FdSource(bus, fd, sink, on_lost, loop, soft, input_masks)
    return ThreadSource(bus, sink, on_lost, loop, soft, input_masks)
