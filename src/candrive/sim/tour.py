"""``candrive demo``'s tour: the whole job on an embedded default — no robot needed.

``--realtime`` (the default) runs the real asyncio daemon and the plant simulator on
python-can's in-process ``virtual`` bus, with a small host task that sends GOAL_POSE
frames one after another; ``--fast`` runs the same tour through the lockstep harness in
simulated time.  Either way: decode feedback, keep the pose, drive to goals, send
commands.  "Reached" is judged by odometry; the true error (against the plant) is
reported beside it.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import json
import math
import shutil
import signal
import sys
import tempfile
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from candrive.codec.peer import Peer
from candrive.config import Config
from candrive.control.supervisor import Fault, Warn
from candrive.host.busclient import flag_names
from candrive.host.goal_tracker import (
    BUS_IGNORED_AFTER_S,
    BUS_LAG_S,
    DriveStatus,
    GoalTracker,
    Outcome,
)
from candrive.kinematics import Pose, angle_diff
from candrive.logs.plotting import heading_arrows, pyplot, save_xy
from candrive.robot import Robot, load_config, load_robot
from candrive.shell import outfile
from candrive.shell.bus import to_message
from candrive.shell.daemon import Daemon
from candrive.shell.systemd import SdNotify
from candrive.sim.lockstep import Lockstep
from candrive.sim.node import SimNode
from candrive.sim.parts import Imperfections, sim_part
from candrive.sim.recording import EPOCH_S, TourRecorder

__all__ = [
    "GOAL_TIMEOUT_S",
    "GoalResult",
    "Tour",
    "main",
    "plant_params",
    "plot",
    "run_fast",
    "run_realtime",
]

GOAL_TIMEOUT_S = 90.0


def plant_params(cfg: Config, robot: Robot, step_s: float) -> Any:
    """The demo's plant: the imperfections a real machine has (docs/simulation.md)."""
    sim = sim_part(robot.facts.name)
    imp = dataclasses.replace(sim.demo_imperfections, step_s=step_s)
    return sim.plant_params(cfg, robot.roles, imp)


@dataclass
class GoalResult:
    goal: tuple[float, float, float]
    reached: bool
    elapsed_s: float
    odometry_error_m: float
    heading_error_rad: float
    true_error_m: float
    attempted: bool = True  # False: a goal after a failure, or after Ctrl-C
    fault: str | None = None  # the fault that ended the goal (names, as DRIVE_STATUS's)

    def as_json(self) -> dict[str, Any]:
        x, y, th = self.goal
        return {
            "goal": {"x": x, "y": y, "theta": th},
            "reached": self.reached,
            "attempted": self.attempted,
            "fault": self.fault,
            # µs and µm: the rest of a float's digits are noise, not measurement
            "elapsed_s": round(self.elapsed_s, 6),
            "odometry_error_m": round(self.odometry_error_m, 6),
            "heading_error_rad": round(self.heading_error_rad, 6),
            "true_error_m": round(self.true_error_m, 6),
        }


@dataclass
class Tour:
    """The goals of a tour and what became of each: the goal tracker of the tour's host
    (:class:`~candrive.host.goal_tracker.GoalTracker`) decides, and remembers the goal
    it saw reached, so that the same goal again is reached at once, not sent."""

    goals: list[tuple[float, float, float]]
    peer: Peer
    tracker: GoalTracker
    results: list[GoalResult] = dataclasses.field(default_factory=list)
    interrupted: bool = False

    def send(
        self, goal: tuple[float, float, float], t: float, goals_reached: int
    ) -> tuple[list[Any], Outcome | None]:
        """The goal's frames to send at ``t``, or its outcome at once: a goal equal, raw
        value for raw value, to the one just reached is ignored by the daemon by design
        (hosts resend goals), so the robot is already there."""
        frames = self.peer.encode_goal(*goal)
        return frames, self.tracker.send(t, goals_reached, key=tuple(frames))

    def record(
        self, goal: tuple[float, float, float], out: Outcome, odo: Pose, truth: Pose
    ) -> None:
        self.results.append(_result(goal, out.reached, out.elapsed_s, odo, truth, out.faults))

    def finish(self, odo: Pose, truth: Pose) -> None:
        """Goals not attempted (after a failure or Ctrl-C) are listed, not dropped."""
        for g in self.goals[len(self.results) :]:
            self.results.append(
                dataclasses.replace(_result(g, False, 0.0, odo, truth), attempted=False)
            )


def _result(
    goal: tuple[float, float, float],
    ok: bool,
    elapsed: float,
    odo: Pose,
    truth: Pose,
    faults: Fault = Fault.NONE,
) -> GoalResult:
    gx, gy, gth = goal
    return GoalResult(
        goal,
        ok,
        elapsed,
        math.hypot(odo.x - gx, odo.y - gy),
        abs(angle_diff(odo.theta, gth)),
        math.hypot(truth.x - gx, truth.y - gy),
        fault=None if ok or not faults else flag_names(Fault, faults),
    )


def table(results: list[GoalResult]) -> list[str]:
    """The tour's table: a line per goal, with what ended a goal not reached."""
    lines = [
        f"{'goal':>26s}  {'reached':7s}  {'time':>7s}  {'odo err':>8s}  {'heading':>8s}  "
        f"{'true err':>8s}"
    ]
    for r in results:
        gx, gy, gth = r.goal
        where = f"({gx:6.2f}, {gy:6.2f}, {math.degrees(gth):6.1f}°)"
        if not r.attempted:
            lines.append(f"{where}  {'skipped':7s}")
            continue
        lines.append(
            f"{where}  {'yes' if r.reached else 'NO':7s}"
            f"  {r.elapsed_s:6.1f}s  {r.odometry_error_m:7.3f}m  "
            f"{math.degrees(r.heading_error_rad):7.2f}°  {r.true_error_m:7.3f}m"
            + ("" if r.reached else f"  {_why_not(r)}")
        )
    return lines


def _why_not(r: GoalResult) -> str:
    """What the table says of a goal not reached: the fault, else the demo's timeout."""
    return f"NO: {r.fault}" if r.fault else f"NO: not in {GOAL_TIMEOUT_S:g} s"


def live_line(
    state: str, odo: Pose, truth: Pose, goal: tuple[float, float, float], width: int
) -> str:
    """The realtime demo's progress line, at most ``width`` − 1 characters (it is
    rewritten in place with a carriage return: a longer one wraps and floods the
    terminal with copies).  The most telling fields first: the state, the pose."""
    text = (
        f"{state:<17} odo {odo.x:.3f}, {odo.y:.3f}, {math.degrees(odo.theta):.1f}°"
        f"  true {truth.x:.3f}, {truth.y:.3f}"
        f"  goal {goal[0]:.2f}, {goal[1]:.2f}, {math.degrees(goal[2]):.0f}°"
    )
    room = max(width - 1, 1)
    return text[:room].ljust(room)


def _live(state: str, odo: Pose, truth: Pose, goal: tuple[float, float, float]) -> None:
    if sys.stderr.isatty():
        width = shutil.get_terminal_size((80, 24)).columns
        print(
            "\r" + live_line(state, odo, truth, goal, width),
            end="",
            file=sys.stderr,
            flush=True,
        )


# the demo's simulated CiA 402 drives: their ramps at the plant's wheel acceleration
DEMO_DRIVES = Imperfections(tau_s=0.02, max_accel_mps2=3.0, seed=1)


def _sim_robot(cfg: Config, robot: Robot, channel: str, truth_log: Path | None) -> Any:
    """The simulated robot on the demo's bus: the DBC plant node, or the robot's
    simulated CiA 402 drives and their plant (``drive.profile: cia402``), or its
    simulated ODrive axes and their plant (``drive.profile: odrive``)."""
    from candrive.sim.cia402_robot import Cia402Robot, setup_of

    if cfg.drive.profile == "odrive":
        from candrive.sim.odrive_axis import OdriveSimNode

        # an axis' position is float32 turns from 0 at power-on: the DBC plant's start
        # near the 32-bit wrap would be 2**18 turns, where float32 steps 256 counts
        return OdriveSimNode(
            cfg,
            dataclasses.replace(plant_params(cfg, robot, 0.001), counter_start=0),
            interface="virtual",
            channel=channel,
            truth_log=truth_log,
        )
    setup = setup_of(cfg)
    if setup is None:
        return SimNode(
            cfg,
            plant_params(cfg, robot, 0.001),
            interface="virtual",
            channel=channel,
            truth_log=truth_log,
        )
    return Cia402Robot(
        cfg, setup, DEMO_DRIVES, interface="virtual", channel=channel, truth_log=truth_log
    )


def run_fast(
    cfg: Config,
    goals: list[tuple[float, float, float]],
    *,
    plant: Any = None,
    recorder: TourRecorder | None = None,
    goal_timeout_s: float | None = None,
    paths: bool = True,
) -> tuple[Tour, Pose, Pose, list[Any], list[Any]]:
    """The tour on the lockstep harness, against ``plant`` (the kind's plant parameters;
    by default the demo's), written by ``recorder`` if given, each goal given
    ``goal_timeout_s`` (:data:`GOAL_TIMEOUT_S`); ``paths``: keep the true and odometry
    paths for the plot."""
    timeout = GOAL_TIMEOUT_S if goal_timeout_s is None else goal_timeout_s
    robot = load_robot(cfg)
    if plant is None:
        plant = plant_params(cfg, robot, 0.002)
    h = Lockstep(cfg, plant, record=False, robot=robot)
    if recorder is not None:
        recorder.attach(h)
    tour = Tour(goals, h.peer, GoalTracker(timeout))
    truth_path: list[tuple[float, float, float]] = []
    odo_path: list[tuple[float, float, float]] = []

    def settle(hh: Lockstep) -> bool:
        if recorder is not None:
            recorder.sample(hh)
        return False

    def sample(hh: Lockstep) -> None:
        if recorder is not None:
            recorder.sample(hh)
        if paths and int(hh.t * 50) % 2 == 0:
            p, o = hh.plant.pose, hh.core.pose
            truth_path.append((p.x, p.y, p.theta))
            odo_path.append((o.x, o.y, o.theta))

    try:
        h.run(0.3, settle)
        for g in goals:
            frames, out = tour.send(g, h.t, h.core.goals_reached)
            if out is None:
                if recorder is not None:
                    recorder.goal(h.t, g)
                h.deliver(frames)
                out = h.follow(tour.tracker, sample)
            tour.record(g, out, h.core.pose, h.plant.pose)
            if not out.reached:
                break
    except KeyboardInterrupt:
        tour.interrupted = True
    tour.finish(h.core.pose, h.plant.pose)
    return tour, h.core.pose, h.plant.pose, truth_path, odo_path


async def run_realtime(
    cfg: Config, goals: list[tuple[float, float, float]], record: Any = None
) -> tuple[Tour, Pose, Pose, list[Any], list[Any]]:
    """The daemon, the plant and a host on the virtual bus; Ctrl-C (SIGINT) or SIGTERM
    ends the tour at once, and the daemon stops its wheels as on any stop.  ``record``
    (a :class:`candrive.viz.demo.DemoRecord`) gets what the host sees and sends, and
    the plant's true poses (its ``truth_log``)."""
    loop = asyncio.get_running_loop()
    channel = f"candrive-demo-{uuid.uuid4().hex[:8]}"
    robot = load_robot(cfg)
    codec = robot.codec
    peer = Peer(codec)
    daemon = Daemon(
        cfg,
        interface="virtual",
        channel=channel,
        notifier=SdNotify({}),
        restore=False,
        handle_signals=False,
    )
    node = _sim_robot(cfg, robot, channel, None if record is None else record.truth_log)
    host = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    stop_sim = asyncio.Event()
    interrupt = asyncio.Event()
    # the host sends over the bus; the daemon takes the goal when its loop reads it
    tracker = GoalTracker(GOAL_TIMEOUT_S, lag_s=BUS_LAG_S, ignored_after_s=BUS_IGNORED_AFTER_S)
    tour = Tour(goals, peer, tracker)
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
            loop.add_signal_handler(sig, interrupt.set)
    d_task = asyncio.create_task(daemon.run(), name="daemon")
    sim_run = node.run_async(stop_sim) if hasattr(node, "run_async") else node.run(stop_sim)
    s_task = asyncio.create_task(sim_run, name="sim")
    live = _Live(daemon, node, host, tour, record, interrupt, d_task)
    try:
        if not await live.started():
            for g in goals:
                if not await live.goal(g):
                    break
        tour.interrupted = interrupt.is_set()
        if sys.stderr.isatty():
            print("", file=sys.stderr)
        core = daemon.core
        assert core is not None
        tour.finish(core.pose, node.plant.pose)
        return tour, core.pose, node.plant.pose, list(node.path), live.odo_path
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                loop.remove_signal_handler(sig)
        daemon.request_stop()
        try:
            await asyncio.wait_for(d_task, 10)  # the daemon stops the wheels first
        finally:
            stop_sim.set()
            try:
                await asyncio.wait_for(s_task, 10)
            finally:
                if record is not None:
                    record.drain(host)
                host.shutdown()


class _Live:
    """The host's side of :func:`run_realtime`: it waits for the drives, sends each goal
    and follows it on the daemon's state, and shows the live line."""

    def __init__(
        self,
        daemon: Daemon,
        node: Any,
        host: can.BusABC,
        tour: Tour,
        record: Any,
        interrupt: asyncio.Event,
        d_task: asyncio.Task[Any],
    ) -> None:
        self.daemon = daemon
        self.node = node
        self.host = host
        self.tour = tour
        self.record = record
        self.interrupt = interrupt
        self.d_task = d_task
        self.odo_path: list[tuple[float, float, float]] = []

    async def wait(self, seconds: float) -> bool:
        """Sleep, or return True at once on an interrupt (or if the daemon ended)."""
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self.interrupt.wait(), seconds)
        if self.record is not None:
            self.record.drain(self.host)
        return self.interrupt.is_set() or self.d_task.done()

    async def started(self) -> bool:
        """The daemon's drives ready (drives that are devices are brought up first), or
        an interrupt: True."""
        if await self.wait(0.3):
            return True
        while True:
            core = self.daemon.core
            if core is not None and not core.warnings(time.monotonic()) & Warn.DRIVE_NOT_READY:
                return False
            if await self.wait(0.05):
                return True

    async def goal(self, g: tuple[float, float, float]) -> bool:
        """Drive to ``g`` and record its outcome; False when the tour ends there (the
        goal not reached, or an interrupt)."""
        core = self.daemon.core
        assert core is not None
        tour, record = self.tour, self.record
        frames, out = tour.send(g, time.monotonic(), core.goals_reached)
        if out is None:
            for f in frames:
                self.host.send(to_message(f))
            if record is not None:
                record.sent(time.time(), frames)
                record.goal(time.time(), g)
            while out is None:
                if await self.wait(0.05):
                    return False  # interrupted
                p = core.pose
                self.odo_path.append((p.x, p.y, p.theta))
                _live(core.state.name, core.pose, self.node.plant.pose, g)
                now = time.monotonic()
                out = tour.tracker.observe(DriveStatus.of_core(core, now))
                if out is None and now >= tour.tracker.deadline:
                    out = tour.tracker.give_up(now)
        tour.record(g, out, core.pose, self.node.plant.pose)
        return out.reached


def plot(
    to: outfile.Target,
    truth: list[Any],
    odo: list[Any],
    goals: list[tuple[float, float, float]],
    title: str,
) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 7), dpi=110)
    if truth:
        ax.plot(
            [p[0] for p in truth],
            [p[1] for p in truth],
            "-",
            color="tab:green",
            lw=2,
            alpha=0.7,
            label="true path (plant)",
        )
    if odo:
        ax.plot(
            [p[0] for p in odo],
            [p[1] for p in odo],
            "--",
            color="tab:blue",
            lw=1.5,
            label="odometry",
        )
        heading_arrows(ax, odo, arrows=30, per_span=20.0, min_span_m=1.0)
    for k, (gx, gy, _gth) in enumerate(goals):
        ax.plot(gx, gy, "o", color="tab:red", ms=8, label="goals" if k == 0 else None)
        ax.annotate(f"{k + 1}", (gx, gy), textcoords="offset points", xytext=(6, 6))
    save_xy(plt, fig, ax, to, title)


def _fast(
    args: argparse.Namespace,
    cfg: Config,
    goals: list[tuple[float, float, float]],
    record: Any,
) -> tuple[Tour, Pose, Pose, list[Any], list[Any]]:
    """The lockstep tour, recorded (:class:`~candrive.sim.recording.TourRecorder`) into
    ``--log`` and ``--truth-log`` when asked, and into scratch files that ``record`` (a
    :class:`candrive.viz.demo.DemoRecord`, for ``--mcap``) replays into the MCAP file."""
    log_path: Path | None = getattr(args, "log", None)
    truth_path: Path | None = getattr(args, "truth_log", None)
    with contextlib.ExitStack() as files:
        if record is not None:
            tmp = Path(files.enter_context(tempfile.TemporaryDirectory(prefix="candrive-demo-")))
            log_path = log_path or tmp / "demo.log"
            truth_path = truth_path or tmp / "truth.csv"
        recorder = None
        if log_path is not None or truth_path is not None:
            lf, tf = (
                None if p is None else files.enter_context(open(p, "w", encoding="ascii"))
                for p in (log_path, truth_path)
            )
            recorder = TourRecorder(lf, tf, outputs=record is not None)
        out = run_fast(cfg, goals, recorder=recorder)
        if record is not None:
            assert recorder is not None and log_path is not None
            for f in (recorder.log, recorder.truth):
                if f is not None:
                    f.flush()
            record.truth_log = truth_path
            record.goals = [(EPOCH_S + t, *g) for t, g in recorder.goals]
            record.write_mcap(args.mcap, cfg, log=log_path)
        return out


def main(
    args: argparse.Namespace,
    config_path: Path,
    goals: list[tuple[float, float, float]],
    record: Any = None,
) -> int:
    """The demo: ``goals`` (none: the kind's tour) on the config at ``config_path``;
    ``record`` (a :class:`candrive.viz.demo.DemoRecord`) for ``--mcap``.  The command
    has checked its arguments (:mod:`candrive.commands.demo`)."""
    cfg = load_config(config_path)
    plot_to = None
    if args.plot is not None:  # not over one of the inputs
        plot_to = outfile.target(args.plot, "--plot", [config_path, *cfg.can.dbc])
    if not goals:
        goals = list(load_robot(cfg).facts.demo_tour)
    # long articulated goals outlast the default 60 s phase timeout
    cfg = dataclasses.replace(
        cfg,
        control=dataclasses.replace(
            cfg.control, phase_timeout_s=max(cfg.control.phase_timeout_s, GOAL_TIMEOUT_S)
        ),
    )
    if args.fast:
        tour, final, truth, tpath, opath = _fast(args, cfg, goals, record)
    else:
        # the demo's daemon persists its pose like any daemon: into a file of its own,
        # never the user's (a later ``candrive run`` would restore the demo's pose)
        with tempfile.TemporaryDirectory(prefix="candrive-demo-") as tmp:
            state = dataclasses.replace(cfg.state, file=Path(tmp) / "pose.json", restore=False)
            cfg = dataclasses.replace(cfg, state=state)
            if record is not None:
                record.truth_log = Path(tmp) / "truth.csv"
            tour, final, truth, tpath, opath = asyncio.run(run_realtime(cfg, goals, record))
            if record is not None:
                record.write_mcap(args.mcap, cfg)
    results = tour.results
    out = sys.stderr if args.json else sys.stdout
    for line in table(results):
        print(line, file=out)
    if tour.interrupted:
        print("interrupted: the tour stopped there; the wheels were stopped", file=out)
    if plot_to is not None:
        plot(
            plot_to,
            tpath,
            opath,
            goals,
            f"candrive demo ({cfg.robot.kind}, {'lockstep' if args.fast else 'real time'})",
        )
        print(f"candrive demo: wrote the plot to {plot_to}", file=sys.stderr)
    all_ok = all(r.reached for r in results)
    if args.json:
        print(
            json.dumps(
                {
                    "goals": [r.as_json() for r in results],
                    "final_pose": {"x": final.x, "y": final.y, "theta": final.theta},
                    "true_pose": {"x": truth.x, "y": truth.y, "theta": truth.theta},
                }
            )
        )
    if tour.interrupted:
        return 130  # as a shell reports SIGINT
    return 0 if all_ok else 1
