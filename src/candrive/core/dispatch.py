"""Frames in, each to its machine: the drive core's receive path.

Runs of feedback go to the ingest (:mod:`candrive.core.ingest`; its batch path from
:data:`~candrive.core.ingest.BATCH_MIN` frames), the drives' statuswords among them to
the device supervision first, and the feedback watch learns which messages were heard
(a glitch among them holds GLITCH).  Every other frame is counted and routed: an error
frame to the link facts, the operator's inputs to :class:`~candrive.core.operator.
OperatorInputs`, a device's frame to the J1939 node (29-bit) or the device supervision
(11-bit); a frame on one of our own output IDs is warned about (a second candrive?).
Arrays of :data:`VECTOR_MIN` or more frames are classified and decoded as arrays; the
result is the same as frame by frame (``tests/test_core.py``).  The codec is read anew
after a device's frame: a J1939 node's move readdresses it.  Pure.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from candrive.codec.classify import CODE
from candrive.codec.codec import Codec
from candrive.control.supervisor import Warn
from candrive.core.devices import DeviceSupervisor
from candrive.core.facts import LinkFacts
from candrive.core.hold import WarningHold
from candrive.core.ingest import Fed, Ingest, interleave
from candrive.core.j1939 import J1939Node
from candrive.core.operator import OperatorInputs
from candrive.core.watch import FeedbackWatch
from candrive.frames import CanFrame, FeedbackSample, FrameArrays, FrameClass
from candrive.kinematics import Pose
from candrive.throttle import LogThrottle

__all__ = ["VECTOR_MIN", "FrameDispatch", "Received"]

VECTOR_MIN = 64  # frames read together that are classified and decoded as arrays
_FEEDBACK = CODE[FrameClass.FEEDBACK]

Received = tuple[CanFrame, int, float]  # (frame, t_us, rx_s)


@dataclass(slots=True)
class FrameDispatch:
    """See the module docstring.  ``codec``: the core's codec now; ``j1939_facts``: the
    core's handling of what its J1939 node did (at once, after the node's frame)."""

    codec: Callable[[], Codec]
    ingest: Ingest
    watch: FeedbackWatch
    hold: WarningHold
    link: LinkFacts
    operator: OperatorInputs
    devices: DeviceSupervisor | None
    j1939: J1939Node | None
    j1939_facts: Callable[[J1939Node, float], None]
    throttle: LogThrottle
    pose: Callable[[], Pose]

    def receive(self, frames: FrameArrays | Sequence[Received]) -> None:
        """Frames received, in order."""
        if isinstance(frames, FrameArrays):
            if len(frames) >= VECTOR_MIN:
                self._arrays(frames)
                return
            frames = [
                (frames.frame(i), int(frames.t_us[i]), float(frames.rx_s[i]))
                for i in range(len(frames))
            ]
        classify = self.codec().classify
        t_run: list[int] = []
        s_run: list[FeedbackSample] = []
        rx_run: list[float] = []
        for frame, t_us, rx_s in frames:
            cls, payload = classify(frame)
            if cls is FrameClass.FEEDBACK:
                t_run.append(t_us)
                s_run.append(payload)
                rx_run.append(rx_s)
                continue
            if s_run:
                self._run(t_run, s_run, rx_run)
                t_run, s_run, rx_run = [], [], []
            self._other(frame, cls, payload, rx_s)
            if cls is FrameClass.DEVICE:
                classify = self.codec().classify  # a J1939 node's move readdresses it
        if s_run:
            self._run(t_run, s_run, rx_run)

    def _run(self, t_us: list[int], samples: list[FeedbackSample], rx_s: list[float]) -> None:
        """A run of decoded feedback frames: the drives' statuswords (devices), then the
        odometry."""
        if self.devices is not None:
            self.devices.statuswords([s.message for s in samples], [s.b for s in samples], rx_s)
        self._heard(rx_s, self.ingest.samples(t_us, samples))

    def _arrays(self, fa: FrameArrays) -> None:
        codec = self.codec()
        codes, fb_rows, rows = codec.classify_arrays(
            fa.ident, fa.eff, fa.rtr, fa.err, fa.fd, fa.n, fa.payload(codec.payload_width)
        )
        others = np.flatnonzero(codes != _FEEDBACK)
        for lo, hi, k in interleave(fb_rows, others):
            if hi > lo:
                at = fb_rows[lo:hi]
                run = rows.take(slice(lo, hi))
                if self.devices is not None:
                    self.devices.statuswords(
                        run.message.tolist(), run.b.tolist(), fa.rx_s[at].tolist()
                    )
                self._heard(fa.rx_s[at], self.ingest.feedback(fa.t_us[at], run))
            if k >= 0:
                j = int(others[k])
                frame = fa.frame(j)
                cls, payload = self.codec().classify(frame)  # rare: inputs, errors, rejects
                self._other(frame, cls, payload, float(fa.rx_s[j]))

    def _heard(self, rx_s: Any, fed: Fed) -> None:
        """A run of feedback was fed: the watch learns which messages were heard, and a
        glitch among them sets GLITCH."""
        self.watch.heard(rx_s, fed.accepted, fed.message)
        if fed.glitches:
            self.hold.warn(Warn.GLITCH, float(rx_s[fed.glitch_at]))

    def _other(self, frame: CanFrame, cls: FrameClass, payload: Any, rx_s: float) -> None:
        """A frame that is not accepted feedback: counted; errors and inputs acted on."""
        self.ingest.count(cls)
        if cls is FrameClass.ERROR_FRAME:
            self.link.error_frame(frame, rx_s, self.pose())
        elif cls is FrameClass.OWN_OUTPUT:
            # we never receive our own frames: another node sends on our IDs (a second
            # candrive on this bus would drive the same wheels)
            self.throttle.at(
                rx_s,
                "own_output",
                logging.WARNING,
                "another node sends %s (0x%X), one of our messages: is a second candrive "
                "on this bus?",
                self.codec().output_name(frame.arbitration_id, frame.is_extended_id),
                frame.arbitration_id,
            )
        elif cls is FrameClass.COMMAND_INPUT:
            for ev in payload:
                self.operator.take(ev, rx_s)
        elif cls is FrameClass.DEVICE:
            j = self.j1939
            if frame.is_extended_id and j is not None:
                j.frame(frame.arbitration_id, bytes(frame.data), rx_s)
                # at once: a CLEAR_FAULT right behind a DM1 that shows the lamp off
                self.j1939_facts(j, rx_s)
            elif self.devices is not None:
                self.devices.frame(frame.arbitration_id, bytes(frame.data), rx_s)
