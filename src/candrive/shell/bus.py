"""The python-can adapter: open with kernel filters, non-blocking receive and send.

Buses are opened with ``ignore_config=True`` so that no ``~/.canrc`` or environment
variable changes a robot's behaviour.  Receive filters pass only our input IDs (the
kernel applies them on socketcan; python-can applies them in software elsewhere); error
frames still arrive for the bus-health state.  A node never receives its own frames
back, as on a real bus: where python-can's interface hands them back (``udp_multicast``)
the bus drops them (:class:`SentFrames`).
"""

from __future__ import annotations

import errno
import functools
import logging
import threading
import time
from collections import deque
from typing import Any

import can

from candrive.frames import (
    OutFrame,
)

__all__ = [
    "ECHO_PENDING_MAX",
    "ECHO_WINDOW_S",
    "LOST_ERRNOS",
    "NOBUFS_ERRNOS",
    "Masked",
    "SentFrames",
    "bus_fileno",
    "input_filters",
    "kernel_filtered",
    "kernel_tx_queue",
    "open_bus",
    "os_errno",
    "passes_filters",
    "to_message",
    "why_unavailable",
]

log = logging.getLogger(__name__)

LOST_ERRNOS = {errno.ENETDOWN, errno.ENODEV, errno.ENXIO, errno.EBADF}
NOBUFS_ERRNOS = {errno.ENOBUFS, errno.EAGAIN}


Masked = frozenset[tuple[int, int]]  # extended-frame filters: (can_id, can_mask)


def input_filters(ids: frozenset[int], masked: Masked = frozenset()) -> list[dict[str, Any]]:
    """Receive filters: our IDs (inputs, and outputs so that another node sending them
    is noticed) as standard frames, and as extended frames with the same 29-bit value (so
    that such collisions are counted, not silently lost); and ``masked`` extended-frame
    filters (J1939 messages at any priority, ``docs/protocol.md``, "SAE J1939")."""
    out: list[dict[str, Any]] = []
    for i in sorted(ids):
        if i <= 0x7FF:  # a 29-bit value above it has no standard twin
            out.append({"can_id": i, "can_mask": 0x7FF, "extended": False})
        out.append({"can_id": i, "can_mask": 0x1FFFFFFF, "extended": True})
    for can_id, mask in sorted(masked):
        out.append({"can_id": can_id, "can_mask": mask, "extended": True})
    return out


def passes_filters(msg: can.Message, ids: frozenset[int], masked: Masked = frozenset()) -> bool:
    """The same filters in software; error frames always pass (as in the kernel, where
    they have a filter of their own)."""
    if msg.is_error_frame or msg.arbitration_id in ids:
        return True
    return bool(msg.is_extended_id) and any(
        msg.arbitration_id & mask == can_id for can_id, mask in masked
    )


def open_bus(
    interface: str,
    channel: str,
    *,
    bitrate: int | None = None,
    filter_ids: frozenset[int] | None = None,
    filter_masks: Masked = frozenset(),
    fd: bool = False,
    stamped: bool = False,
) -> Any:
    """Open a python-can bus, ignoring any user config; with ``fd``, for CAN FD (on
    socketcan the socket then also receives and sends FD frames; the interface needs an
    MTU of 72).

    ``stamped``: the sender gives each frame its own timestamp (:func:`to_message`'s
    ``timestamp``), and on the virtual bus the receivers get that one, not the time of
    the send call.  A simulated drive stamps its feedback with the time it sampled the
    counts, as a real drive's frame is stamped on arrival right after its sampling: a
    send delayed by a busy interpreter would otherwise carry the counts of one instant
    with the time of a later one, and the odometry's plausibility gate would take the
    travel between them for a glitch.  Other interfaces stamp on arrival themselves.

    On socketcan the receive filters are the kernel's.  Other interfaces get none here:
    python-can's software filters would also drop error frames, so the daemon applies
    :func:`passes_filters` itself before anything reaches the core.
    """
    kwargs: dict[str, Any] = {"interface": interface, "channel": channel, "ignore_config": True}
    if bitrate is not None:
        kwargs["bitrate"] = bitrate
    if filter_ids is not None and interface == "socketcan":
        kwargs["can_filters"] = input_filters(filter_ids, filter_masks)
    if interface == "virtual":
        kwargs["receive_own_messages"] = False
        if stamped:
            kwargs["preserve_timestamps"] = True
    if fd:
        kwargs["fd"] = True
    if interface == "udp_multicast":
        del kwargs["interface"], kwargs["ignore_config"]  # no config is read this way
        return _udp_multicast_without_echoes()(**kwargs)
    return can.Bus(**kwargs)


ECHO_WINDOW_S = 1.0  # a sent frame's echo is expected this long (on one host: within ms)
ECHO_PENDING_MAX = 4096  # sent frames waiting for their echo, at most


class SentFrames:
    """The frames a node sent that have not come back yet, on a bus that hands a node
    its own frames: each received frame equal to one of them is that frame's echo.

    python-can's ``udp_multicast`` delivers every datagram to every member of the group,
    the sender too, and nodes on one host share the port, so the sender's address cannot
    tell them apart.  Without this the daemon would take its own POSE and DRIVE_STATUS
    for another node's (``own_output``: "a second candrive?").  Another node's frame is
    dropped only if it equals, bit for bit, one we sent in the last
    :data:`ECHO_WINDOW_S` whose echo has not come back.  Bounded: at most
    :data:`ECHO_PENDING_MAX` frames wait, the oldest forgotten first."""

    def __init__(self, window_s: float = ECHO_WINDOW_S, most: int = ECHO_PENDING_MAX) -> None:
        self.window_s = window_s
        self.most = most
        self._order: deque[tuple[float, tuple[Any, ...]]] = deque()  # in the order sent
        self._waiting: dict[tuple[Any, ...], int] = {}  # sent, echo not yet seen
        self._seen: dict[tuple[Any, ...], int] = {}  # echo seen, still in _order
        self._lock = threading.Lock()  # a reader thread may receive while the loop sends

    @staticmethod
    def _key(msg: can.Message) -> tuple[Any, ...]:
        return (
            msg.arbitration_id,
            bool(msg.is_extended_id),
            bool(msg.is_remote_frame),
            bool(msg.is_error_frame),
            bool(msg.is_fd),
            bytes(msg.data),
        )

    def sent(self, msg: can.Message, now: float) -> None:
        key = self._key(msg)
        with self._lock:
            self._expire(now)
            self._order.append((now, key))
            self._waiting[key] = self._waiting.get(key, 0) + 1
            while len(self._order) > self.most:
                self._drop_oldest()

    def not_sent(self, msg: can.Message) -> None:
        """The send of ``msg`` failed: no echo will come."""
        with self._lock:
            self._consume(self._key(msg))

    def is_echo(self, msg: can.Message, now: float) -> bool:
        """``msg`` is the echo of a frame we sent (and is consumed as such)."""
        key = self._key(msg)
        with self._lock:
            self._expire(now)
            return self._consume(key)

    def __len__(self) -> int:
        return sum(self._waiting.values())

    def _consume(self, key: tuple[Any, ...]) -> bool:
        n = self._waiting.get(key, 0)
        if n == 0:
            return False
        if n == 1:
            del self._waiting[key]
        else:
            self._waiting[key] = n - 1
        # the oldest of its kind is the one consumed; it leaves _order when it expires
        self._seen[key] = self._seen.get(key, 0) + 1
        return True

    def _expire(self, now: float) -> None:
        order = self._order
        while order and order[0][0] < now - self.window_s:
            self._drop_oldest()

    def _drop_oldest(self) -> None:
        _, key = self._order.popleft()
        for book in (self._seen, self._waiting):  # consumed already, else still waiting
            n = book.get(key, 0)
            if n:
                if n == 1:
                    del book[key]
                else:
                    book[key] = n - 1
                return


@functools.cache
def _udp_multicast_without_echoes() -> type[Any]:
    """python-can's UdpMulticastBus that drops its own frames' echoes (imported when a
    bus of that interface is opened: it needs msgpack)."""
    from can.interfaces.udp_multicast import UdpMulticastBus

    class UdpMulticastWithoutEchoes(UdpMulticastBus):
        def __init__(self, **kwargs: Any) -> None:
            super().__init__(**kwargs)
            self.own = SentFrames()

        def send(self, msg: can.Message, timeout: float | None = None) -> None:
            self.own.sent(msg, time.monotonic())  # before: the echo may come at once
            try:
                super().send(msg, timeout)
            except BaseException:
                self.own.not_sent(msg)
                raise

        def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
            msg, filtered = super()._recv_internal(timeout)
            while msg is not None and self.own.is_echo(msg, time.monotonic()):
                msg, filtered = super()._recv_internal(0.0)  # what else is queued
            return msg, filtered

    return UdpMulticastWithoutEchoes


def why_unavailable(exc: BaseException, interface: str, channel: str) -> str:
    """What a failure to open a bus means, in words an operator can act on."""
    code = os_errno(exc)
    if interface == "socketcan" and code == errno.EAFNOSUPPORT:
        return (
            "this kernel has no SocketCAN support (AF_CAN): load it with "
            "'modprobe can can_raw' (and 'modprobe vcan' for a virtual bus)"
        )
    if interface == "socketcan" and code in (errno.ENODEV, errno.ENXIO):
        return f"no CAN interface {channel!r} (see 'ip -details link show')"
    if interface == "socketcan" and code == errno.ENETDOWN:
        return f"{channel} is down (ip link set {channel} up type can bitrate ...)"
    return f"{type(exc).__name__}: {exc}"


def kernel_tx_queue(interface: str, channel: str) -> int | None:
    """How many frames the kernel may still hold for us after we stop handing it any:
    the interface's transmit queue (``txqueuelen``, 10 by default on CAN; 0 on vcan) and
    the controller's one transmit buffer.  None where it cannot be known (not SocketCAN,
    or ``/sys`` unreadable).  Frames there were formed before a stop and go out at bus
    speed (at 500 kbit/s about 0.25 ms each)."""
    if interface != "socketcan":
        return None
    try:
        with open(f"/sys/class/net/{channel}/tx_queue_len", "rb") as f:
            qlen = int(f.read().strip())
    except (OSError, ValueError):
        return None
    return qlen + 1 if qlen > 0 else 0


def kernel_filtered(interface: str) -> bool:
    return interface == "socketcan"


def bus_fileno(bus: Any) -> int | None:
    """The bus's file descriptor for ``loop.add_reader``, or None (virtual bus)."""
    try:
        fd = bus.fileno()
    except (NotImplementedError, AttributeError, OSError, ValueError):
        return None
    return fd if isinstance(fd, int) and fd >= 0 else None


def to_message(frame: OutFrame, timestamp: float = 0.0) -> can.Message:
    """The python-can message of ``frame``; ``timestamp`` (s, ``time.time()``'s clock)
    matters only on a bus opened ``stamped`` (:func:`open_bus`)."""
    return can.Message(
        timestamp=timestamp,
        arbitration_id=frame.arbitration_id,
        data=frame.data,
        is_extended_id=frame.is_extended_id,
        is_fd=frame.is_fd,
        bitrate_switch=frame.bitrate_switch,
        check=False,
    )


def os_errno(exc: BaseException) -> int | None:
    """The errno behind a python-can error, if any."""
    code = getattr(exc, "error_code", None)
    if isinstance(code, int):
        return code
    cause = exc.__cause__ or exc.__context__
    if isinstance(cause, OSError):
        return cause.errno
    if isinstance(exc, OSError):
        return exc.errno
    return None


# ---------------------------------------------------------------- the socketcan hot path
