"""What the simulators ask of a robot kind: its simulation part (:class:`SimPart`).

A kind's part lives in :mod:`candrive.sim.kinds` under the kind's name and plays the
kind's machine: it builds the plant from the config and the imperfections asked for,
turns the plant's reported values into the kind's feedback frames, and gives decoded
command frames to the plant.  The node on a bus (:mod:`candrive.sim.node`), the lockstep
harness and the demo use only this interface.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

from candrive.codec.peer import Peer
from candrive.codec.rolemap import RoleMap
from candrive.config import Config
from candrive.frames import OutFrame
from candrive.kinematics import Pose

if TYPE_CHECKING:
    from candrive.sim.plants import FeedbackSchedule

__all__ = ["Imperfections", "Plant", "SimPart", "sim_part"]


@dataclass(frozen=True, slots=True)
class Imperfections:
    """What a simulated machine does differently from its nominal model (``candrive sim``
    options, the demo's plant).  Each kind uses the fields that apply to it."""

    latency_s: float = 0.0  # command → actuators
    tau_s: float = 0.0  # first-order response of the wheels (or the speed)
    max_accel_mps2: float = float("inf")
    tau_joint_s: float = 0.1  # articulated: the joint actuator
    radius_error_left: float = 0.0  # true travel = nominal × (1 + error)
    radius_error_right: float = 0.0
    wheelbase_error: float = 0.0
    slip_std: float = 0.0
    counter_start: int = 0
    drop_prob: float = 0.0
    jitter_s: float = 0.0
    step_s: float = 0.001
    seed: int = 0


class Plant(Protocol):
    """A truth model in simulated time (:mod:`candrive.sim.plants`)."""

    pose: Pose
    path_length_m: float

    @property
    def next_feedback_t(self) -> float: ...

    @property
    def schedules(self) -> tuple[FeedbackSchedule, ...]:
        """Its feedback schedules, one per feedback message cycle."""
        ...

    def advance(self, until_t: float) -> None: ...

    def feedback_due(self) -> tuple[float, Any] | None:
        """If feedback is due now: (its reported timestamp, the values it reports)."""
        ...


class SimPart(Protocol):
    """One kind's machine in simulation."""

    demo_imperfections: Imperfections

    def plant_params(self, cfg: Config, roles: RoleMap, imp: Imperfections) -> Any:
        """The plant's parameters: the config's nominal geometry and the DBC's feedback
        cycle and counters, with these imperfections."""
        ...

    def plant(self, params: Any, start: Pose) -> Plant: ...

    def frames(self, peer: Peer, values: Any) -> list[OutFrame]:
        """The feedback frames the plant's reported values make."""
        ...

    def command(self, plant: Plant, t: float, command: Mapping[str, float | None]) -> bool:
        """Give a decoded command frame to the plant; False if it is not a command the
        plant can take (a role missing)."""
        ...

    def sample(
        self,
        t: float,
        command: Mapping[str, float | None],
        state: int,
        body_speeds: tuple[float, float],
    ) -> Any:
        """A record of one command as the machine decoded it (lockstep tests)."""
        ...


def sim_part(kind: str) -> SimPart:
    """The simulation part of the kind named ``kind`` (``candrive.sim.kinds.<kind>``)."""
    module = importlib.import_module(f"candrive.sim.kinds.{kind}")
    part: SimPart = module.PART
    return part
