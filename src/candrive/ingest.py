"""The receive front end: frames → classes, odometry updates and input events.

Shared by replay (offline) and the drive core (live), so both count and integrate
exactly alike.  Pure: the caller passes each frame's timestamp in integer microseconds.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from candrive.codec import Codec
from candrive.config import DIFFERENTIAL, Config
from candrive.frames import REJECTED, CanFrame, FrameClass
from candrive.kinematics import Pose
from candrive.odometry import (
    ArticulatedGeometry,
    ArticulatedOdometry,
    DiffGeometry,
    DiffOdometry,
    Outcome,
)

Odometry = DiffOdometry | ArticulatedOdometry


def make_odometry(cfg: Config, codec: Codec, start: Pose = Pose(0.0, 0.0, 0.0)) -> Odometry:
    """The odometry object for a config, with the wrap width and cycle from the DBC."""
    r = cfg.robot
    if r.kind == DIFFERENTIAL:
        return DiffOdometry(
            DiffGeometry(
                r.wheel_separation_m, r.meters_per_count, r.max_wheel_speed_mps, codec.counter_bits
            ),
            cycle_us=codec.feedback_cycle_us,
            feedback_timeout_us=codec.feedback_timeout_us,
            split=codec.split,
            start=start,
        )
    return ArticulatedOdometry(
        ArticulatedGeometry(r.front_length_m, r.rear_length_m, r.joint_rate_correction),
        speed_scale=codec.speed_scale,
        speed_offset=codec.speed_offset,
        feedback_timeout_us=codec.feedback_timeout_us,
        start=start,
    )


@dataclass(slots=True)
class FrameCounts:
    """A counter per frame class, zero counts included."""

    counts: dict[FrameClass, int] = field(default_factory=lambda: dict.fromkeys(FrameClass, 0))

    def add(self, cls: FrameClass, n: int = 1) -> None:
        self.counts[cls] += n

    @property
    def rejected(self) -> int:
        return sum(v for k, v in self.counts.items() if k in REJECTED)

    def as_dict(self) -> dict[str, int]:
        return {k.value: v for k, v in self.counts.items()}

    def __getitem__(self, cls: FrameClass) -> int:
        return self.counts[cls]


class Ingest:
    """Classifies each frame, feeds feedback to the odometry and returns what happened.

    :meth:`feed` returns ``(class, payload)``: for feedback, the odometry
    :class:`~candrive.odometry.Outcome` (``UPDATE`` when a pose update was produced); for
    command inputs, the decoded event(s); otherwise None.
    """

    def __init__(self, cfg: Config, codec: Codec, start: Pose = Pose(0.0, 0.0, 0.0)) -> None:
        self.cfg = cfg
        self.codec = codec
        self.odometry: Odometry = make_odometry(cfg, codec, start)
        self.frames = FrameCounts()
        self._diff = cfg.robot.kind == DIFFERENTIAL
        self._split = codec.split

    def feed(self, frame: CanFrame, t_us: int) -> tuple[FrameClass, Any]:
        cls, payload = self.codec.classify(frame)
        if cls is FrameClass.FEEDBACK:
            odo = self.odometry
            if self._diff:
                assert isinstance(odo, DiffOdometry)
                if self._split:
                    outcome = odo.feed_side(payload[0], t_us, payload[1])
                else:
                    outcome = odo.feed(t_us, payload[0], payload[1])
            else:
                assert isinstance(odo, ArticulatedOdometry)
                outcome = odo.feed(t_us, payload[0], payload[1])
            if outcome is Outcome.GLITCH:
                cls = FrameClass.GLITCH
            elif outcome is Outcome.NON_MONOTONIC:
                cls = FrameClass.NON_MONOTONIC
            payload = outcome
        self.frames.counts[cls] += 1
        return cls, payload
