"""``candrive replay``: CAN logs → trajectory, through the daemon's codec and odometry.

Two paths, one answer:

* the reference path reads any format (:mod:`candrive.logs.readers`) and feeds every
  frame through :class:`~candrive.core.ingest.Ingest`, exactly as the daemon does;
* the fast path, for candump ``-L`` text, works in blocks of whole lines so memory
  stays flat: parse in parts (:func:`candrive.logs.candump.parse_chunk_parts`) → classify
  and decode each part (:class:`ArrayClassifier`: the codec's one order of the frame
  classes) → interleave feedback and events in line order
  (:func:`~candrive.core.ingest.interleave`) → ingest (the odometry's batch path).
  Command inputs (SET_POSE, RESET_POSE, goals) and lines the bulk parser does not take
  go through the same per-frame code at their place in the stream, so the state never
  diverges; lines the per-line parser had to read are counted as ``fallback_frames``.

The CSV rows, class counts and JSON summary are described in ``docs/replay.md``.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Iterator
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from candrive.codec.classify import CLASSES, CODE
from candrive.codec.codec import Codec
from candrive.config import Config
from candrive.core.ingest import FrameCounts, Ingest, interleave, pose_input
from candrive.core.j1939 import J1939Node
from candrive.devices.events import MAX_EVENTS, EventLog
from candrive.errors import DataError
from candrive.frames import (
    CAN_EFF_MASK,
    CAN_ERR_FLAG,
    FeedbackRows,
    FeedbackSample,
    FrameClass,
    RawFrame,
)
from candrive.kinematics import Pose
from candrive.logs.candump import (
    PLAIN_CANDUMP_B,
    PLAIN_CANDUMP_REASON,
    ChunkParts,
    ParsedChunk,
    channel_key,
    parse_candump_line,
    parse_chunk_parts,
    read_chunks,
)
from candrive.logs.plotting import heading_arrows, pyplot, save_xy
from candrive.logs.readers import (
    CompressedDataError,
    check_exists,
    iter_messages,
    log_format,
    malformed_candump,
    open_binary,
    overlong_reason,
)
from candrive.odometry import BatchResult, Outcome
from candrive.robot import Robot, load_robot

__all__ = [
    "CHUNK_BYTES",
    "MALFORMED_EXAMPLES",
    "PLOT_POINTS",
    "ArrayClassifier",
    "Classified",
    "IntervalStats",
    "ReplayOptions",
    "ReplayResult",
    "Replayer",
    "RowSink",
    "SeenIds",
    "csv_rows",
    "iter_rows_csv",
    "keep_freed_memory",
    "plot_trajectory",
    "replay",
]

if TYPE_CHECKING:
    from candrive.shell.outfile import Target


@cache
def _load_orjson() -> Any:
    """orjson if installed (``candrive[fast-csv]``): it writes the CSV 5× faster."""
    try:
        import orjson
    except ImportError:  # pragma: no cover (depends on the installation)
        return None
    return orjson


CHUNK_BYTES = 1 << 20  # measured: arrays of ~20 000 lines stay in cache (bench/bench_replay.py)


@cache
def keep_freed_memory() -> bool:
    """Tell glibc's malloc to keep freed blocks up to 32 MiB in the heap, not in fresh
    mappings each time: the fast path's temporaries are a few hundred kB each, and
    mapping and faulting them in anew cost 15 % of its time (bench/bench_replay.py).
    Peak memory is unchanged, as the blocks are reused.  A no-op where malloc is not
    glibc's; once per process."""
    import ctypes  # numpy has imported it already

    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError, TypeError):  # no C library by that call, or no mallopt
        return False
    m_trim_threshold, m_mmap_threshold = -1, -3
    return bool(mallopt(m_mmap_threshold, 32 << 20)) and bool(mallopt(m_trim_threshold, 64 << 20))


PLOT_POINTS = 20_000
MALFORMED_EXAMPLES = 5  # malformed lines kept for the summary; the rest are only counted


class IntervalStats:
    """Exact linear-interpolation percentiles of integer-µs intervals, in O(distinct) memory.

    ``numpy.percentile``'s default method on the expanded data, computed from counts.
    """

    def __init__(self) -> None:
        self._counts: dict[int, int] = {}
        self.n = 0

    def add(self, intervals_us: npt.NDArray[np.int64]) -> None:
        if intervals_us.shape[0] == 0:
            return
        lo = int(intervals_us.min())
        span = int(intervals_us.max()) - lo
        if span < 1 << 16:
            cnt_all = np.bincount(intervals_us - lo)
            vals = np.flatnonzero(cnt_all)
            cnt = cnt_all[vals]
            vals = vals + lo
        else:
            vals, cnt = np.unique(intervals_us, return_counts=True)
        c = self._counts
        for v, k in zip(vals.tolist(), cnt.tolist(), strict=True):
            c[v] = c.get(v, 0) + k
        self.n += int(intervals_us.shape[0])

    def percentile_s(self, q: float) -> float | None:
        if self.n == 0:
            return None
        keys = sorted(self._counts)
        cum = np.cumsum([self._counts[k] for k in keys])
        h = (self.n - 1) * q / 100.0
        lo = math.floor(h)
        hi = min(lo + 1, self.n - 1)

        def at(i: int) -> float:
            return float(keys[int(np.searchsorted(cum, i, side="right"))]) * 1e-6

        vlo, vhi = at(lo), at(hi)
        return vlo + (h - lo) * (vhi - vlo)


@dataclass
class SeenIds:
    """How often each ID nobody expects was seen (for the hint when a replay finds no
    feedback: the wrong config, or the wrong log).  Bounded: at most :data:`MAX` IDs are
    told apart, whatever the log holds."""

    MAX = 256

    def __init__(self) -> None:
        self.counts: dict[tuple[int, bool], int] = {}

    def add(self, ident: int, extended: bool, n: int = 1) -> None:
        key = (ident, extended)
        if key in self.counts or len(self.counts) < self.MAX:
            self.counts[key] = self.counts.get(key, 0) + n

    def most(self, k: int = 5) -> list[tuple[int, bool, int]]:
        top = sorted(self.counts.items(), key=lambda kv: (-kv[1], kv[0]))[:k]
        return [(i, e, n) for (i, e), n in top]


# candump's default output ("  can0  100   [8]  01 02 …"): a log recorded without -L


# what str.strip() takes from a line of ASCII (a line of only these is blank)
_BLANK = b" \t\n\r\x0b\x0c\x1c\x1d\x1e\x1f"
# the classes of decoded feedback frames (the odometry's verdicts on them)
_FED = frozenset({FrameClass.FEEDBACK, FrameClass.GLITCH, FrameClass.NON_MONOTONIC})


@dataclass
class ReplayResult:
    final_pose: Pose
    distance_m: float
    updates: int
    first_t_us: int | None
    last_t_us: int | None
    frames: dict[str, int]
    gaps: int
    intervals: IntervalStats
    fast_path: bool
    fallback_frames: int
    malformed: list[tuple[str, int, str]] = field(default_factory=list)  # the first few
    hints: list[str] = field(default_factory=list)  # why a replay found nothing, if it did
    device_events: list[dict[str, Any]] | None = None  # drives that are devices: their story
    device_events_more: int = 0  # beyond the first MAX_EVENTS, only counted

    @property
    def duration_s(self) -> float:
        if self.first_t_us is None or self.last_t_us is None:
            return 0.0
        return (self.last_t_us - self.first_t_us) * 1e-6

    def as_json(self) -> dict[str, Any]:
        d = self.duration_s
        return {
            "final_pose": {
                "x": self.final_pose.x,
                "y": self.final_pose.y,
                "theta": self.final_pose.theta,
            },
            "distance_m": self.distance_m,
            "duration_s": d,
            "updates": self.updates,
            "frames": self.frames,
            "gaps": self.gaps,
            "feedback_rate_hz": self.updates / d if d > 0 else 0.0,
            "interval_p50_s": self.intervals.percentile_s(50),
            "interval_p99_s": self.intervals.percentile_s(99),
            "fast_path": self.fast_path,
            "fallback_frames": self.fallback_frames,
            **(
                {}
                if self.device_events is None
                else {
                    "device_events": self.device_events,
                    "device_events_more": self.device_events_more,
                }
            ),
        }


class RowSink:
    """Receives odometry updates in order: CSV rows, interval statistics, plot samples."""

    def __init__(self, csv: IO[str] | None, plot: bool = True) -> None:
        self.csv = csv
        self.want_plot = plot
        if csv is not None:
            csv.write("timestamp,x,y,theta\n")
        self.intervals = IntervalStats()
        self.first_t: int | None = None
        self.last_t: int | None = None
        self.count = 0
        self.plot_stride = 1
        self.plot: list[tuple[float, float, float]] = []
        self._pending: list[tuple[int, float, float, float]] = []

    def row(self, t_us: int, pose: Pose) -> None:
        self._pending.append((t_us, pose.x, pose.y, pose.theta))
        if len(self._pending) >= 4096:
            self.flush()

    def flush(self) -> None:
        if not self._pending:
            return
        p = self._pending
        self._pending = []
        t = np.fromiter((r[0] for r in p), np.int64, len(p))
        self.rows(
            t, np.array([r[1] for r in p]), np.array([r[2] for r in p]), np.array([r[3] for r in p])
        )

    def batch(self, res: BatchResult) -> None:
        """The updates of a batch (their headings are only read when written or plotted)."""
        wanted = self.csv is not None or self.want_plot
        self.rows(res.t_us, res.x, res.y, res.theta if wanted else None)

    def rows(
        self,
        t_us: npt.NDArray[np.int64],
        x: npt.NDArray[np.float64],
        y: npt.NDArray[np.float64],
        theta: npt.NDArray[np.float64] | None,
    ) -> None:
        """Updates in order; ``theta`` may be None when there is no CSV and no plot."""
        n = t_us.shape[0]
        if n == 0:
            return
        if self._pending:
            self.flush()
        if self.last_t is not None:
            self.intervals.add(np.diff(t_us, prepend=np.int64(self.last_t)))
        else:
            self.intervals.add(np.diff(t_us))
            self.first_t = int(t_us[0])
        self.last_t = int(t_us[-1])
        if not (self.csv is not None or self.want_plot):
            self.count += n
            return
        assert theta is not None
        if self.csv is not None:
            self.csv.write(csv_rows(t_us / 1e6, x, y, theta))
        if not self.want_plot:
            self.count += n
            return
        # plot samples: every stride-th row, the stride doubling to bound memory
        start = (-self.count) % self.plot_stride
        sel = slice(start, None, self.plot_stride)
        self.plot.extend(zip(x[sel].tolist(), y[sel].tolist(), theta[sel].tolist(), strict=True))
        self.count += n
        while len(self.plot) > 2 * PLOT_POINTS:
            self.plot = self.plot[::2]
            self.plot_stride *= 2


def _repr_rows(*cols: npt.NDArray[np.float64]) -> str:
    return "".join(
        ",".join(map(repr, row)) + "\n" for row in zip(*(c.tolist() for c in cols), strict=True)
    )


def csv_rows(*cols: npt.NDArray[np.float64]) -> str:
    """CSV lines of the columns' values, each exactly as ``repr()`` writes it.

    With orjson installed (``candrive[fast-csv]``), values in [1e-4, 1e16) and zeros
    are written by orjson, whose shortest round-trip text equals ``repr()`` there (a
    test holds them together); runs of rows with any other value use ``repr()``.
    """
    n = cols[0].shape[0]
    orjson = _load_orjson()
    if orjson is None or n == 0:
        return _repr_rows(*cols)
    a = np.empty((n, len(cols)))
    for i, c in enumerate(cols):
        a[:, i] = c
    mag = np.abs(a)
    odd = np.flatnonzero((~((mag >= 1e-4) & (mag < 1e16)) & (a != 0)).any(axis=1))
    parts: list[str] = []
    prev = 0
    for i in [*odd.tolist(), n]:
        for lo in range(prev, i, _ORJSON_ROWS):
            parts.append(_orjson_rows(orjson, a[lo : min(i, lo + _ORJSON_ROWS)]))
        if i < n:
            parts.append(_repr_rows(*(a[i : i + 1, j] for j in range(len(cols)))))
        prev = i + 1
    return "".join(parts)


_ORJSON_ROWS = 8192  # rows serialized at once: the text stays in cache


def _orjson_rows(orjson: Any, a: npt.NDArray[np.float64]) -> str:
    """CSV lines of the rows of ``a`` by orjson: the values as one flat JSON array
    (``[v,v,…]``; a flat array serializes at twice the speed of a 2-D one), then every
    row's last comma made a newline in place."""
    text = bytearray(orjson.dumps(a.reshape(-1), option=orjson.OPT_SERIALIZE_NUMPY))
    b = np.frombuffer(text, np.uint8)
    ncols = a.shape[1]
    b[np.flatnonzero(b == 44)[ncols - 1 :: ncols]] = 10  # "," → "\n"; JSON numbers hold none
    b[-1] = 10  # the closing "]"
    return text[1:].decode("ascii")


@dataclass
class ReplayOptions:
    strict: bool = False
    log_channel: str | None = None
    start: Pose = Pose(0.0, 0.0, 0.0)
    odometry_only: bool = False
    fast: bool = True
    progress: bool = False


@dataclass(slots=True)
class Classified:
    """The classify step's answer for a block of parsed frames (arrays of one length)."""

    cls: npt.NDArray[np.int8]  # index into list(FrameClass); −1: feedback or a per-frame event
    is_fb: npt.NDArray[np.bool_]  # decoded feedback to integrate in bulk
    fb_rows: npt.NDArray[np.int64]  # its rows, ascending
    fb: FeedbackRows  # the decoded feedback, one per feedback row


class ArrayClassifier:
    """The classify step of the fast path: the codec's one order of the frame classes
    (:meth:`~candrive.codec.codec.Codec.classify_arrays`), on a block of parsed frames,
    laid out for the interleave step."""

    def __init__(self, codec: Codec) -> None:
        self.codec = codec
        # classes handled frame by frame, in their place: command inputs, and the drives'
        # own frames when they are devices (their events), and the J1939 node's frames
        self._events = [CODE[FrameClass.COMMAND_INPUT]]
        if codec.devices.rx or codec.devices.j1939:
            self._events.append(CODE[FrameClass.DEVICE])

    def __call__(
        self,
        can_id: npt.NDArray[np.int64],
        extended: npt.NDArray[np.bool_],
        remote: npt.NDArray[np.bool_],
        fd: npt.NDArray[np.bool_],
        dlc: npt.NDArray[np.int64],
        data: npt.NDArray[np.uint8],
    ) -> Classified:
        """``can_id`` with CAN_ERR_FLAG set for error frames, ``data`` (n, 8), or (n, 64)
        for a block with CAN FD lines, zero padded."""
        err = extended & ((can_id & CAN_ERR_FLAG) != 0)
        ident = can_id & CAN_EFF_MASK
        codes, fb_rows, fb = self.codec.classify_arrays(ident, extended, remote, err, fd, dlc, data)
        return self._laid_out(codes, fb_rows, fb)

    def one_id(self, pc: ParsedChunk) -> Classified:
        """:meth:`__call__` for a part whose rows share one ID, flags and length."""
        ident = int(pc.can_id[0])
        ext = bool(pc.extended[0])
        codes, fb_rows, fb = self.codec.classify_one_id(
            ident & CAN_EFF_MASK,
            ext,
            bool(pc.remote[0]),
            ext and bool(ident & CAN_ERR_FLAG),
            bool(pc.fd[0]),
            int(pc.dlc[0]),
            pc.data,
        )
        return self._laid_out(codes, fb_rows, fb)

    def _laid_out(
        self, codes: npt.NDArray[np.int8], fb_rows: npt.NDArray[np.int64], fb: FeedbackRows
    ) -> Classified:
        is_fb = np.zeros(codes.shape[0], bool)
        is_fb[fb_rows] = True
        # feedback and the per-frame events are left to the next steps (−1)
        np.putmask(codes, is_fb | np.isin(codes, self._events), -1)
        return Classified(codes, is_fb, fb_rows, fb)


class ReplayTap:
    """What sees a replay beside the odometry, in log order: the MCAP writer
    (:mod:`candrive.viz.mcap_out`) and ``candrive calibrate fit``'s store of decoded
    feedback (:mod:`candrive.calibration.feedstore`).  Each overrides what it needs;
    every method here does nothing."""

    def new_log(self, path: Path) -> None:
        """The frames that follow are from this file (a new baseline)."""

    def part(self, pc: ParsedChunk, c: Classified) -> None:
        """A classified part of a fast-path block."""

    def feedback(self, t_us: npt.NDArray[np.int64], rows: FeedbackRows) -> None:
        """A run of decoded feedback frames, before the odometry takes them."""

    def outcomes(self, t_us: npt.NDArray[np.int64], res: BatchResult) -> None:
        """The odometry's outcomes of that run."""

    def sample(self, t_us: int, sample: FeedbackSample) -> None:
        """One decoded feedback frame (fed one by one), before the odometry takes it."""

    def frame(self, frame: Any, t_us: int, cls: FrameClass) -> None:
        """A frame fed one by one, and its class."""


# one part's feedback: its lines, their times (µs) and the decoded rows
_FbPart = tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], FeedbackRows]


class Replayer:
    """Runs logs through one :class:`~candrive.core.ingest.Ingest`, so the pose carries
    across files."""

    def __init__(
        self,
        cfg: Config,
        robot: Robot,
        opts: ReplayOptions,
        sink: RowSink,
        tap: ReplayTap | None = None,
    ) -> None:
        self.cfg = cfg
        self.robot = robot
        self.codec = robot.codec
        self.opts = opts
        self.sink = sink
        self.tap = tap
        self.ingest = Ingest(robot, opts.start)
        self.devices = None if robot.devices is None else robot.devices.watch()
        # the watched ECUs' DM1s, read as the daemon reads them (a passive J1939 node)
        node = robot.j1939
        self.j1939 = None if node is None or not node.sources else J1939Node(node, passive=True)
        self.j1939_events = EventLog()
        self.fallback_frames = 0
        self.all_fast = True
        self.malformed: list[tuple[str, int, str]] = []  # the first few only
        self.seen = SeenIds()
        self.plain_candump = 0  # malformed lines in candump's default (not -L) format
        self._want = None if opts.log_channel is None else channel_key(opts.log_channel)
        self._classifier: ArrayClassifier | None = None
        # feedback IDs: a line of one parses against a template with the ID fixed
        self._pinned = self.codec.feedback_keys

    # --------------------------------------------------------------- events
    def _apply_input(self, payload: Any) -> None:
        if self.opts.odometry_only:
            return
        for ev in payload:
            pose_input(self.ingest.odometry, ev)

    def _feed_one(self, frame: Any, t_us: int) -> None:
        tap = self.tap
        if tap is None:
            cls, payload = self.ingest.frame(frame, t_us)
        else:  # the ingest's two steps, the decoded sample shown to the tap between
            cls, payload = self.codec.classify(frame)
            if cls is FrameClass.FEEDBACK:
                tap.sample(t_us, payload)
                cls, payload = self.ingest.sample(t_us, payload)
            else:
                self.ingest.count(cls)
            tap.frame(frame, t_us, cls)
        if cls is FrameClass.DEVICE and frame.is_extended_id and self.j1939 is not None:
            self.j1939.frame(frame.arbitration_id, bytes(frame.data), t_us * 1e-6)
            self.j1939_events.add(self.j1939.drain())
        devices = self.devices
        if devices is not None:
            if cls is FrameClass.DEVICE and not frame.is_extended_id:
                devices.frame(frame.arbitration_id, bytes(frame.data), t_us)
            elif cls in _FED:
                s = self.codec.classify(frame)[1]
                devices.statuswords(
                    np.array([s.message]), np.array([int(s.b)]), np.array([t_us], np.int64)
                )
        if cls is FrameClass.UNKNOWN_ID:
            self.seen.add(frame.arbitration_id, bool(frame.is_extended_id))
        elif cls is FrameClass.FEEDBACK and payload is Outcome.UPDATE:
            odo = self.ingest.odometry
            t = odo.last_update_t_us
            assert t is not None
            self.sink.row(t, odo.pose)
        elif cls is FrameClass.COMMAND_INPUT:
            self._apply_input(payload)

    def _on_channel(self, msg: Any) -> bool:
        return self._want is None or channel_key(msg.channel) == self._want

    def _malformed(self, path: Path, lineno: int, reason: str) -> None:
        self.ingest.count(FrameClass.MALFORMED_LINE)
        if reason == PLAIN_CANDUMP_REASON:  # both paths: the hint says how to record
            self.plain_candump += 1
        if len(self.malformed) < MALFORMED_EXAMPLES:
            self.malformed.append((str(path), lineno, reason))

    def _bad_line(self, path: Path, lineno: int, reason: str) -> None:
        if self.opts.strict:
            raise malformed_candump(path, lineno, reason)
        self._malformed(path, lineno, reason)

    # --------------------------------------------------------------- reference path
    def replay_reference(self, path: Path) -> None:
        self.ingest.odometry.new_baseline()

        def bad(lineno: int, reason: str) -> None:
            self._malformed(path, lineno, reason)

        for msg in iter_messages(path, strict=self.opts.strict, on_malformed=bad):
            if self._on_channel(msg):
                self._feed_one(msg, round(msg.timestamp * 1e6))
        self.sink.flush()

    # --------------------------------------------------------------- fast path
    def replay_fast(self, path: Path) -> None:
        keep_freed_memory()
        self.ingest.odometry.new_baseline()
        fmt, compressed = log_format(path)
        assert fmt == ".log"
        size = path.stat().st_size
        progress = self.opts.progress and size > (64 << 20)
        lineno = 0
        done = 0
        with open_binary(path, compressed) as f:
            try:
                for block in read_chunks(f, CHUNK_BYTES):
                    if block is None:
                        lineno += 1
                        self._bad_line(path, lineno, overlong_reason())
                        continue
                    lineno = self._chunk(path, block, lineno)
                    if progress:
                        done = f.tell() if not compressed else done + len(block)
                        pct = min(100.0, 100.0 * done / size) if not compressed else 0.0
                        msg = f"{pct:5.1f} %" if not compressed else f"{done >> 20} MiB"
                        print(f"\rcandrive replay: {path.name} {msg}", end="", file=sys.stderr)
            except CompressedDataError as e:
                if self.opts.strict:
                    raise
                self._malformed(path, lineno + 1, str(e))
        if progress:
            print("", file=sys.stderr)
        self.sink.flush()

    def _chunk(self, path: Path, buf: bytes, lineno0: int) -> int:
        """Parse → classify → interleave → ingest one block of whole lines; returns the
        line count so far.

        Each part of the block (:func:`~candrive.logs.candump.parse_chunk_parts`) is
        classified on its own; only the feedback and the per-frame events are put back
        in line order, the other frames are only counted.
        """
        cp = parse_chunk_parts(buf, self.opts.log_channel, self._pinned)
        fb, events = self._classify_parts(cp)
        fb_lines, fb_t, fb_rows = _in_line_order(fb)
        slow = self._slow_lines(path, buf, cp, lineno0, events)
        # events (command inputs, frames of slow lines) in line order, feedback before each
        events.sort()
        for lo, hi, k in interleave(fb_lines, [e[0] for e in events]):
            if hi > lo:
                self._ingest_feedback(fb_t[lo:hi], fb_rows.take(slice(lo, hi)))
            if k < 0:
                break
            _, part, row = events[k]
            if part >= 0:
                pc = cp.parts[part]
                frame = RawFrame(
                    int(pc.can_id[row]) & 0x1FFFFFFF,
                    bytes(pc.data[row, : pc.dlc[row]]),
                    bool(pc.extended[row]),
                    is_fd=bool(pc.fd[row]),
                )
                self._feed_one(frame, int(pc.t_us[row]))
            else:
                msg = slow[row]
                self.fallback_frames += 1
                self._feed_one(msg, round(msg.timestamp * 1e6))
        return lineno0 + cp.nlines

    def _classify_parts(self, cp: ChunkParts) -> tuple[list[_FbPart], list[tuple[int, int, int]]]:
        """Classify each part of a block and count its frames; returns, per part, the
        lines, times and rows of its feedback, and the (line, part, row) of its command
        inputs (events at their place in the stream)."""
        if self._classifier is None:
            self._classifier = ArrayClassifier(self.codec)
        counts = np.zeros(len(CLASSES), np.int64)
        fb: list[_FbPart] = []
        events: list[tuple[int, int, int]] = []
        for k, pc in enumerate(cp.parts):
            if self._want is not None and not pc.channel_ok.all():
                cp.parts[k] = pc = pc.take(pc.channel_ok)
            li, t, dlc, data = pc.line_index, pc.t_us, pc.dlc, pc.data
            cid, ext, fd, remote = pc.can_id, pc.extended, pc.fd, pc.remote
            if li.shape[0] == 0:
                continue
            if pc.one_id:
                c = self._classifier.one_id(pc)
            else:
                c = self._classifier(cid, ext, remote, fd, dlc, data)
            if self.tap is not None:
                self.tap.part(pc, c)
            cls, is_fb = c.cls, c.is_fb
            # for the hint, should nothing be integrated (once something is, there is none)
            if self.sink.count == 0:
                unknown = cls == CODE[FrameClass.UNKNOWN_ID]
                if unknown.any():
                    idm = cid[unknown] & 0x1FFFFFFF
                    pairs, n = np.unique(idm * 2 + ext[unknown], return_counts=True)
                    for key, m in zip(pairs.tolist(), n.tolist(), strict=True):
                        self.seen.add(key >> 1, bool(key & 1), m)
            is_event = (cls < 0) & ~is_fb
            counts += np.bincount(cls[~is_fb & ~is_event], minlength=len(CLASSES))
            if c.fb_rows.shape[0]:
                fb.append((li[c.fb_rows], t[c.fb_rows], c.fb))
            if is_event.any():
                for row in np.flatnonzero(is_event).tolist():
                    events.append((int(li[row]), k, row))
        for ci, n_ in enumerate(counts.tolist()):
            if n_:
                self.ingest.count(CLASSES[ci], n_)
        return fb, events

    def _slow_lines(
        self,
        path: Path,
        buf: bytes,
        cp: ChunkParts,
        lineno0: int,
        events: list[tuple[int, int, int]],
    ) -> list[Any]:
        """The lines the bulk parser left, parsed here; each frame appended to ``events``
        at its line (part -1, its index in the list returned).  A malformed line is only
        counted, since it changes no state, so it does not cut the run of feedback around
        it (a log of good and bad lines alternating was one batch per line: ten times the
        reference path's time)."""
        slow: list[Any] = []
        starts, ends = cp.starts.tolist(), cp.ends.tolist()
        bad = 0  # malformed lines counted here, once the examples are taken
        parse, plain_b, strict = parse_candump_line, PLAIN_CANDUMP_B, self.opts.strict
        for i in cp.slow_lines.tolist():
            raw = buf[starts[i] : ends[i]]
            if strict or len(self.malformed) < MALFORMED_EXAMPLES:
                msg = self._parse_slow(path, raw.decode("ascii", "replace"), lineno0 + i + 1)
            elif b"#" not in raw:
                # every frame line holds a '#': without one, a line is blank or malformed,
                # and once the examples are taken its reason is not needed.  Parsing it
                # only to throw it away was most of a log of short bad lines' time.
                if raw.strip(_BLANK):
                    bad += 1
                    if plain_b.match(raw, 0, 200) and len(raw.split()) not in (3, 4):
                        self.plain_candump += 1  # as parse_candump_line would name it
                continue
            else:
                try:
                    msg = parse(raw.decode("ascii", "replace"))
                except ValueError as e:
                    bad += 1
                    self.plain_candump += str(e) == PLAIN_CANDUMP_REASON
                    continue
                if msg is not None and not self._on_channel(msg):
                    continue
            if msg is not None:
                events.append((i, -1, len(slow)))
                slow.append(msg)
        if bad:
            self.ingest.count(FrameClass.MALFORMED_LINE, bad)
        return slow

    def _ingest_feedback(self, t: npt.NDArray[np.int64], rows: FeedbackRows) -> None:
        """Integrate one run of feedback frames with the odometry's batch path."""
        if self.tap is not None:
            self.tap.feedback(t, rows)
        if self.devices is not None:
            self.devices.statuswords(rows.message, rows.b, t)
        updates = self.ingest.feedback(t, rows, batch=True).updates
        assert updates is not None
        if self.tap is not None:
            self.tap.outcomes(t, updates)
        self.sink.batch(updates)

    def _parse_slow(self, path: Path, text: str, lineno: int) -> Any:
        """A line the bulk parser left, as a frame of the channel asked for; None for a
        blank line, another channel's frame or a malformed line (counted)."""
        try:
            msg = parse_candump_line(text)
        except ValueError as e:
            self._bad_line(path, lineno, str(e))
            return None
        if msg is None or not self._on_channel(msg):
            return None
        return msg

    # --------------------------------------------------------------- driver
    def run(self, paths: list[Path]) -> ReplayResult:
        for p in paths:
            check_exists(p)
            log_format(p)
        for p in paths:
            fmt, _ = log_format(p)
            if self.tap is not None:
                self.tap.new_log(p)
            if self.opts.fast and fmt == ".log":
                self.replay_fast(p)
            else:
                self.all_fast = False
                self.replay_reference(p)
        odo = self.ingest.odometry
        events, more = self._device_events()
        return ReplayResult(
            final_pose=odo.pose,
            distance_m=odo.distance_m,
            updates=self.sink.count,
            first_t_us=self.sink.first_t,
            last_t_us=self.sink.last_t,
            frames=self.ingest.frames.as_dict(),
            gaps=odo.stats.gaps,
            intervals=self.sink.intervals,
            fast_path=self.all_fast,
            fallback_frames=self.fallback_frames,
            malformed=self.malformed,
            hints=self._hints(),
            device_events=events,
            device_events_more=more,
        )

    def _device_events(self) -> tuple[list[dict[str, Any]] | None, int]:
        """The drives' events and the watched ECUs' DM1 changes, in time order (at most
        :data:`~candrive.devices.events.MAX_EVENTS`, then a count); None without
        either."""
        if self.devices is None and self.j1939 is None:
            return None, 0
        events = [] if self.devices is None else self.devices.as_json()
        more = 0 if self.devices is None else self.devices.more
        if self.j1939 is not None:
            events += [e.as_json() for e in self.j1939_events.events]
            events.sort(key=lambda e: float(e["timestamp"]))  # type: ignore[arg-type]
            more += self.j1939_events.more + max(0, len(events) - MAX_EVENTS)
            events = events[:MAX_EVENTS]
        return events, more

    def _hints(self) -> list[str]:
        """When nothing was integrated, why: one line that says what the logs held
        instead (the status is :class:`~candrive.errors.NoFeedbackError`'s)."""
        if self.sink.count:
            return []
        args = (self.plain_candump, self.seen, self.opts.log_channel, bool(self._want))
        return [_no_feedback(self.robot, self.ingest.frames, *args)]


def _no_feedback(
    robot: Robot,
    frames: FrameCounts,
    plain_candump: int,
    seen: SeenIds,
    log_channel: str | None,
    filtered: bool,
) -> str:
    """Replay's hint when nothing was integrated: what the config expects, and what the
    logs held instead (the IDs seen most; candump's default format)."""
    roles = robot.roles
    want = sorted(
        {f"{roles[r].message.name} (0x{roles[r].frame_id:X})" for r in robot.facts.feedback_roles}
    )
    head = "no feedback in these logs"
    if plain_candump and plain_candump >= frames[FrameClass.MALFORMED_LINE] // 2:
        return (
            f"{head}: the lines look like candump's default output; candrive replays "
            "candump's log format: record with 'candump -L' (or python-can's .log writer)"
        )
    line = f"{head}: the config expects {', '.join(want)}"
    if log_channel is not None:
        line += f" on channel {log_channel!r} (--log-channel)"
    top = seen.most()
    if top:
        listed = ", ".join(f"0x{i:X}{' (29-bit)' if e else ''} ×{n}" for i, e, n in top)
        line += f"; the IDs seen most were {listed} (the wrong config, or another channel?)"
    elif not any(frames.as_dict().values()):
        line += "; they hold no frames" + (" on that channel" if filtered else "")
    return line


def _in_line_order(fb: list[_FbPart]) -> _FbPart:
    """The feedback of a block's parts as one run in line order: lines, times, rows."""
    if len(fb) == 1:
        return fb[0]
    if not fb:
        none = np.empty(0, np.int64)
        return none, none, FeedbackRows(none, none, none)
    lines = np.concatenate([f[0] for f in fb])
    t = np.concatenate([f[1] for f in fb])
    rows = FeedbackRows(
        *(np.concatenate([getattr(f[2], c) for f in fb]) for c in ("message", "a", "b"))
    )
    order = np.argsort(lines, kind="stable")
    return lines[order], t[order], rows.take(order)


def replay(
    cfg: Config, paths: list[Path], opts: ReplayOptions, csv: IO[str] | None = None
) -> ReplayResult:
    """Replay logs in order; the library entry point (the CLI wraps it)."""
    sink = RowSink(csv, plot=False)
    return Replayer(cfg, load_robot(cfg), opts, sink).run(paths)


def plot_trajectory(
    res: ReplayResult, samples: list[tuple[float, float, float]], to: Target, title: str
) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 7), dpi=110)
    if samples:
        xs = [s[0] for s in samples]
        ys = [s[1] for s in samples]
        ax.plot(xs, ys, "-", color="tab:blue", lw=1.5, label="odometry")
        heading_arrows(ax, samples, arrows=25, per_span=25.0, min_span_m=1e-3)
        ax.plot(xs[0], ys[0], "o", color="tab:green", ms=9, label="start")
        ax.plot(xs[-1], ys[-1], "s", color="tab:red", ms=9, label="end")
    save_xy(plt, fig, ax, to, title)


def iter_rows_csv(path: Path) -> Iterator[tuple[float, float, float, float]]:
    """Read a replay CSV back (for tests and tools)."""
    with open(path, encoding="ascii") as f:
        header = f.readline().strip()
        if header != "timestamp,x,y,theta":
            raise DataError("not a replay CSV", file=path, where="line 1")
        for line in f:
            a, b, c, d = line.split(",")
            yield float(a), float(b), float(c), float(d)
