"""The interface every robot kind implements (see :mod:`candrive.kinds`)."""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, TypeVar

import numpy as np
import numpy.typing as npt

from candrive.config import Config
from candrive.frames import FrameClass
from candrive.kinematics import Pose
from candrive.odometry import BatchResult, Outcome

if TYPE_CHECKING:
    from candrive.codec.codec import Codec
    from candrive.codec.layout import FastDecoder, RawValue
    from candrive.codec.rolemap import Role, RoleMap

Decoded = tuple[FrameClass, Any]
Handler = Callable[[bytes | bytearray], Decoded]
Raws = dict[str, "RawValue"]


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


P = TypeVar("P")


def params_from_config(cls: type[P], cfg: Config) -> P:
    """A parameter dataclass filled from the config: each field from the ``control``
    or ``robot`` key of the same name, where there is one (the config dataclasses are
    where those defaults live); the other fields keep their own defaults."""
    values: dict[str, Any] = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        for section in (cfg.control, cfg.robot):
            if f.name in section.__dataclass_fields__:
                values[f.name] = getattr(section, f.name)
                break
    return cls(**values)


class RobotKind(ABC):
    """One robot kind, bound to a config's role map."""

    name: ClassVar[str]
    feedback_roles: ClassVar[tuple[str, ...]]
    command_roles: ClassVar[tuple[str, ...]]
    default_signals: ClassVar[Mapping[str, str]]
    # control defaults that differ from the config dataclass's (the kind's shipped values)
    control_defaults: ClassVar[Mapping[str, Any]] = {}
    # roles whose values are integer counts (no scale allowed)
    counter_roles: ClassVar[tuple[str, ...]] = ()
    # ``candrive demo``: the tour of goals (x m, y m, θ rad) and the plant's imperfections
    demo_tour: ClassVar[tuple[tuple[float, float, float], ...]] = ()
    demo_imperfections: ClassVar[Imperfections] = Imperfections()
    # ``candrive calibrate``: the config keys a fit adjusts (robot.*), and whether the
    # UMBmark square test applies (it calibrates wheels and their separation)
    calibration_keys: ClassVar[tuple[str, ...]] = ()
    umbmark: ClassVar[bool] = False
    # ``candrive monitor``: rows of (title, cells of (label, role, format, unit))
    monitor_rows: ClassVar[tuple[tuple[str, tuple[tuple[str, str, str, str], ...]], ...]] = ()
    # the command's raw value that means "hold the joint" (articulated), if any
    hold_raw: int | None = None

    def __init__(self, cfg: Config, roles: RoleMap) -> None:
        self.cfg = cfg
        self.roles = roles
        self.notes: tuple[str, ...] = ()
        self.decoders: dict[int, FastDecoder] = {}  # per feedback frame ID

    @classmethod
    def role_names(cls) -> tuple[str, ...]:
        from candrive.protocol import INPUT_ROLES, OUTPUT_ROLES

        return cls.feedback_roles + cls.command_roles + INPUT_ROLES + OUTPUT_ROLES

    @classmethod
    @abstractmethod
    def check_roles(cls, roles: Mapping[str, Role], cfg: Config) -> list[str]:
        """The kind's own rules on its roles; raises ConfigError, returns notes."""

    # ---------------------------------------------------------------- feedback
    @property
    def per_message_feedback(self) -> bool:
        """The feedback roles are in more than one message."""
        return len(self.feedback_messages) > 1

    @property
    def feedback_messages(self) -> tuple[tuple[int, bool], ...]:
        """The feedback messages' (frame ID, extended), in the order of
        :attr:`feedback_roles`."""
        keys: list[tuple[int, bool]] = []
        for n in self.feedback_roles:
            m = self.roles[n].message
            if (m.frame_id, m.is_extended_frame) not in keys:
                keys.append((m.frame_id, m.is_extended_frame))
        return tuple(keys)

    def feedback_message(self, p0: Any, p1: Any) -> Any:
        """Which of :attr:`feedback_messages` decoded payloads came from (an index, or
        an int64 array of them for arrays of payloads)."""
        return np.zeros_like(p0, np.int64)

    def feedback_layout(self) -> str:
        """How the feedback arrives, for ``candrive check``."""
        if self.per_message_feedback:
            return "one message per signal, paired as docs/protocol.md says"
        return "one message"

    @abstractmethod
    def feedback_handlers(self) -> dict[tuple[int, bool], tuple[int, Handler]]:
        """Per feedback message (frame ID, extended): its length and its decoder."""

    @abstractmethod
    def feedback_batch(
        self, ident: npt.NDArray[np.int64], data8: npt.NDArray[np.uint8]
    ) -> tuple[Any, Any, npt.NDArray[np.bool_]]:
        """The decoders over arrays: the payloads' two fields, and which rows are out
        of range (those get no payload from the per-frame decoder).  ``ident``: the DBC
        frame ID of the message each row matched (a J1939 frame's own ID may differ)."""

    @abstractmethod
    def check_lines(self) -> list[str]:
        """What ``candrive check`` says of this kind's feedback and zero command."""

    def decoders_used(self) -> list[str]:
        """How each feedback message is decoded (``candrive check``)."""
        return [d.kind for d in self.decoders.values()]

    @abstractmethod
    def make_odometry(self, cfg: Config, start: Pose) -> Any:
        """The odometry for this kind."""

    @abstractmethod
    def feed(self, odometry: Any, t_us: int, payload: Any) -> Outcome:
        """One decoded feedback frame into the odometry."""

    @abstractmethod
    def feed_arrays(self, odometry: Any, t_us: Any, p0: Any, p1: Any) -> BatchResult:
        """Decoded feedback frames (arrays, in order) into the odometry's batch path."""

    # ---------------------------------------------------------------- control
    @abstractmethod
    def make_controller(self, cfg: Config) -> Any:
        """The go-to-pose controller (a Supervisor)."""

    @abstractmethod
    def command(
        self, codec: Codec, controller: Any, odometry: Any, now: float, pose: Pose, dt_s: float
    ) -> tuple[Raws | None, bool]:
        """One control step: the command roles' raw values (None: send none) and
        whether a value was clamped."""

    @abstractmethod
    def zero(self, codec: Codec, odometry: Any) -> Raws | None:
        """The zero command's raw values (None: none can be formed yet)."""

    def before_feedback(self, codec: Codec, odometry: Any) -> Raws | None:
        """What is commanded before the first feedback frame: zero by default."""
        return self.zero(codec, odometry)

    @abstractmethod
    def calibration_values(self, cfg: Config) -> dict[str, float]:
        """The current values of :attr:`calibration_keys`, in the config's units."""

    def cumulative_counts(self, odometry: Any) -> tuple[int, int] | None:
        """The integer counts integrated since the start, for kinds that count."""
        return None

    def joint_angle(self, odometry: Any) -> float | None:
        """The last measured joint angle (rad), for kinds that have a joint."""
        return None

    @abstractmethod
    def speeds(self, controller: Any) -> tuple[float, float]:
        """The controller's current body speeds (m/s, rad/s)."""

    # ---------------------------------------------------------------- simulation
    @abstractmethod
    def plant_params(self, cfg: Config, imp: Imperfections) -> Any:
        """The plant simulator's parameters: the config's nominal geometry and the DBC's
        feedback cycle and counters, with these imperfections."""

    @abstractmethod
    def plant(self, params: Any, start: Pose) -> Any:
        """The plant simulator for this kind."""

    @abstractmethod
    def plant_frames(self, peer: Any, values: Any) -> list[Any]:
        """The feedback frames a plant's reported values make."""

    @abstractmethod
    def plant_command(self, plant: Any, t: float, command: Mapping[str, float | None]) -> bool:
        """Give a decoded command frame to the plant; False if it lacks a role."""

    @abstractmethod
    def command_sample(
        self,
        t: float,
        command: Mapping[str, float | None],
        state: int,
        body_speeds: tuple[float, float],
    ) -> Any:
        """A record of one command as the machine decoded it (lockstep tests)."""
