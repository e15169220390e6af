"""``candrive goal X,Y,THETA [--deg] [--wait [--timeout S]]``: send GOAL_POSE and, with
``--wait``, follow DRIVE_STATUS until the goal is reached (0) or a fault or the timeout
(1).  On a terminal it shows the state and the distance to the goal as it goes."""

from __future__ import annotations

import argparse
import math
import sys
import time
from typing import TYPE_CHECKING, Any

from candrive.commands._common import (
    UsageError,
    add_common,
    add_pose,
    open_client,
    pose_of,
    send_or_fail,
    sendable,
)

__all__ = ["STATUS_WAIT_S", "add_subparser", "run"]

if TYPE_CHECKING:  # imported when a goal is waited for, not with the CLI
    from candrive.host.busclient import Telemetry

STATUS_WAIT_S = 1.5  # for the first DRIVE_STATUS, before sending


def add_subparser(subparsers: Any) -> None:
    p: argparse.ArgumentParser = subparsers.add_parser(
        "goal",
        help="send GOAL_POSE; --wait follows it to arrival",
        description=(
            "Send a goal pose (odometry frame) to the daemon. Negative values: "
            "candrive goal -- -1,2,0 (--deg may follow the pose)."
        ),
    )
    add_pose(p)
    p.add_argument("--wait", action="store_true", help="follow DRIVE_STATUS until arrival")
    p.add_argument(
        "--timeout", type=float, metavar="S", help="with --wait: give up after S seconds (120)"
    )
    add_common(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    x, y, th = pose_of(args)
    if args.timeout is not None and not args.wait:
        raise UsageError("--timeout needs --wait")
    timeout = 120.0 if args.timeout is None else args.timeout
    if not (timeout > 0 and math.isfinite(timeout)):
        raise UsageError(f"--timeout must be > 0 seconds, got {args.timeout}")
    with open_client(args, sendable("goal", x, y, th)) as client:
        if not args.wait:
            send_or_fail(client, client.goal, x, y, th)
            print(f"sent GOAL_POSE x={x:.3f} y={y:.3f} theta={th:.4f} on {_bus(client)}")
            return 0
        return _wait(client, x, y, th, timeout)


def _bus(client: Any) -> str:
    return f"{client.interface}/{client.channel}"


def _wait(client: Any, x: float, y: float, th: float, timeout: float) -> int:
    from candrive.control.supervisor import Fault
    from candrive.host.busclient import Telemetry, flag_names, state_name
    from candrive.host.goal_tracker import (
        BUS_IGNORED_AFTER_S,
        BUS_LAG_S,
        GoalTracker,
        Verdict,
    )

    tel = Telemetry(client.decoder)
    tty = sys.stdout.isatty()
    # the goal counter before ours, so that an earlier arrival is not taken for ours; a
    # DRIVE_STATUS that reached the socket in time counts, however late this process reads
    for msg in client.frames_by(time.time() + STATUS_WAIT_S):
        _feed(tel, msg)
        if "status" in tel.seen:
            break
    before = tel.status()
    if before is None:
        print(
            f"candrive goal: no DRIVE_STATUS on {_bus(client)}: is the daemon running?",
            file=sys.stderr,
        )
        return 1
    tracker = GoalTracker(timeout, lag_s=BUS_LAG_S, ignored_after_s=BUS_IGNORED_AFTER_S)
    send_or_fail(client, client.goal, x, y, th)
    tracker.send(time.monotonic(), before.goals_reached)
    print(f"sent GOAL_POSE x={x:.3f} y={y:.3f} theta={th:.4f} on {_bus(client)}; waiting")
    last_shown = 0.0
    while True:
        now = time.monotonic()
        if now >= tracker.deadline:
            out = tracker.give_up(now)
            break
        if _read(client, tel, 0.1) != "status":
            continue
        status = tel.status()
        assert status is not None
        decided = tracker.observe(status)
        if decided is not None:
            out = decided
            break
        if tty and status.t - last_shown >= 0.2:
            last_shown = status.t
            sys.stdout.write(f"\r{state_name(status.state):18s} {_where(tel, x, y)}   ")
            sys.stdout.flush()
    _clear_line(tty)
    where = _where(tel, x, y)
    v = out.verdict
    if v is Verdict.REACHED:
        print(f"arrived in {out.elapsed_s:.1f} s ({where})")
    elif v is Verdict.ALREADY:
        # still ARRIVED, the counter unchanged: the daemon ignored ours as the goal it
        # has just reached (a resent goal changes nothing)
        print(f"already reached: the daemon's last goal ({where})")
    elif v is Verdict.FAULT:
        print(f"fault: {flag_names(Fault, out.faults)} ({where})")
    elif v is Verdict.REFUSED:
        print("refused: the daemon has had no feedback from the drive yet")
    else:
        print(f"timeout: the goal was not reached in {timeout:g} s ({where})")
    return 0 if out.reached else 1


def _read(client: Any, tel: Telemetry, timeout: float) -> str:
    msg = client.recv(timeout)
    return "" if msg is None else _feed(tel, msg)


def _feed(tel: Telemetry, msg: Any) -> str:
    if msg.is_error_frame or msg.is_remote_frame:
        return ""
    return tel.feed(msg.arbitration_id, bytes(msg.data), time.monotonic(), msg.is_extended_id)


def _where(tel: Telemetry, x: float, y: float) -> str:
    d = tel.distance_to(x, y)
    if d is None:
        return "no POSE seen"
    px, py, pt = tel.get("pose_x"), tel.get("pose_y"), tel.get("pose_theta")
    assert px is not None and py is not None and pt is not None
    return f"pose {px:.3f}, {py:.3f}, {pt:.3f} rad; {d:.3f} m to the goal"


def _clear_line(tty: bool) -> None:
    if tty:
        sys.stdout.write("\r" + " " * 78 + "\r")
