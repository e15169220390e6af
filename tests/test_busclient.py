"""The host's side of the protocol (:mod:`candrive.host.busclient`): decoding what the daemon
and the drive send, as ``candrive monitor`` and ``candrive goal --wait`` read it."""

from __future__ import annotations

import time

from candrive.host.busclient import OutputDecoder, Telemetry
from candrive.robot import load_config, load_robot
from tests.conftest import ROOT


def test_j1939_pdu1_commands_to_another_node_decode_at_any_priority() -> None:
    """The wheel loader's MACHINE_CMD is PDU1 to the machine controller (DA 0x27), not
    to candrive: the host still reads it as the daemon's command, as the classifier counts
    it ``own_output``; at another priority too (the table matches PGN and SA)."""
    robot = load_robot(load_config(ROOT / "config" / "wheel-loader-j1939.yaml"))
    codec = robot.codec
    (cmd_id,) = codec.command_ids
    assert cmd_id == 0x0CEF2780  # priority 3, PGN 0xEF00, DA 0x27, SA 0x80
    (frame,) = codec.pack(
        {"speed_cmd": codec.raw_for("speed_cmd", 1.25)[0], "joint_angle_cmd": 0xFFFF}
    )
    assert frame.arbitration_id == cmd_id and frame.is_extended_id
    decoder = OutputDecoder(robot)
    for ident in (cmd_id, cmd_id | 0x1C000000):  # priority 3 and 7
        values = decoder.decode(ident, frame.data, True)
        assert values is not None, hex(ident)
        assert values["speed_cmd"] == 1.25 and values["joint_angle_cmd"] is None
        assert Telemetry(decoder).feed(ident, frame.data, 0.0, extended=True) == "command"
    # the same PGN from another source address is another node's
    assert decoder.decode(cmd_id & ~0xFF | 0x81, frame.data, True) is None


def test_a_rate_falls_once_its_frames_stop() -> None:
    """916 Hz was shown while the feedback was STALE: the rate is over the window up to
    now, not up to the last frame."""
    robot = load_robot(load_config(ROOT / "config" / "diffdrive.yaml"))
    codec = robot.codec
    tel = Telemetry(OutputDecoder(robot))
    (frame,) = codec.encode_pose(1.0, 2.0, 0.5)
    for k in range(200):  # 100 Hz for 2 s
        tel.feed(frame.arbitration_id, frame.data, 10.0 + k * 0.01)
    assert abs(tel.rate("pose", 11.99) - 100.0) < 1.0
    assert tel.rate("pose", 12.99) < 60.0  # a second after the last frame
    assert tel.rate("pose", 14.5) == 0.0  # the window is empty


def test_frames_by_a_deadline_are_read_however_late_and_none_after() -> None:
    """What reached the socket by the deadline is read even when the reading starts
    after it; a frame received after the deadline ends the reading, unread."""
    import uuid

    import can

    from candrive.host.busclient import BusClient

    cfg = load_config(ROOT / "config" / "diffdrive.yaml")
    ch = f"t-{uuid.uuid4().hex[:8]}"
    with BusClient(cfg, interface="virtual", channel=ch) as client:
        other = can.Bus(interface="virtual", channel=ch, ignore_config=True)
        try:
            for i in range(3):
                other.send(can.Message(arbitration_id=0x120 + i, is_extended_id=False))
            deadline = time.time()
            time.sleep(0.05)  # the reader runs late: the deadline has passed
            other.send(can.Message(arbitration_id=0x130, is_extended_id=False))
            got = [m.arbitration_id for m in client.frames_by(deadline)]
            assert got == [0x120, 0x121, 0x122]
            # 0x130, received after the deadline, ended that read, unread; nothing is left
            assert list(client.frames_by(time.time())) == []
        finally:
            other.shutdown()
