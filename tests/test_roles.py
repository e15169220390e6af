"""DBC → role map: resolution, the checks, the notes; the shipped DBCs are clean."""

from __future__ import annotations

from pathlib import Path

import pytest

from candrive.errors import ConfigError
from candrive.robot import load_config, load_robot
from tests.conftest import ROOT, write_config


def test_nodeless_dbc_skips_direction_check(tmp_path: Path) -> None:
    text = (ROOT / "dbc" / "diffdrive.dbc").read_text().replace("BU_: DRIVE HOST CANDRIVE", "BU_:")
    text = "\n".join(ln for ln in text.splitlines() if not ln.startswith("CM_ BU_"))
    for node in ("DRIVE", "HOST", "CANDRIVE"):
        text = text.replace(f",{node}\n", "\n").replace(f" {node}\n", " Vector__XXX\n")
    cfg = load_config(write_config(tmp_path, dbc_text=text))
    assert any("names no nodes" in n for n in load_robot(cfg).notes)


def test_a_multiplexed_signal_cannot_carry_a_role(tmp_path: Path) -> None:
    """A role on a signal only some frames carry (a multiplexed one) is refused at
    start-up with the file and the key, instead of failing on the first such frame."""
    text = (ROOT / "dbc" / "diffdrive.dbc").read_text()
    text = text.replace("BO_ 769 DRIVE_CONTROL: 1 HOST", "BO_ 769 DRIVE_CONTROL: 2 HOST")
    text = text.replace(
        " SG_ Command : 0|8@1+",
        ' SG_ Mux M : 8|1@1+ (1,0) [0|1] "" CANDRIVE\n SG_ Command m0 : 0|8@1+',
    )
    path = write_config(tmp_path, dbc_text=text)
    with pytest.raises(ConfigError) as e:
        load_robot(load_config(path))
    assert "can.signals.control_command" in str(e.value) and "multiplexed" in str(e.value)


def test_the_role_map_is_plain_frozen_data() -> None:
    import dataclasses

    rm = load_robot(load_config(ROOT / "config" / "diffdrive.yaml")).codec.roles
    assert rm.kind == "differential" and rm.feedback_cycle_s == 0.01
    assert rm.feedback_timeout_s == 0.2 and rm.output_cycle_s["status"] == 0.1
    assert rm["left_count"].message.name == "WHEEL_ENCODERS"
    with pytest.raises(dataclasses.FrozenInstanceError):
        rm.node = "OTHER"  # type: ignore[misc]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["diffdrive.dbc", "articulated.dbc"])
def test_cantools_dump_is_clean(name: str) -> None:
    import subprocess
    import sys

    r = subprocess.run(
        [sys.executable, "-m", "cantools", "dump", str(ROOT / "dbc" / name)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert r.returncode == 0 and not r.stderr.strip(), r.stderr
    for msg in ("GOAL_POSE", "DRIVE_CONTROL", "SET_POSE", "POSE", "DRIVE_STATUS", "VELOCITY"):
        assert f"Name:           {msg}" in r.stdout
    assert "Cycle time:" in r.stdout


@pytest.mark.parametrize("special", ["devzero", "fifo"])
def test_the_dbc_must_be_a_regular_file(tmp_path: Path, special: str) -> None:
    """``/dev/zero`` as the DBC would be read until memory runs out; a FIFO would hang."""
    import os

    if special == "devzero":
        dbc = "/dev/zero"
    else:
        dbc = str(tmp_path / "fifo.dbc")
        os.mkfifo(dbc)
    path = write_config(tmp_path, edit={"can.dbc": dbc})
    with pytest.raises(ConfigError, match="not a regular file"):
        load_robot(load_config(path))


def _split_dbc(tmp_path: Path) -> tuple[Path, Path]:
    """The shipped differential DBC as two files: the drive's messages (a "vendor" DBC)
    and candrive's own (goals, controls, outputs)."""
    text = (ROOT / "dbc" / "diffdrive.dbc").read_text()
    head, _, rest = text.partition("BO_ ")
    blocks = ["BO_ " + b for b in rest.split("\nBO_ ")]
    tail_at = blocks[-1].find("\n\n")
    tail = blocks[-1][tail_at:]
    blocks[-1] = blocks[-1][:tail_at]
    drive = [b for b in blocks if "WHEEL_" in b.split("\n")[0]]
    ours = [b for b in blocks if b not in drive]
    keep = [ln for ln in tail.splitlines() if not ln.startswith(("CM_ BO_", "BA_ ", "VAL_ "))]

    def ids(bs: list[str]) -> set[str]:
        return {b.split()[1] for b in bs}

    def lines_for(bs: list[str]) -> list[str]:
        return [
            ln for ln in tail.splitlines()
            if ln.startswith(("CM_ BO_", "BA_ ", "VAL_ ")) and any(f" {i} " in ln for i in ids(bs))
        ]  # fmt: skip

    a = tmp_path / "vendor.dbc"
    b = tmp_path / "candrive.dbc"
    a.write_text(head + "\n".join(drive) + "\n" + "\n".join(keep + lines_for(drive)) + "\n")
    b.write_text(head + "\n".join(ours) + "\n" + "\n".join(keep + lines_for(ours)) + "\n")
    return a, b


def test_several_dbc_files_are_merged_in_order(tmp_path: Path) -> None:
    """A vendor's DBC beside candrive's own: the same roles and the same codec as the
    one shipped file, and ``check`` says which file each role's message comes from."""
    import io

    from candrive.commands.check import render

    vendor, ours = _split_dbc(tmp_path)
    path = write_config(tmp_path, edit={"can.dbc": [str(vendor), str(ours)]})
    cfg = load_config(path)
    assert cfg.can.dbc == (vendor, ours)
    codec = load_robot(cfg).codec
    assert codec.roles["left_count"].message.source == str(vendor)
    assert codec.roles["goal_x"].message.source == str(ours)
    one = load_robot(
        load_config(
            write_config(tmp_path / "one" if (tmp_path / "one").mkdir() is None else tmp_path)
        )
    ).codec
    assert sorted(codec.input_ids) == sorted(one.input_ids)
    assert codec.roles.feedback_cycle_s == one.roles.feedback_cycle_s
    out = io.StringIO()
    render(cfg, load_robot(cfg), out)
    text = out.getvalue()
    assert "vendor.dbc" in text and "candrive.dbc" in text and text.endswith("OK\n")


def test_the_nodes_of_every_file_count(tmp_path: Path) -> None:
    """cantools' merge keeps only the last file's nodes: our node, named only in the
    vendor's file, must still be found, and ``check`` lists the nodes of both."""
    vendor, ours = _split_dbc(tmp_path)
    vendor.write_text(vendor.read_text().replace("BU_: DRIVE HOST CANDRIVE", "BU_: DRIVE CANDRIVE"))
    ours.write_text(ours.read_text().replace("BU_: DRIVE HOST CANDRIVE", "BU_: HOST"))
    path = write_config(tmp_path, edit={"can.dbc": [str(vendor), str(ours)]})
    rm = load_robot(load_config(path)).codec.roles
    assert rm.nodes == ("DRIVE", "CANDRIVE", "HOST")


def test_the_same_message_in_two_files_names_both(tmp_path: Path) -> None:
    vendor, _ = _split_dbc(tmp_path)
    twice = tmp_path / "twice.dbc"
    twice.write_text(vendor.read_text())
    path = write_config(tmp_path, edit={"can.dbc": [str(vendor), str(twice)]})
    with pytest.raises(ConfigError) as e:
        load_robot(load_config(path))
    assert "vendor.dbc" in str(e.value) and "twice.dbc" in str(e.value)
    assert "can.dbc" in str(e.value)


def test_roles_on_29_bit_ids(tmp_path: Path) -> None:
    """Feedback on an extended ID: a frame matches only with its ID type; the same value
    as a standard frame collides; our extended outputs go out extended."""
    from candrive.codec.peer import Peer
    from candrive.frames import FrameClass, RawFrame

    text = (ROOT / "dbc" / "diffdrive.dbc").read_text()
    text = text.replace("BO_ 256 WHEEL_ENCODERS", f"BO_ {0x80000000 | 0x18FF0100} WHEEL_ENCODERS")
    text = text.replace(" 256 ", f" {0x80000000 | 0x18FF0100} ")
    text = text.replace("BO_ 384 POSE", f"BO_ {0x80000000 | 0x180} POSE")
    text = text.replace(" 384 ", f" {0x80000000 | 0x180} ")
    codec = load_robot(load_config(write_config(tmp_path, dbc_text=text))).codec
    peer = Peer(codec)
    (fb,) = peer.pack({"left_count": 10, "right_count": 20})
    assert fb.is_extended_id and fb.arbitration_id == 0x18FF0100
    cls, payload = codec.classify(RawFrame(0x18FF0100, fb.data, True))
    assert cls is FrameClass.FEEDBACK and (payload.a, payload.b) == (10, 20)
    assert codec.classify(RawFrame(0x100, fb.data))[0] is FrameClass.UNKNOWN_ID
    assert codec.classify(RawFrame(0x180, bytes(8)))[0] is FrameClass.EXTENDED_COLLISION
    (pose,) = codec.encode_pose(1.0, 2.0, 0.5)
    assert pose.is_extended_id and pose.arbitration_id == 0x180


def test_a_signal_with_scale_zero_cannot_carry_a_role(tmp_path: Path) -> None:
    """Its raw value cannot be computed (the first tick would divide by zero)."""
    text = (ROOT / "dbc" / "diffdrive.dbc").read_text()
    old = next(ln for ln in text.splitlines() if ln.startswith(" SG_ LeftSpeed"))
    text = text.replace(old, old.replace("(0.001,0)", "(0,0)"))
    with pytest.raises(ConfigError, match=r"can\.signals\.left_speed_cmd: .* non-zero scale"):
        load_robot(load_config(write_config(tmp_path, dbc_text=text)))


def _one_dbc(tmp_path: Path, dbc_text: bytes) -> Path:
    cfg = write_config(tmp_path)
    (tmp_path / "diffdrive.dbc").write_bytes(dbc_text)
    return cfg


def test_a_message_twice_in_one_dbc_is_said_once_naming_both(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> None:
    """Not cantools' two warnings and then 'POSE is in both diffdrive.dbc and
    diffdrive.dbc'."""
    from candrive.cli import main

    text = (ROOT / "dbc" / "diffdrive.dbc").read_text()
    pose = text[text.index("BO_ 384 POSE") : text.index("BO_ 385")]
    for dup, says in (
        (
            pose.replace("BO_ 384", "BO_ 399"),
            "message POSE is defined twice (frame IDs 0x180 and 0x18F)",
        ),
        (pose.replace("POSE:", "POSE2:"), "frame ID 0x180 (standard) is both POSE and POSE2"),
    ):
        cfg = _one_dbc(tmp_path, text.replace("BO_ 385", dup + "BO_ 385", 1).encode())
        assert main(["check", "--config", str(cfg)]) == 78
        err = capsys.readouterr().err
        assert err == f"candrive: {tmp_path / 'diffdrive.dbc'}: {says}\n"
        assert "Overwriting" not in caplog.text


def test_a_dbc_with_a_utf8_bom_is_read(tmp_path: Path) -> None:
    text = (ROOT / "dbc" / "diffdrive.dbc").read_bytes()
    cfg = _one_dbc(tmp_path, b"\xef\xbb\xbf" + text)
    assert load_robot(load_config(cfg)).roles["pose_x"].frame_id == 0x180


def test_an_empty_dbc_list_says_what_is_missing(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as e:
        load_config(write_config(tmp_path, edit={"can.dbc": []}))
    assert str(e.value).endswith(
        "can.dbc: required: the DBC file (a path, or a list of paths), got []"
    )


def test_values_of_an_array_are_the_values_of_each_raw() -> None:
    """A reader's raw → value over arrays (the viewer's) equals the per-frame one (the
    monitor's): HOLD as NaN where one frame reads None, counters as their integers."""
    import math

    import numpy as np

    for cfg, role, counter in (
        ("articulated.yaml", "joint_angle_cmd", False),
        ("articulated.yaml", "speed", False),
        ("diffdrive.yaml", "left_count", True),
    ):
        r = load_robot(load_config(ROOT / "config" / cfg)).codec.roles[role]
        n = r.signal.length
        lo, hi = (-(1 << (n - 1)), (1 << (n - 1)) - 1) if r.signal.is_signed else (0, (1 << n) - 1)
        raws = np.array(sorted({lo, lo + 1, 0, 7, hi, *r.signal.choices}), np.int64)
        arr = r.values_of(raws, counter=counter)
        for raw, v in zip(raws.tolist(), arr.tolist(), strict=True):
            one = r.value_of(raw, counter=counter)
            assert (math.isnan(v) and one is None) if one is None else v == one, (role, raw)
        if role == "joint_angle_cmd":
            assert r.hold_raw is not None and math.isnan(arr[raws.tolist().index(r.hold_raw)])
