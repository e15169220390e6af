"""The python-can adapter (candrive.shell.bus): a node never receives its own frames back,
also on an interface that hands them back (udp_multicast)."""

from __future__ import annotations

import asyncio
import logging
import random
import time
from pathlib import Path
from typing import Any

import can
import pytest

from candrive.shell.bus import ECHO_WINDOW_S, SentFrames, open_bus
from tests.daemon_harness import daemon_config, running, wait_for


def frame(fid: int = 0x180, data: bytes = b"\x01\x02", **kw: Any) -> can.Message:
    return can.Message(arbitration_id=fid, data=data, is_extended_id=False, **kw)


def test_an_echo_is_the_frame_sent_and_is_seen_once() -> None:
    sent = SentFrames()
    sent.sent(frame(), 10.0)
    sent.sent(frame(), 10.001)  # the same frame twice: two echoes to come
    assert not sent.is_echo(frame(data=b"\x01\x03"), 10.002)  # other data
    assert not sent.is_echo(frame(0x181), 10.002)  # another ID
    assert not sent.is_echo(frame(is_fd=True), 10.002)  # another kind of frame
    ext = can.Message(arbitration_id=0x180, data=b"\x01\x02", is_extended_id=True)
    assert not sent.is_echo(ext, 10.002)
    assert sent.is_echo(frame(), 10.003) and sent.is_echo(frame(), 10.003)
    assert not sent.is_echo(frame(), 10.004)  # a third: another node sent it
    assert len(sent) == 0


def test_echoes_not_seen_are_forgotten_after_the_window_and_beyond_the_bound() -> None:
    sent = SentFrames(most=3)
    sent.sent(frame(data=b"a"), 0.0)
    assert not sent.is_echo(frame(data=b"a"), ECHO_WINDOW_S + 0.01)  # lost on the way
    for k in range(5):
        sent.sent(frame(data=bytes([k])), 100.0)
    assert len(sent) == 3  # the two oldest forgotten
    assert not sent.is_echo(frame(data=b"\x00"), 100.0)
    assert sent.is_echo(frame(data=b"\x04"), 100.0)
    sent.sent(frame(data=b"z"), 100.0)
    sent.not_sent(frame(data=b"z"))  # the send failed: no echo will come
    assert not sent.is_echo(frame(data=b"z"), 100.0)


def test_a_seen_echo_leaves_the_waiting_one_of_its_kind_alone_when_it_expires() -> None:
    sent = SentFrames()
    sent.sent(frame(), 0.0)
    assert sent.is_echo(frame(), 0.001)
    sent.sent(frame(), 0.9)
    # the first entry expires; the frame sent at 0.9 still waits for its echo
    assert sent.is_echo(frame(), 1.5) and len(sent) == 0


def group() -> str:
    """A multicast group of this test's own (administratively scoped)."""
    return f"239.{random.randrange(1, 255)}.{random.randrange(256)}.{random.randrange(1, 255)}"


def test_udp_multicast_hands_no_node_its_own_frames() -> None:
    pytest.importorskip("msgpack")
    channel = group()
    a, b = open_bus("udp_multicast", channel), open_bus("udp_multicast", channel)
    raw = can.Bus(interface="udp_multicast", channel=channel, ignore_config=True)
    try:
        a.send(frame())
        got = b.recv(timeout=2.0)
        assert got is not None and got.arbitration_id == 0x180
        assert raw.recv(timeout=2.0) is not None  # python-can's own bus: every member…
        raw.send(frame(0x181))
        assert raw.recv(timeout=2.0) is not None  # …its sender too (why this exists)
        assert a.recv(timeout=2.0).arbitration_id == 0x181  # another node's frame
        assert a.recv(timeout=0.2) is None  # and not a's own
        b.send(frame())  # another node sends the frame a sent: a receives it
        got = a.recv(timeout=2.0)
        assert got is not None and got.arbitration_id == 0x180 and bytes(got.data) == b"\x01\x02"
    finally:
        for bus in (a, b, raw):
            bus.shutdown()


@pytest.mark.slow
def test_the_daemon_on_udp_multicast_takes_no_frame_of_its_own_for_another_node(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """The daemon and the plant on udp_multicast: POSE, VELOCITY, DRIVE_STATUS and the
    command go out and none comes back as ``own_output`` ("a second candrive?"); a frame
    on our IDs from another node still does."""
    pytest.importorskip("msgpack")
    caplog.set_level(logging.WARNING, logger="candrive")

    async def body() -> None:
        cfg = daemon_config(tmp_path)
        async with running(cfg, interface="udp_multicast", channel=group()) as (daemon, _, host):
            assert await wait_for(lambda: daemon.core.has_feedback, 10)
            sent = daemon.totals.sent
            assert await wait_for(lambda: daemon.totals.sent >= sent + 100, 10)
            assert await wait_for(lambda: len(host.frames(0x180)) >= 20, 5)  # POSE arrives
            snap = daemon.core.snapshot(time.monotonic())
            assert snap.frames["own_output"] == 0 and snap.frames["feedback"] > 50
            host.bus.send(frame(0x180, bytes(8)))  # a second node sends a POSE
            assert await wait_for(
                lambda: daemon.core.snapshot(time.monotonic()).frames["own_output"] == 1, 5
            )
            await asyncio.sleep(0.2)
            assert daemon.core.snapshot(time.monotonic()).frames["own_output"] == 1

    asyncio.run(asyncio.wait_for(body(), 60))
    assert [r for r in caplog.records if "second candrive" in r.getMessage()]
