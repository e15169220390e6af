"""candrive sim as a process: feedback at the DBC cycle, the truth log, the count on exit."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import ROOT


@pytest.mark.parametrize("cfg", ["diffdrive.yaml", "articulated.yaml"])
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
    time.sleep(2.0)
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=10)
    assert p.returncode == 0, err
    sent = int(out.split("sent ")[1].split()[0])
    cycle = 0.01 if cfg == "diffdrive.yaml" else 0.02
    assert sent > 0.5 / cycle  # feedback at the DBC cycle time (after start-up)
    rows = truth.read_text().splitlines()
    assert rows[0] == "t,x,y,theta" and len(rows) > 20
