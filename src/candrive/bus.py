"""The python-can adapter: open with kernel filters, non-blocking receive and send.

Buses are opened with ``ignore_config=True`` so that no ``~/.canrc`` or environment
variable changes a robot's behaviour.  Receive filters pass only our input IDs (the
kernel applies them on socketcan; python-can applies them in software elsewhere); error
frames still arrive for the bus-health state.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import socket
import struct
from typing import Any

import can

from candrive.frames import (
    CAN_EFF_FLAG,
    CAN_EFF_MASK,
    CAN_ERR_FLAG,
    CAN_RTR_FLAG,
    OutFrame,
    RawFrame,
)

log = logging.getLogger(__name__)

# Linux CAN error frame classes (linux/can/error.h)
CAN_ERR_CRTL = 0x00000004
CAN_ERR_BUSOFF = 0x00000040
CAN_ERR_RESTARTED = 0x00000100
CAN_ERR_CRTL_RX_PASSIVE = 0x10
CAN_ERR_CRTL_TX_PASSIVE = 0x20
CAN_ERR_CRTL_ACTIVE = 0x40

LOST_ERRNOS = {errno.ENETDOWN, errno.ENODEV, errno.ENXIO, errno.EBADF}
NOBUFS_ERRNOS = {errno.ENOBUFS, errno.EAGAIN}


def error_frame_health(msg: can.Message) -> str | None:
    """'bus_off', 'error_passive', 'recovered' or None for a CAN error frame."""
    cls = msg.arbitration_id
    data = bytes(msg.data)
    if cls & CAN_ERR_BUSOFF:
        return "bus_off"
    if cls & CAN_ERR_RESTARTED:
        return "recovered"
    if cls & CAN_ERR_CRTL and len(data) > 1:
        if data[1] & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE):
            return "error_passive"
        if data[1] & CAN_ERR_CRTL_ACTIVE:
            return "recovered"
    return None


def input_filters(ids: frozenset[int]) -> list[dict[str, Any]]:
    """Receive filters: our input IDs as standard frames, and as extended frames with the
    same 29-bit value (so that such collisions are counted, not silently lost)."""
    out: list[dict[str, Any]] = []
    for i in sorted(ids):
        out.append({"can_id": i, "can_mask": 0x7FF, "extended": False})
        out.append({"can_id": i, "can_mask": 0x1FFFFFFF, "extended": True})
    return out


def passes_filters(msg: can.Message, ids: frozenset[int]) -> bool:
    """The same filters in software; error frames always pass (as in the kernel, where
    they have a filter of their own)."""
    return bool(msg.is_error_frame) or msg.arbitration_id in ids


def open_bus(
    interface: str,
    channel: str,
    *,
    bitrate: int | None = None,
    filter_ids: frozenset[int] | None = None,
) -> Any:
    """Open a python-can bus, ignoring any user config.

    On socketcan the receive filters are the kernel's.  Other interfaces get none here:
    python-can's software filters would also drop error frames, so the daemon applies
    :func:`passes_filters` itself before anything reaches the core.
    """
    kwargs: dict[str, Any] = {"interface": interface, "channel": channel, "ignore_config": True}
    if bitrate is not None:
        kwargs["bitrate"] = bitrate
    if filter_ids is not None and interface == "socketcan":
        kwargs["can_filters"] = input_filters(filter_ids)
    if interface == "virtual":
        kwargs["receive_own_messages"] = False
    return can.Bus(**kwargs)


def kernel_filtered(interface: str) -> bool:
    return interface == "socketcan"


def bus_fileno(bus: Any) -> int | None:
    """The bus's file descriptor for ``loop.add_reader``, or None (virtual bus)."""
    try:
        fd = bus.fileno()
    except (NotImplementedError, AttributeError, OSError, ValueError):
        return None
    return fd if isinstance(fd, int) and fd >= 0 else None


def to_message(frame: OutFrame) -> can.Message:
    return can.Message(
        arbitration_id=frame.arbitration_id, data=frame.data, is_extended_id=False, check=False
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
CANFD_MTU = 72
_HEAD = struct.Struct("=IB")  # struct can_frame: can_id, len (then pad, res0, len8_dlc)
_TIMESPEC = struct.Struct("@ll")  # SO_TIMESTAMPNS: tv_sec, tv_nsec
_U32 = struct.Struct("=I")  # SO_RXQ_OVFL: the socket's drop count
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
_SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40)
_FLAGS = CAN_EFF_FLAG | CAN_RTR_FLAG | CAN_ERR_FLAG
_FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
_ANC_SIZE = (
    socket.CMSG_SPACE(_TIMESPEC.size) + socket.CMSG_SPACE(_U32.size)
    if hasattr(socket, "CMSG_SPACE")
    else 0
)
RCVBUF_WANTED = 1 << 20  # bytes; the kernel caps it at net.core.rmem_max (and doubles it)


class SocketReader:
    """Reads ``struct can_frame`` datagrams straight off a bus's raw CAN socket.

    The daemon's receive hot path on socketcan: one ``recvmsg`` per frame, no
    ``can.Message``.  It gives exactly what python-can's ``capture_message`` gives (the
    same ID masking, flags, data and float timestamp; ``tests/vcan`` and
    ``tests/test_bus.py`` check this frame for frame) for a fraction of the cost.
    Reads are non-blocking through ``MSG_DONTWAIT``.

    The socket keeps python-can's filters and error mask.  The reader makes sure of
    kernel timestamps (``timestamped`` says whether the kernel agreed), turns on
    ``SO_RXQ_OVFL`` so that frames the kernel dropped because the receive queue was full
    are counted (``kernel_dropped``, the socket's running total), and asks for a
    receive buffer of :data:`RCVBUF_WANTED` (``rcvbuf_bytes`` is what it got), since the
    daemon lets frames wait in the queue until its next tick.
    """

    __slots__ = ("kernel_dropped", "rcvbuf_bytes", "sock", "timestamped")

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.kernel_dropped = 0
        try:
            sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
            self.timestamped = True
        except OSError:
            self.timestamped = False
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, _SO_RXQ_OVFL, 1)
        with contextlib.suppress(OSError):
            if sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) < RCVBUF_WANTED:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_WANTED)
        try:
            self.rcvbuf_bytes = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        except OSError:
            self.rcvbuf_bytes = 0

    def recv(self) -> tuple[RawFrame, float | None] | None:
        """The next frame and its kernel timestamp (s; None if the kernel gave none),
        or None when no frame is queued.

        Raises OSError when the interface is down or gone (ENETDOWN, ENODEV).
        """
        try:
            cf, anc, _flags, _addr = self.sock.recvmsg(CANFD_MTU, _ANC_SIZE, socket.MSG_DONTWAIT)
        except BlockingIOError:
            return None
        frame, ts, dropped = _parse(cf, anc)
        if dropped > self.kernel_dropped:
            self.kernel_dropped = dropped
        return frame, ts

    def drain(
        self, out: list[tuple[RawFrame, int]], limit: int, fallback_us: int
    ) -> OSError | None:
        """Append up to ``limit`` queued frames to ``out`` as ``(frame, t_us)``, with
        ``t_us = round(timestamp * 1e6)`` (``fallback_us`` for a frame without one), until
        the queue is empty.  Returns the error that ended the drain (interface down or
        gone), or None; the frames read before it are in ``out``.
        """
        recvmsg = self.sock.recvmsg
        dontwait = socket.MSG_DONTWAIT
        append = out.append
        head = _HEAD.unpack_from
        timespec = _TIMESPEC.unpack_from
        make = tuple.__new__
        dropped = self.kernel_dropped
        err: OSError | None = None
        for _ in range(limit):
            try:
                cf, anc, _flags, _addr = recvmsg(CANFD_MTU, _ANC_SIZE, dontwait)
            except BlockingIOError:
                break
            except OSError as e:
                err = e
                break
            if len(cf) == 16 and len(anc) == 1:  # the common frame: classic, stamped
                level, kind, payload = anc[0]
                can_id, n = head(cf)
                if not can_id & _FLAGS and n <= 8 and kind == _SO_TIMESTAMPNS and level == 1:
                    sec, nsec = timespec(payload)
                    frame = make(
                        RawFrame, (can_id & 0x7FF, cf[8 : 8 + n], False, False, False, False)
                    )
                    append((frame, round((sec + nsec * 1e-9) * 1e6)))
                    continue
            frame, ts, d = _parse(cf, anc)  # everything else, exactly as python-can
            if d > dropped:
                dropped = d
            append((frame, fallback_us if ts is None else round(ts * 1e6)))
        self.kernel_dropped = dropped
        return err


def parse_can_frame(cf: bytes, anc: list[tuple[int, int, bytes]]) -> tuple[RawFrame, float | None]:
    """One datagram of a raw CAN socket (and its ancillary data) as a frame and time."""
    frame, ts, _dropped = _parse(cf, anc)
    return frame, ts


def _parse(cf: bytes, anc: list[tuple[int, int, bytes]]) -> tuple[RawFrame, float | None, int]:
    """:func:`parse_can_frame`, and the socket's drop count if the kernel sent one."""
    can_id, n = _HEAD.unpack_from(cf)
    ts = None
    dropped = 0
    for level, kind, payload in anc:
        if level == socket.SOL_SOCKET:
            if kind == _SO_TIMESTAMPNS:
                sec, nsec = _TIMESPEC.unpack_from(payload)
                ts = sec + nsec * 1e-9
            elif kind == _SO_RXQ_OVFL and len(payload) >= _U32.size:
                dropped = _U32.unpack_from(payload)[0]
    eff = bool(can_id & CAN_EFF_FLAG)
    rtr = bool(can_id & CAN_RTR_FLAG)
    if n > 8 and n not in _FD_LENGTHS:  # as python-can: up to the next CAN FD length
        n = min((k for k in _FD_LENGTHS if k >= n), default=64)
    frame = RawFrame(
        can_id & (CAN_EFF_MASK if eff else 0x7FF),
        b"" if rtr else cf[8 : 8 + n],  # a remote frame carries no data
        eff,
        rtr,
        bool(can_id & CAN_ERR_FLAG),
        len(cf) == CANFD_MTU,
    )
    return frame, ts, dropped


def raw_can_socket(bus: Any) -> socket.socket | None:
    """The raw AF_CAN socket of a python-can socketcan bus, else None."""
    sock = getattr(bus, "socket", None)
    af_can = getattr(socket, "AF_CAN", None)
    if isinstance(sock, socket.socket) and af_can is not None and sock.family == af_can:
        return sock
    return None
