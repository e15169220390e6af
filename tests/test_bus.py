"""The socketcan receive hot path gives exactly what python-can gives.

The daemon reads raw CAN sockets itself (:class:`candrive.bus.SocketReader`) instead of
through ``bus.recv()``.  Here both parse the same datagrams: each struct can_frame /
canfd_frame is written into a datagram socket with SO_TIMESTAMPNS on, received once with
its ancillary data, and handed to python-can's own ``capture_message`` and to ours.
(``tests/vcan`` repeats this on a real vcan0 socket.)
"""

from __future__ import annotations

import socket
import struct

from can.interfaces.socketcan import constants
from can.interfaces.socketcan.socketcan import capture_message
from hypothesis import given
from hypothesis import strategies as st

from candrive.bus import CANFD_MTU, SocketReader, parse_can_frame

SO_TIMESTAMPNS = constants.SO_TIMESTAMPNS


class _Recorded:
    """Replays one recorded ``recvmsg`` result to python-can's capture_message."""

    def __init__(self, result: tuple[bytes, list[tuple[int, int, bytes]], int, object]):
        self.result = result

    def recvmsg(self, *_args: int) -> tuple[bytes, list[tuple[int, int, bytes]], int, object]:
        return self.result


def _pair() -> tuple[socket.socket, socket.socket]:
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    b.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    return a, b


frames = st.tuples(
    st.integers(0, 0x1FFFFFFF),  # id bits
    st.booleans(),  # EFF
    st.booleans(),  # RTR
    st.booleans(),  # ERR
    st.booleans(),  # FD
    st.binary(min_size=0, max_size=64),
)


@given(st.lists(frames, min_size=1, max_size=20))
def test_socket_reader_equals_python_can_capture_message(batch: list) -> None:  # type: ignore[type-arg]
    a, b = _pair()
    try:
        for ident, eff, rtr, err, fd, data in batch:
            data = data if fd else data[:8]
            can_id = ident | (0x80000000 if eff else 0)
            can_id |= (0x40000000 if rtr else 0) | (0x20000000 if err else 0)
            size = CANFD_MTU if fd else 16
            cf = struct.pack("=IBBBB", can_id, len(data), 0, 0, 0) + data
            a.send(cf.ljust(size, b"\0"))
            got = b.recvmsg(CANFD_MTU, socket.CMSG_SPACE(16))
            theirs = capture_message(_Recorded(got))  # type: ignore[arg-type]
            ours, ts = parse_can_frame(got[0], got[1])
            assert theirs is not None and ts is not None
            assert ours.arbitration_id == theirs.arbitration_id
            assert ours.is_extended_id == theirs.is_extended_id
            assert ours.is_remote_frame == theirs.is_remote_frame
            assert ours.is_error_frame == theirs.is_error_frame
            assert ours.is_fd == theirs.is_fd
            assert bytes(ours.data) == bytes(theirs.data)
            # the daemon's integer microseconds, from the same float python-can gives
            assert round(ts * 1e6) == round(theirs.timestamp * 1e6)
    finally:
        a.close()
        b.close()


def test_socket_reader_is_non_blocking_and_drains_in_order() -> None:
    a, b = _pair()
    try:
        r = SocketReader(b)
        assert r.recv() is None  # nothing queued: returns at once
        for k in range(5):
            a.send(struct.pack("=IB3x", 0x100 + k, 1) + bytes([k]).ljust(8, b"\0"))
        got = []
        while (x := r.recv()) is not None:
            got.append(x[0])
        assert [f.arbitration_id for f in got] == [0x100 + k for k in range(5)]
        assert [bytes(f.data) for f in got] == [bytes([k]) for k in range(5)]
    finally:
        a.close()
        b.close()


def test_socket_reader_raises_when_the_socket_is_gone() -> None:
    a, b = _pair()
    r = SocketReader(b)
    a.close()
    b.close()
    try:
        r.recv()
    except OSError:
        pass
    else:  # pragma: no cover - the assertion message is the point
        raise AssertionError("a closed socket must raise, so the daemon re-opens the bus")
