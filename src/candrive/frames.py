"""Frame classes, input events and output frames: the vocabulary shared by the codec,
the odometry front end, replay and the drive core.  Pure: no cantools, no bus."""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum, StrEnum
from typing import Any, NamedTuple, Protocol

import numpy as np
import numpy.typing as npt

# Linux CAN ID flags (linux/can.h), as raw sockets and candump logs carry them
CAN_EFF_FLAG = 0x80000000
CAN_RTR_FLAG = 0x40000000
CAN_ERR_FLAG = 0x20000000
CAN_EFF_MASK = 0x1FFFFFFF
CANFD_MTU = 72  # sizeof(struct canfd_frame); a classic struct can_frame is 16
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


class FrameClass(StrEnum):
    """Every received frame ends up in exactly one class (INTERFACES.md, in this order)."""

    ERROR_FRAME = "error_frame"
    REMOTE = "remote"
    FD_UNEXPECTED = "fd_unexpected"
    EXTENDED_COLLISION = "extended_collision"
    UNKNOWN_ID = "unknown_id"
    OWN_OUTPUT = "own_output"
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
    """A frame to send: an 11-bit ID and its payload."""

    arbitration_id: int
    data: bytes


class Command(IntEnum):
    """DRIVE_CONTROL.Command values."""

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
    command: Command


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


_FD_ROUND = np.array(
    [
        n if n <= 8 or n in FD_LENGTHS else min((k for k in FD_LENGTHS if k >= n), default=64)
        for n in range(256)
    ],
    np.int64,
)
