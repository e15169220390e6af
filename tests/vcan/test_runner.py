"""The VM runner itself, from the host: CMD's exit status and output come back exactly.

This gates CI (``.ci/run`` runs the vcan tier through the runner), so a runner that
swallowed a failure would hide every other failure.  Each case boots the VM (~4 s under
TCG).  The tests skip where the VM has not been prepared (``tests/vcan/run-in-vm.sh
--prepare``) and fail instead under CANDRIVE_REQUIRE_VM=1, which ``.ci/run`` sets.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

from tests.conftest import ROOT
from tests.vcan.tools import skip_unless

# each case boots the VM: a busybox boot takes ~4 s under TCG; systemd as PID 1 takes
# much longer, and beside a CPU load of 2x the cores it took over the suite's default
# 120 s.  A case may take as long as the runner's own limit, plus the VM's shutdown.
RUN_TIMEOUT_S = 300
pytestmark = [pytest.mark.slow, pytest.mark.timeout(RUN_TIMEOUT_S + 30)]

RUNNER = ROOT / "tests" / "vcan" / "run-in-vm.sh"
VM_FAILED = 86


def _prepared() -> str | None:
    cache = Path(
        os.environ.get("CANDRIVE_VM_CACHE")
        or Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "candrive-vm"
    )
    if shutil.which("qemu-system-x86_64") is None:
        return "qemu-system-x86_64 is not installed (tests/vcan/run-in-vm.sh --prepare)"
    if not list(cache.glob("*/vmlinux")) or not list(cache.glob("*/initramfs.cpio.gz")):
        return f"no VM kernel in {cache} (tests/vcan/run-in-vm.sh --prepare)"
    return None


@pytest.fixture(autouse=True)
def _need_vm() -> None:
    skip_unless(_prepared(), "CANDRIVE_REQUIRE_VM", "the VM runner")


def run(*cmd: str, **env: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(RUNNER), *cmd],
        capture_output=True,
        text=True,
        timeout=RUN_TIMEOUT_S,
        env={**os.environ, **env},
        cwd=ROOT,
    )


def test_false_inside_fails_the_host_command() -> None:
    r = run("false")
    assert r.returncode == 1, (r.stdout, r.stderr)
    assert "guest exit status 1" in r.stderr


def test_exit_status_and_output_come_back_exactly() -> None:
    r = run("sh", "-c", "echo out; echo err >&2; ip -br link show vcan0; exit 7")
    assert r.returncode == 7, (r.stdout, r.stderr)
    lines = r.stdout.splitlines()
    assert lines[:2] == ["out", "err"]  # no carriage returns, nothing before CMD's output
    assert lines[2].startswith("vcan0") and "UP" in lines[2]
    assert "Power down" not in r.stdout + r.stderr  # ended through isa-debug-exit
    # the guest has no network card: only lo and vcan0
    r = run("sh", "-c", "ls /sys/class/net | sort | tr '\\n' ' '")
    assert r.returncode == 0 and r.stdout.split() == ["lo", "vcan0"], (r.stdout, r.stderr)


def test_a_vm_failure_is_its_own_exit_code() -> None:
    r = run("true", CANDRIVE_VM_QEMU="false")  # QEMU "fails" at once
    assert r.returncode == VM_FAILED
    assert "VM failure" in r.stderr


def test_systemd_mode_boots_systemd_with_two_can_controllers() -> None:
    r = run(
        "--systemd",
        "sh",
        "-c",
        "cat /proc/1/comm; ls /sys/class/net | sort | tr '\\n' ' '; echo;"
        " readlink /sys/class/net/can0/device/driver; systemctl is-active systemd-journald;"
        " exit 5",
    )
    assert r.returncode == 5, (r.stdout, r.stderr)
    lines = r.stdout.splitlines()
    assert lines[0] == "systemd", lines  # PID 1
    assert lines[1].split() == ["can0", "can1", "lo"], lines  # no vcan0, no network card
    assert lines[2].endswith("/kvaser_pci"), lines  # a real controller driver
    assert lines[3] == "active", lines
    assert "systemd started CMD at guest uptime" in r.stderr
