"""Bit layouts: the compiled decoders equal cantools on every shipped message, and
encoding round-trips."""

from __future__ import annotations

import math
import struct
from pathlib import Path
from typing import Any

import cantools
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from candrive.codec.layout import FastDecoder, FastEncoder, raw_range
from candrive.codec.roles import message_def
from candrive.robot import load_config, load_robot
from tests.conftest import ROOT

DBCS = [
    ROOT / "dbc" / "diffdrive.dbc",
    ROOT / "dbc" / "articulated.dbc",
    ROOT / "tests" / "data" / "exotic.dbc",
]
MESSAGES = [(p.name, m.name) for p in DBCS for m in cantools.database.load_file(str(p)).messages]
_DB_CACHE: dict[str, Any] = {}


def _msg(dbc: str, name: str) -> Any:
    if dbc not in _DB_CACHE:
        path = next(p for p in DBCS if p.name == dbc)
        _DB_CACHE[dbc] = cantools.database.load_file(str(path))
    return _DB_CACHE[dbc].get_message_by_name(name)


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return bool(a == b) and type(a) is type(b)


@pytest.mark.parametrize(("dbc", "name"), MESSAGES)
@settings(max_examples=150)
@given(payload=st.binary(min_size=8, max_size=8))
def test_fast_decoder_equals_cantools(dbc: str, name: str, payload: bytes) -> None:
    m = _msg(dbc, name)
    data = payload[: m.length]
    dec = FastDecoder(message_def(m, Path(dbc)), [s.name for s in m.signals])
    assert dec.kind in ("struct", "bits")
    ref = m.decode(data, decode_choices=False, scaling=True)
    got = dec.physical(data)
    for s, v in zip(m.signals, got, strict=True):
        assert _same(v, ref[s.name]), (s.name, v, ref[s.name])
    raw_ref = m.decode(data, decode_choices=False, scaling=False)
    for s, v in zip(m.signals, dec.raw(data), strict=True):
        assert _same(v, raw_ref[s.name])
    # padded (longer) payloads decode the same
    padded = dec.raw(data + b"\xaa" * 3)
    assert all(_same(a, b) for a, b in zip(padded, dec.raw(data), strict=True))


def test_shipped_feedback_uses_the_struct_fast_path() -> None:
    for name in ("diffdrive.yaml", "articulated.yaml"):
        robot = load_robot(load_config(ROOT / "config" / name))
        assert set(robot.decoder.decoders_used()) == {"struct"}
    exotic = load_robot(load_config(ROOT / "tests" / "data" / "exotic.yaml"))
    assert set(exotic.decoder.decoders_used()) == {"bits"}  # unaligned, BE


def _raw_strategy(sig: Any) -> st.SearchStrategy[Any]:
    lo, hi = raw_range(sig)  # cantools' signal has the fields raw_range reads
    if sig.is_float:
        width = 32 if sig.length == 32 else 64
        return st.floats(allow_nan=False, allow_infinity=False, width=width)
    return st.integers(int(lo), int(hi))


@pytest.mark.parametrize(("dbc", "name"), MESSAGES)
@settings(max_examples=100)
@given(data=st.data())
def test_encode_decode_round_trip(dbc: str, name: str, data: st.DataObject) -> None:
    m = _msg(dbc, name)
    raws = {s.name: data.draw(_raw_strategy(s)) for s in m.signals}
    md = message_def(m, Path(dbc))
    enc = FastEncoder(md)
    payload = enc.pack(raws)
    assert payload == m.encode(raws, scaling=False, strict=False)
    dec = FastDecoder(md, [s.name for s in m.signals])
    back = dict(zip(dec.names, dec.raw(payload), strict=True))
    for s in m.signals:
        want = raws[s.name]
        if s.is_float and s.length == 32:
            want = struct.unpack("<f", struct.pack("<f", want))[0]
        assert back[s.name] == want


def _one_signal_message(length: int, signed: bool, is_float: bool) -> Any:
    from candrive.codec.layout import MessageDef, SignalDef

    sig = SignalDef(
        name="S", start=0, length=length, byte_order="little_endian", is_signed=signed,
        is_float=is_float, scale=1, offset=0, minimum=None, maximum=None, unit="",
        choices={}, receivers=(), multiplexed=False,
    )  # fmt: skip
    return MessageDef("M", 1, False, False, 8, None, (), (), (sig,), False)


@settings(max_examples=200)
@given(st.integers(0, 2**64 - 1))
def test_unsigned_64_bit_values_stay_unsigned_in_arrays(v: int) -> None:

    dec = FastDecoder(_one_signal_message(64, False, False), ["S"])
    payload = v.to_bytes(8, "little")
    (arr,) = dec.raw_batch(np.frombuffer(payload, np.uint8).reshape(1, 8))
    assert int(arr[0]) == dec.raw(payload)[0] == v


def test_a_signalling_nan_decodes_quietly() -> None:
    import warnings

    dec = FastDecoder(_one_signal_message(32, False, True), ["S"])
    snan = np.array([[0x01, 0x00, 0x80, 0x7F, 0, 0, 0, 0]], np.uint8)  # float32 sNaN
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        (arr,) = dec.raw_batch(snan)
    assert math.isnan(arr[0]) and math.isnan(dec.raw(snan[0].tobytes())[0])


@st.composite
def fd_message(draw: st.DrawFn) -> Any:
    """A CAN FD message of 12–64 bytes with up to three signals anywhere in it, of one
    byte order, up to 64 bits each (unaligned ones straddle nine bytes)."""
    from cantools.database.can import Message, Signal

    length = draw(st.sampled_from([12, 16, 20, 24, 32, 48, 64]))
    be = draw(st.booleans())
    sigs = []
    pos = draw(st.integers(0, 8 * length - 1))  # LE bit numbering, or MSB-first for BE
    for i in range(draw(st.integers(1, 3))):
        room = 8 * length - pos
        if room < 1:
            break
        bits = draw(st.integers(1, min(64, room)))
        start = 8 * (pos // 8) + 7 - pos % 8 if be else pos  # cantools' start: BE's MSB
        sigs.append(
            Signal(
                f"S{i}",
                start,
                bits,
                byte_order="big_endian" if be else "little_endian",
                is_signed=draw(st.booleans()),
            )
        )
        pos += bits + draw(st.integers(0, 40))
    return Message(0x123, "FD", length, sigs, is_fd=True, strict=False)


@pytest.mark.slow
@settings(max_examples=300)
@given(fd_message(), st.data())
def test_fd_payloads_decode_as_cantools_one_by_one_and_in_arrays(m: Any, data: Any) -> None:
    """Big-endian shifts depend on the message length: up to 64 bytes, the scalar and the
    array decoders equal cantools, and encoding round-trips."""

    md = message_def(m, Path("fd.dbc"))
    assert md.is_fd and md.length == m.length
    rows = [data.draw(st.binary(min_size=m.length, max_size=m.length)) for _ in range(3)]
    dec = FastDecoder(md, [s.name for s in m.signals])
    arr = np.zeros((3, 64), np.uint8)
    for k, payload in enumerate(rows):
        arr[k, : m.length] = np.frombuffer(payload, np.uint8)
    batch = dec.raw_batch(arr)
    for k, payload in enumerate(rows):
        ref = m.decode(payload, decode_choices=False, scaling=False)
        got = dec.raw(payload)
        for j, s in enumerate(m.signals):
            assert got[j] == ref[s.name] and int(batch[j][k]) == ref[s.name], s
    raws = {s.name: data.draw(_raw_strategy(s)) for s in m.signals}
    packed = FastEncoder(md).pack(raws)
    assert packed == m.encode(raws, scaling=False, strict=False)
    assert dict(zip(dec.names, dec.raw(packed), strict=True)) == raws
