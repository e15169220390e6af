"""Frame classes, input events and output frames: the vocabulary shared by the codec,
the odometry front end, replay and the drive core.  Pure: no cantools, no bus."""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum, IntEnum, StrEnum
from typing import Any, NamedTuple, Protocol

import numpy as np
import numpy.typing as npt

__all__ = [
    "CANFD_MTU",
    "CAN_EFF_FLAG",
    "CAN_EFF_MASK",
    "CAN_ERR_BUSOFF",
    "CAN_ERR_CRTL",
    "CAN_ERR_CRTL_ACTIVE",
    "CAN_ERR_CRTL_RX_PASSIVE",
    "CAN_ERR_CRTL_TX_PASSIVE",
    "CAN_ERR_FLAG",
    "CAN_ERR_RESTARTED",
    "CAN_RTR_FLAG",
    "FD_LENGTHS",
    "IGNORED",
    "REJECTED",
    "CanFrame",
    "ControlInput",
    "ErrorReport",
    "FeedbackRows",
    "FeedbackSample",
    "FrameArrays",
    "FrameClass",
    "GoalInput",
    "HostCommand",
    "InputEvent",
    "OutFrame",
    "RawFrame",
    "RxBatch",
    "SetPoseInput",
    "error_report",
    "fd_length",
]

# Linux CAN ID flags (linux/can.h), as raw sockets and candump logs carry them
CAN_EFF_FLAG = 0x80000000
CAN_RTR_FLAG = 0x40000000
CAN_ERR_FLAG = 0x20000000
CAN_EFF_MASK = 0x1FFFFFFF
CANFD_MTU = 72  # sizeof(struct canfd_frame); a classic struct can_frame is 16
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)  # by DLC code 0..15


def fd_length(n: int) -> int:
    """The CAN FD data length that carries ``n`` bytes: ``n`` itself up to 8, else the
    next length a DLC code (9..15 → 12, 16, 20, 24, 32, 48, 64) gives; 64 at most."""
    if n <= 8 or n in FD_LENGTHS:
        return min(n, 64)
    return min((k for k in FD_LENGTHS if k >= n), default=64)


class FrameClass(StrEnum):
    """Every received frame ends up in exactly one class (``docs/protocol.md``, in this order)."""

    ERROR_FRAME = "error_frame"
    REMOTE = "remote"
    FD_UNEXPECTED = "fd_unexpected"
    EXTENDED_COLLISION = "extended_collision"
    UNKNOWN_ID = "unknown_id"
    OWN_OUTPUT = "own_output"
    DEVICE = "device"  # our drives' own traffic: heartbeats, EMCYs, SDO answers, other TPDOs
    EMPTY = "empty"
    WRONG_DLC = "wrong_dlc"
    OUT_OF_RANGE = "out_of_range"
    NON_MONOTONIC = "non_monotonic"
    GLITCH = "glitch"
    FEEDBACK = "feedback"
    COMMAND_INPUT = "command_input"
    MALFORMED_LINE = "malformed_line"  # replay only: a text-log line that cannot be parsed


REJECTED = frozenset(
    {
        FrameClass.EMPTY,
        FrameClass.WRONG_DLC,
        FrameClass.OUT_OF_RANGE,
        FrameClass.NON_MONOTONIC,
        FrameClass.GLITCH,
        FrameClass.REMOTE,
        FrameClass.FD_UNEXPECTED,
        FrameClass.EXTENDED_COLLISION,
    }
)
IGNORED = frozenset({FrameClass.UNKNOWN_ID, FrameClass.OWN_OUTPUT})


class CanFrame(Protocol):
    """What the codec reads of a received frame; ``can.Message`` satisfies it."""

    @property
    def arbitration_id(self) -> int: ...
    @property
    def is_extended_id(self) -> bool: ...
    @property
    def is_remote_frame(self) -> bool: ...
    @property
    def is_error_frame(self) -> bool: ...
    @property
    def is_fd(self) -> bool: ...
    @property
    def data(self) -> bytes | bytearray: ...


class RawFrame(NamedTuple):
    """A minimal received frame (used by replay's fast path and by tests)."""

    arbitration_id: int
    data: bytes
    is_extended_id: bool = False
    is_remote_frame: bool = False
    is_error_frame: bool = False
    is_fd: bool = False


class OutFrame(NamedTuple):
    """A frame to send: its ID, payload, ID type and FD flag (as its message in the
    DBC), for an FD frame whether its data phase switches bit rate (BRS), and whether
    it commands motion (a command other than the zero command: the drive core refuses
    to send such a frame once a stop is requested).

    ``expires``: the frame is stale once its tick's period is over (a command, a cyclic
    output: the next tick forms a fresh one), so the send path drops it rather than send
    it late.  A device's protocol frame (an NMT command, an SDO request, candrive's
    heartbeat, an ODrive request) does not expire: nothing forms it again, and its loss
    would cost the protocol's own timeout (a failed bring-up, a drive that thinks
    candrive is gone), so it goes out late, in order, rather than never."""

    arbitration_id: int
    data: bytes
    is_extended_id: bool = False
    is_fd: bool = False
    bitrate_switch: bool = False
    motion: bool = False
    expires: bool = True


class FeedbackSample(NamedTuple):
    """One decoded feedback frame: which of the kind's feedback messages it is (an index
    into its decoder's ``messages``) and its two values, whose meaning is the kind's own
    (its decoder writes them, its odometry reads them)."""

    message: int
    a: Any
    b: Any


@dataclass(frozen=True, slots=True)
class FeedbackRows:
    """Decoded feedback frames as arrays (the batch form of :class:`FeedbackSample`):
    per row the message index and the two values."""

    message: npt.NDArray[np.int64]
    a: npt.NDArray[Any]
    b: npt.NDArray[Any]

    def __len__(self) -> int:
        return int(self.message.shape[0])

    def take(self, rows: Any) -> FeedbackRows:
        """The rows selected by an index array, a mask or a slice."""
        return FeedbackRows(self.message[rows], self.a[rows], self.b[rows])


class HostCommand(IntEnum):
    """DRIVE_CONTROL.Command values: what a host asks of the drive."""

    NONE = 0
    CANCEL = 1
    ESTOP = 2
    CLEAR_FAULT = 3
    RESET_POSE = 4


class GoalInput(NamedTuple):
    """A GOAL_POSE: the pose in SI units and the raw values (for the idempotency rule)."""

    x: float
    y: float
    theta: float
    raw: tuple[int | float, ...]


class SetPoseInput(NamedTuple):
    x: float
    y: float
    theta: float


class ControlInput(NamedTuple):
    command: HostCommand


InputEvent = GoalInput | SetPoseInput | ControlInput


@dataclass(slots=True)
class RxBatch:
    """Datagrams read from a raw CAN socket, as arrays, one row per datagram in order.

    ``can_id`` keeps the flag bits; ``length`` is the frame's ``len`` field and ``size``
    the datagram's size (16 for a CAN frame, 72 for CAN FD); ``data`` is (n, 64) and
    meaningful up to each frame's length; ``t_us`` the kernel's receive time.
    :meth:`frames` turns rows into frames exactly as ``bus.parse_can_frame`` does.
    """

    can_id: npt.NDArray[np.uint32]
    length: npt.NDArray[np.int64]
    size: npt.NDArray[np.int64]
    data: npt.NDArray[np.uint8]
    t_us: npt.NDArray[np.int64]

    def __len__(self) -> int:
        return int(self.t_us.shape[0])

    def rows(self, lo: int, hi: int) -> RxBatch:
        return RxBatch(
            self.can_id[lo:hi],
            self.length[lo:hi],
            self.size[lo:hi],
            self.data[lo:hi],
            self.t_us[lo:hi],
        )

    def fields(self) -> tuple[Any, ...]:
        """Per row: (id, extended, remote, error, fd, data length), as ``bus.parse_can_frame``
        derives them (the ID masked, a length beyond 8 rounded up to a CAN FD length and
        cut to what the datagram holds, no data for a remote frame)."""
        cid = self.can_id.astype(np.int64)
        eff = (cid & CAN_EFF_FLAG) != 0
        rtr = (cid & CAN_RTR_FLAG) != 0
        err = (cid & CAN_ERR_FLAG) != 0
        fd = self.size == CANFD_MTU
        ident = np.where(eff, cid & CAN_EFF_MASK, cid & 0x7FF)
        n = _FD_ROUND[np.minimum(self.length, 255)]
        n = np.where(rtr, 0, np.clip(np.minimum(n, self.size - 8), 0, None))
        return ident, eff, rtr, err, fd, n

    def arrays(self, rx_s: npt.NDArray[np.float64]) -> FrameArrays:
        """The rows as frames (:meth:`fields`), with their receive times ``rx_s``."""
        ident, eff, rtr, err, fd, n = self.fields()
        return FrameArrays(ident, eff, rtr, err, fd, n, self.data, self.t_us, rx_s)

    def frames(self) -> list[tuple[RawFrame, int]]:
        """Every row as ``(frame, t_us)``, the frames equal to ``bus.parse_can_frame``'s."""
        ident, eff, rtr, err, fd, n = self.fields()
        out: list[tuple[RawFrame, int]] = []
        make = tuple.__new__
        data = self.data
        for i, (a, e, r, x, f, k, t) in enumerate(
            zip(
                ident.tolist(),
                eff.tolist(),
                rtr.tolist(),
                err.tolist(),
                fd.tolist(),
                n.tolist(),
                self.t_us.tolist(),
                strict=True,
            )
        ):
            out.append((make(RawFrame, (a, data[i, :k].tobytes(), e, r, x, f)), t))
        return out


_FD_ROUND = np.array([fd_length(n) for n in range(256)], np.int64)


@dataclass(slots=True)
class FrameArrays:
    """Received frames as arrays, one row per frame in order: what the drive core's
    :meth:`~candrive.core.drive.DriveCore.receive` takes from a bulk read.  ``data`` is
    (rows, ≥ 8) and meaningful up to each row's length ``n``; ``t_us`` is each frame's own
    timestamp (integer µs, for integration), ``rx_s`` its monotonic receive time (s, for
    deadlines)."""

    ident: npt.NDArray[np.int64]
    eff: npt.NDArray[np.bool_]
    rtr: npt.NDArray[np.bool_]
    err: npt.NDArray[np.bool_]
    fd: npt.NDArray[np.bool_]
    n: npt.NDArray[np.int64]
    data: npt.NDArray[np.uint8]
    t_us: npt.NDArray[np.int64]
    rx_s: npt.NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.t_us.shape[0])

    def data8(self) -> npt.NDArray[np.uint8]:
        """The first 8 bytes of each row, zero beyond the row's length."""
        return self.payload(8)

    def payload(self, width: int) -> npt.NDArray[np.uint8]:
        """The first ``width`` bytes of each row, zero beyond the row's length."""
        d = self.data[:, :width]
        cols = _COLS8 if width == 8 else np.arange(d.shape[1])
        return np.where(self.n[:, None] > cols, d, 0).astype(np.uint8)

    def frame(self, i: int) -> RawFrame:
        return RawFrame(
            int(self.ident[i]),
            self.data[i, : int(self.n[i])].tobytes(),
            bool(self.eff[i]),
            bool(self.rtr[i]),
            bool(self.err[i]),
            bool(self.fd[i]),
        )


_COLS8 = np.arange(8)


# Linux CAN error frame classes (linux/can/error.h)
CAN_ERR_CRTL = 0x00000004
CAN_ERR_BUSOFF = 0x00000040
CAN_ERR_RESTARTED = 0x00000100
CAN_ERR_CRTL_RX_PASSIVE = 0x10
CAN_ERR_CRTL_TX_PASSIVE = 0x20
CAN_ERR_CRTL_ACTIVE = 0x40


class ErrorReport(Enum):
    """What a CAN error frame says about the controller's health."""

    NONE = "none"
    BUS_OFF = "bus_off"
    ERROR_PASSIVE = "error_passive"
    RECOVERED = "recovered"


def error_report(error_class: int, data: bytes) -> ErrorReport:
    """An error frame's report, from its error class (the ID bits) and data."""
    if error_class & CAN_ERR_BUSOFF:
        return ErrorReport.BUS_OFF
    if error_class & CAN_ERR_RESTARTED:
        return ErrorReport.RECOVERED
    if error_class & CAN_ERR_CRTL and len(data) > 1:
        if data[1] & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE):
            return ErrorReport.ERROR_PASSIVE
        if data[1] & CAN_ERR_CRTL_ACTIVE:
            return ErrorReport.RECOVERED
    return ErrorReport.NONE
