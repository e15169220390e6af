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

import functools
import math
import re
from collections.abc import Iterator
from dataclasses import dataclass
from typing import IO, TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from candrive.frames import CAN_EFF_MASK, CAN_ERR_FLAG, fd_length
from candrive.numerics import take_rows

__all__ = [
    "CR",
    "DOT",
    "HASH",
    "I64",
    "LPAR",
    "MAX_ABS_T_US",
    "MAX_LINE_BYTES",
    "NL",
    "RPAR",
    "SP",
    "U8",
    "U64",
    "BoolA",
    "ChunkParts",
    "ParsedChunk",
    "channel_key",
    "contract_us",
    "merge_parts",
    "parse_candump_line",
    "parse_chunk",
    "parse_chunk_parts",
    "read_chunks",
    "split_lines",
    "timestamp_us",
]

if TYPE_CHECKING:
    import can

U8 = npt.NDArray[np.uint8]
I64 = npt.NDArray[np.int64]
BoolA = npt.NDArray[np.bool_]
U64 = npt.NDArray[np.uint64]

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


# candump's default output (``  can0  100   [8]  E8 03 …``, with -t a timestamp first):
# the most common wrong log, named as such on every path (replay's hint counts it)
PLAIN_CANDUMP = re.compile(r"^\s*\(?[\d.]*\)?\s*\S+\s+[0-9A-Fa-f]{3,8}\s+\[\d+\]")
PLAIN_CANDUMP_B = re.compile(PLAIN_CANDUMP.pattern.encode())
PLAIN_CANDUMP_REASON = "candump's default output format, not candump -L's"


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
    elif PLAIN_CANDUMP.match(temp[:200]):
        raise ValueError(PLAIN_CANDUMP_REASON)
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
        # no DLC code gives this length, so no bus carried this frame: the line is
        # damaged (a digit pair lost or added), not a frame of some length.  Padding it
        # with zeros made valid-looking feedback of it; a frame class (wrong_dlc) is for
        # frames a bus did carry
        raise ValueError(f"{len(data)} data bytes: no CAN FD frame has that many")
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
    nl = a == NL
    crs = b"\r" in buf
    # a block of lines of one width (a log of one message): every newline at a
    # multiple of the width, and no other (checked by count); no positions to search
    width = buf.find(b"\n") + 1
    if width > 1 and not a.shape[0] % width and not crs:
        n = a.shape[0] // width
        if nl[width - 1 :: width].all() and int(np.count_nonzero(nl)) == n:
            starts = np.arange(0, a.shape[0], width, dtype=np.int64)
            return a, starts, starts + (width - 1)
    term = np.flatnonzero(nl)
    if crs:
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
    if not crs:
        return a, starts, ends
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
    one_id: bool = False  # every row has the same ID, flags and length (a pinned template)

    def take(self, rows: I64 | BoolA, one_id: bool = False, one_shape: bool = False) -> ParsedChunk:
        """These rows of the parsed lines (``rows``: indices, or a boolean mask).  With
        ``one_shape`` (a template's part: flags, length and channel alike in every row)
        those columns are cut, not gathered."""
        if rows.dtype == np.bool_:
            rows = np.flatnonzero(rows)
        same: Any = slice(rows.shape[0]) if one_shape else rows
        return ParsedChunk(
            line_index=self.line_index[rows],
            t_us=self.t_us[rows],
            can_id=self.can_id[rows],
            extended=self.extended[same],
            remote=self.remote[same],
            fd=self.fd[same],
            dlc=self.dlc[same],
            data=take_rows(self.data, rows),
            channel_ok=self.channel_ok[same],
            slow_lines=self.slow_lines,
            nlines=self.nlines,
            starts=self.starts,
            ends=self.ends,
            one_id=one_id,
        )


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
    beyond that (the year 2255) lines go to the per-line parser, as do those whose
    rounded µs leave the range :func:`timestamp_us` accepts (2**53 − 1 µs rounds up).
    """
    t = exact_us.astype(np.float64) / 1e6
    us = np.rint(t * 1e6)
    ok = (exact_us < (1 << 53)) & (np.abs(us) <= MAX_ABS_T_US)
    # only the lines kept are cast: near 2**63 µs the float rounds past int64's range
    # (numpy's "invalid value encountered in cast")
    return np.where(ok, us, 0.0).astype(np.int64), np.asarray(ok, dtype=bool)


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
            ids, ok_id, idlen = _ids(rows, o2, oh)
            good &= ok_id
            p = oh + 1
            g_fd = g_remote = None
            if oh2:
                ok_p, g_dlc, g_data = _fd_payload(rows, p, fe, oh2)
                if g_data.shape[1] > data.shape[1]:
                    data = np.pad(data, ((0, 0), (0, g_data.shape[1] - data.shape[1])))
                g_fd = True
            else:
                ok_p, g_dlc, g_data, g_remote = _classic_payload(rows, p, fe)
            good &= ok_p
            if channel is not None:
                channel_ok[lines] = _channel_ok(rows[:, o1 + 1 : o2], channel)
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
        data=take_rows(data, idx),
        channel_ok=channel_ok[idx],
        slow_lines=slow,
        nlines=n,
        starts=starts,
        ends=ends,
    )


def _ids(rows: U8, o2: int, oh: int) -> tuple[I64, BoolA, int]:
    """The ID between columns ``o2`` and ``oh`` of one shape's lines: 3 hex digits (up
    to 0x7FF) or 8 (bits 30-31 no part of an ID, as the line parser: only with the error
    flag).  Per line: the ID, well formed; and the digits' count."""
    idlen = oh - o2 - 1
    ids, ok = _hex_cols(rows[:, o2 + 1 : oh])
    ok = ok & ((idlen == 8) | ((idlen == 3) & (ids <= 0x7FF))) & (idlen in (3, 8))
    if idlen == 8:
        ok &= ~((ids > CAN_EFF_MASK) & ((ids & CAN_ERR_FLAG) == 0))
    return ids, ok, idlen


def _fd_payload(rows: U8, p: int, fe: int, oh2: int) -> tuple[BoolA, I64, U8]:
    """CAN FD's ``##<flags><hex>`` in columns ``p`` to ``fe`` of one shape's lines: up to
    64 bytes, of an FD length (13 bytes: no FD frame has them, the reference says).
    Per line: well formed, the length, the data (64 columns; 8 for a shape that is no
    FD frame's)."""
    m = rows.shape[0]
    dl = fe - p - 2
    if oh2 != p or dl < 0 or dl % 2 or dl > 128 or _FD_LEN[dl // 2] != dl // 2:
        return np.zeros(m, bool), np.zeros(m, np.int64), np.zeros((m, 8), np.uint8)
    _, ok = _hex_cols(rows[:, p + 1 : fe])
    g_dlc = np.full(m, _FD_LEN[dl // 2], np.int64)
    g_data = np.zeros((m, 64), np.uint8)
    if dl:
        hexv = np.maximum(_HEXVAL[rows[:, p + 2 : fe]].astype(np.int64), 0)
        pairs = hexv.reshape(m, dl // 2, 2)
        g_data[:, : dl // 2] = (pairs[:, :, 0] << 4) | pairs[:, :, 1]
    return ok, g_dlc, g_data


def _classic_payload(rows: U8, p: int, fe: int) -> tuple[BoolA, I64, U8, BoolA]:
    """A classic frame's ``#<hex>`` or ``#R[<dlc>]`` in columns ``p`` to ``fe`` of one
    shape's lines.  Per line: well formed, the DLC, the data (8 columns), remote."""
    m = rows.shape[0]
    ok = np.ones(m, bool)
    g_dlc = np.zeros(m, np.int64)
    g_data = np.zeros((m, 8), np.uint8)
    dl = fe - p
    first = rows[:, p] if dl > 0 else np.zeros(m, np.uint8)
    is_r = (first == ord("R")) | (first == ord("r")) if dl > 0 else np.zeros(m, bool)
    ok &= ~is_r | (dl <= 2)  # remote: "R" or "R<dlc>" only
    if dl == 1:
        ok &= is_r
    elif dl == 2:
        rd = _DIGIT[rows[:, p + 1]].astype(np.int64)
        ok &= ~is_r | ((rd >= 0) & (rd <= 8))
        g_dlc = np.where(is_r, rd, 1)
    if dl % 2 == 0 and dl <= 16:
        if dl:
            hexv = _HEXVAL[rows[:, p:fe]].astype(np.int64)
            okd = (hexv >= 0).all(axis=1)
            ok &= is_r | okd
            pairs = hexv.reshape(m, dl // 2, 2)
            vals = ((pairs[:, :, 0] << 4) | pairs[:, :, 1]) & 0xFF
            g_data[:, : dl // 2] = np.where(is_r[:, None], 0, vals)
        g_dlc = np.where(is_r, g_dlc if dl == 2 else 0, dl // 2)
    elif dl > 1:
        ok[:] = False
    return ok, g_dlc, g_data, is_r


@dataclass(slots=True)
class ChunkParts:
    """The lines of a chunk in parts, each of one template (or the general parser's):
    every part's ``line_index`` is the chunk's line numbers, ascending within the part,
    but parts interleave.  ``slow_lines``: the lines for the per-line parser."""

    parts: list[ParsedChunk]
    slow_lines: I64
    nlines: int
    starts: I64
    ends: I64


def parse_chunk(buf: bytes, channel: str | None = None) -> ParsedChunk:
    """Parse every line of ``buf`` (a block from :func:`read_chunks`) in bulk.

    Returns the lines decoded exactly as :func:`parse_candump_line` would, and the
    indices of all others (another layout, or malformed) in ``slow_lines``.  With
    ``channel``, ``channel_ok`` tells which lines are on it (see :func:`channel_key`).
    :func:`parse_chunk_parts` is the same, its parts not merged in line order.
    """
    cp = parse_chunk_parts(buf, channel)
    res = merge_parts(cp.parts, cp.nlines, cp.starts, cp.ends)
    res.slow_lines = cp.slow_lines
    return res


def parse_chunk_parts(
    buf: bytes, channel: str | None = None, pinned: frozenset[tuple[int, bool]] = frozenset()
) -> ChunkParts:
    """:func:`parse_chunk` in parts.

    Lines are grouped by width; each of the most common widths learns a template from
    its first line (:func:`_template`) and parses every line that fits it
    (:func:`_parse_template`), up to three templates per width.  The rest go through
    :func:`_parse_general`.  The lines of a template part whose (ID, extended) is in
    ``pinned`` make a part of their own (``one_id``).
    """
    a, starts, ends = split_lines(buf)
    n = starts.shape[0]
    usable = (ends > starts) & (ends - starts <= MAX_LINE_BYTES)
    parts: list[ParsedChunk] = []
    slow: list[I64] = [np.flatnonzero(~usable & (ends > starts))]
    todo_all = np.flatnonzero(usable)
    if todo_all.shape[0]:
        # the block as aligned little-endian words (gathers from them cost a fifth of
        # unaligned ones), with two words of zeros past its end
        padded = np.empty(((a.shape[0] + 7) // 8 + 2) * 8, np.uint8)
        padded[: a.shape[0]] = a
        padded[a.shape[0] :] = 0
        words = padded.view("<u8")
        odd = _OddWhitespace(buf, a, starts, ends)
        # many short lines: in batches, so that memory is bounded by the block's size
        for i in range(0, todo_all.shape[0], _MAX_BATCH):
            todo = todo_all[i : i + _MAX_BATCH]
            _parse_lines(a, words, starts, ends, todo, channel, pinned, parts, slow, odd)
    return ChunkParts(parts, np.sort(np.concatenate(slow)), n, starts, ends)


class _OddWhitespace:
    """Which lines of a block hold whitespace other than space (``str.split`` splits on
    it): those are the per-line parser's.  A template never fits such a line (none of
    its bytes can be one), so only the general parser's lines are asked about, and the
    block is searched once, on the first question."""

    def __init__(self, buf: bytes, a: U8, starts: I64, ends: I64) -> None:
        self.buf, self.a, self.starts, self.ends = buf, a, starts, ends
        self.lines: BoolA | None = None
        self.searched = False

    def __call__(self, rows: I64) -> BoolA | None:
        """Per line of ``rows``, whether it holds one; None when the block has none."""
        if not self.searched:
            self.searched = True
            if any(c in self.buf for c in _ODD_WS_BYTES):
                odd = np.flatnonzero(_ODD_WS[self.a])
                line = np.searchsorted(self.starts, odd, side="right") - 1
                inside = odd < self.ends[line]
                self.lines = np.zeros(self.starts.shape[0], bool)
                self.lines[line[inside]] = True
        return None if self.lines is None else self.lines[rows]


_MAX_BATCH = 1 << 16  # lines parsed together


def _parse_lines(
    a: U8,
    words: npt.NDArray[np.uint64],
    starts: I64,
    ends: I64,
    todo: I64,
    channel: str | None,
    pinned: frozenset[tuple[int, bool]],
    parts: list[ParsedChunk],
    slow: list[I64],
    odd: _OddWhitespace,
) -> None:
    """Parse the lines ``todo`` (usable ones, ascending) into ``parts`` and ``slow``."""
    rest: list[I64] = []
    widths = ends[todo] - starts[todo]
    counts = np.bincount(widths)
    common = np.argsort(counts)[::-1][:_MAX_WIDTHS]
    common = common[counts[common] > 0]
    for width in common.tolist():
        sel = todo if common.shape[0] == 1 else todo[widths == width]
        for _ in range(3):
            first, last = int(starts[sel[0]]), int(starts[sel[-1]])
            tpl = _template(bytes(a[first : first + width]), bytes(a[last : last + width]), pinned)
            if tpl is None:
                break
            fits, good, pc = _parse_template(words, starts[sel], tpl, channel)
            if pc.line_index.shape[0]:
                pc.line_index = sel[pc.line_index]
                parts.extend(_split_pinned(pc, pinned) if pinned and not pc.one_id else (pc,))
            slow.append(sel[fits & ~good])
            sel = sel[~fits]
            if sel.shape[0] == 0:
                break
        rest.append(sel)
    if common.shape[0] < counts.nonzero()[0].shape[0]:
        rest.append(todo[~np.isin(widths, common)])
    left = np.sort(np.concatenate(rest)) if rest else np.empty(0, np.int64)
    if left.shape[0] and (bad := odd(left)) is not None:
        slow.append(left[bad])
        left = left[~bad]
    if left.shape[0]:
        pc = _parse_general(a, starts[left], ends[left], channel)
        slow.append(left[pc.slow_lines])
        pc.line_index = left[pc.line_index]
        pc.slow_lines = np.empty(0, np.int64)
        if pc.line_index.shape[0]:
            parts.append(pc)


_MAX_WIDTHS = 16  # line widths given a template per batch; lines of rarer widths: general


# the shape a template is learnt from: (seconds.µs) channel ID#data, ID##flags data (CAN FD)
# and an optional direction; the groups end at the dot, the channel, the ID, the FD flags
# and the data.  No byte of it is whitespace but its spaces, so neither is any byte of a
# line that fits the template (see _OddWhitespace).
_LINE_SHAPE = re.compile(
    rb"\((\d{1,12})\.\d{6}\) ([^ \t\x0b\x0c\x1c-\x1f\x80-\xff]+) "
    rb"([0-9A-Fa-f]{8}|[0-9A-Fa-f]{3})#(#[0-9A-Fa-f])?([0-9A-Fa-f]*)(?: [RTrt])?"
)


@dataclass(frozen=True, slots=True)
class _Template:
    """The exact shape of one candump line: what every byte must be, and where the
    fields are.  ``kinds`` holds per byte F (this very byte), D (a decimal digit) or H
    (a hex digit).

    A template may be stricter than the grammar, never looser: a line that does not fit
    goes on to the next template or to :func:`_parse_general`.  So its hex digits are of
    one case (the learnt line's), the leading seconds digits that the block's lines
    share are fixed bytes, and so are the digits of a pinned ID."""

    width: int
    line: bytes
    kinds: bytes
    secs: int  # number of seconds digits, from offset 1
    sec_fixed: int  # how many of them, from the first, are fixed bytes
    dot: int
    id_at: int
    extended: bool
    fixed_id: int | None  # the ID, when its digits are fixed bytes
    fd: bool
    data_at: int
    data_chars: int
    lower: bool  # the hex letters are a-f (else A-F)
    channel: str


def _template(
    line: bytes, last: bytes, pinned: frozenset[tuple[int, bool]] = frozenset()
) -> _Template | None:
    """The template of a classic or CAN FD data or error frame line; None for anything
    else (remote frames, odd channels, malformed lines: :func:`_parse_general`).

    ``last``, another line of the same width (the block's last), tells how many leading
    seconds digits to fix: those it shares with ``line``.  The ID's digits are fixed
    when (ID, extended) is in ``pinned``.
    """
    width = len(line)
    m = _LINE_SHAPE.fullmatch(line)
    if m is None:
        return None
    dot, o2 = m.end(1), m.end(2)
    h, fd = m.end(3) - m.start(3), m.start(4) >= 0
    nchars = m.end(5) - m.start(5)
    if nchars % 2 or nchars > (128 if fd else 16):
        return None
    if fd and fd_length(nchars // 2) != nchars // 2:
        return None  # no FD frame has that many bytes: the reference's (malformed)
    digits = line[m.start(3) : m.end(5)]
    lower = digits.upper() != digits
    if lower and digits.lower() != digits:
        return None  # both cases in one line: the general parser's
    chan = line[dot + 9 : o2]
    id_at = o2 + 1
    data_at = id_at + h + (3 if fd else 1)
    ident = int(line[id_at : id_at + h], 16)
    fixed_id = ident if (ident, h == 8) in pinned else None
    sec_fixed = 0  # the leading seconds digits that ``last`` shares
    while sec_fixed < dot - 1 and last[1 + sec_fixed] == line[1 + sec_fixed]:
        sec_fixed += 1
    kinds = bytearray(b"F" * width)
    kinds[1 + sec_fixed : dot] = b"D" * (dot - 1 - sec_fixed)
    kinds[dot + 1 : dot + 7] = b"D" * 6
    if fixed_id is None:
        kinds[id_at : id_at + h] = b"H" * h
    if fd:
        kinds[data_at - 1] = ord("H")  # the flags digit
    kinds[data_at : data_at + nchars] = b"H" * nchars
    return _Template(
        width,
        line,
        bytes(kinds),
        dot - 1,
        sec_fixed,
        dot,
        id_at,
        h == 8,
        fixed_id,
        fd,
        data_at,
        nchars,
        lower,
        chan.decode("ascii"),
    )


_K = 0x0101010101010101
_M64 = (1 << 64) - 1


@functools.cache
def _u(v: int) -> np.uint64:
    return np.uint64(v & _M64)


def _fixed_errors(v: npt.NDArray[np.uint64], tpl: _Template, j: int) -> Any:
    """Per line, nonzero where word ``j`` (bytes 8j…8j+7) differs from the template in a
    fixed byte; None when the word has none.  (Digits are checked as they are read:
    :func:`_digits`, :func:`_hex_digits`.)"""
    lo, hi = 8 * j, min(8 * j + 8, tpl.width)
    fixed = want = 0
    for i in range(lo, hi):
        if tpl.kinds[i] == 70:  # F
            fixed |= 0xFF << (8 * (i - lo))
            want |= tpl.line[i] << (8 * (i - lo))
    return (v ^ _u(want)) & _u(fixed) if fixed else None


class _Words:
    """The lines at ``st``, all of one width, as 8-byte little-endian words:
    :meth:`at` gives each line's 8 bytes from its byte ``off`` (bytes past the line's
    end are whatever follows it; every reader masks them off).

    Lines that follow each other (the block is one run of them, as in a log of one
    message) are read as strided views of the block, one pass per field.  Others are
    gathered as aligned words (an unaligned gather costs five times as much), joined by
    a shift of the line's offset in its first word, and fields cut out of those words
    with funnel shifts."""

    def __init__(self, aligned: npt.NDArray[np.uint64], st: I64, width: int) -> None:
        m = st.shape[0]
        self.aligned, self.m, self.stride = aligned, m, width + 1
        self.base = int(st[0]) if m else 0
        # consecutive lines of one width start width + 1 bytes apart at least; a span
        # of exactly that many times m − 1 means every one of them does
        self.regular = m > 1 and int(st[-1]) - self.base == (m - 1) * self.stride
        self.words: list[npt.NDArray[np.uint64]] = []
        if not self.regular:
            nw = (width + 7) // 8
            k0 = st >> 3
            right = (st & 7).astype(np.uint64) << _u(3)
            left = _u(64) - right  # a shift by 64 gives 0 in numpy
            upto = [aligned[i:].take(k0) for i in range(nw + 1)]  # a view per word
            self.words = [(upto[j] >> right) | (upto[j + 1] << left) for j in range(nw)]

    def at(self, off: int) -> npt.NDArray[np.uint64]:
        """The 8 bytes of each line from byte ``off``."""
        if self.regular:
            return np.ndarray(
                (self.m,), self.aligned.dtype, self.aligned, self.base + off, (self.stride,)
            )
        words = self.words
        j, r = divmod(off, 8)
        if r == 0:
            return words[j]
        x = words[j] >> _u(8 * r)
        if j + 1 < len(words):
            x = x | (words[j + 1] << _u(64 - 8 * r))
        return x


def _digits(words: _Words, off: int, k: int) -> tuple[I64, Any]:
    """The ``k`` (≤ 8) decimal digits from byte ``off`` as a number (SWAR: three
    multiplies for eight digits, the simdjson method), and per line nonzero where one
    of them is no digit.

    The field is shifted to the top bytes and '0' subtracted from each: a digit leaves
    0…9, so adding 0x76 sets no high bit; any other byte sets the high bit of its
    difference or of that sum.  Carries and borrows only leave an invalid byte, so the
    lowest invalid byte is always flagged and a valid field never is.
    """
    sh = _u(8 * (8 - k))
    v = (words.at(off) << sh) - (_u(0x3030303030303030) << sh)
    bad = ((v + (_u(0x7676767676767676) << sh)) | v) & (_u(_K * 0x80) << sh)
    v = v * _u(10) + (v >> _u(8))
    v = (
        ((v & _u(0x000000FF000000FF)) * _u(100 + (1000000 << 32)))
        + (((v >> _u(16)) & _u(0x000000FF000000FF)) * _u(1 + (10000 << 32)))
    ) >> _u(32)
    return (v & _u(0xFFFFFFFF)).astype(np.int64), bad


def _hex_digits(words: _Words, off: int, k: int, lower: bool) -> tuple[npt.NDArray[np.uint64], Any]:
    """The ``k`` (≤ 8) hex digits from byte ``off``, each byte → its value (0…15) in the
    same byte, and per line nonzero where one of them is no hex digit of the case
    ``lower`` says.

    A byte c gives n = (c & 15) + 9·bit6(c), at most 24.  The digit that n names is
    '0' + n, plus 7 (A-F) or 39 (a-f) where n ≥ 10; c is a digit exactly when n ≤ 15
    and c is that digit, as this names each of the 16 digits of the case once.  No step
    carries out of a byte (every sum stays below 0x100).
    """
    x = words.at(off)
    mask = _u((1 << (8 * k)) - 1)
    if k < 8:
        x = x & mask
    nib = (x & _u(_K * 0x0F)) + ((x >> _u(6)) & _u(_K)) * _u(9)
    letter = ((nib + _u(_K * 0x76)) >> _u(7)) & _u(_K)  # 1 where n ≥ 10
    digit: Any = nib + _u(_K * 0x30) + letter * _u(39 if lower else 7)
    bad = ((digit ^ x) | ((nib + _u(_K * 0x70)) & _u(_K * 0x80))) & mask
    return nib, bad


def _hex_bytes(nib: npt.NDArray[np.uint64]) -> npt.NDArray[np.uint64]:
    """Up to 8 digit values (:func:`_hex_digits`), two to a byte, in order, packed
    little-endian."""
    b = ((nib << _u(4)) | (nib >> _u(8))) & _u(0x00FF00FF00FF00FF)
    b = (b | (b >> _u(8))) & _u(0x0000FFFF0000FFFF)
    out: U64 = (b | (b >> _u(16))) & _u(0xFFFFFFFF)
    return out


# Below 2**32 s, round(float(text) * 1e6) is the exact integer µs e: the quotient
# fl(e / 1e6) is within ulp/2 ≤ 2**-22 of e / 1e6, so its product with 1e6 is within
# 0.2385 of e and, rounded to a double (ulp ≤ 0.5 there), within 0.4885 (a test checks
# ten million stamps of the top octave)
_SAFE_EXACT_US = (1 << 32) * 1_000_000


def _template_time(words: _Words, tpl: _Template, m: int) -> tuple[I64, BoolA]:
    """The timestamps of ``m`` lines of ``tpl`` as :func:`_parse_template` reads them:
    exact integer µs, then the float rounding the reference does (none needed below
    ``_SAFE_EXACT_US``); and per line, its digits valid."""
    k = tpl.secs - tpl.sec_fixed
    at = 1 + tpl.sec_fixed
    base = int(tpl.line[1:at] or b"0") * 10**k
    bad: Any = None
    if k > 8:
        (hi, bad), (secs, bad_lo) = _digits(words, at, k - 8), _digits(words, at + k - 8, 8)
        secs += hi * 100_000_000
        bad |= bad_lo
    elif k:
        secs, bad = _digits(words, at, k)
    usec, bad_us = _digits(words, tpl.dot + 1, 6)
    bad = bad_us if bad is None else bad | bad_us
    exact = usec + base * 1_000_000 if k == 0 else secs * 1_000_000 + usec + base * 1_000_000
    if m and int(exact.max()) < _SAFE_EXACT_US:
        return exact, bad == _u(0)
    t_us, good = contract_us(exact)
    return t_us, good & (bad == _u(0))


def _parse_template(
    aligned: npt.NDArray[np.uint64], st: I64, tpl: _Template, channel: str | None
) -> tuple[BoolA, BoolA, ParsedChunk]:
    """The lines at ``st`` that fit ``tpl``, exactly as the reference parses them.

    Returns (fits: the line has the template's shape, good: it fits and the reference
    accepts it — those that fit and are not good are malformed, for it to report —, the
    good lines parsed, ``line_index`` their rows in ``st``).

    Each line is read as 8-byte words (:class:`_Words`) and its fixed bytes checked
    against the template word by word; its fields' digits are checked as they are
    decoded, with SWAR arithmetic.
    """
    nw = (tpl.width + 7) // 8
    words = _Words(aligned, st, tpl.width)
    err: Any = None

    def add(e: Any) -> None:
        nonlocal err
        if e is not None:
            err = e if err is None else err | e

    for j in range(nw):
        add(_fixed_errors(words.at(8 * j), tpl, j))
    m = st.shape[0]  # every row is decoded (rows that do not fit are dropped at the end)
    t_us, good = _template_time(words, tpl, m)
    if tpl.fixed_id is not None:
        can_id = np.full(m, tpl.fixed_id, np.int64)
    elif tpl.extended:
        nib, e = _hex_digits(words, tpl.id_at, 8, tpl.lower)
        add(e)
        can_id = _hex_bytes(nib).astype(np.uint32).byteswap().astype(np.int64)
        good &= ~((can_id > CAN_EFF_MASK) & ((can_id & CAN_ERR_FLAG) == 0))  # bits 30-31
        if tpl.fd:  # an error frame carries classic data only
            good &= (can_id & CAN_ERR_FLAG) == 0
    else:
        nib, e = _hex_digits(words, tpl.id_at, 3, tpl.lower)
        add(e)
        can_id = (
            ((nib & _u(0xF)) << _u(8)) | ((nib >> _u(4)) & _u(0xF0)) | ((nib >> _u(16)) & _u(0xF))
        ).astype(np.int64)
        good &= can_id <= 0x7FF
    if tpl.fd:
        add(_hex_digits(words, tpl.data_at - 1, 1, tpl.lower)[1])  # the flags digit
    nbytes = tpl.data_chars // 2

    def payload(j: int) -> npt.NDArray[np.uint64]:
        nib, e = _hex_digits(words, tpl.data_at + j, min(8, tpl.data_chars - j), tpl.lower)
        add(e)
        return _hex_bytes(nib)

    if tpl.fd:
        data = np.zeros((m, 64), np.uint8)
        for j in range(0, tpl.data_chars, 8):
            cols = min(4, nbytes - j // 2)
            data[:, j // 2 : j // 2 + cols] = (
                payload(j).astype("<u4").view(np.uint8).reshape(m, 4)[:, :cols]
            )
        dlc = int(_FD_LEN[nbytes])
    else:
        pay = payload(0) if nbytes else np.zeros(m, np.uint64)
        if tpl.data_chars > 8:
            pay = pay | (payload(8) << _u(32))
        data = pay.astype("<u8").view(np.uint8).reshape(m, 8)
        dlc = nbytes
    fits = np.ones(m, bool) if err is None else np.asarray(err == _u(0))
    on = channel is None or channel_key(tpl.channel) == channel_key(channel)
    good &= fits
    idx = np.flatnonzero(good)
    whole = idx.shape[0] == m
    pc = ParsedChunk(
        line_index=idx,
        t_us=t_us if whole else t_us[idx],
        can_id=can_id if whole else can_id[idx],
        extended=np.full(idx.shape[0], tpl.extended),
        remote=np.zeros(idx.shape[0], bool),
        fd=np.full(idx.shape[0], tpl.fd),
        dlc=np.full(idx.shape[0], dlc, np.int64),
        data=data if whole else take_rows(data, idx),
        channel_ok=np.full(idx.shape[0], on),
        slow_lines=np.empty(0, np.int64),
        nlines=m,
        starts=st,
        ends=st,
        one_id=tpl.fixed_id is not None,
    )
    return fits, good, pc


def _split_pinned(pc: ParsedChunk, pinned: frozenset[tuple[int, bool]]) -> list[ParsedChunk]:
    """A template's part (one shape: flags and length alike) cut into a part per pinned
    ID it holds (``one_id``) and the rest."""
    ext = bool(pc.extended[0])
    out: list[ParsedChunk] = []
    rest: BoolA | None = None
    for ident, e in pinned:
        if e != ext:
            continue
        rows = pc.can_id == ident
        if not rows.any():
            continue
        if rest is None and rows.all():
            pc.one_id = True
            return [pc]
        out.append(pc.take(rows, one_id=True, one_shape=True))
        rest = ~rows if rest is None else rest & ~rows
    if rest is None:
        return [pc]
    if rest.any():
        out.append(pc.take(rest, one_shape=True))
    return out


def merge_parts(parts: list[ParsedChunk], n: int, starts: I64, ends: I64) -> ParsedChunk:
    """Parts of a chunk (:class:`ChunkParts`) as one, in line order."""
    if not parts:
        e = np.empty(0, np.int64)
        b = np.empty(0, bool)
        return ParsedChunk(e, e, e, b, b, b, e, np.empty((0, 8), np.uint8), b, e, n, starts, ends)
    line_index = np.concatenate([pc.line_index for pc in parts])
    order = np.argsort(line_index, kind="stable") if len(parts) > 1 else None

    def cat(name: str) -> Any:
        if name == "data":
            return _cat_data([pc.data for pc in parts], order)
        arr = np.concatenate([getattr(pc, name) for pc in parts])
        return arr if order is None else arr[order]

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
        slow_lines=np.empty(0, np.int64),
        nlines=n,
        starts=starts,
        ends=ends,
    )


def _cat_data(parts: list[U8], order: I64 | None = None) -> U8:
    """Payload arrays one after the other, as wide as the widest (8, or 64 with FD),
    then rows in ``order`` (gathered as 8-byte words: 2-D byte gathers are slow)."""
    width = max(p.shape[1] for p in parts)
    d = np.concatenate([p if p.shape[1] == width else _widen(p, width) for p in parts])
    return d if order is None else take_rows(d, order)


def _widen(d: U8, width: int) -> U8:
    out = np.zeros((d.shape[0], width), np.uint8)
    out[:, : d.shape[1]] = d
    return out
