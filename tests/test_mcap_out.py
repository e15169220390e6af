"""``replay --mcap`` and ``demo --mcap``: the files read back with the ``mcap`` library's
own reader (an independent parser of the format)."""

from __future__ import annotations

import io
import json
import math
import sys
from pathlib import Path
from typing import Any

import pytest

from candrive.cli import main
from candrive.logs.replay import iter_rows_csv
from candrive.robot import load_config, load_robot
from tests.conftest import ROOT, write_config
from tests.logsynth import T0_US, Line, enc_frame, write_log

mcap_reader = pytest.importorskip("mcap.reader")

CFG = ROOT / "config" / "diffdrive.yaml"
LOG = ROOT / "tests" / "data" / "diffdrive_wrap.log"
FOXGLOVE_SCHEMAS = {
    "/pose": "foxglove.PoseInFrame",
    "/path": "foxglove.SceneUpdate",
    "/tf": "foxglove.FrameTransform",
    "/log": "foxglove.Log",
}
DECODED = {
    "/feedback": "candrive.Feedback",
    "/command": "candrive.Command",
    "/candrive/pose": "candrive.Pose",
    "/candrive/velocity": "candrive.Velocity",
    "/candrive/status": "candrive.DriveStatus",
    "/host/goal": "candrive.Goal",
    "/host/set_pose": "candrive.SetPose",
    "/host/control": "candrive.DriveControl",
}


def read(path: Path) -> tuple[Any, list[tuple[str, int, dict[str, Any]]]]:
    """The summary, and every message as (topic, log time ns, decoded JSON), in file order."""
    with open(path, "rb") as f:
        r = mcap_reader.make_reader(f)
        summary = r.get_summary()
        msgs = [(ch.topic, m.log_time, json.loads(m.data)) for _, ch, m in r.iter_messages()]
    return summary, msgs


@pytest.fixture(scope="module")
def replayed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("mcap")
    out, csv = d / "r.mcap", d / "r.csv"
    rc = main(["replay", "--config", str(CFG), str(LOG), "--mcap", str(out), "--csv", str(csv)])
    assert rc == 0
    return out, csv


def test_every_channel_has_its_schema_name_and_json_encoding(replayed: tuple[Path, Path]) -> None:
    summary, _ = read(replayed[0])
    got = {
        ch.topic: (summary.schemas[ch.schema_id].name, summary.schemas[ch.schema_id].encoding)
        for ch in summary.channels.values()
    }
    for topic, name in {**FOXGLOVE_SCHEMAS, **DECODED}.items():
        assert got[topic] == (name, "jsonschema"), topic
    assert {ch.message_encoding for ch in summary.channels.values()} == {"json"}
    for s in summary.schemas.values():  # each schema is a JSON schema titled by its name
        assert json.loads(s.data)["title"] == s.name


def test_poses_equal_the_csv_rows(replayed: tuple[Path, Path]) -> None:
    _, msgs = read(replayed[0])
    poses = [(t, m) for topic, t, m in msgs if topic == "/pose"]
    rows = list(iter_rows_csv(replayed[1]))
    assert len(poses) == len(rows) == 6001
    for (t_ns, m), (ts, x, y, th) in zip(poses, rows, strict=True):
        stamp = m["timestamp"]
        assert stamp["sec"] * 1_000_000_000 + stamp["nsec"] == t_ns == round(ts * 1e6) * 1000
        assert m["frame_id"] == "odom"
        p, q = m["pose"]["position"], m["pose"]["orientation"]
        assert (p["x"], p["y"], p["z"]) == (x, y, 0)  # bit for bit through JSON
        assert (q["x"], q["y"]) == (0, 0)
        assert abs(2 * math.atan2(q["z"], q["w"]) - th) <= 1e-15  # the heading, as a quaternion
        assert q["z"] ** 2 + q["w"] ** 2 == pytest.approx(1.0, abs=1e-15)


@pytest.mark.slow
def test_times_are_monotonic_per_channel_and_in_log_time_order(
    replayed: tuple[Path, Path],
) -> None:
    _, msgs = read(replayed[0])
    last: dict[str, int] = {}
    for topic, t, _ in msgs:
        assert t >= last.get(topic, 0), topic
        last[topic] = t
    with open(replayed[0], "rb") as f:
        times = [m.log_time for _, _, m in mcap_reader.make_reader(f).iter_messages()]
    assert times == sorted(times)


def test_feedback_is_decoded_with_measured_wheel_speeds(replayed: tuple[Path, Path]) -> None:
    _, msgs = read(replayed[0])
    fb = [m for topic, _, m in msgs if topic == "/feedback"]
    assert len(fb) == 6001
    assert set(fb[1]) == {"left_count", "left_speed", "right_count", "right_speed"}
    assert fb[0]["left_speed"] is None  # no interval before the first frame
    # the speeds integrate to the distance the replay reports (the mean of both wheels)
    dist = sum(abs(m["left_speed"] + m["right_speed"]) / 2 * 0.01 for m in fb[1:])
    assert dist == pytest.approx(22.427, rel=1e-3)


def test_the_path_is_a_line_strip_ending_at_the_last_pose(replayed: tuple[Path, Path]) -> None:
    _, msgs = read(replayed[0])
    paths = [m for topic, _, m in msgs if topic == "/path"]
    assert len(paths) >= 2
    (entity,) = paths[-1]["entities"]
    assert entity["frame_id"] == "odom" and entity["id"] == "path"
    (line,) = entity["lines"]
    assert line["type"] == 0  # LINE_STRIP
    last = [m for topic, _, m in msgs if topic == "/pose"][-1]["pose"]["position"]
    end = line["points"][-1]
    assert (end["x"], end["y"]) == pytest.approx((last["x"], last["y"]), abs=1e-4)
    tfs = [m for topic, _, m in msgs if topic == "/tf"]
    assert tfs[0]["parent_frame_id"] == "odom" and tfs[0]["child_frame_id"] == "base_link"
    assert 590 <= len(tfs) <= 601  # 10 Hz over 60 s


@pytest.mark.slow
def test_fast_and_reference_paths_write_the_same_messages(
    replayed: tuple[Path, Path], tmp_path: Path
) -> None:
    """The same feedback, and the same poses within the few ulps by which the fast
    path's batch trigonometry may differ from the reference path's."""
    out = tmp_path / "ref.mcap"
    assert main(["replay", "--config", str(CFG), str(LOG), "--no-fast", "--mcap", str(out)]) == 0
    ref, fast = read(out)[1], read(replayed[0])[1]
    for topic in ("/feedback", "/log"):
        assert [m for tp, _, m in ref if tp == topic] == [m for tp, _, m in fast if tp == topic]
    rp = [(t, m["pose"]["position"]) for tp, t, m in ref if tp == "/pose"]
    fp = [(t, m["pose"]["position"]) for tp, t, m in fast if tp == "/pose"]
    assert [t for t, _ in rp] == [t for t, _ in fp]
    for (_, a), (_, b) in zip(rp, fp, strict=True):
        assert (a["x"], a["y"]) == pytest.approx((b["x"], b["y"]), abs=1e-12)


def _rejecting_log(path: Path) -> None:
    t = T0_US
    lines = []
    count = 1000
    for k in range(50):
        t += 10_000
        count += 40
        lines.append(Line(t, 0x100, enc_frame(count, count)))
        if k == 20:
            lines.append(Line(t + 1, 0x100, b"\x01\x02"))  # wrong_dlc
        if k == 30:
            lines.append(Line(t + 2, 0x100, enc_frame(count + 10**6, count)))  # glitch
        if k == 40:
            lines.append(Line(t - 5000, 0x100, enc_frame(count, count)))  # non_monotonic
    write_log(path, lines)


def test_rejected_frames_are_logged_by_class(tmp_path: Path) -> None:
    log, out = tmp_path / "bad.log", tmp_path / "bad.mcap"
    _rejecting_log(log)
    for fast in ([], ["--no-fast"]):
        assert main(["replay", "--config", str(CFG), str(log), *fast, "--mcap", str(out)]) == 0
        logs = [m for topic, _, m in read(out)[1] if topic == "/log"]
        texts = sorted(m["message"] for m in logs)
        assert texts == [
            "rejected frame glitch",
            "rejected frame non_monotonic",
            "rejected frame wrong_dlc: 0x100 WHEEL_ENCODERS",
        ], fast
        assert {m["level"] for m in logs} == {3}  # WARNING
        assert all(m["name"] == "candrive" for m in logs)


def test_device_events_are_logged_with_their_level(tmp_path: Path) -> None:
    from candrive.viz.mcap_out import McapRecorder

    out = tmp_path / "ev.mcap"
    rec = McapRecorder(out, load_robot(load_config(CFG)))
    events = [  # replay's device_events, made up: {timestamp, wheel, event, code, text}
        {
            "timestamp": 12.5,
            "wheel": "left",
            "event": "emcy",
            "code": 0x2310,
            "text": "overcurrent",
        },
        {"timestamp": 10.0, "wheel": "right", "event": "state", "code": None, "text": "enabled"},
        {"timestamp": 13.0, "wheel": "left", "event": "lost", "code": None, "text": "heartbeat"},
        {"timestamp": 14.0, "wheel": "left", "event": "bootup", "code": None, "text": ""},
        {"timestamp": 15.0, "wheel": "0x8C", "event": "dm1", "code": "SPN 190 FMI 2", "text": ""},
    ]
    rec.device_events(events)
    rec.close()
    logs = [(t, m) for topic, t, m in read(out)[1] if topic == "/log"]
    assert [t for t, _ in logs] == [10_000_000_000, 12_500_000_000, 13e9, 14e9, 15e9]
    assert [(m["level"], m["message"]) for _, m in logs] == [
        (2, "right: state: enabled"),
        (4, "left: emcy 0x2310: overcurrent"),
        (4, "left: lost: heartbeat"),
        (3, "left: bootup"),
        (3, "0x8C: dm1 SPN 190 FMI 2"),
    ]
    assert all(m["name"] == "device" for _, m in logs)


@pytest.mark.slow
def test_demo_mcap_holds_truth_goals_commands_and_state_names(tmp_path: Path) -> None:
    out = tmp_path / "demo.mcap"
    assert main(["demo", "--fast", "--mcap", str(out)]) == 0
    summary, msgs = read(out)
    topics = {ch.topic for ch in summary.channels.values()}
    assert {"/truth/pose", "/truth/path", "/goals"} <= topics
    by: dict[str, list[dict[str, Any]]] = {}
    for topic, _, m in msgs:
        by.setdefault(topic, []).append(m)
    assert len(by["/host/goal"]) == 4 and by["/host/goal"][0] == {
        "x": 1.0,
        "y": 0.0,
        "theta": 1.5708,
    }
    assert len(by["/goals"][-1]["entities"][0]["arrows"]) == 4
    cmd = by["/command"][-1]
    assert set(cmd) == {"left_speed_cmd", "right_speed_cmd", "cmd_alive"}
    states = {m["state"] for m in by["/candrive/status"]}
    assert {"IDLE", "DRIVE", "ROTATE_TO_HEADING", "ARRIVED"} <= states
    st = by["/candrive/status"][-1]
    assert st["faults"] == "none" and isinstance(st["state_code"], int)
    log = [m["message"] for m in by["/log"]]
    assert "state IDLE → DRIVE" in log
    # the odometry (the daemon's, replayed) and the truth end near the last goal (0, 0)
    end = by["/pose"][-1]["pose"]["position"]
    true_end = by["/truth/pose"][-1]["pose"]["position"]
    assert math.hypot(end["x"], end["y"]) < 0.02
    assert math.hypot(true_end["x"], true_end["y"]) < 0.05
    assert by["/truth/path"][-1]["entities"][0]["id"] == "truth"


@pytest.mark.slow
def test_a_million_frame_log_opens_from_its_summary(tmp_path: Path) -> None:
    sys.path.insert(0, str(ROOT / "bench"))
    from _common import write_encoder_log

    log, out = tmp_path / "big.log", tmp_path / "big.mcap"
    write_encoder_log(log, 1_000_000, other_ratio=0.0)
    assert main(["replay", "--config", str(CFG), str(log), "--mcap", str(out)]) == 0
    size = out.stat().st_size

    class Counting(io.BufferedReader):
        """A file that counts the bytes read from it."""

        read_bytes = 0

        def read(self, n: int | None = -1) -> bytes:
            b = super().read(n)
            Counting.read_bytes += len(b)
            return b

        def read1(self, n: int = -1) -> bytes:
            b = super().read1(n)
            Counting.read_bytes += len(b)
            return b

    with Counting(io.FileIO(out, "rb")) as f:
        r = mcap_reader.make_reader(f)
        summary = r.get_summary()
        assert summary.statistics.message_count > 2_000_000
        assert summary.statistics.channel_message_counts[1] == 1_000_000  # /pose
        assert len(summary.chunk_indexes) > 10
        assert Counting.read_bytes < size // 100  # the footer and the summary, no scan
        Counting.read_bytes = 0
        mid = (summary.statistics.message_start_time + summary.statistics.message_end_time) // 2
        first = next(r.iter_messages(topics=["/pose"], starting_at=mid))
        assert first[2].log_time >= mid
        assert Counting.read_bytes < size // 20  # one chunk (and the summary), not the file


def test_without_the_extra_mcap_exits_2_with_the_install_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setitem(sys.modules, "mcap", None)  # import mcap raises ImportError
    out = tmp_path / "x.mcap"
    assert main(["replay", "--config", str(CFG), str(LOG), "--mcap", str(out)]) == 2
    err = capsys.readouterr().err
    assert "pip install 'candrive[foxglove]'" in err and "mcap" in err
    assert not out.exists()
    assert main(["demo", "--fast", "--mcap", str(out)]) == 2


def test_mcap_in_a_missing_directory_is_refused_before_the_work(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "nowhere" / "x.mcap"
    assert main(["replay", "--config", str(CFG), str(LOG), "--mcap", str(out)]) == 2
    assert "--mcap: no such directory" in capsys.readouterr().err


@pytest.mark.slow
def test_the_shipped_layout_shows_channels_the_files_have(tmp_path: Path) -> None:
    layout = json.loads((ROOT / "docs" / "foxglove-layout.json").read_text())
    out = tmp_path / "demo.mcap"
    assert main(["demo", "--fast", "--mcap", str(out)]) == 0
    topics = {ch.topic for ch in read(out)[0].channels.values()}
    cfg = layout["configById"]
    three_d = next(v for k, v in cfg.items() if k.startswith("3D!"))
    assert three_d["followTf"] == "odom"
    assert set(three_d["topics"]) <= topics
    paths = [p["value"] for k, v in cfg.items() for p in v.get("paths", [])]
    for p in paths:
        topic = p.split(".")[0]
        assert topic in topics, p
    fields = {p for p in paths if p.startswith(("/command.", "/feedback.", "/candrive/status."))}
    demo = read(out)[1]
    have = {
        f"{tp}.{k}"
        for tp, _, m in demo
        for k in m
        if tp in ("/command", "/feedback", "/candrive/status")
    }
    # the differential fields are in the demo; the articulated ones in an articulated file
    assert fields - have == {"/command.speed_cmd", "/feedback.speed"}
    assert next(v for k, v in cfg.items() if k.startswith("RosOut!"))["topicToRender"] == "/log"


@pytest.mark.slow
def test_realtime_demo_mcap_ends_at_the_daemons_pose(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "rt.mcap"
    # the shipped config, with a feedback timeout a starved machine can keep: the plant
    # and the daemon share one process here, and a loaded run stalled it past the
    # derived 0.2 s at the goal's start (STALE_FEEDBACK, exit 1).  Staleness has its
    # own tests.
    cfg = write_config(tmp_path, edit={"control.feedback_timeout_s": 1.0})
    args = ["demo", "--config", str(cfg), "--goal", "0.3,0,0", "--json", "--mcap", str(out)]
    assert main(args) == 0
    final = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["final_pose"]
    _, msgs = read(out)
    end = [m for tp, _, m in msgs if tp == "/pose"][-1]["pose"]["position"]
    # the bus log replayed ends where the daemon's odometry did (the demo's stop comes
    # after the last frame the host saw: a few mm of deceleration at most)
    assert (end["x"], end["y"]) == pytest.approx((final["x"], final["y"]), abs=5e-3)
    truth = [m for tp, _, m in msgs if tp == "/truth/pose"]
    assert truth and truth[-1]["pose"]["position"]["x"] == pytest.approx(0.3, abs=0.03)
