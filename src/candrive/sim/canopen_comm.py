"""A simulated CiA 402 drive's CANopen side (:mod:`candrive.sim.canopen_drive`): what
CiA 301 makes of a device, around python canopen's ``LocalNode``.

:class:`DriveComm` puts the drive between the bus and python canopen's services: an NMT
command, an SDO request or a SYNC reaches the node only while the drive talks (powered,
not hung) and its NMT state allows it; an SDO request for an object the drive's spec
refuses gets that abort; objects the drive computes (statusword, actual values, the
error register) are read from it, and writes are checked as the drive would (the
object's range, the modes it supports, the PDO rules of :class:`DrivePdos`) before
python canopen stores them.  It is also the heartbeat consumer (0x1016: one producer,
candrive's, watched from its first heartbeat, as CiA 301 says).
"""

from __future__ import annotations

import contextlib
import logging
import struct
from typing import TYPE_CHECKING

import canopen
from canopen import SdoAbortedError
from canopen.objectdictionary import ODVariable

from candrive.sim.canopen_pdo import ABORT_INVALID, NMT_OPERATIONAL, DrivePdos, od_entry

if TYPE_CHECKING:
    from candrive.sim.canopen_drive import SimDrive

__all__ = ["EMCY_PDO_LENGTH", "DriveComm"]

log = logging.getLogger(__name__)

EMCY_PDO_LENGTH = 0x8210  # CiA 301: PDO not processed due to length error
_TOO_HIGH = 0x06090031
_TOO_LOW = 0x06090032
_NMT_STOPPED = "STOPPED"
_SUPPORTED_MODES = frozenset({0, 2, 3, 9})  # no mode, vl, pv, csv (0x6502 = 0x106)


class DriveComm:
    """The CANopen side of ``drive`` (see the module docstring), on ``network``."""

    def __init__(self, drive: SimDrive, network: canopen.Network) -> None:
        self.drive = drive
        self.network = network
        spec = drive.spec
        self.node = canopen.LocalNode(spec.node_id, canopen.import_od(str(spec.eds), spec.node_id))
        network.add_node(self.node)
        nid = spec.node_id
        # SDO requests and NMT commands go through the drive first, which answers only
        # when it is powered, not hung and in an NMT state that allows it
        network.unsubscribe(0x600 + nid, self.node.sdo.on_request)
        network.subscribe(0x600 + nid, self._on_sdo)
        network.unsubscribe(0, self.node.nmt.on_command)
        network.subscribe(0, self._on_nmt)
        network.subscribe(0x80, self._on_sync)
        self.node.add_read_callback(self._on_read)
        self.node.add_write_callback(self._on_write)
        self.pdos = DrivePdos(
            self.node,
            network,
            operational=self.operational,
            statusword=lambda: drive.statusword,
            now=lambda: drive.now,
            length_error=lambda: drive.emcy(EMCY_PDO_LENGTH, drive.now),
        )
        self.consumer_node = 0  # the consumer heartbeat's producer (0x1016 sub 1)
        self.consumer_time_s = 0.0
        self.consumer_last: float | None = None  # its last heartbeat; None: not monitoring

    def operational(self) -> bool:
        return self.drive.talks() and self.node.nmt.state == NMT_OPERATIONAL

    # ------------------------------------------------------------ boot

    def restart(self) -> None:
        """The communication part of a boot: consumer off, PDOs read anew, the boot-up
        message, pre-operational (the heartbeat starts with 0x1017's value)."""
        self.set_consumer(0, 0.0)
        self.drive.comm_reset()
        self.pdos.reload(self.drive.powered)
        self.node.nmt.state = "INITIALISING"  # python canopen sends the boot-up message
        self.node.nmt.state = "PRE-OPERATIONAL"  # and starts the heartbeat (0x1017)
        log.info("node %d (%s): boot-up", self.drive.spec.node_id, self.drive.wheel)

    def reset_values(self, indices: range) -> None:
        """The objects in ``indices`` back to their defaults, then the spec's stored
        values (a reset node: all; a reset communication: 0x1000-0x1FFF)."""
        store = self.node.data_store
        for index in [i for i in store if i in indices]:
            del store[index]
        for (index, sub), value in self.drive.spec.stored.items():
            if index in indices:
                entry = od_entry(self.node, index, sub)
                store.setdefault(index, {})[sub] = entry.encode_raw(value)

    # ------------------------------------------------------------ the heartbeat consumer

    def set_consumer(self, producer: int, time_s: float) -> None:
        if self.consumer_node:
            with contextlib.suppress(KeyError, ValueError):
                self.network.unsubscribe(0x700 + self.consumer_node, self._on_master_heartbeat)
        self.consumer_node = producer if time_s > 0 else 0
        self.consumer_time_s = time_s
        self.consumer_last = None  # CiA 301: monitoring starts with the first heartbeat
        if self.consumer_node:
            self.network.subscribe(0x700 + self.consumer_node, self._on_master_heartbeat)

    def consumer_late(self, now: float) -> bool:
        """The producer's heartbeat is late at ``now``: True once (monitoring resumes
        with its next heartbeat)."""
        last = self.consumer_last
        if last is None or now - last <= self.consumer_time_s:
            return False
        self.consumer_last = None
        return True

    def _on_master_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self.drive.talks():
            self.consumer_last = self.drive.now
            self.drive.comm_restored()

    # ------------------------------------------------------------ frames in

    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        drive = self.drive
        if not drive.talks() or len(data) < 2 or data[1] not in (0, drive.spec.node_id):
            return
        was = self.node.nmt.state
        self.node.nmt.on_command(can_id, data, timestamp)
        if data[0] == 0x81:  # reset node
            drive.boot(drive.now)
        elif data[0] == 0x82:  # reset communication
            self.reset_values(range(0x1000, 0x2000))
            self.restart()
        now_state = self.node.nmt.state
        if now_state == NMT_OPERATIONAL and was != NMT_OPERATIONAL:
            self.pdos.start()
        elif now_state != NMT_OPERATIONAL:
            self.pdos.pending.clear()

    def _on_sdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if not self.drive.talks() or self.node.nmt.state == _NMT_STOPPED or len(data) < 4:
            return
        ccs = data[0] & 0xE0
        index, sub = struct.unpack_from("<HB", data, 1)
        if ccs in (0x20, 0x40):  # initiate download / upload
            aborts = self.drive.spec.aborts
            code = aborts.get((index, sub), aborts.get((index, None)))
            if code is not None:
                self.network.send_message(
                    0x580 + self.drive.spec.node_id, struct.pack("<BHBL", 0x80, index, sub, code)
                )
                return
        if data[0] & 0xE3 == 0x22:  # expedited, size not indicated: the object's own size
            data = self._sized(data, index, sub)
        self.node.sdo.on_request(can_id, data, timestamp)
        if self.pdos.dirty:
            self.pdos.reload(self.drive.powered)

    def _sized(self, data: bytearray, index: int, sub: int) -> bytearray:
        try:
            entry = od_entry(self.node, index, sub)
        except KeyError:
            return data  # python canopen answers: no such object
        if not entry.fixed_size or len(entry) > 32:
            return data
        out = bytearray(data)
        out[0] = 0x23 | (4 - len(entry) // 8) << 2
        return out

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if not self.operational():
            return
        self.pdos.apply_pending()
        self.drive.synced()
        self.pdos.sync_tpdos(self.drive.now)

    # ------------------------------------------------------------ the object dictionary

    def _on_read(self, index: int, subindex: int, od: ODVariable) -> int | None:
        d = self.drive
        if index == 0x6041:
            return d.statusword
        if index == 0x6061:
            return d.mode
        if index == 0x6064:
            return d.position_actual
        if index == 0x606C:
            return _clamp(round(d.velocity_actual), 32)
        if index == 0x6043:
            return _clamp(round(d.demand), 16)
        if index == 0x6044:
            return _clamp(round(d.velocity_actual), 16)
        if index == 0x603F:
            return d.error_code
        if index == 0x1001:
            return d.error_register_now()
        return None

    def _on_write(self, index: int, subindex: int, od: ODVariable, data: bytes) -> None:
        """Check a write as the drive would (raising the SDO abort), then act on it;
        python canopen stores the value afterwards."""
        if index == 0x1017 and self.drive.heartbeat_stopped:
            self.node.nmt.stop_heartbeat()  # python canopen's NMT slave restarted it
        if not od.fixed_size:
            return
        value = od.decode_raw(bytes(data))
        assert isinstance(value, int | float)
        if 0x1400 <= index < 0x1C00:
            self.pdos.check_write(index, subindex, int(value))
            self.pdos.dirty = True
        if od.min is not None and value < od.min:
            raise SdoAbortedError(_TOO_LOW)
        if od.max is not None and value > od.max:
            raise SdoAbortedError(_TOO_HIGH)
        if index == 0x6060 and value not in _SUPPORTED_MODES:
            raise SdoAbortedError(ABORT_INVALID)
        if index == 0x1016 and subindex >= 1:
            producer, ms = (int(value) >> 16) & 0xFF, int(value) & 0xFFFF
            if ms and not 1 <= producer <= 127:
                raise SdoAbortedError(ABORT_INVALID)
            self.set_consumer(producer, ms / 1000.0)
        elif index == 0x6040:
            self.drive.command(int(value))


def _clamp(value: int, bits: int) -> int:
    """``value`` clamped to a signed integer of ``bits``."""
    hi = (1 << (bits - 1)) - 1
    return max(-hi - 1, min(hi, value))
