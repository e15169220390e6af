"""``candrive sim``: the plant simulator as a node on a bus (:mod:`candrive.sim.node`),
with J1939 ECUs beside a J1939 machine (:mod:`candrive.sim.j1939_ecu`); for
``drive.profile: cia402``, the robot's CiA 402 drives as CANopen nodes
(:mod:`candrive.sim.cia402_robot`); for ``drive.profile: odrive``, its ODrive axes
(:mod:`candrive.sim.odrive_axis`).

With CiA 402 drives, faults can be injected: T is seconds after the simulator started,
WHEEL a wheel of drive.nodes, CODE an EMCY error code in hex (2310 or 0x2310).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from candrive.commands._common import add_bus, add_config, described
from candrive.errors import CandriveError, ConfigError, UsageError

if TYPE_CHECKING:
    from candrive.sim.canopen_drive import Scheduled

__all__ = ["DRIVE_OPTIONS", "add_subparser", "drive_faults", "run"]

# the fault injection options of CiA 402 drives: option -> (its fields, what it does)
DRIVE_OPTIONS: Mapping[str, tuple[str, str]] = {
    "--drive-fault": (
        "T,WHEEL,CODE",
        "at T, WHEEL's drive faults with EMCY CODE (Fault reaction active, then Fault; "
        "a fault reset clears it); for drive.profile odrive CODE is an error flag of the "
        "firmware by name (CURRENT_LIMIT_VIOLATION) or hex axis flags",
    ),
    "--drive-power-loss": (
        "T,WHEEL,SECONDS",
        "at T, WHEEL's drive loses power for SECONDS, then boots again with its defaults",
    ),
    "--drive-sto": (
        "T,WHEEL[,SECONDS]",
        "at T, WHEEL's safe-torque-off input drops, for SECONDS (default: for good): "
        "Switch on disabled, EMCY 5441",
    ),
    "--drive-warning": (
        "T,WHEEL,CODE[,SECONDS]",
        "at T, WHEEL's drive warns with EMCY CODE and statusword bit 7 for SECONDS (1)",
    ),
    "--drive-heartbeat-stop": (
        "T,WHEEL",
        "at T, WHEEL's drive stops its heartbeat (and otherwise works on)",
    ),
    "--drive-hang": (
        "T,WHEEL",
        "at T, WHEEL's drive hangs: no frame in or out, its wheel stopped",
    ),
    "--drive-silent": ("WHEEL", "WHEEL's node never answers (a drive that is not there)"),
    "--drive-abort": (
        "WHEEL,INDEX[,SUB[,CODE]]",
        "WHEEL's drive aborts SDO requests for object INDEX (hex), sub-index SUB (default: "
        "all) with abort CODE (hex, default 06020000: object does not exist)",
    ),
    "--drive-start-fault": (
        "WHEEL[,CODE]",
        "WHEEL's drive starts in Fault, with EMCY CODE (hex, default 1000: generic error)",
    ),
    "--drive-start-quickstop": (
        "WHEEL",
        "WHEEL's drive starts in Quick stop active (quick stop option 6: it stays there)",
    ),
}


def add_subparser(sub: Any) -> None:
    p = sub.add_parser("sim", help="the plant simulator as a node on a bus")
    add_config(p)
    add_bus(p)
    p.add_argument("--truth-log", type=Path, metavar="FILE", help="write the true pose (CSV)")
    p.add_argument("--latency", type=float, default=0.02, help="command latency, s (0.02)")
    p.add_argument("--tau", type=float, default=0.02, help="wheel time constant, s (0.02)")
    p.add_argument(
        "--wheel-accel", type=float, default=3.0, help="wheel acceleration limit, m/s² (3.0)"
    )
    p.add_argument("--radius-error-left", type=float, default=0.0, help="e.g. 0.01 for +1 %%")
    p.add_argument("--radius-error-right", type=float, default=0.0, help="as for the left")
    p.add_argument(
        "--wheelbase-error", type=float, default=0.0, help="relative, e.g. 0.02 for +2 %%"
    )
    p.add_argument("--slip", type=float, default=0.0, help="relative random slip per step")
    p.add_argument("--counter-start", type=int, default=0, help="initial counter value")
    p.add_argument("--drop", type=float, default=0.0, help="feedback drop probability")
    p.add_argument("--jitter", type=float, default=0.0, help="timestamp jitter, ± s")
    p.add_argument(
        "--seed", type=int, default=0, help="seed of the random slip, drops and jitter (0)"
    )
    j = p.add_argument_group(
        "J1939 ECUs",
        'a J1939 machine\'s ECUs beside the plant (docs/simulation.md, "J1939 ECUs"); '
        "T is seconds after the simulator starts",
    )
    j.add_argument(
        "--dm1",
        action="append",
        default=[],
        metavar="T,LAMPS[,SPN:FMI[:COUNT]…]",
        help="from T on, the DM1 source reports these lamps (off, or any of red, amber, "
        "protect, mil joined by +) and active codes (count 1 unless given); more than one "
        "code goes over BAM. E.g. 5,red,127:3,177:0; repeatable",
    )
    j.add_argument(
        "--dm1-source",
        type=_address,
        metavar="ADDR",
        help="the DM1 source's address (default: the config's first can.j1939.dm1_sources)",
    )
    j.add_argument(
        "--address-clash",
        action="append",
        default=[],
        metavar="T,lower|higher",
        help="at T, an ECU claims candrive's address (the one candrive's NAME claimed last) "
        "with a NAME lower (it wins: candrive moves or loses its address) or higher "
        "(candrive defends it) than candrive's; repeatable",
    )
    g = p.add_argument_group(
        "simulated drives (drive.profile: cia402; odrive: --drive-fault, --drive-heartbeat-stop)",
        described(__doc__, 1),
    )
    for option, (fields, text) in DRIVE_OPTIONS.items():
        g.add_argument(option, action="append", default=[], metavar=fields, help=text)
    # drive.profile: odrive (the axes of candrive.sim.odrive_axis): --drive-fault's CODE is
    # an error flag of the firmware by name (CURRENT_LIMIT_VIOLATION) or hex axis flags
    od = p.add_argument_group("ODrive axes (drive.profile: odrive)")
    od.add_argument(
        "--error-rate",
        type=float,
        default=0.0,
        metavar="S",
        help="the axes also send their error message (0.6 Get_Error, 0.5 Get_Motor_Error) "
        "every S s (0: never, ODrive's default)",
    )
    od.add_argument(
        "--axis-watchdog",
        type=float,
        default=None,
        metavar="S",
        help="the axes' watchdog (axis.config.watchdog_timeout): closed-loop control "
        "without a message for S s is WATCHDOG_TIMER_EXPIRED (default: off)",
    )
    p.set_defaults(func=run)


_LAMPS = ("red", "amber", "protect", "mil")


def _address(text: str) -> int:
    """A J1939 address, decimal or 0x hex."""
    try:
        return int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"an address 0–253, got {text!r}") from None


def _time(text: str, option: str) -> float:
    try:
        t = float(text)
    except ValueError:
        raise UsageError(f"{option}: T must be seconds, got {text!r}") from None
    if not t >= 0:
        raise UsageError(f"{option}: T must be >= 0, got {text!r}")
    return t


def parse_dm1(text: str) -> tuple[float, Any]:
    """``T,LAMPS[,SPN:FMI[:COUNT]…]`` → (T, the report)."""
    from candrive.sim.j1939_ecu import Dm1Report

    parts = text.split(",")
    if len(parts) < 2:
        raise UsageError(f"--dm1 {text}: expected T,LAMPS[,SPN:FMI…]")
    t = _time(parts[0], "--dm1")
    lamps = frozenset() if parts[1] == "off" else frozenset(parts[1].split("+"))
    bad = sorted(lamps - set(_LAMPS))
    if bad:
        raise UsageError(f"--dm1 {text}: unknown lamp {bad[0]!r} (off, {', '.join(_LAMPS)})")
    codes = []
    for c in parts[2:]:
        f = c.split(":")
        try:
            spn, fmi, oc = int(f[0]), int(f[1]), int(f[2]) if len(f) > 2 else 1
        except (ValueError, IndexError):
            raise UsageError(f"--dm1 {text}: a code is SPN:FMI[:COUNT], got {c!r}") from None
        if len(f) > 3 or not (0 < spn < 1 << 19 and 0 <= fmi < 32 and 0 <= oc < 127):
            raise UsageError(f"--dm1 {text}: {c!r}: SPN 1–524287, FMI 0–31, COUNT 0–126")
        codes.append((spn, fmi, oc))
    return t, Dm1Report(lamps, tuple(codes))


def parse_clash(text: str) -> Any:
    """``T,lower|higher`` → the clash."""
    from candrive.sim.j1939_ecu import ClashSpec

    t, _, side = text.partition(",")
    if side not in ("lower", "higher"):
        raise UsageError(f"--address-clash {text}: expected T,lower or T,higher")
    return ClashSpec(_time(t, "--address-clash"), side == "lower")


def j1939_ecus(args: argparse.Namespace, cfg: Any, robot: Any) -> Any:
    """The ECUs the J1939 options ask for (None without them); a usage error when the
    config cannot have them."""
    from candrive.sim.j1939_ecu import J1939Ecus

    plan = [parse_dm1(d) for d in args.dm1]
    clashes = [parse_clash(c) for c in args.address_clash]
    if not plan and not clashes and args.dm1_source is None:
        return None
    j = cfg.can.j1939
    if clashes and (j.name is None or robot.roles.j1939_address is None):
        raise UsageError(
            "--address-clash needs a config whose candrive claims an address (can.j1939.name)"
        )
    sa = args.dm1_source
    if sa is None and plan:
        if not j.dm1_sources:
            raise UsageError("--dm1: name the source (--dm1-source): the config watches none")
        sa = j.dm1_sources[0]
    if sa is not None and not 0 <= sa <= 253:
        raise UsageError(f"--dm1-source must be an address 0–253, got {sa}")
    name = None if j.name is None else j.name.value
    for c in clashes:
        if name is not None and (name == 0 if c.lower else name == (1 << 64) - 1):
            raise UsageError("--address-clash: no NAME is on that side of candrive's")
    return J1939Ecus(
        candrive_name=name,
        candrive_address=robot.roles.j1939_address,
        dm1_sa=sa,
        plan=plan,
        clashes=clashes,
    )


def _dest(option: str) -> str:
    return option[2:].replace("-", "_")


def _number(text: str, option: str, what: str, *, hex_: bool = False) -> float:
    try:
        value = float(int(text, 16)) if hex_ else float(text)
    except ValueError:
        raise UsageError(f"{option}: {what} must be a number, got {text!r}") from None
    if not 0.0 <= value < float("inf"):
        raise UsageError(f"{option}: {what} must be >= 0, got {text!r}")
    return value


def _code(text: str, option: str, bits: int = 16) -> int:
    code = int(_number(text.removeprefix("0x").removeprefix("0X"), option, "CODE", hex_=True))
    if code >= 1 << bits:
        raise UsageError(f"{option}: CODE must fit {bits} bits, got {text!r}")
    return code


def drive_faults(
    args: argparse.Namespace, wheels: Sequence[str]
) -> tuple[list[Scheduled], dict[str, dict[str, Any]]]:
    """The ``--drive-*`` options as scheduled injections and per-wheel start conditions
    (fields of :class:`candrive.sim.canopen_drive.DriveSpec`); exit 2 on a bad one."""
    from candrive.sim import canopen_drive as cd

    def secs(got: dict[str, str], o: str, default: str | None = None) -> float | None:
        text = got.get("SECONDS", default)
        return None if text is None else _number(text, o, "SECONDS")

    timed: dict[str, Callable[[dict[str, str], str], cd.Injection]] = {
        "--drive-fault": lambda g, o: cd.Fault(_code(g["CODE"], o)),
        "--drive-power-loss": lambda g, o: cd.PowerLoss(secs(g, o) or 0.0),
        "--drive-sto": lambda g, o: cd.SafeTorqueOff(secs(g, o)),
        "--drive-warning": lambda g, o: cd.DriveWarning(
            _code(g["CODE"], o), secs(g, o, "1") or 0.0
        ),
        "--drive-heartbeat-stop": lambda g, o: cd.HeartbeatStop(),
        "--drive-hang": lambda g, o: cd.Hang(),
    }
    schedule: list[Scheduled] = []
    conditions: dict[str, dict[str, Any]] = {}
    for option, got in _given(args, wheels):
        wheel = got["WHEEL"]
        when = conditions.setdefault(wheel, {})
        if option in timed:
            t = _number(got["T"], option, "T")
            schedule.append(cd.Scheduled(t, wheel, timed[option](got, option)))
        elif option == "--drive-silent":
            when["silent"] = True
        elif option == "--drive-start-fault":
            when["start_fault"] = _code(got.get("CODE", "1000"), option)
        elif option == "--drive-start-quickstop":
            when["start_quick_stop"] = True
        else:  # --drive-abort
            sub = None if "SUB" not in got else _code(got["SUB"], option, 8)
            key = (_code(got["INDEX"], option), sub)
            code = _code(got.get("CODE", "06020000"), option, 32)
            when["aborts"] = {**when.get("aborts", {}), key: code}
    return schedule, {w: c for w, c in conditions.items() if c}


def _given(args: argparse.Namespace, wheels: Sequence[str]) -> Iterator[tuple[str, dict[str, str]]]:
    """Each ``--drive-*`` value given, as (option, {field: text}), its wheel checked."""
    for option, (fields, _) in DRIVE_OPTIONS.items():
        shape = fields.replace("[", "").replace("]", "").split(",")
        need = fields.split("[")[0].count(",") + 1
        for text in getattr(args, _dest(option)):
            parts = text.split(",")
            if not need <= len(parts) <= len(shape):
                raise UsageError(f"{option} takes {fields}, got {text!r}")
            got = dict(zip(shape, parts, strict=False))
            if got["WHEEL"] not in wheels:
                raise UsageError(
                    f"{option}: no drive for wheel {got['WHEEL']!r} "
                    f"(drive.nodes: {', '.join(wheels)})"
                )
            yield option, got


def run(args: argparse.Namespace) -> int:
    import logging

    from candrive.robot import load_config, load_robot
    from candrive.shell import outfile
    from candrive.shell.systemd import setup_logging
    from candrive.sim.cia402_robot import setup_of
    from candrive.sim.node import SimNode
    from candrive.sim.parts import sim_part

    cfg = load_config(args.config)
    ecus = j1939_ecus(args, cfg, load_robot(cfg))
    if ecus is not None and cfg.drive.device:
        raise UsageError(
            "the J1939 ECU options are for a J1939 machine, not drives that are devices"
        )
    if args.truth_log is not None:  # before the bus: a directory, no directory, an input
        outfile.target(args.truth_log, "--truth-log", [args.config, *cfg.can.dbc])
    if cfg.drive.profile != "odrive" and (args.error_rate or args.axis_watchdog is not None):
        option = "--error-rate" if args.error_rate else "--axis-watchdog"
        raise UsageError(f"{option} needs ODrive axes (drive.profile: odrive)")
    setup = setup_of(cfg)
    if setup is not None:
        setup_logging(args.verbose)
        # python canopen logs every SDO request and PDO read at INFO: only with -vv
        logging.getLogger("canopen").setLevel(
            logging.DEBUG if args.verbose >= 2 else logging.WARNING
        )
        return _run_cia402(args, cfg, setup)
    if cfg.drive.profile != "odrive":
        given = [o for o in DRIVE_OPTIONS if getattr(args, _dest(o))]
        if given:
            raise UsageError(f"{given[0]} needs simulated drives (drive.profile: cia402 or odrive)")
    setup_logging(args.verbose)
    robot = load_robot(cfg)
    # the wheel options do not apply to an articulated machine; --tau and
    # --wheel-accel act on its speed
    params = sim_part(robot.facts.name).plant_params(cfg, robot.roles, _imperfections(args))
    if cfg.drive.profile == "odrive":  # the axes, on their own CANSimple stack
        return _odrive(args, cfg, params)
    node = SimNode(
        cfg,
        params,
        interface=args.interface or cfg.can.interface,
        channel=args.channel or cfg.can.channel,
        truth_log=args.truth_log,
        ecus=ecus,
    )

    sent = _until_signal(node)
    each = ", ".join(f"0x{fid:X}: {n}" for fid, n in sorted(node.sent_by_id.items()))
    print(f"candrive sim: sent {sent} feedback frames ({each or 'none'})")
    late = [(c, n) for c, n in sorted(node.behind.items(), reverse=True) if n]
    if late:  # starved of CPU: behind its schedule, and it says so
        said = ", ".join(f"{n} of the {c * 1e3:g} ms cycle" for c, n in late)
        print(f"candrive sim: behind its schedule at the end: {said} due and not yet sent")
    return 0


def _until_signal(node: Any) -> int:
    """Run a simulated node (``node.run(stop)``) until SIGTERM or SIGINT; what it
    returns.  A bus that cannot be opened is a CandriveError naming it."""
    import asyncio
    import signal

    import can

    from candrive.shell.bus import why_unavailable

    async def main() -> int:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, stop.set)
        result: int = await node.run(stop)
        return result

    try:
        return asyncio.run(main())
    except (OSError, can.CanError) as e:  # the bus could not be opened
        raise CandriveError(
            f"cannot open the bus: {why_unavailable(e, node.interface, node.channel)}"
        ) from None


def _imperfections(args: argparse.Namespace) -> Any:
    from candrive.sim.parts import Imperfections

    return Imperfections(
        latency_s=args.latency,
        tau_s=args.tau,
        max_accel_mps2=args.wheel_accel,
        radius_error_left=args.radius_error_left,
        radius_error_right=args.radius_error_right,
        wheelbase_error=args.wheelbase_error,
        slip_std=args.slip,
        counter_start=args.counter_start,
        drop_prob=args.drop,
        jitter_s=args.jitter,
        seed=args.seed,
    )


def _run_cia402(args: argparse.Namespace, cfg: Any, setup: Any) -> int:
    """The robot's CiA 402 drives on the bus until SIGTERM or SIGINT."""
    import can

    from candrive.shell.bus import why_unavailable
    from candrive.shell.signals import stop_on_signals
    from candrive.sim.cia402_robot import Cia402Robot

    schedule, conditions = drive_faults(args, list(setup.nodes))
    try:
        robot = Cia402Robot(
            cfg,
            setup,
            _imperfections(args),
            interface=args.interface or cfg.can.interface,
            channel=args.channel or cfg.can.channel,
            schedule=schedule,
            conditions=conditions,
            truth_log=args.truth_log,
        )
    except ValueError as e:  # wheels no side holds, shared node IDs
        raise ConfigError(str(e), file=cfg.path, where="drive.nodes") from None
    try:
        with stop_on_signals() as stop:
            robot.run(stop)
    except (OSError, can.CanError) as e:  # the bus could not be opened
        raise CandriveError(
            f"cannot open the bus: {why_unavailable(e, robot.interface, robot.channel)}"
        ) from None
    sent = robot.sent_by_id
    each = ", ".join(f"0x{fid:03X}: {n}" for fid, n in sorted(sent.items()))
    print(f"candrive sim: sent {sum(sent.values())} drive frames ({each or 'none'})")
    return 0


def _odrive(args: argparse.Namespace, cfg: Any, params: Any) -> int:
    """``candrive sim`` for ``drive.profile: odrive``: an ODrive axis per wheel."""

    from candrive.errors import UsageError
    from candrive.sim.odrive_axis import OdriveSimNode, parse_events

    for option in DRIVE_OPTIONS:
        if option not in ("--drive-fault", "--drive-heartbeat-stop") and getattr(
            args, _dest(option)
        ):
            raise UsageError(f"{option} is for CiA 402 drives; these drives are ODrive axes")
    try:
        events = parse_events(
            args.drive_fault, args.drive_heartbeat_stop, cfg.drive.nodes, cfg.drive.firmware
        )
    except ValueError as e:
        raise UsageError(f"--drive-fault/--drive-heartbeat-stop: {e}") from None
    for name, v in (("--error-rate", args.error_rate), ("--axis-watchdog", args.axis_watchdog)):
        if v is not None and not (v >= 0 and v < 3600):
            raise UsageError(f"{name}: must be in [0, 3600) s, got {v:g}")
    node = OdriveSimNode(
        cfg,
        params,
        interface=args.interface or cfg.can.interface,
        channel=args.channel or cfg.can.channel,
        events=events,
        error_rate_s=args.error_rate,
        watchdog_s=args.axis_watchdog,
        truth_log=args.truth_log,
    )

    sent = _until_signal(node)
    each = ", ".join(f"0x{fid:03X}: {n}" for fid, n in sorted(node.sent_by_id.items()))
    print(f"candrive sim: {sent} encoder cycles of {len(node.axes)} ODrive axes ({each})")
    return 0
