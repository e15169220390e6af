"""candrive replay: known poses, fast path ≡ reference path, formats, errors."""

from __future__ import annotations

import itertools
import json
import math
import random
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from candrive.cli import main
from candrive.logs import replay as replay_mod
from candrive.logs.candump import parse_candump_line
from candrive.logs.replay import IntervalStats, ReplayOptions, iter_rows_csv
from candrive.odometry import DiffGeometry, DiffOdometry
from candrive.robot import load_config
from tests.conftest import ROOT, write_config
from tests.logsynth import (
    JOINT,
    T0_US,
    Line,
    art_log_lines,
    art_motion,
    art_split_events,
    art_split_log_lines,
    diff_log_lines,
    diff_motion,
    enc_frame,
    machine_joint,
    machine_speed,
    machine_state,
    python_can_messages,
    reference_articulated_split,
    reference_diff,
    wrapping_start,
    write_log,
)
from tests.replay_rig import assert_paths_agree

DIFF_CFG = ROOT / "config" / "diffdrive.yaml"
ART_CFG = ROOT / "config" / "articulated.yaml"
EXOTIC_CFG = ROOT / "tests" / "data" / "exotic.yaml"
SPLIT_CFG = ROOT / "tests" / "data" / "articulated-split.yaml"  # speed 20 ms, joint 50 ms


def run_json(capsys: pytest.CaptureFixture[str], *args: str) -> dict:
    rc = main(["replay", *args, "--json"])
    out = capsys.readouterr().out
    assert rc == 0
    return json.loads(out.strip().splitlines()[-1])


@pytest.mark.parametrize("log", ["diffdrive_wrap", "articulated"])
@pytest.mark.parametrize("fast", [True, False])
def test_shipped_logs_reproduce_the_known_pose(
    capsys: pytest.CaptureFixture[str], log: str, fast: bool
) -> None:
    """Each known pose with the config its file names (articulated.json named the
    shipped config but held the seed config's pose)."""
    known = json.loads((ROOT / "tests" / "data" / f"{log}.json").read_text())
    args = ["--config", str(ROOT / known["config"]), str(ROOT / "tests" / "data" / f"{log}.log")]
    j = run_json(capsys, *args, *([] if fast else ["--no-fast"]))
    for k in ("x", "y"):
        assert abs(j["final_pose"][k] - known["final_pose"][k]) <= 1e-9
    assert abs(j["final_pose"]["theta"] - known["final_pose"]["theta"]) <= 1e-9
    assert j["updates"] == known["updates"]
    assert math.isclose(j["distance_m"], known["distance_m"], rel_tol=1e-12)
    assert j["fast_path"] is fast and j["fallback_frames"] == 0
    if "gaps" in known:
        assert j["gaps"] == known["gaps"]


def test_shipped_diff_log_really_wraps() -> None:
    known = json.loads((ROOT / "tests" / "data" / "diffdrive_wrap.json").read_text())
    values = []
    for line in (ROOT / "tests" / "data" / "diffdrive_wrap.log").read_text().splitlines():
        m = parse_candump_line(line)
        if m is not None and m.arbitration_id == 0x100:
            values.append(int.from_bytes(m.data[:4], "little", signed=True))
    assert values[0] == known["start_count"] or values[0] - (1 << 32) == known["start_count"]
    jumps = [abs(b - a) for a, b in itertools.pairwise(values)]
    assert max(jumps) > 2**31  # the raw signed value jumps across the wrap


def every_class_lines(rng: random.Random, kind: str) -> list[Line]:
    """A log that carries every frame class of the contract, and malformed lines."""
    out: list[Line] = []
    t = T0_US
    if kind == "differential":
        incs = diff_motion(seed=rng.randrange(1000), nframes=1500)
        frames = list(diff_log_lines(incs, start_count=wrapping_start(incs), seed=3))
    else:
        frames = list(art_log_lines(art_motion(rng.randrange(1000), 800, 200_000), seed=4))
    fb_id = 0x100 if kind == "differential" else 0x110
    last_fb: Line | None = None
    for i, ln in enumerate(frames):
        out.append(ln)
        t = ln.t_us
        if ln.can_id == fb_id:
            last_fb = ln
        r = rng.random()
        if i % 97 == 5:
            out.append(Line(t + 1, 0x080, bytes(8), error=True))  # python-can's bus error
            out.append(Line(t + 2, 0x004, bytes(8), error=True))  # a controller-class error
        elif i % 97 == 11:
            out.append(Line(t + 1, fb_id, b"", remote=True))
        elif i % 97 == 17:
            out.append(Line(t + 1, fb_id, bytes(12), fd=True))
        elif i % 97 == 23:
            out.append(Line(t + 1, fb_id, bytes(8), extended=True))
        elif i % 97 == 29:
            out.append(Line(t + 1, 0x180, bytes(8)))
            out.append(Line(t + 2, 0x200 if kind == "differential" else 0x210, bytes(8)))
        elif i % 97 == 31:
            out.append(Line(t + 1, fb_id, b""))
            out.append(Line(t + 2, fb_id, bytes(5)))
        elif i % 97 == 37:
            out.append(Line(t + 1, 0x301, bytes([7])))  # Command outside the table
            out.append(Line(t + 2, 0x300, bytes(6) + (32000).to_bytes(2, "little")))
            if kind == "articulated":
                out.append(Line(t + 3, 0x110, machine_state(100, 16000)))  # |φ| ≥ π/2
        elif i % 97 == 41 and last_fb is not None:
            out.append(Line(t, fb_id, last_fb.data))  # same timestamp: non_monotonic
        elif i % 97 == 47 and kind == "differential" and last_fb is not None:
            # a corrupted frame, never two in a row
            out.append(Line(t + 5000, fb_id, enc_frame(123456789, -5)))
        elif i % 97 == 53:
            out.append(
                Line(
                    t + 1,
                    0x300,
                    (1500).to_bytes(3, "little", signed=True)
                    + (-2500).to_bytes(3, "little", signed=True)
                    + (3000).to_bytes(2, "little", signed=True),
                )
            )
            out.append(Line(t + 2, 0x301, bytes([1])))
        elif i % 97 == 59:
            out.append(
                Line(
                    t + 1,
                    0x302,
                    (10000).to_bytes(3, "little", signed=True)
                    + (-4000).to_bytes(3, "little", signed=True)
                    + (15000).to_bytes(2, "little", signed=True),
                )
            )
        elif i % 97 == 67:
            out.append(Line(t + 1, 0x301, bytes([4])))  # RESET_POSE
        elif i % 97 == 71:
            out.append(Line(0, 0, b"", raw="this is not a candump line"))
            out.append(Line(0, 0, b"", raw=f"({t / 1e6:.6f}) can0 1G0#00"))
            out.append(Line(0, 0, b"", raw=""))
        elif i % 97 == 73:
            out.append(Line(t + 3, 0x18FEF100, bytes(8), extended=True))
        del r
    return out


def compare_paths(
    capsys: pytest.CaptureFixture[str],
    tmp_path: Path,
    cfg: Path,
    logs: list[Path],
    extra: tuple[str, ...] = (),
) -> tuple[dict, dict]:
    fast_csv, ref_csv = tmp_path / "fast.csv", tmp_path / "ref.csv"
    fast = run_json(capsys, "--config", str(cfg), *map(str, logs), "--csv", str(fast_csv), *extra)
    ref = run_json(
        capsys, "--config", str(cfg), *map(str, logs), "--csv", str(ref_csv), "--no-fast", *extra
    )
    assert fast["fast_path"] is True and ref["fast_path"] is False
    assert fast["fallback_frames"] == 0
    assert fast["frames"] == ref["frames"]
    assert fast["updates"] == ref["updates"] and fast["gaps"] == ref["gaps"]
    a = list(iter_rows_csv(fast_csv))
    b = list(iter_rows_csv(ref_csv))
    assert len(a) == len(b) == fast["updates"]
    for ra, rb in zip(a, b, strict=True):
        assert ra[0] == rb[0]
        assert abs(ra[1] - rb[1]) <= 1e-9 and abs(ra[2] - rb[2]) <= 1e-9
        assert abs(math.remainder(ra[3] - rb[3], 2 * math.pi)) <= 1e-9
    assert a[-1][1:3] == pytest.approx(
        (fast["final_pose"]["x"], fast["final_pose"]["y"]), abs=1e-12
    )
    assert fast["interval_p50_s"] == ref["interval_p50_s"]
    assert math.isclose(fast["distance_m"], ref["distance_m"], rel_tol=1e-12, abs_tol=1e-12)
    return fast, ref


@pytest.mark.parametrize("kind", ["differential", "articulated"])
def test_fast_equals_reference_with_every_frame_class(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, kind: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    log = tmp_path / "all.log"
    write_log(log, every_class_lines(random.Random(5), kind))
    cfg = DIFF_CFG if kind == "differential" else ART_CFG
    monkeypatch.setattr(replay_mod, "CHUNK_BYTES", 4096)  # many chunk boundaries
    fast, _ = compare_paths(capsys, tmp_path, cfg, [log])
    counts = fast["frames"]
    expected = {
        "error_frame",
        "remote",
        "fd_unexpected",
        "extended_collision",
        "unknown_id",
        "own_output",
        "empty",
        "wrong_dlc",
        "out_of_range",
        "non_monotonic",
        "feedback",
        "command_input",
        "malformed_line",
    }
    if kind == "differential":
        expected.add("glitch")
    assert {k for k, v in counts.items() if v} == expected
    assert set(counts) == {c.value for c in replay_mod.FrameClass}


def test_fast_equals_reference_split_feedback(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """One message per wheel, 24-bit unsigned counters (one LE unaligned, one BE), wrapping."""
    rng = random.Random(9)
    incs = diff_motion(seed=3, nframes=3000, per_frame_max=400)
    lines: list[Line] = []
    peak = max(itertools.accumulate(a for a, _ in incs))
    low = min(itertools.accumulate(a for a, _ in incs))
    # the left counter crosses the 24-bit wrap during the run (up or down)
    cl = cr = (1 << 24) - peak // 2 if peak >= -low else -low // 2
    t = T0_US
    for k, (a, b) in enumerate([(0, 0), *incs]):
        cl += a
        cr += b
        left = (((cl % (1 << 24)) << 4) | 0x3).to_bytes(8, "little")
        right = (cr % (1 << 24)).to_bytes(3, "big") + bytes(5)
        order = [(0x101, left), (0x102, right)]
        if rng.random() < 0.5:
            order.reverse()
        for j, (cid, d) in enumerate(order):
            lines.append(Line(t + j * 137, cid, d))
        if k % 50 == 7:
            lines.append(Line(t + 400, 0x101, left))  # a newer duplicate value, same counts
        if k % 201 == 100:
            lines.append(Line(t + 500, 0x102, (12345).to_bytes(3, "big") + bytes(5)))  # glitch
        if rng.random() < 0.3:
            lines.append(Line(t + 900, 0x555, bytes(4)))
        t += 10_000
    log = tmp_path / "split.log"
    write_log(log, lines)
    fast, _ = compare_paths(capsys, tmp_path, EXOTIC_CFG, [log])
    assert fast["frames"]["glitch"] > 0
    assert fast["updates"] > 2900


@pytest.mark.slow
def test_split_articulated_log_reproduces_the_two_message_reference(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Speed and joint angle from two ECUs at 20 ms and 50 ms, with a gap and the joint
    message silent for a while: both paths give the mpmath reference within 1 µm.  The
    silence is no gap: speed events keep coming 20 ms apart, integrated with the held
    joint angle."""
    events = art_split_events(seed=21, seconds=120.0, timeout_us=250_000)
    log = tmp_path / "split.log"
    write_log(log, art_split_log_lines(events))
    ref = reference_articulated_split(events, 1.5, 2.0, 0.001, 0.0001, 250_000, True)
    monkeypatch.setattr(replay_mod, "CHUNK_BYTES", 1 << 14)  # many chunk boundaries
    fast, slow = compare_paths(capsys, tmp_path, SPLIT_CFG, [log])
    for j in (fast, slow):
        assert math.hypot(j["final_pose"]["x"] - ref["x"], j["final_pose"]["y"] - ref["y"]) <= 1e-6
        assert abs(math.remainder(j["final_pose"]["theta"] - ref["theta"], 2 * math.pi)) <= 1e-9
        assert j["updates"] == ref["updates"] and j["gaps"] == ref["gaps"]
        assert math.isclose(j["distance_m"], ref["distance_m"], rel_tol=1e-9)
        assert j["frames"]["feedback"] == len(events) and j["frames"]["non_monotonic"] == 0
    joint_t = [t for t, which, _ in events if which == JOINT]
    assert max(b - a for a, b in itertools.pairwise(joint_t)) > 3 * 250_000  # the silence
    # one gap, where both messages are silent for the timeout + 80 ms; every event from
    # the baseline (the first joint frame, after one speed frame) on is an update
    assert ref["gaps"] == 1 and ref["updates"] == len(events) - 1 == 8361
    assert ref["distance_m"] > 100


@st.composite
def split_log(draw: st.DrawFn) -> list[Line]:
    """Two-message feedback as a log can hold it: any interleaving, equal timestamps,
    late frames of either message (late in their own message, or only against the
    other's), gaps, out-of-range joint angles, short frames and other traffic."""
    t = T0_US
    out: list[Line] = []
    for _ in range(draw(st.integers(1, 150))):
        t += draw(st.sampled_from([0, 0, 1, 5_000, 20_000, 20_000, 50_000, 400_000]))
        tt = t - draw(st.sampled_from([0] * 10 + [1, 15_000, 60_000]))
        r = draw(st.integers(0, 19))
        if r < 9:
            out.append(Line(tt, 0x110, machine_speed(draw(st.integers(-3000, 3000)))))
        elif r < 17:
            out.append(Line(tt, 0x118, machine_joint(draw(st.integers(-16000, 16000)))))
        elif r == 17:
            out.append(Line(tt, draw(st.sampled_from([0x110, 0x118])), bytes(1)))  # wrong DLC
        elif r == 18:
            out.append(Line(tt, 0x555, bytes(3)))
        else:
            out.append(Line(tt, 0x302, bytes(8)))  # SET_POSE to the origin, in its place
    return out


@settings(max_examples=40)
@given(split_log(), st.sampled_from([1 << 9, 1 << 12, 1 << 20]))
@pytest.mark.slow
def test_fast_equals_reference_two_message_articulated(
    tmp_path_factory: pytest.TempPathFactory, lines: list[Line], chunk: int
) -> None:
    """The numpy path (classify_arrays → feedback_batch → feed_split_batch) and the
    reference path (frame by frame) agree class for class and row for row."""
    tmp = tmp_path_factory.mktemp("split")
    log = tmp / "mixed.log"
    write_log(log, lines)
    assert_paths_agree(load_config(SPLIT_CFG), log, chunk)


def _damaged_log(
    tmp_path: Path, log: str, fid: str, after: int, damage: Callable[[list[str]], list[str]]
) -> tuple[str, Path, Path]:
    """A shipped log with the lines from its first ``fid`` line after line ``after`` on
    damaged, and the log without that line: (its config, damaged, without)."""
    known = json.loads((ROOT / "tests" / "data" / f"{log}.json").read_text())
    lines = (ROOT / "tests" / "data" / f"{log}.log").read_text().splitlines()
    if after < 0:
        after += len(lines)
    i = next(k for k in range(after, len(lines)) if f" {fid}#" in lines[k])
    assert lines[i].startswith("(1765") and len(lines) - i > 3000
    damaged, without = tmp_path / "damaged.log", tmp_path / "without.log"
    damaged.write_text("\n".join(lines[:i] + damage(lines[i:])) + "\n")
    without.write_text("\n".join(lines[:i] + lines[i + 1 :]) + "\n")
    return str(ROOT / known["config"]), damaged, without


@pytest.mark.parametrize(
    ("log", "fid"), [("diffdrive_wrap", "100"), ("articulated", "110")], ids=["diff", "art"]
)
def test_one_far_future_timestamp_costs_its_line_only(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, log: str, fid: str
) -> None:
    """A feedback line whose timestamp's first digit changed (1765… → 2765…): that line
    is non_monotonic and the 3000 lines after it integrate as if it were not there
    (before, every one of them was non_monotonic), on both paths."""
    cfg, odd, without = _damaged_log(
        tmp_path, log, fid, -3200, lambda rest: ["(2" + rest[0][2:], *rest[1:]]
    )
    ref = run_json(capsys, "--config", cfg, str(without))
    for extra in ([], ["--no-fast"]):
        j = run_json(capsys, "--config", cfg, str(odd), *extra)
        assert j["frames"]["non_monotonic"] == 1 and j["updates"] == ref["updates"]
        assert j["gaps"] == ref["gaps"] and j["duration_s"] == ref["duration_s"]
        for k in ("x", "y", "theta"):
            assert abs(j["final_pose"][k] - ref["final_pose"][k]) <= 1e-9
    assert_paths_agree(load_config(cfg), odd, 4096)


def test_a_clock_step_back_in_a_log_costs_one_line(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """Every timestamp from some line on 10 s earlier (the recorder's clock stepped):
    one feedback line is lost, the counts integrate across the step (one gap), and the
    pose is that of the log without the line."""

    def earlier(rest: list[str]) -> list[str]:
        out = []
        for ln in rest:
            t, tail = ln[1:].split(")", 1)
            out.append(f"({float(t) - 10:.6f}){tail}")
        return out

    cfg, stepped, without = _damaged_log(tmp_path, "diffdrive_wrap", "100", 4000, earlier)
    ref = run_json(capsys, "--config", cfg, str(without))
    fast, _ = compare_paths(capsys, tmp_path, Path(cfg), [stepped])
    assert fast["frames"]["non_monotonic"] == 1 and fast["updates"] == ref["updates"]
    assert fast["gaps"] == ref["gaps"] + 1
    for k in ("x", "y", "theta"):
        assert abs(fast["final_pose"][k] - ref["final_pose"][k]) <= 1e-9
    assert_paths_agree(load_config(cfg), stepped, 4096)


def test_multiple_logs_carry_the_pose_with_a_new_baseline(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    incs = diff_motion(seed=12, nframes=1200)
    a, b = tmp_path / "a.log", tmp_path / "b.log"
    write_log(a, diff_log_lines(incs[:600], 1000, seed=1))
    # the drive was power-cycled: the second log's counters start elsewhere
    write_log(b, diff_log_lines(incs[600:], -77_777, seed=2, t0_us=T0_US + 7_000_000))
    both = run_json(capsys, "--config", str(DIFF_CFG), str(a), str(b))
    whole = run_json(capsys, "--config", str(DIFF_CFG), str(tmp_path / "a.log"))
    assert both["updates"] == 601 + 601
    compare_paths(capsys, tmp_path, DIFF_CFG, [a, b])
    del whole


def test_set_pose_and_reset_are_applied_unless_odometry_only(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    incs = [(50, 50)] * 100
    lines = list(diff_log_lines(incs, 0, other_ratio=0.0))
    sp = Line(
        lines[50].t_us + 1,
        0x302,
        (5000).to_bytes(3, "little", signed=True)
        + (6000).to_bytes(3, "little", signed=True)
        + (15708).to_bytes(2, "little", signed=True),
    )
    log = tmp_path / "sp.log"
    write_log(log, [*lines[:51], sp, *lines[51:]])
    j = run_json(capsys, "--config", str(DIFF_CFG), str(log))
    # 50 frames after SET_POSE (5, 6, 1.5708): 50 × 50 counts × 1e-4 m along 1.5708 rad
    assert j["final_pose"]["x"] == pytest.approx(5.0 + 0.25 * math.cos(1.5708), abs=1e-9)
    assert j["final_pose"]["y"] == pytest.approx(6.0 + 0.25 * math.sin(1.5708), abs=1e-9)
    o = run_json(capsys, "--config", str(DIFF_CFG), str(log), "--odometry-only")
    assert o["final_pose"]["x"] == pytest.approx(0.5, abs=1e-12)
    s = run_json(capsys, "--config", str(DIFF_CFG), str(log), "--odometry-only", "--start=-1,2,0")
    assert s["final_pose"]["x"] == pytest.approx(-0.5, abs=1e-12)
    assert s["final_pose"]["y"] == pytest.approx(2.0, abs=1e-12)
    compare_paths(capsys, tmp_path, DIFF_CFG, [log])


def test_log_channel_filter(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    incs = [(40, 40)] * 200
    lines = list(diff_log_lines(incs, 0, other_ratio=0.0))
    noise = [Line(ln.t_us + 3, 0x100, enc_frame(999_999, 3), channel="can1") for ln in lines]
    log = tmp_path / "ch.log"
    write_log(log, sorted([*lines, *noise], key=lambda ln: ln.t_us))
    j = run_json(capsys, "--config", str(DIFF_CFG), str(log), "--log-channel", "can0")
    assert j["frames"]["glitch"] == 0 and j["updates"] == 201
    assert j["final_pose"]["x"] == pytest.approx(200 * 40e-4, abs=1e-12)
    compare_paths(capsys, tmp_path, DIFF_CFG, [log], ("--log-channel", "can0"))
    # by default channels are ignored, and the other bus's frames are glitches
    j2 = run_json(capsys, "--config", str(DIFF_CFG), str(log))
    assert j2["frames"]["glitch"] > 0


@pytest.mark.parametrize("suffix", [".log", ".log.gz", ".asc", ".blf", ".csv", ".trc"])
def test_every_log_format(capsys: pytest.CaptureFixture[str], tmp_path: Path, suffix: str) -> None:
    msgs = python_can_messages()
    path = tmp_path / f"x{suffix}"
    with can.Logger(str(path)) as writer:
        for m in msgs:
            writer.on_message_received(m)
    j = run_json(capsys, "--config", str(DIFF_CFG), str(path), "--no-fast")
    assert j["updates"] == 400
    assert j["frames"]["unknown_id"] == 40
    o = DiffOdometry(DiffGeometry(0.4, 1e-4, 1.0), cycle_us=10_000, feedback_timeout_us=200_000)
    for m in msgs:
        if m.arbitration_id == 0x100:
            o.feed(
                round(m.timestamp * 1e6),
                int.from_bytes(m.data[:4], "little", signed=True),
                int.from_bytes(m.data[4:], "little", signed=True),
            )
    assert j["final_pose"]["x"] == pytest.approx(o.pose.x, abs=1e-12)
    assert j["final_pose"]["theta"] == pytest.approx(o.pose.theta, abs=1e-12)
    ref = run_json(capsys, "--config", str(DIFF_CFG), str(path))
    for k in ("x", "y", "theta"):
        assert ref["final_pose"][k] == pytest.approx(j["final_pose"][k], abs=1e-9)
    assert ref["frames"] == j["frames"]
    assert ref["fast_path"] is suffix.startswith(".log")


def test_malformed_line_counted_or_strict(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    lines = list(diff_log_lines([(10, 10)] * 20, 0, other_ratio=0.0))
    bad = Line(0, 0, b"", raw="(1765500000.05) can0 100#ZZ")
    log = tmp_path / "m.log"
    write_log(log, [*lines[:5], bad, *lines[5:]])
    j = run_json(capsys, "--config", str(DIFF_CFG), str(log))
    assert j["frames"]["malformed_line"] == 1 and j["updates"] == 21
    for extra in ([], ["--no-fast"]):
        rc = main(["replay", "--config", str(DIFF_CFG), str(log), "--strict", *extra])
        err = capsys.readouterr().err
        assert rc == 65
        assert err.startswith(f"candrive: {log}: line 6: malformed candump line")


def test_malformed_line_in_csv_log(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    path = tmp_path / "x.csv"
    with can.Logger(str(path)) as w:
        for m in python_can_messages(50):
            w.on_message_received(m)
    text = path.read_text().splitlines()
    text.insert(10, "garbage,line")
    path.write_text("\n".join(text) + "\n")
    j = run_json(capsys, "--config", str(DIFF_CFG), str(path))
    assert j["frames"]["malformed_line"] == 1 and j["updates"] == 50
    rc = main(["replay", "--config", str(DIFF_CFG), str(path), "--strict"])
    assert rc == 65
    assert capsys.readouterr().err.startswith(f"candrive: {path}: line 11: malformed csv line")


@pytest.mark.slow
def test_exit_codes(tmp_path: Path) -> None:
    def run(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "candrive", "replay", *args],
            capture_output=True,
            text=True,
            check=False,
        )

    r = run("--config", str(DIFF_CFG), str(tmp_path / "missing.log"))
    assert r.returncode == 66
    assert r.stderr.strip() == f"candrive: {tmp_path / 'missing.log'}: no such file"
    (tmp_path / "x.bin").write_bytes(b"\x00")
    r = run("--config", str(DIFF_CFG), str(tmp_path / "x.bin"))
    assert r.returncode == 65 and "unknown log format" in r.stderr
    (tmp_path / "bad.blf").write_bytes(b"not a blf file at all" * 10)
    r = run("--config", str(DIFF_CFG), str(tmp_path / "bad.blf"))
    assert r.returncode == 65 and str(tmp_path / "bad.blf") in r.stderr
    r = run("--config", str(tmp_path / "none.yaml"), str(tmp_path / "x.bin"))
    assert r.returncode == 78


def test_human_summary(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["replay", "--config", str(DIFF_CFG), str(ROOT / "tests/data/diffdrive_wrap.log")])
    out = capsys.readouterr().out
    assert rc == 0
    for needle in (
        "final pose",
        "distance",
        "feedback",
        "interval p50",
        "p99",
        "frames",
        "unknown_id",
        "feedback 6001",
    ):
        assert needle in out


def test_json_keys(capsys: pytest.CaptureFixture[str]) -> None:
    j = run_json(capsys, "--config", str(DIFF_CFG), str(ROOT / "tests/data/diffdrive_wrap.log"))
    assert set(j) == {
        "final_pose",
        "distance_m",
        "duration_s",
        "updates",
        "frames",
        "gaps",
        "feedback_rate_hz",
        "interval_p50_s",
        "interval_p99_s",
        "fast_path",
        "fallback_frames",
    }
    assert j["duration_s"] == pytest.approx(60.0)
    assert j["feedback_rate_hz"] == pytest.approx(6001 / 60.0)
    assert j["interval_p50_s"] == pytest.approx(0.01)


@pytest.mark.slow
def test_plot_writes_png(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    png = tmp_path / "t.png"
    rc = main(
        [
            "replay",
            "--config",
            str(ART_CFG),
            str(ROOT / "tests/data/articulated.log"),
            "--plot",
            str(png),
        ]
    )
    capsys.readouterr()
    assert rc == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_plot_without_matplotlib_says_how_to_install(tmp_path: Path) -> None:
    code = (
        "import sys; sys.modules['matplotlib'] = None; from candrive.cli import main; "
        f"sys.exit(main(['replay', '--config', {str(DIFF_CFG)!r}, "
        f"{str(ROOT / 'tests/data/diffdrive_wrap.log')!r}, '--plot', "
        f"{str(tmp_path / 'p.png')!r}]))"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert r.returncode == 2  # as README says: a usage error, before the work
    assert "pip install 'candrive[plot]'" in r.stderr


WRAP_LOG = ROOT / "tests" / "data" / "diffdrive_wrap.log"


@pytest.mark.parametrize(
    ("option", "name", "says"),
    [
        ("--csv", "{log}", "--csv: {log} is an input of this run"),
        ("--csv", "{link}", "--csv: {link} is an input of this run"),
        ("--csv", "{tmp}", "is a directory, not a file"),
        ("--csv", "{tmp}/nowhere/x.csv", "--csv: no such directory: {tmp}/nowhere"),
        ("--plot", "{tmp}/x.txt", "--plot: x.txt: .txt is not an image format; give one of"),
        ("--plot", "{tmp}/nowhere/x.png", "--plot: no such directory: {tmp}/nowhere"),
        ("--plot", "{log}", "--plot: drive.log: .log is not an image format"),
        ("--plot", "{tmp}/drive.png", "--plot: {tmp}/drive.png is an input of this run"),
    ],
)
def test_outputs_that_cannot_be_written_are_usage_errors_before_the_work(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], option: str, name: str, says: str
) -> None:
    """Never an internal error, and never an input overwritten (``--csv drive.log``
    destroyed the log)."""
    log = tmp_path / "drive.log"
    log.write_bytes(WRAP_LOG.read_bytes())
    link = tmp_path / "link.csv"
    link.symlink_to(log)
    (tmp_path / "drive.png").symlink_to(log)
    fill = {"log": str(log), "link": str(link), "tmp": str(tmp_path)}
    rc = main(["replay", "--config", str(DIFF_CFG), str(log), option, name.format(**fill)])
    err = capsys.readouterr().err
    assert rc == 2 and says.format(**fill) in err and "internal error" not in err, err
    assert log.read_bytes() == WRAP_LOG.read_bytes()


def test_csv_to_a_stream_is_written_in_place_and_the_json_follows_it(tmp_path: Path) -> None:
    """``--csv /dev/stdout`` (here /dev/fd/1, stdout a file): the rows, then the JSON, in
    that file; a link to a device (``/dev/null``) stays a link."""
    out = tmp_path / "out.txt"
    with open(out, "w") as f:
        r = subprocess.run(
            [sys.executable, "-m", "candrive", "replay", "--config", str(DIFF_CFG),
             str(WRAP_LOG), "--csv", "/dev/fd/1", "--json"],
            stdout=f, stderr=subprocess.PIPE, text=True, timeout=120,
        )  # fmt: skip
    assert r.returncode == 0, r.stderr
    lines = out.read_text().splitlines()
    assert lines[0] == "timestamp,x,y,theta" and len(lines) == 6001 + 2
    assert json.loads(lines[-1])["updates"] == 6001
    null = tmp_path / "null.csv"
    null.symlink_to("/dev/null")
    assert main(["replay", "--config", str(DIFF_CFG), str(WRAP_LOG), "--csv", str(null)]) == 0
    assert null.is_symlink()


def test_plot_says_where_it_wrote(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    png = tmp_path / "p.svg"
    assert main(["replay", "--config", str(DIFF_CFG), str(WRAP_LOG), "--plot", str(png)]) == 0
    assert f"candrive replay: wrote the plot to {png}" in capsys.readouterr().err
    assert png.read_text().lstrip().startswith("<?xml")  # the format its suffix names


@pytest.mark.parametrize("seed", range(5))
def test_interval_percentiles_equal_numpy(seed: int) -> None:
    rng = np.random.default_rng(seed)
    v = rng.integers(9000, 11000, size=rng.integers(1, 5000))
    s = IntervalStats()
    for part in np.array_split(v, 7):
        s.add(part)
    for q in (50, 99, 0, 100, 37.5):
        assert s.percentile_s(q) == pytest.approx(float(np.percentile(v * 1e-6, q)), abs=1e-15)


def test_replay_never_touches_the_state_file(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """Neither the library entry point nor the CLI reads, writes or creates state.file."""
    state = tmp_path / "pose.json"
    cfg_path = write_config(tmp_path, edit={"state.file": str(state)})
    cfg = load_config(cfg_path)
    assert cfg.state.file == state
    log = ROOT / "tests/data/diffdrive_wrap.log"
    res = replay_mod.replay(cfg, [log], ReplayOptions())
    assert res.updates == 6001
    assert not state.exists()
    run_json(capsys, "--config", str(cfg_path), str(log))
    assert not state.exists()
    state.write_text("not json at all")  # a replay that read it would fail or change it
    state.chmod(0o000)
    try:
        j = run_json(capsys, "--config", str(cfg_path), str(log), "--no-fast")
    finally:
        state.chmod(0o600)
    assert j["updates"] == 6001 and j["final_pose"]["x"] == pytest.approx(res.final_pose.x)
    assert state.read_text() == "not json at all"


@pytest.mark.slow
@settings(max_examples=300)
@given(
    st.lists(
        st.tuples(
            st.integers(-(2**53) + 1, 2**53 - 1),
            st.floats(allow_nan=True, allow_infinity=True),
            st.floats(-1e-3, 1e-3),
            st.floats(-4.0, 4.0, allow_subnormal=True),
        ),
        max_size=40,
    )
)
def test_csv_rows_equal_repr(rows: list[tuple[int, float, float, float]]) -> None:
    """The CSV writer (orjson where installed) writes every value exactly as repr()."""
    t = np.array([r[0] for r in rows], np.int64) / 1e6
    cols = [np.array([r[i] for r in rows], np.float64) for i in (1, 2, 3)]
    want = "".join(",".join(repr(float(c[k])) for c in (t, *cols)) + "\n" for k in range(len(rows)))
    assert replay_mod.csv_rows(t, *cols) == want


@pytest.mark.slow
def test_csv_rows_equal_repr_in_bulk() -> None:
    rng = np.random.default_rng(3)
    n = 200_000
    e = rng.integers(1023 - 16, 1023 + 56, n).astype(np.uint64)
    bits = (e << np.uint64(52)) | rng.integers(0, 2**52, n, dtype=np.uint64)
    v = bits.view(np.float64) * np.where(rng.random(n) < 0.5, -1.0, 1.0)
    v[::97] = 0.0
    t = rng.integers(0, 2**52, n) / 1e6
    x, y = v, np.roll(v, 1)
    rows = zip(t.tolist(), x.tolist(), y.tolist(), strict=True)
    want = "".join(f"{a!r},{b!r},{c!r}\n" for a, b, c in rows)
    assert replay_mod.csv_rows(t, x, y) == want


def test_csv_rows_without_orjson(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(replay_mod, "_load_orjson", lambda: None)
    t = np.array([1.5, 2e-5]), np.array([-0.0, 1e16])
    assert replay_mod.csv_rows(*t) == "1.5,-0.0\n2e-05,1e+16\n"


@pytest.mark.slow
def test_the_wrong_config_says_which_ids_the_logs_held(tmp_path: Path) -> None:
    """The articulated log replayed with the differential config: nothing to integrate,
    and a hint naming the feedback expected and the IDs seen most, on both paths."""
    for extra in ([], ["--no-fast"]):
        r = subprocess.run(
            [sys.executable, "-m", "candrive", "replay", "--config", str(DIFF_CFG),
             str(ROOT / "tests" / "data" / "articulated.log"), "--json", *extra],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert r.returncode == 65, r.stderr  # nothing to integrate: bad data, not success
        assert r.stderr.startswith(
            "candrive: no feedback in these logs: the config expects WHEEL_ENCODERS (0x100)"
        )
        assert "the IDs seen most were 0x110 ×3000" in r.stderr
        assert json.loads(r.stdout.strip().splitlines()[-1])["updates"] == 0  # and its summary


@pytest.mark.parametrize("extra", [[], ["--no-fast"]])
def test_a_log_recorded_without_candump_l_says_so(tmp_path: Path, extra: list[str]) -> None:
    """On both paths (the reference path said nothing), and with -t a timestamps."""
    log = tmp_path / "plain.log"
    log.write_text(
        "".join(f"  can0  100   [8]  E8 03 00 00 {k:02X} 03 00 00\n" for k in range(50))
        + "".join(f" (1765500000.{k:06d})  can0  100   [2]  E8 03\n" for k in range(50))
    )
    r = subprocess.run(
        [sys.executable, "-m", "candrive", "replay", "--config", str(DIFF_CFG), str(log),
         *extra],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 65 and "record with 'candump -L'" in r.stderr, r.stderr
    assert "candump's default output format, not candump -L's" in r.stdout  # each line's


def test_a_log_channel_that_matches_nothing_is_no_feedback(
    capsys: pytest.CaptureFixture[str],
) -> None:
    rc = main(["replay", "--config", str(DIFF_CFG), str(WRAP_LOG), "--log-channel", "can9"])
    err = capsys.readouterr().err
    assert rc == 65
    assert "on channel 'can9' (--log-channel); they hold no frames on that channel" in err


# CAN FD ------------------------------------------------------------------------------

FD_CFG = ROOT / "config" / "diffdrive-fd.yaml"


def fd_robot_lines(incs: list[tuple[int, int]], start: int, seed: int) -> tuple[list[Line], dict]:
    """The FD robot's log (docs/protocol.md, "Frame classes"): 16-byte FD feedback with
    the counters in bytes 8–15, sent at every FD length from 16 up (DLC 10–15, padded
    with noise), among FD and classic traffic of other nodes and, on our IDs, frames of
    the wrong kind: classic feedback, a 12-byte FD feedback frame (DLC 9: wrong_dlc), FD
    frames on the classic host messages, classic and FD wheel commands."""
    rng = random.Random(seed)
    lines: list[Line] = []
    cl = cr = start
    t = T0_US
    want = {"fd_unexpected": 0, "wrong_dlc": 0, "own_output": 0, "unknown_id": 0}

    def fb(t_us: int, left: int, right: int, length: int, flags: int = 1) -> Line:
        head = bytes(rng.randrange(256) for _ in range(8))
        pad = bytes(rng.randrange(256) for _ in range(length - 16))
        return Line(t_us, 0x100, head + enc_frame(left, right) + pad, fd=True, fd_flags=flags)

    lengths = [16, 20, 24, 32, 48, 64]
    lines.append(fb(t, cl, cr, 16))
    for k, (a, b) in enumerate(incs):
        t += 10_000
        cl += a
        cr += b
        lines.append(fb(t, cl, cr, lengths[k % len(lengths)], flags=k % 4))
        bogus = enc_frame(cl + 5000, cr - 7000)  # implausible nowhere, wrong everywhere
        if k % 37 == 3:  # a classic frame on the FD feedback ID
            lines.append(Line(t + 1, 0x100, bogus))
            want["fd_unexpected"] += 1
        if k % 41 == 5:  # DLC 9: 12 bytes, shorter than the 16-byte message
            lines.append(Line(t + 2, 0x100, bytes(4) + bogus, fd=True, fd_flags=1))
            want["wrong_dlc"] += 1
        if k % 43 == 7:  # an FD frame on a classic message's ID: a goal, a RESET_POSE
            lines.append(Line(t + 3, 0x300, bytes(8), fd=True, fd_flags=1))
            lines.append(Line(t + 4, 0x301, bytes([4]), fd=True))
            want["fd_unexpected"] += 2
        if k % 47 == 9:  # our FD command from another node; and a classic one
            lines.append(Line(t + 5, 0x200, bytes(12), fd=True, fd_flags=1))
            lines.append(Line(t + 6, 0x200, bytes(8)))
            want["own_output"] += 1
            want["fd_unexpected"] += 1
        if k % 5 == 0:  # other nodes' FD and classic traffic on an FD bus
            n = rng.choice([*lengths, 0, 3, 8, 12])
            lines.append(Line(t + 7, 0x2A0, bytes(rng.randrange(256) for _ in range(n)), fd=True))
            lines.append(Line(t + 8, 0x3F5, bytes(rng.randrange(9))))
            want["unknown_id"] += 2
    return lines, want


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2])
def test_fd_robot_replay_equals_the_mpmath_reference(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, seed: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Both paths, on the FD robot's log with every FD length and the wrong frame kinds
    on our IDs, give the pose mpmath computes from the accepted counts (1e-9 m)."""
    incs = diff_motion(seed=seed, nframes=2500)
    lines, want = fd_robot_lines(incs, wrapping_start(incs), seed)
    log = tmp_path / "fd.log"
    write_log(log, lines)
    monkeypatch.setattr(replay_mod, "CHUNK_BYTES", 8192)  # FD and classic chunks both
    fast, ref = compare_paths(capsys, tmp_path, FD_CFG, [log])
    cfg = load_config(FD_CFG)
    exact = reference_diff(incs, cfg.robot.meters_per_count, cfg.robot.wheel_separation_m)
    for j in (fast, ref):
        assert j["frames"]["feedback"] == len(incs) + 1
        for cls, n in want.items():
            assert j["frames"][cls] == n, cls
        assert j["frames"]["malformed_line"] == 0 and j["frames"]["command_input"] == 0
        p = j["final_pose"]
        assert abs(p["x"] - exact["x"]) <= 1e-9 and abs(p["y"] - exact["y"]) <= 1e-9
        assert abs(math.remainder(p["theta"] - exact["theta"], 2 * math.pi)) <= 1e-9
        assert math.isclose(j["distance_m"], exact["distance_m"], rel_tol=1e-12)


def test_a_classic_config_keeps_calling_every_fd_frame_unexpected(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """On a classic robot an FD frame is fd_unexpected whatever its ID, as before CAN FD
    messages existed: of the FD robot's log only its classic frames count."""
    incs = diff_motion(seed=4, nframes=300)
    lines, _ = fd_robot_lines(incs, 0, 4)
    log = tmp_path / "fd.log"
    write_log(log, lines)
    fast, _ = compare_paths(capsys, tmp_path, DIFF_CFG, [log])
    n_fd = sum(ln.fd for ln in lines)
    classic_fb = sum(not ln.fd and ln.can_id == 0x100 for ln in lines)
    f = fast["frames"]
    assert f["fd_unexpected"] == n_fd > 0
    assert f["feedback"] + f["glitch"] == classic_fb > 0
    assert f["own_output"] == sum(not ln.fd and ln.can_id == 0x200 for ln in lines) > 0
