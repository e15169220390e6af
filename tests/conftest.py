"""Shared fixtures and helpers for the candrive test suite."""

from __future__ import annotations

import atexit
import dataclasses
import os
import shutil
import socket
import tempfile
import uuid
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, settings

from candrive.config import (
    CanConfig,
    Config,
    ControlConfig,
    RobotConfig,
    StateConfig,
)
from candrive.control.articulated import ArticulatedParams
from candrive.control.goto_pose import DiffParams
from candrive.kinds import KINDS, articulated, differential

# Hypothesis: in CI a fixed, derandomized search (the same examples every run, so a
# result never depends on luck); at a desk a random one; a deeper random search on demand
# (``CANDRIVE_FUZZ=1``, see docs/development.md), apart from the default loop.
_SLOW_OK = [HealthCheck.too_slow]
settings.register_profile("ci", deadline=None, suppress_health_check=_SLOW_OK, derandomize=True)
settings.register_profile("dev", deadline=None, suppress_health_check=_SLOW_OK)
settings.register_profile("fuzz", deadline=None, suppress_health_check=_SLOW_OK, max_examples=2000)
if os.environ.get("CANDRIVE_FUZZ"):
    settings.load_profile("fuzz")
else:
    settings.load_profile("ci" if os.environ.get("CI") else "dev")

ROOT = Path(__file__).resolve().parent.parent

# No test, and nothing a test starts, may touch the user's real pose file: the default
# state file (``$XDG_STATE_HOME/candrive/pose.json``) points into a scratch directory for
# the whole session, subprocesses included.
STATE_HOME = Path(tempfile.mkdtemp(prefix="candrive-test-state-"))
os.environ["XDG_STATE_HOME"] = str(STATE_HOME)
# nor the user's cache (``candrive replay`` caches role maps there); the VM runner's
# prepared kernel and images stay where its README puts them
os.environ.setdefault(
    "CANDRIVE_VM_CACHE",
    str(Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "candrive-vm"),
)
CACHE_HOME = Path(tempfile.mkdtemp(prefix="candrive-test-cache-"))
os.environ["XDG_CACHE_HOME"] = str(CACHE_HOME)
# both scratch folders go with the session (a suite run leaves nothing in /tmp)
for _scratch in (STATE_HOME, CACHE_HOME):
    atexit.register(shutil.rmtree, _scratch, ignore_errors=True)
os.environ.pop("STATE_DIRECTORY", None)


def notify_socket(tmp: Path, abstract: bool) -> tuple[socket.socket, str]:
    """A bound datagram socket standing in for systemd's NOTIFY_SOCKET, and its address
    as systemd writes it (``@name`` for the abstract namespace)."""
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    if abstract:
        name = f"candrive-test-{uuid.uuid4().hex}"
        sock.bind("\0" + name)
        return sock, "@" + name
    addr = str(tmp / "notify.sock")
    sock.bind(addr)
    return sock, addr


def to_raw(value: int, bits: int, signed: bool) -> int:
    """An integer counter value as the bus carries it: wrapped to the signal's range."""
    m = 1 << bits
    v = value % m
    if signed and v >= m >> 1:
        v -= m
    return v


def counter_frames(
    increments: Iterable[tuple[int, int]],
    *,
    start: int = 0,
    bits: int = 32,
    signed: bool = True,
    t0_us: int = 1_000_000,
    period_us: int = 10_000,
) -> Iterator[tuple[int, int, int]]:
    """(t_us, raw_l, raw_r) frames: a baseline at ``start``, then one frame per increment."""
    cl = cr = start
    t = t0_us
    yield t, to_raw(cl, bits, signed), to_raw(cr, bits, signed)
    for a, b in increments:
        cl += a
        cr += b
        t += period_us
        yield t, to_raw(cl, bits, signed), to_raw(cr, bits, signed)


@pytest.fixture
def root() -> Path:
    return ROOT


def write_config(
    tmp: Path,
    kind: str = "differential",
    *,
    edit: dict[str, object] | None = None,
    dbc_text: str | None = None,
    raw_yaml: str | None = None,
) -> Path:
    """A copy of a shipped config in ``tmp`` (with its DBC), with dotted-key edits;
    ``kind`` ``cia402`` / ``odrive``: the differential robot with CiA 402 drives / ODrive
    axes; ``exotic``: tests/data/exotic.yaml (README's bring-up example).

    An edit value of ``DELETE`` removes the key.
    """
    import yaml

    src, dbc_src = {
        "differential": (ROOT / "config" / "diffdrive.yaml", ROOT / "dbc" / "diffdrive.dbc"),
        "articulated": (ROOT / "config" / "articulated.yaml", ROOT / "dbc" / "articulated.dbc"),
        # CiA 402 wheel drives
        "cia402": (
            ROOT / "config" / "diffdrive-cia402.yaml",
            ROOT / "dbc" / "candrive-canopen-host.dbc",
        ),
        # ODrive axes
        "odrive": (ROOT / "config" / "diffdrive-odrive.yaml", ROOT / "dbc" / "candrive-host.dbc"),
        "exotic": (ROOT / "tests" / "data" / "exotic.yaml", ROOT / "tests" / "data" / "exotic.dbc"),
    }[kind]
    dbc = tmp / dbc_src.name
    dbc.write_text(dbc_text if dbc_text is not None else dbc_src.read_text())
    cfg_path = tmp / "robot.yaml"
    if raw_yaml is not None:
        cfg_path.write_text(raw_yaml)
        return cfg_path
    data = yaml.safe_load(src.read_text())
    data["can"]["dbc"] = dbc.name
    if "drive" in data and "eds" in data["drive"]:
        data["drive"]["eds"] = str(ROOT / "eds" / "cia402-wheel.eds")
    _edit(data, edit)
    cfg_path.write_text(yaml.safe_dump(data, sort_keys=False))
    return cfg_path


def _edit(data: dict[str, Any], edit: dict[str, object] | None) -> None:
    for key, value in (edit or {}).items():
        node = data
        parts = key.split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        if value is DELETE:
            node.pop(parts[-1], None)
        else:
            node[parts[-1]] = value


DELETE = object()


def j1939_config(
    tmp: Path, src: Path | None = None, *, edit: dict[str, object] | None = None
) -> Path:
    """A copy of a J1939 config (default the shipped wheel loader) in ``tmp``, its DBC
    files where they are, its state file in ``tmp``, with dotted-key edits as
    :func:`write_config`'s."""
    import yaml

    src = src or ROOT / "config" / "wheel-loader-j1939.yaml"
    data = yaml.safe_load(src.read_text())
    dbc = data["can"]["dbc"]
    data["can"]["dbc"] = [str((src.parent / d).resolve()) for d in dbc]
    data.setdefault("state", {})["file"] = str(tmp / "pose.json")
    _edit(data, edit)
    path = tmp / src.name
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def config_of(
    kind: str = "differential",
    *,
    robot: dict[str, Any] | None = None,
    control: dict[str, Any] | None = None,
) -> Config:
    """A :class:`Config` built from the config dataclasses' own defaults (the kind's
    control defaults applied as the loader applies them), with keyword overrides."""
    return Config(
        path=Path("<test>"),
        robot=RobotConfig(kind=kind, **(robot or {})),
        can=CanConfig(dbc=(Path("<test>.dbc"),)),
        control=ControlConfig(**{**KINDS[kind].facts.control_defaults, **(control or {})}),
        state=StateConfig(file=Path("<test>.pose")),
    )


def diff_params(**control: Any) -> DiffParams:
    """The differential controller's parameters for the default config (+ ``control``)."""
    return differential.controller_params(config_of("differential", control=control))


def articulated_params(**tuning: Any) -> ArticulatedParams:
    """The articulated controller's parameters for the default config (+ tuning)."""
    return dataclasses.replace(articulated.controller_params(config_of("articulated")), **tuning)


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    """Where the vcan tier is required (inside the VM runner), a skip is a failure."""
    if not os.environ.get("CANDRIVE_REQUIRE_VCAN"):
        return
    reporter = session.config.pluginmanager.get_plugin("terminalreporter")
    skipped = reporter.stats.get("skipped", []) if reporter is not None else []
    if skipped and session.exitstatus == 0:
        session.exitstatus = pytest.ExitCode.TESTS_FAILED
