"""Vectorized parsing of candump ``-L`` text: lines → arrays, in bulk with numpy.

A candump line is ``(SSSSSSSSSS.UUUUUU) CHANNEL ID#DATA`` (python-can's writer adds
`` R``/`` T``).  The parser finds the field separators of every line of a chunk at once
and decodes timestamps (exactly, as integer microseconds), IDs and payload bytes with
lookup tables.  Lines it cannot vouch for (another layout, or malformed) are returned
by index, for the per-line parser of :mod:`candrive.logs` to handle; nothing is guessed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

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

CAN_ERR_FLAG = 0x20000000
NL, SP, HASH, LPAR, RPAR, DOT, CR = (ord(c) for c in "\n #().\r")


@dataclass(slots=True)
class ParsedChunk:
    """The lines of a chunk that parsed in bulk, and the indices of those that did not."""

    line_index: I64  # index of each parsed line within the chunk
    t_us: I64
    can_id: I64  # with CAN_ERR_FLAG still set for error frames
    extended: BoolA
    remote: BoolA
    fd: BoolA
    dlc: I64
    data: U8  # (n, 8), zero padded
    channel_ok: BoolA  # the channel equals the requested one (all True without a filter)
    slow_lines: I64  # indices of lines for the per-line parser
    nlines: int
    starts: I64  # byte offset of every line of the chunk
    ends: I64  # end offset (exclusive, without CR/LF)


def split_lines(buf: bytes) -> tuple[U8, I64, I64]:
    """(bytes, line starts, line ends) for a chunk that ends with a newline."""
    a = np.frombuffer(buf, dtype=np.uint8)
    nl = np.flatnonzero(a == NL)
    starts = np.empty(nl.shape[0], np.int64)
    if nl.shape[0]:
        starts[0] = 0
        starts[1:] = nl[:-1] + 1
    ends = nl.astype(np.int64)
    # strip a trailing CR
    has_cr = np.zeros(nl.shape[0], bool)
    nz = ends > starts
    has_cr[nz] = a[ends[nz] - 1] == CR
    ends = ends - has_cr
    return a, starts, ends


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


def parse_chunk(buf: bytes, channel: bytes | None = None) -> ParsedChunk:
    """Parse every line of ``buf`` (ending with a newline) that fits the candump layout.

    Lines are grouped by shape (the offsets of their separators); within a shape every
    field sits at fixed columns, so each field of the whole group is decoded with one
    lookup and one small matrix product.
    """
    a, starts, ends = split_lines(buf)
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
            if o3:
                rt = rows[:, o3 + 1]
                good &= (o3 + 2 == L) & (
                    (rt == ord("R")) | (rt == ord("T")) | (rt == ord("r")) | (rt == ord("t"))
                )
            idlen = oh - o2 - 1
            ids, ok3 = _hex_cols(rows[:, o2 + 1 : oh])
            good &= ok3 & ((idlen == 8) | ((idlen == 3) & (ids <= 0x7FF)))
            good &= idlen in (3, 8)
            p = oh + 1
            g_fd = g_remote = None
            g_dlc = np.zeros(lines.shape[0], np.int64)
            g_data = np.zeros((lines.shape[0], 8), np.uint8)
            if oh2:
                # CAN FD: "##<flags><hex>"; classified fd_unexpected, payload checked only
                dl = fe - p - 2
                if oh2 != p or dl < 0 or dl % 2 or dl > 128:
                    good[:] = False
                else:
                    _, okf = _hex_cols(rows[:, p + 1 : fe])
                    good &= okf
                    g_dlc[:] = dl // 2
                g_fd = True
            else:
                dl = fe - p
                first = rows[:, p] if dl > 0 else np.zeros(lines.shape[0], np.uint8)
                is_r = (
                    (first == ord("R")) | (first == ord("r"))
                    if dl > 0
                    else np.zeros(lines.shape[0], bool)
                )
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
                if o2 - o1 - 1 == len(channel):
                    want = np.frombuffer(channel, np.uint8)
                    channel_ok[lines] = (rows[:, o1 + 1 : o2] == want).all(axis=1)
                else:
                    channel_ok[lines] = False
            t_us[lines] = secs * 1_000_000 + usec
            can_id[lines] = ids
            extended[lines] = idlen == 8
            fd[lines] = bool(g_fd)
            if g_remote is not None:
                remote[lines] = g_remote
            dlc[lines] = g_dlc
            data[lines] = g_data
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
