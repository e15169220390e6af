"""candump ``-L`` text: one grammar, read at two speeds.

A line is ``(SECONDS.FRACTION) CHANNEL FRAME`` with an optional `` R``/`` T`` direction
column (python-can's writer adds it).  ``FRAME`` is ``ID#DATA`` (3 hex digits for a
standard ID, 8 for an extended one; an 8-digit ID with the CAN_ERR_FLAG bit is an error
frame with at most 8 data bytes), ``ID#R`` or ``ID#R<dlc>`` (remote) or ``ID##<flags>DATA``
(CAN FD).  The timestamp is seconds as ``float`` reads them; its integer microseconds,
``round(t * 1e6)``, must have a magnitude below 2**53 (about the year 2255), or the line is
malformed.

**What a line is.**  A line ends at LF, CR LF or a bare CR: Python's universal newlines,
as ``can.LogReader`` reads text.  :func:`read_chunks` cuts a file into blocks of whole
lines on that rule, and both readers below take their lines from it:

* :func:`parse_candump_line`, the reference: one line → a ``can.Message``, the same as
  ``can.io.CanutilsLogReader`` on valid lines (a test checks they agree);
* :func:`parse_chunk`, the bulk parser: every line of a block → arrays, with numpy.  It
  accepts only lines it can decode exactly as the reference does and returns the others
  by index, for the reference to read; it never guesses.

A line longer than :data:`MAX_LINE_BYTES` is malformed.  One that does not end within a
block is not even read: :func:`read_chunks` reports it (``None``) and skips to its end,
so one huge line costs time linear in its length and no memory.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import IO, TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from candrive.frames import CAN_EFF_MASK, CAN_ERR_FLAG, fd_length

if TYPE_CHECKING:
    import can

U8 = npt.NDArray[np.uint8]
I64 = npt.NDArray[np.int64]
BoolA = npt.NDArray[np.bool_]

_HEXVAL = np.full(256, -1, np.int16)
for _i, _c in enumerate(b"0123456789abcdef"):
    _HEXVAL[_c] = _i
for _i, _c in enumerate(b"ABCDEF"):
    _HEXVAL[_c] = 10 + _i
_DIGIT = np.full(256, -1, np.int16)
for _i, _c in enumerate(b"0123456789"):
    _DIGIT[_c] = _i

# ASCII whitespace other than space, CR and LF (which end lines): str.split() splits on
# it, so a line that holds one is left to the per-line parser.
_ODD_WS_BYTES = [bytes([c]) for c in (9, 11, 12, 28, 29, 30, 31)]
_ODD_WS = np.zeros(256, bool)
_ODD_WS[[9, 11, 12, 28, 29, 30, 31]] = True

NL, SP, HASH, LPAR, RPAR, DOT, CR = (ord(c) for c in "\n #().\r")


MAX_LINE_BYTES = 4096  # a valid line is < 200 bytes; longer ones that span blocks are skipped
MAX_ABS_T_US = (1 << 53) - 1  # integer µs that float64 timestamps carry exactly
_HEX = frozenset("0123456789abcdefABCDEF")
_FD_LEN = np.array([fd_length(n) for n in range(65)], np.int64)  # bytes → FD length


def timestamp_us(t: float) -> int:
    """A frame time in seconds → integer µs, ``round(t * 1e6)``; ValueError if it won't fit."""
    if not math.isfinite(t) or abs(t) > MAX_ABS_T_US / 1e6 + 1.0:
        raise ValueError(f"timestamp {t!r} s out of range")
    us = round(t * 1e6)
    if abs(us) > MAX_ABS_T_US:
        raise ValueError(f"timestamp {t!r} s out of range")
    return us


def parse_candump_line(line: str) -> can.Message | None:
    """One line of ``candump -L`` (or python-can's ``.log`` writer) → a Message.

    Returns None for a blank line; raises ValueError for anything malformed.  An ID
    with the CAN_ERR_FLAG bit is an error frame (candump writes any error class so;
    python-can recognizes only the bus-error class).
    """
    import can  # here, not at the top: the bulk parser needs no python-can

    if len(line) > MAX_LINE_BYTES:
        raise ValueError(f"line longer than {MAX_LINE_BYTES} bytes")
    temp = line.strip()
    if not temp:
        return None
    parts = temp.split()
    if len(parts) == 4:
        if parts[3].lower() not in ("r", "t"):
            raise ValueError("expected '(time) channel frame [R|T]'")
        is_rx = parts[3].lower() == "r"
    elif len(parts) == 3:
        is_rx = True
    else:
        raise ValueError("expected '(time) channel frame'")
    ts, channel_s, frame = parts[0], parts[1], parts[2]
    if len(ts) < 3 or ts[0] != "(" or ts[-1] != ")":
        raise ValueError(f"bad timestamp {ts!r}")
    timestamp = float(ts[1:-1])
    if not math.isfinite(timestamp):
        raise ValueError(f"bad timestamp {ts!r}")
    timestamp_us(timestamp)
    id_s, sep, data_s = frame.partition("#")
    if not sep or not id_s or not set(id_s) <= _HEX or len(id_s) not in (3, 8):
        raise ValueError(f"bad frame {frame!r}")
    can_id = int(id_s, 16)
    is_extended = len(id_s) > 3
    if not is_extended and can_id > 0x7FF:
        raise ValueError(f"standard ID {id_s} above 0x7FF")
    channel: int | str = int(channel_s) if channel_s.isdigit() else channel_s
    if is_extended and can_id > CAN_EFF_MASK and not can_id & CAN_ERR_FLAG:
        # bits 30-31 are socket flags (RTR, EFF) that candump never writes into an ID
        raise ValueError(f"extended ID {id_s} above 0x1FFFFFFF")
    if is_extended and can_id & CAN_ERR_FLAG:
        if data_s and (len(data_s) % 2 or not set(data_s) <= _HEX or len(data_s) > 16):
            raise ValueError(f"bad error frame data {data_s!r}")
        return can.Message(
            timestamp=timestamp,
            is_error_frame=True,
            channel=channel,
            arbitration_id=can_id & CAN_EFF_MASK,
            data=bytes.fromhex(data_s),
            is_rx=is_rx,
        )
    is_fd = brs = esi = False
    if data_s.startswith("#"):
        if len(data_s) < 2 or data_s[1] not in _HEX:
            raise ValueError(f"bad FD flags in {frame!r}")
        flags = int(data_s[1], 16)
        is_fd, brs, esi = True, bool(flags & 0x01), bool(flags & 0x02)
        data_s = data_s[2:]
    if data_s[:1] in ("R", "r"):
        if is_fd:
            raise ValueError("remote FD frame")
        dlc = int(data_s[1:]) if len(data_s) > 1 else 0
        if not 0 <= dlc <= 8:
            raise ValueError(f"bad remote DLC in {frame!r}")
        return can.Message(
            timestamp=timestamp,
            arbitration_id=can_id,
            is_extended_id=is_extended,
            is_remote_frame=True,
            dlc=dlc,
            channel=channel,
            is_rx=is_rx,
        )
    if len(data_s) % 2 or not set(data_s) <= _HEX:
        raise ValueError(f"bad data {data_s!r}")
    data = bytes.fromhex(data_s)
    if len(data) > (64 if is_fd else 8):
        raise ValueError(f"{len(data)} data bytes")
    if is_fd and fd_length(len(data)) != len(data):
        # no DLC code gives this length: as a CAN FD controller (and python-can's
        # socketcan reader) would, up to the next length one gives, with zeros
        data += bytes(fd_length(len(data)) - len(data))
    return can.Message(
        timestamp=timestamp,
        arbitration_id=can_id,
        is_extended_id=is_extended,
        is_fd=is_fd,
        bitrate_switch=brs,
        error_state_indicator=esi,
        dlc=len(data),
        data=data,
        channel=channel,
        is_rx=is_rx,
    )


def channel_key(channel: object) -> object:
    """A channel as ``--log-channel`` compares it: an all-digit name is its number.

    python-can reads candump's ``007`` as the integer 7, so ``007`` and ``7`` name one
    channel on every path.
    """
    if isinstance(channel, str) and channel.isascii() and channel.isdigit():
        return int(channel)
    return channel


# --------------------------------------------------------------------------- lines


def _first_terminator(b: bytes) -> int:
    lf, cr = b.find(b"\n"), b.find(b"\r")
    return lf if cr < 0 else cr if lf < 0 else min(lf, cr)


def read_chunks(f: IO[bytes], size: int) -> Iterator[bytes | None]:
    """The whole lines of ``f`` in blocks of about ``size`` bytes, each ending in its
    terminator; ``None`` in place of a line longer than :data:`MAX_LINE_BYTES` that does
    not end within a block (skipped).  A last line without a terminator gets an LF."""
    tail = b""
    skipping = False  # inside an overlong line: drop bytes up to its terminator
    drop_lf = False  # the last block ended in CR: a leading LF completes its CR LF
    while True:
        block = f.read(size)
        if not block:
            break
        if drop_lf:
            drop_lf = False
            if block[:1] == b"\n":
                block = block[1:]
        if skipping:
            k = _first_terminator(block)
            if k < 0:
                continue
            skipping = False
            if block[k] == CR:
                if k + 1 == len(block):
                    drop_lf = True
                elif block[k + 1] == NL:
                    k += 1
            block = block[k + 1 :]
        buf = tail + block if tail else block
        lf = buf.rfind(b"\n")
        cut = buf.rfind(b"\r", lf + 1)
        if cut < 0:
            cut = lf
        if cut < 0:
            tail = buf
        else:
            drop_lf = cut == len(buf) - 1 and buf[cut] == CR
            tail = buf[cut + 1 :]
            yield buf[: cut + 1]
        if len(tail) > MAX_LINE_BYTES:
            yield None
            tail = b""
            skipping = True
    if tail:
        yield tail + b"\n"


def split_lines(buf: bytes) -> tuple[U8, I64, I64]:
    """(bytes, line starts, line ends without the terminator) of a block from
    :func:`read_chunks`: the lines ``buf.splitlines()`` gives."""
    a = np.frombuffer(buf, dtype=np.uint8)
    term = np.flatnonzero(a == NL)
    if b"\r" in buf:
        cr = np.flatnonzero(a == CR)
        nxt = np.minimum(cr + 1, a.shape[0] - 1)
        bare = cr[(cr + 1 == a.shape[0]) | (a[nxt] != NL)]
        if bare.shape[0]:
            term = np.union1d(term, bare)
    starts = np.empty(term.shape[0], np.int64)
    if term.shape[0]:
        starts[0] = 0
        starts[1:] = term[:-1] + 1
    ends = term.astype(np.int64)
    # a CR before the LF belongs to the terminator
    nz = ends > starts
    has_cr = np.zeros(term.shape[0], bool)
    has_cr[nz] = a[ends[nz] - 1] == CR
    return a, starts, ends - has_cr


# --------------------------------------------------------------------------- bulk


@dataclass(slots=True)
class ParsedChunk:
    """The lines of a chunk that parsed in bulk, and the indices of those that did not."""

    line_index: I64  # index of each parsed line within the chunk
    t_us: I64
    can_id: I64  # with CAN_ERR_FLAG still set for error frames
    extended: BoolA
    remote: BoolA
    fd: BoolA
    dlc: I64  # the data length; for CAN FD the length its DLC code gives (up to 64)
    data: U8  # (n, 8) zero padded; (n, 64) when the chunk holds a CAN FD line
    channel_ok: BoolA  # the channel equals the requested one (all True without a filter)
    slow_lines: I64  # indices of lines for the per-line parser
    nlines: int
    starts: I64  # byte offset of every line of the chunk
    ends: I64  # end offset (exclusive, without CR/LF)


def _per_line_positions(
    a: U8, starts: I64, ends: I64, char: int, max_per_line: int
) -> tuple[I64, npt.NDArray[np.int64]]:
    """Count of ``char`` per line and the first ``max_per_line`` positions (−1 if absent)."""
    pos = np.flatnonzero(a == char)
    n = starts.shape[0]
    line = np.searchsorted(starts, pos, side="right") - 1
    inside = (line >= 0) & (pos < ends[np.clip(line, 0, max(n - 1, 0))]) if n else line >= 0
    pos, line = pos[inside], line[inside]
    counts = np.bincount(line, minlength=n).astype(np.int64)
    out = np.full((n, max_per_line), -1, np.int64)
    if pos.shape[0]:
        first = np.searchsorted(line, np.arange(n), side="left")
        rank = np.arange(pos.shape[0]) - first[line]
        keep = rank < max_per_line
        out[line[keep], rank[keep]] = pos[keep]
    return counts, out


def _hex_cols(m: U8) -> tuple[I64, BoolA]:
    """Hex digits in the columns of ``m`` → (values, all digits valid) per row."""
    v = _HEXVAL[m].astype(np.int64)
    ok = np.asarray((v >= 0).all(axis=1), dtype=bool)
    w = np.int64(16) ** np.arange(m.shape[1] - 1, -1, -1, dtype=np.int64)
    return (np.where(v < 0, 0, v) @ w), ok


def _dec_cols(m: U8) -> tuple[I64, BoolA]:
    v = _DIGIT[m].astype(np.int64)
    ok = np.asarray((v >= 0).all(axis=1), dtype=bool)
    w = np.int64(10) ** np.arange(m.shape[1] - 1, -1, -1, dtype=np.int64)
    return (np.where(v < 0, 0, v) @ w), ok


def _channel_ok(cols: U8, want: str) -> BoolA:
    """Per row of channel-name bytes: the channel is ``want`` (see :func:`channel_key`)."""
    key = channel_key(want)
    target = str(key).zfill(cols.shape[1]) if isinstance(key, int) else want
    if not target.isascii() or len(target) != cols.shape[1]:
        return np.zeros(cols.shape[0], bool)
    return np.asarray((cols == np.frombuffer(target.encode(), np.uint8)).all(axis=1), dtype=bool)


def contract_us(exact_us: I64) -> tuple[I64, BoolA]:
    """The contract's ``round(t * 1e6)`` of the float timestamp python-can would parse.

    ``exact_us / 1e6`` in float64 is the correctly rounded double of the decimal string,
    exactly what ``float()`` gives, as long as ``exact_us`` itself is exact (< 2**53);
    beyond that (the year 2255) lines go to the per-line parser.
    """
    ok = exact_us < (1 << 53)
    t = exact_us.astype(np.float64) / 1e6
    return np.rint(t * 1e6).astype(np.int64), np.asarray(ok, dtype=bool)


def _parse_general(a: U8, starts: I64, ends: I64, channel: str | None) -> ParsedChunk:
    """Parse lines of any candump shape: group them by the offsets of their separators;
    within a shape every field sits at fixed columns."""
    n = starts.shape[0]
    lengths = ends - starts
    sp_count, sp = _per_line_positions(a, starts, ends, SP, 3)
    hash_count, hp = _per_line_positions(a, starts, ends, HASH, 2)
    three = sp_count == 3
    cand = (
        ((sp_count == 2) | three)
        & (hash_count >= 1)
        & (hash_count <= 2)
        & (lengths > 0)
        & (lengths < 256)
    )
    s1o = sp[:, 0] - starts
    s2o = sp[:, 1] - starts
    s3o = np.where(three, sp[:, 2] - starts, 0)
    h1o = hp[:, 0] - starts
    h2o = np.where(hash_count == 2, hp[:, 1] - starts, 0)
    cand &= (s1o > 9) & (s2o > s1o + 1) & (h1o > s2o + 1) & ((s3o == 0) | (s3o > h1o))
    key = lengths | (s1o << 8) | (s2o << 16) | (h1o << 24) | (h2o << 32) | (s3o << 40)
    t_us = np.zeros(n, np.int64)
    can_id = np.zeros(n, np.int64)
    extended = np.zeros(n, bool)
    remote = np.zeros(n, bool)
    fd = np.zeros(n, bool)
    dlc = np.zeros(n, np.int64)
    data = np.zeros((n, 8), np.uint8)
    channel_ok = np.ones(n, bool)
    parsed = np.zeros(n, bool)
    cidx = np.flatnonzero(cand)
    if cidx.shape[0]:
        uniq, inv = np.unique(key[cidx], return_inverse=True)
        order = np.argsort(inv, kind="stable")
        bounds = np.searchsorted(inv[order], np.arange(uniq.shape[0] + 1))
        for g in range(uniq.shape[0]):
            lines = cidx[order[bounds[g] : bounds[g + 1]]]
            i0 = lines[0]
            L = int(lengths[i0])
            o1, o2, oh = int(s1o[i0]), int(s2o[i0]), int(h1o[i0])
            oh2, o3 = int(h2o[i0]), int(s3o[i0])
            rows = a[starts[lines][:, None] + np.arange(L)]
            good = (rows[:, 0] == LPAR) & (rows[:, o1 - 1] == RPAR) & (rows[:, o1 - 8] == DOT)
            secs, ok1 = _dec_cols(rows[:, 1 : o1 - 8])
            usec, ok2 = _dec_cols(rows[:, o1 - 7 : o1 - 1])
            good &= ok1 & ok2 & (o1 - 9 <= 12)
            fe = o3 if o3 else L
            if o3 and o3 + 2 != L:
                good[:] = False
            elif o3:
                rt = rows[:, o3 + 1]
                good &= (rt == ord("R")) | (rt == ord("T")) | (rt == ord("r")) | (rt == ord("t"))
            idlen = oh - o2 - 1
            ids, ok3 = _hex_cols(rows[:, o2 + 1 : oh])
            good &= ok3 & ((idlen == 8) | ((idlen == 3) & (ids <= 0x7FF)))
            good &= idlen in (3, 8)
            p = oh + 1
            g_fd = g_remote = None
            g_dlc = np.zeros(lines.shape[0], np.int64)
            g_data = np.zeros((lines.shape[0], 8), np.uint8)
            if oh2:
                # CAN FD: "##<flags><hex>", up to 64 bytes, padded to an FD length
                dl = fe - p - 2
                if oh2 != p or dl < 0 or dl % 2 or dl > 128:
                    good[:] = False
                else:
                    _, okf = _hex_cols(rows[:, p + 1 : fe])
                    good &= okf
                    g_dlc[:] = _FD_LEN[dl // 2]
                    if data.shape[1] < 64:
                        data = np.pad(data, ((0, 0), (0, 64 - data.shape[1])))
                    g_data = np.zeros((lines.shape[0], 64), np.uint8)
                    if dl:
                        hexv = np.maximum(_HEXVAL[rows[:, p + 2 : fe]].astype(np.int64), 0)
                        pairs = hexv.reshape(lines.shape[0], dl // 2, 2)
                        g_data[:, : dl // 2] = (pairs[:, :, 0] << 4) | pairs[:, :, 1]
                g_fd = True
            else:
                dl = fe - p
                first = rows[:, p] if dl > 0 else np.zeros(lines.shape[0], np.uint8)
                is_r = (
                    (first == ord("R")) | (first == ord("r"))
                    if dl > 0
                    else np.zeros(lines.shape[0], bool)
                )
                good &= ~is_r | (dl <= 2)  # remote: "R" or "R<dlc>" only
                if dl == 1:
                    good &= is_r
                elif dl == 2:
                    rd = _DIGIT[rows[:, p + 1]].astype(np.int64)
                    good &= ~is_r | ((rd >= 0) & (rd <= 8))
                    g_dlc = np.where(is_r, rd, 1)
                if dl % 2 == 0 and dl <= 16:
                    if dl:
                        hexv = _HEXVAL[rows[:, p:fe]].astype(np.int64)
                        okd = (hexv >= 0).all(axis=1)
                        good &= is_r | okd
                        pairs = hexv.reshape(lines.shape[0], dl // 2, 2)
                        vals = ((pairs[:, :, 0] << 4) | pairs[:, :, 1]) & 0xFF
                        g_data[:, : dl // 2] = np.where(is_r[:, None], 0, vals)
                    g_dlc = np.where(is_r, g_dlc if dl == 2 else 0, dl // 2)
                elif dl > 1:
                    good[:] = False
                g_remote = is_r
            if channel is not None:
                channel_ok[lines] = _channel_ok(rows[:, o1 + 1 : o2], channel)
            if idlen == 8:  # as the line parser: bits 30-31 are no part of an ID
                good &= ~((ids > CAN_EFF_MASK) & ((ids & CAN_ERR_FLAG) == 0))
            if idlen == 8 and (g_fd or g_remote is not None):
                # an error frame carries classic data only: FD or remote is malformed
                err = (ids & CAN_ERR_FLAG) != 0
                good &= ~err if g_fd else ~(err & g_remote)
            t_us[lines], ok_t = contract_us(secs * 1_000_000 + usec)
            good &= ok_t
            can_id[lines] = ids
            extended[lines] = idlen == 8
            fd[lines] = bool(g_fd)
            if g_remote is not None:
                remote[lines] = g_remote
            dlc[lines] = g_dlc
            data[lines, : g_data.shape[1]] = g_data
            parsed[lines] = good
    idx = np.flatnonzero(parsed)
    slow = np.flatnonzero(~parsed & (lengths > 0))
    return ParsedChunk(
        line_index=idx,
        t_us=t_us[idx],
        can_id=can_id[idx],
        extended=extended[idx],
        remote=remote[idx],
        fd=fd[idx],
        dlc=dlc[idx],
        data=data[idx],
        channel_ok=channel_ok[idx],
        slow_lines=slow,
        nlines=n,
        starts=starts,
        ends=ends,
    )


_MAX_LAYOUTS = 8


def parse_chunk(buf: bytes, channel: str | None = None) -> ParsedChunk:
    """Parse every line of ``buf`` (a block from :func:`read_chunks`) in bulk.

    Returns the lines decoded exactly as :func:`parse_candump_line` would, and the
    indices of all others (another layout, or malformed) in ``slow_lines``.  With
    ``channel``, ``channel_ok`` tells which lines are on it (see :func:`channel_key`).

    Most lines of a log share one prefix layout: ``(`` seconds ``.`` 6 digits ``)``, a
    space, the channel, a space.  The parser learns that layout from one line, verifies
    it for all lines with single-byte gathers, and decodes the verified lines from a
    fixed-width window copied out per line.  Up to eight layouts (several channels) are
    learnt; whatever is left goes through :func:`_parse_general`.
    """
    a, starts, ends = split_lines(buf)
    n = starts.shape[0]
    usable = (ends > starts) & (ends - starts <= MAX_LINE_BYTES)
    if any(c in buf for c in _ODD_WS_BYTES):  # memchr: rare, so test before the LUT
        odd = np.flatnonzero(_ODD_WS[a])
        line = np.searchsorted(starts, odd, side="right") - 1
        inside = odd < ends[line]
        usable[line[inside]] = False
    if n <= _MAX_BATCH:
        return _parse_lines(a, starts, ends, usable, channel)
    # many short lines: in batches, so that memory is bounded by the block's size
    pieces = [
        (
            i,
            _parse_lines(
                a,
                starts[i : i + _MAX_BATCH],
                ends[i : i + _MAX_BATCH],
                usable[i : i + _MAX_BATCH],
                channel,
            ),
        )
        for i in range(0, n, _MAX_BATCH)
    ]
    return ParsedChunk(
        line_index=np.concatenate([pc.line_index + i for i, pc in pieces]),
        t_us=np.concatenate([pc.t_us for _, pc in pieces]),
        can_id=np.concatenate([pc.can_id for _, pc in pieces]),
        extended=np.concatenate([pc.extended for _, pc in pieces]),
        remote=np.concatenate([pc.remote for _, pc in pieces]),
        fd=np.concatenate([pc.fd for _, pc in pieces]),
        dlc=np.concatenate([pc.dlc for _, pc in pieces]),
        data=_cat_data([pc.data for _, pc in pieces]),
        channel_ok=np.concatenate([pc.channel_ok for _, pc in pieces]),
        slow_lines=np.concatenate([pc.slow_lines + i for i, pc in pieces]),
        nlines=n,
        starts=starts,
        ends=ends,
    )


_MAX_BATCH = 1 << 16  # lines parsed together


def _parse_lines(a: U8, starts: I64, ends: I64, usable: BoolA, channel: str | None) -> ParsedChunk:
    """:func:`parse_chunk` for one batch of lines (indices relative to the batch)."""
    n = starts.shape[0]
    parts: list[tuple[I64, ParsedChunk]] = []
    odd_lines = np.flatnonzero(~usable & (ends > starts))
    todo = np.flatnonzero(usable)
    last = a.shape[0] - 1
    for _ in range(_MAX_LAYOUTS):
        if todo.shape[0] == 0:
            break
        # learn the layout from the first of the next few lines that has one
        for first in todo[:16].tolist():
            text = bytes(a[starts[first] : ends[first]])
            o1 = text.find(b" ")
            o2 = text.find(b" ", o1 + 1)
            if o1 >= 10 and o2 > o1 + 1 and text[:1] == b"(" and text[o1 - 1 : o1] == b")":
                break
        else:
            break
        st = starts[todo]
        ln = ends[todo] - st
        ok = ln > o2 + 4
        ok &= a[np.minimum(st + o1, last)] == SP
        ok &= a[np.minimum(st + o2, last)] == SP
        ok &= a[st] == LPAR
        ok &= a[np.minimum(st + o1 - 1, last)] == RPAR
        ok &= a[np.minimum(st + o1 - 8, last)] == DOT
        for j in range(o1 + 1, o2):  # the channel name holds no space
            ok &= a[np.minimum(st + j, last)] != SP
        sel = todo[ok]
        if sel.shape[0] == 0:
            break
        parts.append((sel, _parse_layout(a, starts[sel], ends[sel], o1, o2, channel)))
        todo = todo[~ok]
    if todo.shape[0]:
        parts.append((todo, _parse_general(a, starts[todo], ends[todo], channel)))
    res = _merge(parts, n, starts, ends)
    if odd_lines.shape[0]:
        res.slow_lines = np.union1d(res.slow_lines, odd_lines)
    return res


def _merge(parts: list[tuple[I64, ParsedChunk]], n: int, starts: I64, ends: I64) -> ParsedChunk:
    """Combine parsed subsets (their indices are relative to each subset) in line order."""
    if not parts:
        e = np.empty(0, np.int64)
        b = np.empty(0, bool)
        return ParsedChunk(e, e, e, b, b, b, e, np.empty((0, 8), np.uint8), b, e, n, starts, ends)
    line_index = np.concatenate([sub[pc.line_index] for sub, pc in parts])
    order = np.argsort(line_index, kind="stable") if len(parts) > 1 else None

    def cat(name: str) -> Any:
        if name == "data":
            arr = _cat_data([pc.data for _, pc in parts])
        else:
            arr = np.concatenate([getattr(pc, name) for _, pc in parts])
        return arr if order is None else arr[order]

    slow = np.concatenate([sub[pc.slow_lines] for sub, pc in parts])
    slow.sort()
    return ParsedChunk(
        line_index=line_index if order is None else line_index[order],
        t_us=cat("t_us"),
        can_id=cat("can_id"),
        extended=cat("extended"),
        remote=cat("remote"),
        fd=cat("fd"),
        dlc=cat("dlc"),
        data=cat("data"),
        channel_ok=cat("channel_ok"),
        slow_lines=slow,
        nlines=n,
        starts=starts,
        ends=ends,
    )


def _cat_data(parts: list[U8]) -> U8:
    """Payload arrays one after the other, as wide as the widest (8, or 64 with FD)."""
    width = max(p.shape[1] for p in parts)
    return np.concatenate([p if p.shape[1] == width else _widen(p, width) for p in parts])


def _widen(d: U8, width: int) -> U8:
    out = np.zeros((d.shape[0], width), np.uint8)
    out[:, : d.shape[1]] = d
    return out


_K = 0x0101010101010101


def _u(v: int) -> np.uint64:
    return np.uint64(v & 0xFFFFFFFFFFFFFFFF)


def _load8(padded: U8) -> npt.NDArray[np.uint64]:
    """A zero-copy view: element i is the 8 bytes starting at byte i, little-endian."""
    return np.ndarray(
        shape=(padded.shape[0] - 7,), dtype="<u8", buffer=padded, offset=0, strides=(1,)
    )


def _swar_digits(v: npt.NDArray[np.uint64], k: int) -> tuple[I64, BoolA]:
    """The last ``k`` (≤ 8) characters of each 8-byte load as a decimal number.

    SWAR: all eight digits are checked and combined with three multiplies (the
    simdjson method); the leading 8 − k bytes are replaced by '0' first.
    """
    if k < 8:
        low = _u((1 << (8 * (8 - k))) - 1)
        v = (v & ~low) | (_u(0x3030303030303030) & low)
    ok = (
        (v & _u(0xF0F0F0F0F0F0F0F0))
        | (((v + _u(0x0606060606060606)) & _u(0xF0F0F0F0F0F0F0F0)) >> _u(4))
    ) == _u(0x3333333333333333)
    v = v - _u(0x3030303030303030)
    v = v * _u(10) + (v >> _u(8))
    v = (
        ((v & _u(0x000000FF000000FF)) * _u(100 + (1000000 << 32)))
        + (((v >> _u(16)) & _u(0x000000FF000000FF)) * _u(1 + (10000 << 32)))
    ) >> _u(32)
    return (v & _u(0xFFFFFFFF)).astype(np.int64), np.asarray(ok, dtype=bool)


def _between(x: npt.NDArray[np.uint64], m: int, n: int) -> npt.NDArray[np.uint64]:
    """Per byte (all < 0x80): the high bit set where m < byte < n (Bit Twiddling Hacks)."""
    t = x & _u(_K * 127)
    return ((_u(_K * (127 + n)) - t) & ~x & (t + _u(_K * (127 - m)))) & _u(_K * 128)


def _swar_hex(v: npt.NDArray[np.uint64], k: int) -> tuple[npt.NDArray[np.uint64], BoolA]:
    """The first ``k`` (≤ 8, even) characters of each load as ``k/2`` bytes, LE packed.

    Characters past ``k`` are replaced by '0'.  Returns (bytes as uint64, valid).
    """
    if k < 8:
        keep = _u((1 << (8 * k)) - 1)
        v = (v & keep) | (_u(0x3030303030303030) & ~keep)
    ascii7 = (v & _u(_K * 128)) == _u(0)
    d = _between(v, 0x2F, 0x3A) | _between(v | _u(_K * 0x20), 0x60, 0x67)
    ok = ascii7 & (d == _u(_K * 128))
    nib = (v & _u(_K * 0x0F)) + ((v >> _u(6)) & _u(_K)) * _u(9)
    b = ((nib << _u(4)) | (nib >> _u(8))) & _u(0x00FF00FF00FF00FF)
    b = (b | (b >> _u(8))) & _u(0x0000FFFF0000FFFF)
    b = (b | (b >> _u(16))) & _u(0xFFFFFFFF)
    return b, np.asarray(ok, dtype=bool)


def _swar_hex_id(v: npt.NDArray[np.uint64], k: int) -> tuple[I64, BoolA]:
    """The last ``k`` (3 or 8) characters of each load as a hex number."""
    if k < 8:
        low = _u((1 << (8 * (8 - k))) - 1)
        v = (v & ~low) | (_u(0x3030303030303030) & low)
    ascii7 = (v & _u(_K * 128)) == _u(0)
    d = _between(v, 0x2F, 0x3A) | _between(v | _u(_K * 0x20), 0x60, 0x67)
    ok = ascii7 & (d == _u(_K * 128))
    nib = (v & _u(_K * 0x0F)) + ((v >> _u(6)) & _u(_K)) * _u(9)
    val = np.zeros(v.shape[0], np.uint64)
    for i in range(8 - k, 8):
        val = (val << _u(4)) | ((nib >> _u(8 * i)) & _u(0xF))
    return val.astype(np.int64), np.asarray(ok, dtype=bool)


def _parse_layout(a: U8, st: I64, en: I64, o1: int, o2: int, channel: str | None) -> ParsedChunk:
    """Decode lines whose prefix layout (o1, o2) is verified; see :func:`parse_chunk`.

    Each field is read as 8-byte words at its offset in every line (one unaligned gather
    per word) and converted with SWAR arithmetic, so the work is a few vector operations
    per field, independent of the line length.  Lines are grouped by frame shape
    (standard or extended ID, payload length) so that offsets are fixed within a group.
    """
    m = st.shape[0]
    # 8 bytes of front padding let a field's last-8-bytes load start before the buffer
    padded = np.concatenate((np.zeros(8, np.uint8), a, np.zeros(32, np.uint8)))
    w8 = _load8(padded)
    last = padded.shape[0] - 1
    st0 = st
    st = st + 8
    en = en + 8
    # timestamp: (o1 − 9) digits of seconds, '.', 6 digits of µs → exact integer µs
    nsec = o1 - 9
    good = np.full(m, 1 <= nsec <= 12)  # µs below 1e18: no int64 overflow
    dot = st + o1 - 8
    if nsec > 8:
        hi, ok_h = _swar_digits(w8[dot - 16], nsec - 8)
        lo, ok_l = _swar_digits(w8[dot - 8], 8)
        secs = hi * 100_000_000 + lo
        good &= ok_h & ok_l
    else:
        secs, ok_s = _swar_digits(w8[dot - 8], max(nsec, 1))
        good &= ok_s
    usec, ok_u = _swar_digits(w8[st + o1 - 9], 6)
    t_us, ok_t = contract_us(secs * 1_000_000 + usec)
    good &= ok_u & ok_t
    # frame shape
    std = padded[st + o2 + 4] == HASH
    ext = (padded[st + o2 + 9] == HASH) & ~std
    good &= std | ext
    lastc = padded[np.maximum(en - 1, 0)]
    dirsuf = (padded[np.maximum(en - 2, 0)] == SP) & (
        (lastc == ord("R")) | (lastc == ord("T")) | (lastc == ord("r")) | (lastc == ord("t"))
    )
    fe = np.where(dirsuf, en - 2, en)
    p = st + np.where(ext, o2 + 10, o2 + 5)  # absolute offset of the first payload char
    dl = fe - p
    good &= (dl >= 0) & (dl <= 130)
    can_id = np.zeros(m, np.int64)
    remote = np.zeros(m, bool)
    fd = np.zeros(m, bool)
    dlc = np.zeros(m, np.int64)
    payload = np.zeros(m, np.uint64)
    wide: U8 | None = None  # (m, 64) payloads, once a CAN FD line is seen
    key = np.where(good, ext * 1024 + np.clip(dl, 0, 1000), -1)
    present = np.flatnonzero(np.bincount(key + 1)) - 1
    for k in present.tolist():
        if k < 0:
            continue
        whole = bool(key[0] == k) and bool((key == k).all())
        r = np.arange(m) if whole else np.flatnonzero(key == k)
        is_ext = k >= 1024
        d = k % 1024
        sr = st[r]
        pr = p[r]
        if is_ext:
            ids, ok = _swar_hex_id(w8[sr + o2 + 1], 8)
        else:
            ids, ok = _swar_hex_id(w8[sr + o2 + 4 - 8], 3)
            ok &= ids <= 0x7FF
        c0 = padded[pr] if d else np.zeros(r.shape[0], np.uint8)
        is_fd = (c0 == HASH) if d else np.zeros(r.shape[0], bool)
        is_r = (((c0 == ord("R")) | (c0 == ord("r"))) & ~is_fd) if d else np.zeros(r.shape[0], bool)
        g_dlc = np.zeros(r.shape[0], np.int64)
        if is_fd.any():  # CAN FD "##<flag><hex…>": up to 64 bytes, padded to an FD length
            fdd = d - 2
            if fdd < 0 or fdd % 2 or fdd > 128:
                ok &= ~is_fd
            else:
                cols = pr[:, None] + 1 + np.arange(fdd + 1)
                okf = (_HEXVAL[padded[np.minimum(cols, last)]] >= 0).all(axis=1)
                ok &= ~is_fd | okf
                g_dlc = np.where(is_fd, _FD_LEN[fdd // 2], g_dlc)
                if wide is None:
                    wide = np.zeros((m, 64), np.uint8)
                rf = r[is_fd]
                pf = pr[is_fd] + 2  # the first hex digit
                for j in range(0, fdd, 8):  # 4 bytes per 8-byte load
                    b, _ = _swar_hex(w8[pf + j], min(8, fdd - j))
                    wide[rf, j // 2 : j // 2 + 4] = b.astype("<u4").view(np.uint8).reshape(-1, 4)
        if is_r.any():  # remote: "R" or "R<digit 0..8>"
            if d == 1:
                rd = np.zeros(r.shape[0], np.int64)
            elif d == 2:
                rd = padded[pr + 1].astype(np.int64) - 48
                ok &= ~is_r | ((rd >= 0) & (rd <= 8))
            else:
                rd = np.zeros(r.shape[0], np.int64)
                ok &= ~is_r
            g_dlc = np.where(is_r, rd, g_dlc)
        plain = ~is_fd & ~is_r
        if plain.any():
            if d % 2 or d > 16:
                ok &= ~plain
            elif d:
                lo_b, ok1 = _swar_hex(w8[pr], min(d, 8))
                pay = lo_b
                okd = ok1
                if d > 8:
                    hi_b, ok2 = _swar_hex(w8[pr + 8], d - 8)
                    pay = lo_b | (hi_b << _u(32))
                    okd = okd & ok2
                ok &= ~plain | okd
                payload[r] = np.where(plain, pay, _u(0))
            g_dlc = np.where(plain, d // 2, g_dlc)
        if is_ext:  # an error frame carries classic data only: FD or remote is malformed
            ok &= ~(((ids & CAN_ERR_FLAG) != 0) & (is_fd | is_r))
            ok &= ~((ids > CAN_EFF_MASK) & ((ids & CAN_ERR_FLAG) == 0))  # bits 30-31
        can_id[r] = ids
        remote[r] = is_r
        fd[r] = is_fd
        dlc[r] = g_dlc
        good[r] &= ok
    if channel is None:
        channel_ok = np.ones(m, bool)
    else:
        channel_ok = _channel_ok(padded[st[:, None] + o1 + 1 + np.arange(o2 - o1 - 1)], channel)
    idx = np.flatnonzero(good)
    data = payload[idx].astype("<u8").view(np.uint8).reshape(-1, 8)
    if wide is not None:  # FD rows have no classic payload, classic rows no wide one
        data8 = data
        data = wide[idx]
        data[:, :8] |= data8
    return ParsedChunk(
        line_index=idx,
        t_us=t_us[idx],
        can_id=can_id[idx],
        extended=ext[idx],
        remote=remote[idx],
        fd=fd[idx],
        dlc=dlc[idx],
        data=data,
        channel_ok=channel_ok[idx],
        slow_lines=np.flatnonzero(~good),
        nlines=m,
        starts=st0,
        ends=en - 8,
    )
