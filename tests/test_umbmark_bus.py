"""``candrive calibrate umbmark`` through the running daemon: the square driven by goals on
the bus, the operator's answers on stdin (here: the plant's truth, the robot put back on
the start mark by moving the simulated plant there)."""

from __future__ import annotations

import io
import json
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from candrive.cli import main
from candrive.kinematics import Pose
from tests.bus_rig import background, rig_config
from tests.calibration_rig import diff_plant
from tests.conftest import ROOT

PLANT = diff_plant(counter_start=2**31 - 3000, seed=1)


class Operator(io.TextIOBase):
    """stdin: Enter when asked to place the robot (it is moved to the mark), then where
    the plant truly stopped.

    The plant is stepped by the simulator on the rig's loop thread, and a step reads the
    pose and writes it back: a move from this thread could land between the two and be
    overwritten by the pose from before it.  So the move and the read are done on the
    rig's loop, between two steps."""

    def __init__(self, box: dict[str, Any]) -> None:
        self.box = box
        self.k = 0

    def _on_rig_loop(self, fn: Callable[[], str]) -> str:
        done = threading.Event()
        out: list[str] = []

        def call() -> None:
            out.append(fn())
            done.set()

        self.box["loop"].call_soon_threadsafe(call)
        assert done.wait(30.0), "the rig's loop did not run the operator's move"
        return out[0]

    def readline(self, size: int = -1) -> str:  # type: ignore[override]
        self.k += 1
        plant = self.box["node"].plant
        if self.k % 2 == 1:

            def place() -> str:
                plant.pose = Pose(0.0, 0.0, 0.0)
                return "\n"

            return self._on_rig_loop(place)
        return self._on_rig_loop(lambda: f"{plant.pose.x!r},{plant.pose.y!r}\n")


@pytest.mark.slow
def test_umbmark_over_the_bus(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    # allow_reverse: a corner overshot (a loop held up near the end of a side: the plant
    # keeps the last command meanwhile) is backed into, not corrected by turning round.
    # The half turns there and back would add the wheelbase error twice more to that
    # run, which UMBmark's model of four turns does not explain (docs/calibrating.md,
    # "Overshoots"); two CI runs failed so, with the ccw error's x 5 cm off.
    cfg = rig_config(
        tmp_path,
        v_ahead_mps=0.6,
        v_rot_mps=0.3,
        max_angular_accel_radps2=4.0,
        allow_reverse=True,
    )
    with background(cfg, plant=PLANT) as box:
        ch = box["daemon"].channel
        monkeypatch.setattr("sys.stdin", Operator(box))
        cfg_file = str(ROOT / "config" / "diffdrive.yaml")
        bus = ["--interface", "virtual", "--channel", ch]
        run = ["--side", "0.6", "--runs", "1", "--save-errors", str(tmp_path / "errors.csv")]
        rc = main(["calibrate", "umbmark", "--config", cfg_file, *bus, *run, "--json"])
    out = capsys.readouterr()
    assert rc == 0, out.err
    j = json.loads(out.out.strip().splitlines()[-1])
    assert "the odometry says it stopped at" in out.err and "where did it stop?" in out.err
    assert j["e_d"] < 1 and j["e_b"] > 1  # the larger left wheel, the wider true track
    assert j["e_max_syst_before_m"] > 0.02
    assert j["e_max_syst_after_m"] < j["e_max_syst_before_m"] / 5
    assert (tmp_path / "errors.csv").read_text().count("\n") == 3
