"""The robot on CiA 402 drives, as nodes on a bus: ``candrive sim`` for
``drive.profile: cia402`` (docs/simulation.md, "CiA 402 drives").

One simulated drive per wheel (:mod:`candrive.sim.canopen_drive`), at the config's node
IDs; their velocity demands turn the wheels of the differential plant
(:class:`candrive.sim.plants.DiffPlant`, with the config's geometry and the
imperfections asked for), whose encoder counts are the drives' position actual.  A
wheel listed in ``drive.reversed`` is a mirrored motor: positive velocity drives it
backwards and its count runs down as the robot drives forward.  A skid-steer robot's
two wheels per side drive that side of the same plant together.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import can

from candrive.config import Config
from candrive.kinematics import Pose
from candrive.shell.bus import open_bus
from candrive.shell.signals import StopFlag
from candrive.sim.canopen_drive import DriveBus, DriveSpec, Scheduled
from candrive.sim.parts import Imperfections
from candrive.sim.plants import DiffPlant, diff_plant_params
from candrive.sim.recording import TruthLog

__all__ = ["Cia402Robot", "Cia402Setup", "PlantWheels", "drive_specs", "setup_of"]

log = logging.getLogger(__name__)

_SIDES = ("left", "right")


@dataclass(frozen=True, slots=True)
class Cia402Setup:
    """The ``drive.*`` keys the simulated drives need (the rest the master writes to
    them at bring-up)."""

    nodes: Mapping[str, int]  # wheel -> node ID
    reversed: frozenset[str] = frozenset()  # wheels whose drive counts forward as negative
    velocity_unit_mps: float | None = None  # m/s of one velocity unit; None: meters_per_count


def setup_of(cfg: Config) -> Cia402Setup | None:
    """The config's drive setup if its drives are CiA 402 (``drive.profile: cia402``),
    else None."""
    drive = cfg.drive
    if drive.profile != "cia402":
        return None
    return Cia402Setup(
        nodes=dict(drive.nodes),
        reversed=frozenset(drive.reversed),
        velocity_unit_mps=drive.velocity_unit_mps,
    )


def _side(wheel: str) -> int:
    hits = [i for i, s in enumerate(_SIDES) if s in wheel]
    if len(hits) != 1:
        raise ValueError(f"wheel {wheel!r} is on neither side (left, right)")
    return hits[0]


class PlantWheels:
    """The drives' demands as the plant's wheel speeds; its counters as the drives'
    position actual.  Each side's speed is the mean of its drives' demands."""

    def __init__(
        self,
        plant: DiffPlant,
        wheels: Sequence[str],
        *,
        velocity_unit_mps: float,
        reversed_wheels: frozenset[str] = frozenset(),
    ) -> None:
        self.plant = plant
        self.unit_mps = velocity_unit_mps
        self._side = {w: _side(w) for w in wheels}
        self._sign = {w: -1.0 if w in reversed_wheels else 1.0 for w in wheels}
        for side in range(2):
            if side not in self._side.values():
                raise ValueError(f"no drive on the {_SIDES[side]} side")

    def advance(self, now: float, demands: Mapping[str, float]) -> None:
        self.plant.advance(now)
        speeds: list[list[float]] = [[], []]
        for w, d in demands.items():
            speeds[self._side[w]].append(self._sign[w] * d * self.unit_mps)
        left, right = (sum(s) / len(s) for s in speeds)
        self.plant.command(now, left, right)

    def velocity(self, wheel: str) -> float:
        side = self._side[wheel]
        v = self.plant.wl if side == 0 else self.plant.wr
        return self._sign[wheel] * v / self.unit_mps

    def position(self, wheel: str) -> float:
        side = self._side[wheel]
        counts = self.plant.counts_l if side == 0 else self.plant.counts_r
        return self._sign[wheel] * counts


def drive_specs(
    cfg: Config,
    setup: Cia402Setup,
    imp: Imperfections,
    conditions: Mapping[str, Mapping[str, Any]] | None = None,
) -> list[DriveSpec]:
    """One drive per wheel at its node, commissioned for this robot: its profile ramps
    (0x6083, 0x6084) at the imperfections' wheel acceleration and its quick stop
    (0x6085) at twice that, its velocity window and threshold (0x606D, 0x606F) at 1 cm/s
    and 2 mm/s, in the drive's velocity unit, and quick stop option 6 (stop on 0x6085,
    stay in Quick stop active).  ``conditions`` are per-wheel
    :class:`~candrive.sim.canopen_drive.DriveSpec` fields (silent, start_fault, ...).
    Raises ValueError for wheels or nodes the drives cannot be."""
    nodes = list(setup.nodes.values())
    if len(set(nodes)) != len(nodes) or not all(1 <= n <= 127 for n in nodes):
        raise ValueError(f"each wheel needs its own node ID 1-127, got {setup.nodes}")
    for wheel in setup.nodes:
        _side(wheel)
    unit = setup.velocity_unit_mps or cfg.robot.meters_per_count
    stored: dict[tuple[int, int], int] = {
        (0x605A, 0): 6,  # a quick stop stays in Quick stop active, enabled at standstill
        (0x606D, 0): _u16(0.01 / unit),
        (0x606F, 0): _u16(0.002 / unit),
    }
    if math.isfinite(imp.max_accel_mps2):
        accel = max(1, min(0xFFFFFFFF, round(imp.max_accel_mps2 / unit)))
        stored[(0x6083, 0)] = stored[(0x6084, 0)] = accel
        stored[(0x6085, 0)] = min(0xFFFFFFFF, 2 * accel)
    specs = []
    for wheel, node in setup.nodes.items():
        spec = DriveSpec(wheel, node, stored=stored, counter_start=imp.counter_start)
        specs.append(replace(spec, **dict((conditions or {}).get(wheel, {}))))
    return specs


def _u16(v: float) -> int:
    return max(1, min(0xFFFF, round(v)))


@dataclass
class Cia402Robot:
    """The robot's drives on a bus (interface and channel) and the plant they turn."""

    cfg: Config
    setup: Cia402Setup
    imp: Imperfections
    interface: str
    channel: str
    schedule: Sequence[Scheduled] = ()
    conditions: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    start: Pose = Pose(0.0, 0.0, 0.0)
    truth_log: Path | None = None
    path: list[tuple[float, float, float]] = field(default_factory=list)  # true poses
    drives: DriveBus | None = None

    def __post_init__(self) -> None:
        unit = self.setup.velocity_unit_mps or self.cfg.robot.meters_per_count
        imp = self.imp
        params = diff_plant_params(
            self.cfg.robot,
            meters_per_count_left=self.cfg.robot.meters_per_count_left,
            meters_per_count_right=self.cfg.robot.meters_per_count_right,
            tau_s=imp.tau_s,  # the drives' own ramps limit the acceleration
            radius_error_left=imp.radius_error_left,
            radius_error_right=imp.radius_error_right,
            wheelbase_error=imp.wheelbase_error,
            slip_std=imp.slip_std,
            step_s=imp.step_s,
            seed=imp.seed,
        )
        self.plant = DiffPlant(params, pose=self.start)
        self.wheels = PlantWheels(
            self.plant,
            list(self.setup.nodes),
            velocity_unit_mps=unit,
            reversed_wheels=self.setup.reversed,
        )
        self.specs = drive_specs(self.cfg, self.setup, imp, self.conditions)

    @property
    def sent_by_id(self) -> Mapping[int, int]:
        return {} if self.drives is None else self.drives.sent_by_id

    async def run_async(self, stop: asyncio.Event) -> None:
        """:meth:`run` in a thread of its own until ``stop`` is set (an asyncio caller:
        the demo)."""
        done = threading.Event()
        task = asyncio.create_task(asyncio.to_thread(self.run, done))
        try:
            await stop.wait()
        finally:
            done.set()
            await task

    def run(self, stop: StopFlag | threading.Event) -> None:
        """Run until ``stop`` is set.  Like real drives, the nodes outlive their bus: if
        the interface goes down they re-open it every 0.1 s (the drives' consumer
        heartbeat stops the wheels meanwhile)."""
        self.drives = DriveBus(
            open_bus(self.interface, self.channel),
            self.specs,
            wheels=self.wheels,
            schedule=self.schedule,
        )
        self.plant.t = time.monotonic()  # the plant's clock is the drives'
        truth = TruthLog(self.truth_log)
        self.path = truth.path
        try:
            self.drives.start()
            while not stop.is_set():
                self._round(self.drives, stop)
                truth.sample(time.monotonic(), self.plant.pose)
        finally:
            truth.close()
            self.drives.close()
            if self.drives.bus is not None:
                with contextlib.suppress(Exception):
                    self.drives.bus.shutdown()

    def _round(self, drives: DriveBus, stop: StopFlag | threading.Event) -> None:
        where = f"{self.interface}/{self.channel}"
        if drives.bus is None:
            try:
                drives.replace_bus(open_bus(self.interface, self.channel))
            except (can.CanError, OSError, ValueError):
                stop.wait(0.1)
                drives.advance_only()
                return
            log.info("bus %s back", where)
        try:
            drives.poll(0.02)
        except (can.CanError, OSError, ValueError) as e:
            log.warning("bus %s lost: %s; re-opening", where, e)
            drives.drop_bus()
