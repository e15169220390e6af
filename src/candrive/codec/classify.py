"""The order of the frame classes, written once.

Every received frame ends up in exactly one class, the first whose test holds
(``docs/protocol.md``, "Frame classes").  Steps 1–8 depend only on the frame's flags,
its ID and its length, so they are a table of tests over a frame's *facts*: evaluated
on one frame (:func:`first_class`, the daemon's per-frame path) or on arrays of frames
(:func:`class_codes`, replay and the batch path), the same expressions either way.  A
frame that passes them all is decoded; its payload decides between ``out_of_range`` and
``feedback``/``command_input``, and the odometry then between ``non_monotonic``,
``glitch`` and ``feedback``.

What a frame's ID means to us comes from :class:`IdTable`: one of our inputs (with the
length it needs), one of our outputs, another ECU's, or a collision — the ID value of
one of our messages with the other IDE flag.  J1939 messages match by PGN and source
address whatever the priority (``docs/protocol.md``, "SAE J1939").
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from candrive.codec import j1939 as j1939_ids
from candrive.frames import FrameClass

# what an ID is to us
NOT_OURS, OUTPUT, INPUT, COLLIDES = 0, 1, 2, 3


class Facts(NamedTuple):
    """What steps 1–8 look at: scalars for one frame, or arrays (one row per frame)."""

    err: Any  # a CAN error frame
    rtr: Any  # a remote frame
    fd: Any  # a CAN FD frame
    role: Any  # NOT_OURS, OUTPUT, INPUT or COLLIDES (IdTable)
    n: Any  # data length in bytes
    need: Any  # the length the message needs (inputs)


ORDER: tuple[tuple[FrameClass, Callable[[Facts], Any]], ...] = (
    (FrameClass.ERROR_FRAME, lambda f: f.err),
    (FrameClass.REMOTE, lambda f: f.rtr),
    (FrameClass.FD_UNEXPECTED, lambda f: f.fd),
    (FrameClass.EXTENDED_COLLISION, lambda f: f.role == COLLIDES),
    (FrameClass.UNKNOWN_ID, lambda f: f.role == NOT_OURS),
    (FrameClass.OWN_OUTPUT, lambda f: f.role == OUTPUT),
    (FrameClass.EMPTY, lambda f: f.n == 0),
    (FrameClass.WRONG_DLC, lambda f: f.n < f.need),  # longer, padded frames are fine
)

CLASSES: tuple[FrameClass, ...] = tuple(FrameClass)
CODE: Mapping[FrameClass, int] = {c: i for i, c in enumerate(CLASSES)}
DECODE = -1  # class code of a frame that passed steps 1–8: its payload decides


def first_class(f: Facts) -> FrameClass | None:
    """The class of one frame by steps 1–8, or None: decode it."""
    for cls, test in ORDER:
        if test(f):
            return cls
    return None


class FirstClass:
    """:func:`first_class` with its answers kept: the facts of real traffic take few
    values (a handful of roles and lengths), so the table is evaluated once per
    combination.  At most 4 roles × 2³ flags × 65 lengths × the distinct needed lengths
    are kept, whatever arrives."""

    MISS = object()

    def __init__(self) -> None:
        # (role, need, err, rtr, fd, n) → class; read directly by the per-frame hot path
        self.memo: dict[tuple[int, int, bool, bool, bool, int], Any] = {}

    def __call__(self, role: int, need: int, err: bool, rtr: bool, fd: bool, n: int) -> Any:
        key = (role, need, bool(err), bool(rtr), bool(fd), n)
        cls = self.memo.get(key, self.MISS)
        if cls is self.MISS:
            cls = self.memo[key] = first_class(Facts(key[2], key[3], key[4], role, n, need))
        return cls


def class_codes(f: Facts) -> npt.NDArray[np.int8]:
    """:func:`first_class` over arrays: one class code (index into :data:`CLASSES`) per
    row, :data:`DECODE` where the payload decides."""
    conds = [np.asarray(test(f), dtype=bool) for _, test in ORDER]
    codes = [CODE[cls] for cls, _ in ORDER]
    return np.select(conds, codes, DECODE).astype(np.int8)


_NOT_OURS = (NOT_OURS, 0)


def _key(ident: int, extended: bool) -> int:
    return (ident << 1) | int(extended)


class IdTable:
    """What each (ID value, IDE flag) is to us.  ``inputs`` maps an input message's
    (frame ID, extended) to its length; ``outputs`` lists our outputs' (frame ID,
    extended).  Any of their ID values with the other IDE flag collides.

    ``j1939`` maps those of them that are J1939 messages to their source address (the
    sending ECU's for inputs, ours for outputs); ``address`` is ours (None: no PDU1
    input is addressed).  A J1939 message's row is keyed by its PGN and SA
    (:func:`candrive.codec.j1939.match_key`), not by its ID: a received extended frame
    whose ID is no row's is looked up by that key, so that any priority matches and a
    PDU1 input must be addressed to us or to all.  The exact ID comes first.
    """

    _LUT = 1 << 12  # keys of standard IDs (and extended ones below 2048) by table

    def __init__(
        self,
        inputs: Mapping[tuple[int, bool], int],
        outputs: frozenset[tuple[int, bool]],
        j1939: Mapping[tuple[int, bool], int] | None = None,
        address: int | None = None,
    ) -> None:
        j1939 = j1939 or {}
        self.address = -1 if address is None else address
        self.has_j1939 = bool(j1939)
        self._keys: dict[tuple[int, bool], int] = {}
        entries: dict[int, tuple[int, int]] = {}
        for fid, ext in outputs:
            for k in self._row_keys(fid, ext, j1939, output=True):
                entries[k] = (OUTPUT, 0)
        for (fid, ext), length in inputs.items():
            for k in self._row_keys(fid, ext, j1939, output=False):
                entries[k] = (INPUT, length)
        for fid, ext in set(outputs) | set(inputs):
            other = _key(fid, not ext)
            if other not in entries:
                entries[other] = (COLLIDES, 0)
        self._entries = entries
        lut_role = np.zeros(self._LUT, np.int8)
        lut_need = np.zeros(self._LUT, np.int64)
        big = sorted(k for k in entries if k >= self._LUT)
        for k, (role, need) in entries.items():
            if k < self._LUT:
                lut_role[k] = role
                lut_need[k] = need
        self._lut_role, self._lut_need = lut_role, lut_need
        self._big_keys = np.array(big, np.int64)
        self._big_role = np.array([entries[k][0] for k in big], np.int8)
        self._big_need = np.array([entries[k][1] for k in big], np.int64)

    def _row_keys(
        self, fid: int, ext: bool, j1939: Mapping[tuple[int, bool], int], *, output: bool
    ) -> list[int]:
        sa = j1939.get((fid, ext))
        if sa is None:
            self._keys[(fid, ext)] = _key(fid, ext)
            return [_key(fid, ext)]
        pg = j1939_ids.pgn(fid)
        self._keys[(fid, ext)] = j1939_ids.row_key(pg, sa)
        # our own outputs are ours to whomever they are addressed
        key = j1939_ids.row_key(pg, sa)
        return [key, j1939_ids.row_key(pg, sa, foreign_da=True)] if output else [key]

    @property
    def entries(self) -> dict[int, tuple[int, int]]:
        """Table key → (role, needed length), for the per-frame path: the key is
        ``ID value << 1 | extended``, or for J1939 rows :meth:`match_j1939`'s."""
        return self._entries

    def key_of(self, frame_id: int, extended: bool) -> int:
        """The table key of one of our messages (by its DBC frame ID)."""
        return self._keys[(frame_id, extended)]

    def match_j1939(self, ident: int) -> int:
        """The J1939 key of an extended frame whose exact ID is no row's."""
        return int(j1939_ids.match_key(ident, self.address))

    def match(self, ident: int, extended: bool) -> int:
        """The table key of one frame."""
        k = (ident << 1) | extended
        if k in self._entries or not (extended and self.has_j1939):
            return k
        return self.match_j1939(ident)

    def lookup(self, ident: int, extended: bool) -> tuple[int, int]:
        """(role, needed length) of one frame's ID."""
        return self._entries.get(self.match(ident, extended), _NOT_OURS)

    def match_arrays(
        self, ident: npt.NDArray[np.int64], extended: npt.NDArray[np.bool_]
    ) -> npt.NDArray[np.int64]:
        """:meth:`match` over arrays."""
        ident = ident.astype(np.int64)
        key = (ident << 1) | extended.astype(np.int64)
        if self.has_j1939:
            role, _ = self.lookup_keys(key)
            j = extended & (role == NOT_OURS)
            key = np.where(j, j1939_ids.match_key(ident, self.address), key)
        return key

    def lookup_keys(
        self, key: npt.NDArray[np.int64]
    ) -> tuple[npt.NDArray[np.int8], npt.NDArray[np.int64]]:
        """(role, needed length) of table keys."""
        small = key < self._LUT
        idx = np.where(small, key, 0)
        role = self._lut_role[idx]
        need = self._lut_need[idx]
        if not small.all():
            rows = np.flatnonzero(~small)
            role[rows] = NOT_OURS
            need[rows] = 0
            if self._big_keys.shape[0]:
                k = key[rows]
                pos = np.minimum(np.searchsorted(self._big_keys, k), self._big_keys.shape[0] - 1)
                hit = self._big_keys[pos] == k
                role[rows[hit]] = self._big_role[pos[hit]]
                need[rows[hit]] = self._big_need[pos[hit]]
        return role, need

    def lookup_arrays(
        self, ident: npt.NDArray[np.int64], extended: npt.NDArray[np.bool_]
    ) -> tuple[npt.NDArray[np.int8], npt.NDArray[np.int64]]:
        """:meth:`lookup` over arrays."""
        return self.lookup_keys(self.match_arrays(ident, extended))
