"""``candrive foxglove``: a WebSocket client speaking ``foxglove.websocket.v1`` (the
``websockets`` library, not candrive's code) against the bridge on loopback, while the
daemon and the simulated robot drive a goal on the virtual bus (tests/bridge_rig.py runs
them and the bridge in one process, the bridge in its main thread)."""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import math
import os
import signal
import socket
import struct
import subprocess
import sys
import time
import uuid
from pathlib import Path
from typing import Any

import pytest

from candrive.cli import main
from tests.conftest import ROOT

websockets = pytest.importorskip("websockets")
from websockets.asyncio.client import connect  # noqa: E402

CFG = ROOT / "config" / "diffdrive.yaml"
PROTOCOL = "foxglove.websocket.v1"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Viewer:
    """A Foxglove client: the channels advertised, the messages of its subscriptions."""

    def __init__(self, ws: Any) -> None:
        self.ws = ws
        self.info: dict[str, Any] = {}
        self.channels: dict[str, dict[str, Any]] = {}
        self.statuses: list[dict[str, Any]] = []
        self.topic_of: dict[int, str] = {}
        self.got: dict[str, list[tuple[int, dict[str, Any]]]] = {}

    async def hello(self) -> None:
        while not (self.info and self.channels):
            await self.receive_one()

    async def receive_one(self) -> None:
        m = await asyncio.wait_for(self.ws.recv(), 10)
        if isinstance(m, str):
            d = json.loads(m)
            if d["op"] == "serverInfo":
                self.info = d
            elif d["op"] == "advertise":
                self.channels.update({c["topic"]: c for c in d["channels"]})
            elif d["op"] == "status":
                self.statuses.append(d)
        else:
            op, sid, t_ns = struct.unpack_from("<BIQ", m)
            assert op == 1
            self.got.setdefault(self.topic_of[sid], []).append((t_ns, json.loads(m[13:])))

    async def subscribe(self, *topics: str) -> None:
        subs = []
        for t in topics:
            sid = len(self.topic_of) + 1
            self.topic_of[sid] = t
            subs.append({"id": sid, "channelId": self.channels[t]["id"]})
        await self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))


def _rig(tmp: Path, *args: str) -> subprocess.Popen[bytes]:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    return subprocess.Popen(
        [sys.executable, "-m", "tests.bridge_rig", str(tmp), *args],
        cwd=ROOT,
        env=env,
        stderr=subprocess.PIPE,
    )


async def _connected(port: int, proc: subprocess.Popen[bytes]) -> Any:
    """A connection once the bridge listens (it starts after the daemon and the robot)."""
    end = time.monotonic() + 60
    while True:
        assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
        try:
            return await connect(f"ws://127.0.0.1:{port}", subprotocols=[PROTOCOL])
        except OSError:
            if time.monotonic() > end:
                raise
            await asyncio.sleep(0.05)


async def _misbehave(port: int) -> list[dict[str, Any]]:
    """Garbage, an unknown channel, an unknown op: the bridge answers with statuses."""
    async with connect(f"ws://127.0.0.1:{port}", subprotocols=[PROTOCOL]) as ws:
        v = Viewer(ws)
        await v.hello()
        await ws.send("this is not json")
        await ws.send(b"\x00\xff\xfe binary junk")
        await ws.send(
            json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": 999}]})
        )
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"nonsense": True}]}))
        await ws.send(json.dumps({"op": "launchTheRockets"}))
        await ws.send(json.dumps([1, 2, 3]))
        while len(v.statuses) < 6:
            await v.receive_one()
        return v.statuses


async def _vanish(port: int) -> None:
    """Subscribe to everything, then drop the connection without a close handshake."""
    ws = await connect(f"ws://127.0.0.1:{port}", subprotocols=[PROTOCOL])
    v = Viewer(ws)
    await v.hello()
    await v.subscribe(*v.channels)
    while not v.got:
        await v.receive_one()
    ws.transport.abort()


@pytest.mark.slow
def test_bridge_serves_a_driving_robot_and_survives_bad_clients(tmp_path: Path) -> None:
    port = free_port()
    proc = _rig(tmp_path, "--port", str(port))

    async def scenario() -> Viewer:
        ws = await _connected(port, proc)
        v = Viewer(ws)
        await v.hello()
        assert ws.subprotocol == PROTOCOL
        assert v.info["name"] == "candrive"
        pose = v.channels["/pose"]
        assert (pose["schemaName"], pose["encoding"], pose["schemaEncoding"]) == (
            "foxglove.PoseInFrame",
            "json",
            "jsonschema",
        )
        assert json.loads(pose["schema"])["title"] == "foxglove.PoseInFrame"
        for topic in ("/path", "/tf", "/log", "/feedback", "/command", "/candrive/status"):
            assert topic in v.channels
        await v.subscribe("/pose", "/candrive/status", "/path")
        (tmp_path / "go").write_text("0.5,0.2,0")
        statuses = await _misbehave(port)
        assert [s["level"] for s in statuses] == [2, 1, 2, 2, 1, 2]
        assert "no channel 999" in [s["message"] for s in statuses]
        await _vanish(port)
        # arrived: the goal reached, by the daemon's own DRIVE_STATUS
        while not any(m["goals_reached"] == 1 for _, m in v.got.get("/candrive/status", [])):
            await v.receive_one()
        n = len(v.got["/pose"])
        while len(v.got["/pose"]) < n + 10:  # still serving after all that
            await v.receive_one()
        proc.send_signal(signal.SIGTERM)  # the bridge's stop
        with contextlib.suppress(websockets.ConnectionClosed):
            while True:
                await v.receive_one()
        return v

    v = asyncio.run(scenario())
    assert proc.wait(30) == 0
    result = json.loads((tmp_path / "result.json").read_text())
    assert result["rc"] == 0 and result["goals_reached"] == 1
    poses = v.got["/pose"]
    assert all(a[0] < b[0] for a, b in itertools.pairwise(poses))  # times in order
    last = poses[-1][1]["pose"]
    x, y, th = result["last_pose_frame"]
    # the robot stands at the goal: the last pose served is the daemon's last POSE
    assert (last["position"]["x"], last["position"]["y"]) == pytest.approx((x, y), abs=1e-3)
    q = last["orientation"]
    assert 2 * math.atan2(q["z"], q["w"]) == pytest.approx(th, abs=2e-4)
    assert (x, y) == pytest.approx((0.5, 0.2), abs=0.02)
    # the last path ends at the position of its own time: a path is written at most
    # every 0.5 s of the updates' time, and the robot may have crept on since (a loaded
    # run saw 2 mm between the last path and the last pose)
    t_path, scene = v.got["/path"][-1]
    path = scene["entities"][0]["lines"][0]["points"]
    at = [m for t, m in poses if t <= t_path][-1]["pose"]["position"]
    assert (path[-1]["x"], path[-1]["y"]) == pytest.approx((at["x"], at["y"]), abs=2e-3)
    assert (path[-1]["x"], path[-1]["y"]) == pytest.approx((x, y), abs=0.01)
    assert path[0]["x"] == pytest.approx(0.0, abs=1e-3)  # the path grew from the start


@pytest.mark.slow
def test_clients_without_the_subprotocol_are_refused(tmp_path: Path) -> None:
    port = free_port()
    proc = _rig(tmp_path, "--port", str(port))

    async def scenario() -> None:
        ws = await _connected(port, proc)  # the bridge is up
        await ws.close()
        for protocols in ([], ["something.else"]):
            c = await connect(f"ws://127.0.0.1:{port}", subprotocols=protocols or None)
            with pytest.raises(websockets.ConnectionClosed) as e:
                await asyncio.wait_for(c.recv(), 10)
            assert e.value.rcvd is not None and e.value.rcvd.code == 1002
        async with connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"]) as ok:
            v = Viewer(ok)
            await v.hello()  # the protocol's current name is served too

    try:
        asyncio.run(scenario())
    finally:
        proc.send_signal(signal.SIGTERM)
    assert proc.wait(30) == 0


def test_a_port_in_use_exits_1(capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        ch = f"candrive-test-{uuid.uuid4().hex[:8]}"
        args = ["--config", str(CFG), "--interface", "virtual", "--channel", ch]
        assert main(["foxglove", *args, "--port", str(port), "--duration", "1"]) == 1
    assert f"cannot listen on 127.0.0.1:{port}" in capsys.readouterr().err


def test_duration_ends_the_bridge_with_0(capsys: pytest.CaptureFixture[str]) -> None:
    ch = f"candrive-test-{uuid.uuid4().hex[:8]}"
    args = ["--config", str(CFG), "--interface", "virtual", "--channel", ch]
    assert main(["foxglove", *args, "--port", "0", "--duration", "0.3"]) == 0
    assert "candrive foxglove: serving ws://127.0.0.1:" in capsys.readouterr().err


def test_without_websockets_exits_2_with_the_install_line(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setitem(sys.modules, "websockets", None)
    args = ["--config", str(CFG), "--interface", "virtual", "--channel", "x"]
    assert main(["foxglove", *args]) == 2
    assert "pip install 'candrive[foxglove]'" in capsys.readouterr().err
