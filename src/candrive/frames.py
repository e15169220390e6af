"""Frame classes, input events and output frames: the vocabulary shared by the codec,
the odometry front end, replay and the drive core.  Pure: no cantools, no bus."""

from __future__ import annotations

from enum import IntEnum, StrEnum
from typing import NamedTuple, Protocol

# Linux CAN ID flags (linux/can.h), as raw sockets and candump logs carry them
CAN_EFF_FLAG = 0x80000000
CAN_RTR_FLAG = 0x40000000
CAN_ERR_FLAG = 0x20000000
CAN_EFF_MASK = 0x1FFFFFFF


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
