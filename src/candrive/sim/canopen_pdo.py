"""The PDO communication of a simulated CiA 402 drive (:mod:`candrive.sim.canopen_drive`):
python canopen's PDO maps, read from the drive's own object dictionary, with what the
drive adds as CiA 301 asks.

* the PDO parameters are checked as they are written (:meth:`DrivePdos.check_write`): a
  COB-ID's CAN-ID changes only while the PDO is not valid, a mapping only while the PDO
  is not valid and its entries while the number of mapped objects is 0; mapped objects
  exist, are mappable and fit 8 bytes;
* after a write they are read anew (:meth:`DrivePdos.reload`): the valid RPDOs
  subscribed under their COB-IDs (python canopen also subscribes the TPDOs'; a drive
  does not listen there);
* event-driven TPDOs go out by their event timer and on a statusword change (inhibit
  time kept); synchronous ones every n-th SYNC, acyclic ones at a SYNC when their data
  changed; a synchronous RPDO is applied at the next SYNC.

Not thread-safe: the drive's bus calls it from its one loop.
"""

from __future__ import annotations

import contextlib
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

import canopen
from canopen import SdoAbortedError
from canopen.objectdictionary import ODArray, ODRecord, ODVariable
from canopen.pdo import PdoMap, PdoMaps

__all__ = [
    "ABORT_INVALID",
    "NMT_OPERATIONAL",
    "PDO_INVALID",
    "DrivePdos",
    "od_entry",
    "od_get",
    "od_store",
]

log = logging.getLogger(__name__)

PDO_INVALID = 1 << 31  # a COB-ID's bit 31: the PDO is not valid
ABORT_INVALID = 0x06090030  # CiA 301 SDO aborts: invalid value for parameter
_NOT_MAPPABLE = 0x06040041  # object cannot be mapped to the PDO
_PDO_LENGTH = 0x06040042  # the objects to be mapped would exceed the PDO length
_NO_OBJECT = 0x06020000  # object does not exist in the object dictionary
NMT_OPERATIONAL = "OPERATIONAL"  # python canopen's name of the NMT state


def od_entry(node: canopen.LocalNode, index: int, sub: int) -> ODVariable:
    """The object dictionary's variable at ``index``/``sub`` (KeyError: none)."""
    obj = node.object_dictionary[index]
    if isinstance(obj, ODRecord | ODArray):
        obj = obj[sub]
    assert isinstance(obj, ODVariable)
    return obj


def od_get(node: canopen.LocalNode, index: int, sub: int = 0) -> int:
    """An object's current value (read as python canopen's SDO server reads it)."""
    value = od_entry(node, index, sub).decode_raw(node.get_data(index, sub))
    assert isinstance(value, int)
    return value


def od_store(node: canopen.LocalNode, index: int, sub: int, value: int) -> None:
    """Set an object's value without the write callbacks (the drive's own doing)."""
    node.data_store.setdefault(index, {})[sub] = od_entry(node, index, sub).encode_raw(value)


@dataclass
class _Tpdo:
    """A TPDO's transmission bookkeeping."""

    next_due: float = math.inf
    last_sent: float = -math.inf
    last_data: bytes | None = None
    last_status: int | None = None
    syncs: int = 0


def _maps(maps: PdoMaps | None) -> PdoMaps:
    assert maps is not None  # python canopen builds them from the object dictionary
    return maps


class DrivePdos:
    """One drive's PDOs (see the module docstring).  ``operational``: the drive talks
    and is NMT operational; ``statusword``, ``now``: the drive's; ``length_error``:
    send the EMCY of an RPDO too short for its mapping."""

    def __init__(
        self,
        node: canopen.LocalNode,
        network: canopen.Network,
        *,
        operational: Callable[[], bool],
        statusword: Callable[[], int],
        now: Callable[[], float],
        length_error: Callable[[], None],
    ) -> None:
        self.node = node
        self.network = network
        self._operational = operational
        self._statusword = statusword
        self._now = now
        self._length_error = length_error
        self.rpdos = _maps(node.rpdo.map)
        self.tpdos = _maps(node.tpdo.map)
        for m in self.rpdos.values():
            m.add_callback(self._on_rpdo)
        self._books: dict[int, _Tpdo] = {}
        self.pending: dict[int, bytes] = {}  # synchronous RPDOs, applied at the next SYNC
        self._subscribed: list[tuple[int, Callable[..., None]]] = []
        self.dirty = False  # a PDO parameter was written: read them anew

    def next_due(self) -> list[float]:
        """When each event-driven TPDO's timer runs out next."""
        return [b.next_due for b in self._books.values()]

    # ------------------------------------------------------------ transmission

    def transmit_due(self, now: float) -> None:
        """Send the event-driven TPDOs that are due (event timer, statusword change)."""
        if not self._operational():
            return
        status = self._statusword()
        for num, m in self.tpdos.items():
            book = self._books.get(num)
            if book is None or not m.enabled or m.trans_type is None or m.trans_type < 254:
                continue
            timer_s = (m.event_timer or 0) / 1000.0
            inhibit_s = (m.inhibit_time or 0) / 10_000.0
            changed = (
                book.last_status is not None
                and status != book.last_status
                and any(v.index == 0x6041 for v in m.map)
            )
            if timer_s > 0 and now >= book.next_due:
                book.next_due = max(book.next_due + timer_s, now + 0.5 * timer_s)
            elif not (changed and now - book.last_sent >= inhibit_s):
                continue
            self._send(m, book, now, status)

    def apply_pending(self) -> None:
        """A SYNC: the synchronous RPDOs received since the last one take effect."""
        for num, payload in sorted(self.pending.items()):
            m = self.rpdos[num]
            m.data = bytearray(payload)
            self._apply(m)
        self.pending.clear()

    def sync_tpdos(self, now: float) -> None:
        """A SYNC: the synchronous TPDOs whose turn it is (every n-th SYNC; acyclic ones
        when their data changed)."""
        status = self._statusword()
        for num, m in self.tpdos.items():
            book = self._books.get(num)
            if book is None or not m.enabled or m.trans_type is None or m.trans_type > 240:
                continue
            if m.trans_type == 0:  # acyclic synchronous: at a SYNC, when the data changed
                if self._data(m) != book.last_data:
                    self._send(m, book, now, status)
                continue
            book.syncs += 1
            if book.syncs >= m.trans_type:
                book.syncs = 0
                self._send(m, book, now, status)

    def start(self) -> None:
        """Operational: the TPDOs' event timers start now."""
        self._books = {}
        now = self._now()
        for num, m in self.tpdos.items():
            book = _Tpdo()
            if m.enabled and m.trans_type is not None and m.trans_type >= 254 and m.event_timer:
                book.next_due = now + m.event_timer / 1000.0
            book.last_status = self._statusword()
            self._books[num] = book

    def _data(self, m: PdoMap) -> bytes:
        for var in m.map:
            var.set_data(self.node.get_data(var.index, var.subindex))
        return bytes(m.data)

    def _send(self, m: PdoMap, book: _Tpdo, now: float, status: int) -> None:
        book.last_data = self._data(m)
        book.last_status = status
        book.last_sent = now
        m.transmit()

    # ------------------------------------------------------------ reception

    def _on_rpdo(self, m: PdoMap) -> None:
        if not self._operational():
            return
        if len(m.data) < (m.length + 7) // 8:
            self._length_error()
            return
        num = next(n for n, x in self.rpdos.items() if x is m)
        if m.trans_type is not None and m.trans_type <= 240:
            self.pending[num] = bytes(m.data)  # CiA 301: applied at the next SYNC
        else:
            self._apply(m)

    def _apply(self, m: PdoMap) -> None:
        for var in m.map:
            try:
                self.node.set_data(var.index, var.subindex, var.get_data(), check_writable=True)
            except SdoAbortedError as e:
                log.debug("node %s: RPDO value for 0x%04X refused: %s", self.node.id, var.index, e)

    # ------------------------------------------------------------ parameters

    def check_write(self, index: int, sub: int, value: int) -> None:
        """CiA 301's rules for a write of PDO parameters (raising the SDO abort); see the
        module docstring."""
        receive = index < 0x1800
        if index & 0x0200:  # mapping (0x16xx, 0x1Axx) of the PDO at index - 0x200
            if self._valid(index - 0x200):
                raise SdoAbortedError(ABORT_INVALID)
            if sub == 0:
                if value > 8:
                    raise SdoAbortedError(_PDO_LENGTH)
                bits = 0
                for i in range(1, value + 1):
                    bits += self._mappable_bits(od_get(self.node, index, i), receive)
                if bits > 64:
                    raise SdoAbortedError(_PDO_LENGTH)
            else:
                if od_get(self.node, index, 0):
                    raise SdoAbortedError(ABORT_INVALID)
                if value:
                    self._mappable_bits(value, receive)
            return
        if sub == 1:
            valid_now, valid_new = self._valid(index), not value & PDO_INVALID
            if value & (1 << 29) or value & 0x1FFFF800:
                raise SdoAbortedError(ABORT_INVALID)  # 11-bit CAN-IDs only
            if valid_now and valid_new and (value & 0x7FF) != (od_get(self.node, index, 1) & 0x7FF):
                raise SdoAbortedError(ABORT_INVALID)
            if valid_new and not od_get(self.node, index + 0x200, 0):
                raise SdoAbortedError(ABORT_INVALID)  # nothing mapped
        elif sub == 2:
            if 240 < value < 254:
                raise SdoAbortedError(ABORT_INVALID)  # reserved, or RTR-only (not supported)
        elif sub == 3 and self._valid(index):
            raise SdoAbortedError(ABORT_INVALID)  # the inhibit time changes only while invalid

    def _mappable_bits(self, entry: int, receive: bool) -> int:
        index, sub, bits = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
        try:
            var = od_entry(self.node, index, sub)
        except KeyError:
            raise SdoAbortedError(_NO_OBJECT) from None
        usable = var.writable if receive else var.readable
        if not var.pdo_mappable or not usable or bits != len(var):
            raise SdoAbortedError(_NOT_MAPPABLE)
        return bits

    def _valid(self, comm_index: int) -> bool:
        return not od_get(self.node, comm_index, 1) & PDO_INVALID

    def reload(self, powered: bool) -> None:
        """Read the PDO parameters anew (python canopen's maps, from the drive's own
        object dictionary), subscribing the valid RPDOs under their COB-IDs; a
        ``powered`` drive that is operational starts its TPDOs' timers again."""
        self.dirty = False
        for can_id, cb in self._subscribed:
            with contextlib.suppress(KeyError, ValueError):
                self.network.unsubscribe(can_id, cb)
        self._subscribed = []
        for maps in (self.rpdos, self.tpdos):
            for m in maps.values():
                m.read(from_od=False)
                if m.enabled and m.cob_id is not None:
                    self._subscribed.append((m.cob_id, m.on_message))
        # python canopen subscribed the TPDOs' COB-IDs too; a drive does not listen there
        for m in self.tpdos.values():
            if m.enabled and m.cob_id is not None:
                with contextlib.suppress(KeyError, ValueError):
                    self.network.unsubscribe(m.cob_id, m.on_message)
        self._subscribed = [(c, cb) for c, cb in self._subscribed if not self._is_tpdo(cb)]
        self.pending.clear()
        if powered and self.node.nmt.state == NMT_OPERATIONAL:
            self.start()

    def _is_tpdo(self, cb: Callable[..., None]) -> bool:
        return any(cb == m.on_message for m in self.tpdos.values())
