"""candrive's CANopen (CiA 301) tables and its SDO client, held to python canopen's own
(an independent implementation of the same standard)."""

from __future__ import annotations

import struct

import canopen
import pytest
from canopen.emcy import EmcyError
from canopen.sdo.exceptions import SdoAbortedError

from candrive.devices import canopen as co


def test_the_abort_codes_are_the_standards_as_canopen_has_them() -> None:
    assert set(co.ABORT_CODES) == set(SdoAbortedError.CODES)
    assert "does not exist" in co.abort_meaning(0x06020000)
    assert "vendor" in co.abort_meaning(0x12345678)


def test_the_emcy_classes_are_the_standards_as_canopen_has_them() -> None:
    """Every code canopen gives a class: our class is the same (its "/" in words)."""
    compared = 0
    for code in range(0, 0x10000, 0x10):
        theirs = EmcyError(code, 0, b"", 0.0).get_desc().lower().replace(" / ", " or ")
        if theirs:
            compared += 1
            assert co.emcy_class(code) == theirs, hex(code)
    assert compared > 1000


def test_an_emcy_says_its_code_register_and_meaning() -> None:
    e = co.parse_emcy(bytes([0x10, 0x23, 0x03, 0, 0, 0, 0, 0]))
    assert e is not None and e.code == 0x2310 and e.register == 0x03
    assert e.text() == (
        "EMCY 0x2310 continuous over current (current), error register 0x03 (generic, current)"
    )
    assert co.parse_emcy(bytes(8)) is not None and co.parse_emcy(bytes(8)).reset  # type: ignore[union-attr]
    assert co.parse_emcy(b"\x10") is None
    # a code the tables do not list: its class
    assert co.emcy_meaning(0x4F99) == "temperature"
    assert co.emcy_meaning(0x8611) == "following error (monitoring)"


def test_cob_ids_and_functions_round_trip() -> None:
    for fn in ("emcy", "tpdo1", "rpdo1", "tpdo4", "rpdo4", "sdo_tx", "sdo_rx", "heartbeat"):
        for node in (1, 42, 127):
            assert co.function_of(co.cob(fn, node)) == (fn, node)
    assert co.function_of(0x000) is None and co.function_of(0x080) is None
    assert co.function_of(0x100) is None and co.function_of(0x7E5) is None


def test_nmt_and_heartbeat_frames() -> None:
    assert co.nmt_frame(co.NmtCommand.START, 5) == (0, b"\x01\x05")
    assert co.heartbeat_frame(127, co.NmtState.OPERATIONAL) == (0x77F, b"\x05")
    assert co.parse_heartbeat(b"\x7f") == co.Heartbeat(co.NmtState.PRE_OPERATIONAL, 0x7F)
    assert co.parse_heartbeat(b"\x85") == co.Heartbeat(co.NmtState.OPERATIONAL, 5)  # toggle bit
    assert co.parse_heartbeat(b"\x33").state is None  # type: ignore[union-attr]
    assert co.parse_heartbeat(b"") is None
    # canopen's NMT states and commands agree
    from canopen.nmt import COMMAND_TO_STATE, NMT_COMMANDS, NMT_STATES

    assert NMT_COMMANDS["OPERATIONAL"] == co.NmtCommand.START
    assert NMT_COMMANDS["PRE-OPERATIONAL"] == co.NmtCommand.ENTER_PRE_OPERATIONAL
    assert NMT_STATES[co.NmtState.PRE_OPERATIONAL] == "PRE-OPERATIONAL"
    assert COMMAND_TO_STATE[co.NmtCommand.START] == co.NmtState.OPERATIONAL


@pytest.mark.slow
@pytest.mark.parametrize(
    ("size", "value", "signed"),
    [(1, 3, False), (2, 100, False), (4, 0x7F0001, False), (2, -5, True)],
)
def test_an_expedited_write_is_what_canopens_sdo_server_reads(
    size: int, value: int, signed: bool
) -> None:
    """Our download request, served by python canopen's SDO server (a LocalNode on a
    virtual bus), writes the value; its response completes our request."""
    import can

    fmt = {1: "b", 2: "h", 4: "i"}[size] if signed else {1: "B", 2: "H", 4: "I"}[size]
    network = canopen.Network()
    network.connect(interface="virtual", channel="sdo-test", receive_own_messages=False)
    master = can.Bus(interface="virtual", channel="sdo-test")
    try:
        od = canopen.ObjectDictionary()
        var = canopen.objectdictionary.ODVariable("x", 0x2000, 0)
        var.data_type = {
            (1, False): canopen.objectdictionary.UNSIGNED8,
            (2, False): canopen.objectdictionary.UNSIGNED16,
            (4, False): canopen.objectdictionary.UNSIGNED32,
            (2, True): canopen.objectdictionary.INTEGER16,
        }[(size, signed)]
        var.access_type = "rw"
        od.add_object(var)
        node = canopen.LocalNode(5, od)
        network.add_node(node)
        client = co.SdoClient(5, 0.5)
        req = co.SdoRequest(0x2000, 0, "x", size, value)
        master.send(
            can.Message(arbitration_id=0x605, data=client.start(req, 0.0), is_extended_id=False)
        )
        answer = master.recv(2.0)
        assert answer is not None and answer.arbitration_id == 0x585
        outcome, abort = client.receive(answer.data)
        assert outcome is not None and outcome.ok and abort is None
        assert (
            struct.unpack(f"<{fmt}", node.sdo[0x2000].raw.to_bytes(size, "little", signed=signed))[
                0
            ]
            == value
            or node.sdo[0x2000].raw == value
        )
        # read it back: an expedited upload
        read = co.SdoRequest(0x2000, 0, "x")
        master.send(
            can.Message(arbitration_id=0x605, data=client.start(read, 0.1), is_extended_id=False)
        )
        answer = master.recv(2.0)
        assert answer is not None
        outcome, _ = client.receive(answer.data)
        assert outcome is not None and outcome.ok
        want = value & ((1 << (8 * size)) - 1)
        assert outcome.value == want
        # an object it does not have: an abort with the standard's code
        missing = co.SdoRequest(0x2001, 0, "y", 1, 1)
        master.send(
            can.Message(arbitration_id=0x605, data=client.start(missing, 0.2), is_extended_id=False)
        )
        answer = master.recv(2.0)
        assert answer is not None
        outcome, _ = client.receive(answer.data)
        assert outcome is not None and outcome.abort == 0x06020000
        assert "object does not exist" in outcome.text(0.5)
    finally:
        master.shutdown()
        network.disconnect()


def test_the_client_times_out_aborts_and_ignores_strangers() -> None:
    client = co.SdoClient(3, 0.5)
    req = co.SdoRequest(0x6060, 0, "modes of operation", 1, 3)
    data = client.start(req, 10.0)
    assert data == bytes([0x2F, 0x60, 0x60, 0x00, 0x03, 0, 0, 0])
    assert client.tick(10.4) == (None, None)
    # an answer about another object is someone else's (a late one): ignored
    assert client.receive(bytes([0x60, 0x17, 0x10, 0, 0, 0, 0, 0])) == (None, None)
    outcome, abort = client.tick(10.6)
    assert outcome is not None and outcome.timed_out
    assert abort == struct.pack("<BHBI", 0x80, 0x6060, 0, 0x05040000)
    assert outcome.text(0.5) == (
        "no answer to the SDO write of 0x6060:00 (modes of operation) within 0.5 s"
    )
    assert client.pending is None
    # a segmented answer to a read: refused with an abort
    client.start(co.SdoRequest(0x1008, 0, "device name"), 0.0)
    outcome, abort = client.receive(bytes([0x41, 0x08, 0x10, 0, 20, 0, 0, 0]))
    assert outcome is not None and not outcome.ok and "segmented" in outcome.protocol
    assert abort is not None and abort[0] == 0x80
