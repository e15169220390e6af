"""candrive sim as a process: feedback at the DBC cycle, the truth log, the count on exit."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from tests.conftest import ROOT


@pytest.mark.parametrize("cfg", ["diffdrive.yaml", "articulated.yaml", "skid-steer.yaml"])
@pytest.mark.slow
def test_sim_runs_and_reports(tmp_path: Path, cfg: str) -> None:
    truth = tmp_path / "truth.csv"
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "candrive",
            "sim",
            "--config",
            str(ROOT / "config" / cfg),
            "--interface",
            "virtual",
            "--channel",
            "sim-cli-test",
            "--truth-log",
            str(truth),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    # wait on the truth log (a row every 20 ms of simulated motion), not on wall time:
    # on a loaded machine the start alone can take seconds
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if truth.exists() and len(truth.read_text().splitlines()) > 50:
            break
        time.sleep(0.05)
    time.sleep(0.5)
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=30)
    assert p.returncode == 0, err
    sent = int(out.split("sent ")[1].split()[0])
    cycle = 0.02 if cfg == "articulated.yaml" else 0.01
    rows = len(truth.read_text().splitlines()) - 1
    # feedback at the DBC cycle: about one frame per cycle of the time the truth covers
    # (a row per 20 ms), within what a starved process can lag
    assert sent >= 0.5 * rows * 0.02 / cycle, (sent, rows)
    rows = truth.read_text().splitlines()
    assert rows[0] == "t,x,y,theta" and len(rows) > 20


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
@pytest.mark.slow
def test_the_cia402_sim_ends_on_a_signal_and_reports(tmp_path: Path, sig: int) -> None:
    """The CiA 402 drives' loop ends on SIGINT or SIGTERM, exit 0, with its report (the
    handler sets a lock-free flag: tests/test_signals.py)."""
    truth = tmp_path / "truth.csv"
    p = subprocess.Popen(
        [sys.executable, "-m", "candrive", "sim", "--config",
         str(ROOT / "config" / "diffdrive-cia402.yaml"), "--interface", "virtual",
         "--channel", f"sim-cia402-{sig}", "--truth-log", str(truth)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    deadline = time.monotonic() + 60
    while not (truth.exists() and len(truth.read_text().splitlines()) > 20):
        assert time.monotonic() < deadline and p.poll() is None, p.stderr
        time.sleep(0.05)
    p.send_signal(sig)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 0, err
    # the two drives' heartbeats (0x700 + node ID) at least
    assert re.search(r"sent [1-9]\d* drive frames \(.*0x70[0-9A-F]: [1-9]", out), out


def test_sim_without_kernel_can_says_what_to_load() -> None:
    """This kernel has no AF_CAN: one line that says so and how to load it, exit 1."""
    import socket as _socket

    try:
        _socket.socket(_socket.AF_CAN, _socket.SOCK_RAW, _socket.CAN_RAW).close()
        pytest.skip("this kernel has CAN: the message is for kernels without it")
    except OSError:
        pass
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "candrive",
            "sim",
            "--config",
            str(ROOT / "config" / "diffdrive.yaml"),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 1
    assert "no SocketCAN support" in r.stderr and "modprobe can can_raw" in r.stderr
    assert "internal error" not in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("where", ["nowhere/truth.csv", "."])
def test_a_truth_log_that_cannot_be_written_is_bad_usage(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], where: str
) -> None:
    """Not "cannot open the bus: FileNotFoundError" after the bus opened."""
    from candrive.cli import main

    cfg = ROOT / "config" / "diffdrive.yaml"
    rc = main(["sim", "--config", str(cfg), "--interface", "virtual",
               "--truth-log", str(tmp_path / where)])  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("candrive: --truth-log: ") and "bus" not in err, err


@pytest.mark.parametrize(
    ("args", "said"),
    [
        (["--dm1", "x,red"], "T must be seconds"),
        (["--dm1", "1"], "expected T,LAMPS"),
        (["--dm1", "1,blue"], "unknown lamp 'blue'"),
        (["--dm1", "1,red,127"], "a code is SPN:FMI"),
        (["--dm1", "1,red,127:32"], "FMI 0–31"),
        (["--address-clash", "1,sideways"], "expected T,lower or T,higher"),
        (["--address-clash=-1,lower"], "T must be >= 0"),
        (["--dm1-source", "300", "--dm1", "1,red"], "address 0–253"),
    ],
)
def test_sim_j1939_options_are_checked(
    args: list[str], said: str, capsys: pytest.CaptureFixture[str]
) -> None:
    from candrive.cli import main

    cfg = str(ROOT / "config" / "wheel-loader-j1939.yaml")
    assert main(["sim", "--config", cfg, "--interface", "virtual", *args]) == 2
    assert said in capsys.readouterr().err


def test_sim_j1939_options_need_a_j1939_node(capsys: pytest.CaptureFixture[str]) -> None:
    from candrive.cli import main

    cfg = str(ROOT / "config" / "articulated.yaml")
    assert main(["sim", "--config", cfg, "--address-clash", "1,lower"]) == 2
    assert "can.j1939.name" in capsys.readouterr().err
    assert main(["sim", "--config", cfg, "--dm1", "1,red"]) == 2
    assert "--dm1-source" in capsys.readouterr().err


def test_the_sim_options_build_the_ecus() -> None:
    import argparse

    from candrive.commands.sim import j1939_ecus
    from candrive.robot import load_config, load_robot

    cfg = load_config(ROOT / "config" / "wheel-loader-j1939.yaml")
    args = argparse.Namespace(
        dm1=["5,red+amber,127:3,177:0:4", "9,off"], address_clash=["3,higher"], dm1_source=None
    )
    ecus = j1939_ecus(args, cfg, load_robot(cfg))
    assert ecus.ecu is not None and ecus.ecu.sa == 0x03
    (t1, r1), (t2, r2) = ecus.plan
    assert (t1, r1.lamps, r1.codes) == (
        5.0,
        frozenset({"red", "amber"}),
        ((127, 3, 1), (177, 0, 4)),
    )
    assert (t2, r2.lamps, r2.codes) == (9.0, frozenset(), ())
    assert [(c.t, c.lower) for c in ecus.clashes] == [(3.0, False)]


def _drive_args(*argv: str) -> Any:
    import argparse

    from candrive.commands import sim

    p = argparse.ArgumentParser()
    sub = p.add_subparsers()
    sim.add_subparser(sub)
    return p.parse_args(["sim", "--config", "x.yaml", *argv])


def test_the_drive_options_as_injections_and_start_conditions() -> None:
    from candrive.commands.sim import drive_faults
    from candrive.sim import canopen_drive as cd

    args = _drive_args(
        "--drive-fault", "2.5,left,2310",
        "--drive-power-loss", "4,right,1.5",
        "--drive-sto", "6,left",
        "--drive-sto", "7,right,0.5",
        "--drive-warning", "1,left,0x4210",
        "--drive-heartbeat-stop", "8,right",
        "--drive-hang", "9,left",
        "--drive-silent", "rear",
        "--drive-abort", "left,6060",
        "--drive-abort", "left,1016,1,08000022",
        "--drive-start-fault", "right,5530",
        "--drive-start-quickstop", "left",
    )  # fmt: skip
    schedule, conditions = drive_faults(args, ["left", "right", "rear"])
    assert sorted(schedule, key=lambda s: s.t_s) == [
        cd.Scheduled(1.0, "left", cd.DriveWarning(0x4210, 1.0)),
        cd.Scheduled(2.5, "left", cd.Fault(0x2310)),
        cd.Scheduled(4.0, "right", cd.PowerLoss(1.5)),
        cd.Scheduled(6.0, "left", cd.SafeTorqueOff(None)),
        cd.Scheduled(7.0, "right", cd.SafeTorqueOff(0.5)),
        cd.Scheduled(8.0, "right", cd.HeartbeatStop()),
        cd.Scheduled(9.0, "left", cd.Hang()),
    ]
    assert conditions == {
        "rear": {"silent": True},
        "left": {
            "aborts": {(0x6060, None): 0x06020000, (0x1016, 1): 0x08000022},
            "start_quick_stop": True,
        },
        "right": {"start_fault": 0x5530},
    }
    _, conditions = drive_faults(_drive_args("--drive-start-fault", "left"), ["left"])
    assert conditions == {"left": {"start_fault": 0x1000}}


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--drive-fault", "1,left"], "--drive-fault takes T,WHEEL,CODE, got '1,left'"),
        (
            ["--drive-fault", "1,middle,2310"],
            "no drive for wheel 'middle' (drive.nodes: left, right)",
        ),
        (["--drive-fault", "soon,left,2310"], "--drive-fault: T must be a number, got 'soon'"),
        (["--drive-fault=-1,left,2310"], "--drive-fault: T must be >= 0, got '-1'"),
        (["--drive-fault", "1,left,overcurrent"], "CODE must be a number"),
        (["--drive-fault", "1,left,12345"], "--drive-fault: CODE must fit 16 bits"),
        (["--drive-sto", "1,left,nan"], "SECONDS must be >= 0"),
        (["--drive-abort", "left,6060,300"], "--drive-abort: CODE must fit 8 bits, got '300'"),
        (["--drive-silent", "left,right"], "--drive-silent takes WHEEL"),
    ],
)
def test_a_bad_drive_option_is_bad_usage(argv: list[str], message: str) -> None:
    from candrive.commands.sim import drive_faults
    from candrive.errors import UsageError

    with pytest.raises(UsageError) as e:
        drive_faults(_drive_args(*argv), ["left", "right"])
    assert message in str(e.value) and e.value.exit_code == 2


def test_drive_options_need_cia402_drives(capsys: pytest.CaptureFixture[str]) -> None:
    from candrive.cli import main

    cfg = ROOT / "config" / "diffdrive.yaml"
    rc = main(["sim", "--config", str(cfg), "--interface", "virtual",
               "--drive-fault", "1,left,2310"])  # fmt: skip
    err = capsys.readouterr().err
    assert (
        rc == 2 and "--drive-fault needs simulated drives (drive.profile: cia402 or odrive)" in err
    ), err


def test_cia402_wheels_the_plant_cannot_have_are_a_config_error(tmp_path: Path) -> None:
    from candrive.commands.sim import _run_cia402
    from candrive.errors import ConfigError
    from candrive.sim.cia402_robot import Cia402Setup
    from tests.conftest import config_of

    cfg = config_of("differential")
    args = _drive_args("--interface", "virtual")
    args.truth_log = None
    for nodes in ({"left": 1, "middle": 2}, {"left": 3, "right": 3}):
        with pytest.raises(ConfigError) as e:
            _run_cia402(args, cfg, Cia402Setup(nodes))
        assert e.value.exit_code == 78 and e.value.where == "drive.nodes"
