"""The role-map cache: exact round trips, every change a miss, a bad file a miss, and a
cached ``candrive replay`` that imports neither cantools nor python-can."""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from candrive.codec import rolecache
from candrive.codec.rolemap import RoleMap
from candrive.codec.roles import load_dbc
from candrive.config import Config
from candrive.errors import ConfigError
from candrive.robot import KINDS_FACTS, load_config, load_robot, robot_roles
from tests.conftest import ROOT


def _load_roles(cfg: Config) -> RoleMap:
    """The config's role map, for its kind."""
    return robot_roles(cfg)


CONFIGS = [
    *sorted((ROOT / "config").glob("*.yaml")),
    ROOT / "tests" / "data" / "exotic.yaml",
    ROOT / "tests" / "data" / "articulated-split.yaml",
    ROOT / "tests" / "data" / "j1939-articulated.yaml",
]


@pytest.fixture
def cache_home(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    home = tmp_path / "cache"
    monkeypatch.setenv("XDG_CACHE_HOME", str(home))
    return home


class Counting:
    """``load_roles`` that counts its calls: a call is a cache miss."""

    def __init__(self) -> None:
        self.calls = 0

    def __call__(self, cfg: Config) -> RoleMap:
        self.calls += 1
        return _load_roles(cfg)


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_a_role_map_survives_the_round_trip_exactly(path: Path) -> None:
    roles = _load_roles(load_config(path))
    back = rolecache.decode(json.loads(json.dumps(rolecache.encode(roles))))
    assert back == roles
    for name, role in roles.roles.items():  # types too: 2 and 2.0 scale differently
        b = back.roles[name]
        assert type(b.signal.scale) is type(role.signal.scale), name
        assert type(b.signal.offset) is type(role.signal.offset), name


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_the_conversion_is_cantools_own(path: Path) -> None:
    """What the role map encodes with equals cantools' conversion of the same signal."""
    cfg = load_config(path)
    db = load_dbc(cfg)[0]
    roles = _load_roles(cfg)
    values = [0.0, 1.0, -1.0, 0.5, 2.5, 123.456, -77.7, 1e3]
    for role in roles.roles.values():
        if role.message.source == "drive.nodes":  # a drive profile's PDO, not the DBC's
            continue
        sig = db.get_message_by_name(role.message.name).get_signal_by_name(role.signal.name)
        for v in values:
            assert role.signal.to_raw(v) == sig.conversion.numeric_scaled_to_raw(v)


def test_a_hit_builds_nothing_and_every_input_change_misses(
    cache_home: Path, tmp_path: Path
) -> None:
    src = tmp_path / "cfg"
    shutil.copytree(ROOT / "config", src / "config")
    shutil.copytree(ROOT / "dbc", src / "dbc")
    cfg_path = src / "config" / "diffdrive.yaml"
    build = Counting()
    first = rolecache.cached_roles(load_config(cfg_path), build)
    assert build.calls == 1 and list(cache_home.glob("candrive/roles-*.json"))
    assert rolecache.cached_roles(load_config(cfg_path), build) == first
    assert build.calls == 1
    # the DBC changes: a miss, and the new scale is what comes back
    dbc = src / "dbc" / "diffdrive.dbc"
    text = dbc.read_text()
    old = "LeftSpeed : 0|16@1- (0.001,0) [-32.768|32.767]"
    assert old in text
    dbc.write_text(text.replace(old, "LeftSpeed : 0|16@1- (0.002,0) [-65.536|65.534]"))
    second = rolecache.cached_roles(load_config(cfg_path), build)
    assert build.calls == 2
    assert second["left_speed_cmd"].signal.scale == 0.002
    # the config changes: a miss
    cfg_text = cfg_path.read_text()
    cfg_path.write_text(cfg_text.replace("command_rate_hz: 50", "command_rate_hz: 40"))
    rolecache.cached_roles(load_config(cfg_path), build)
    assert build.calls == 3


def _signed(key: str, body: str) -> str:
    """A cache file's text as rolecache writes it: key, SHA-256 of the body, body."""
    return f"{key}\n{hashlib.sha256(body.encode()).hexdigest()}\n{body}"


def test_a_bad_cache_file_is_a_miss_and_is_rewritten(cache_home: Path) -> None:
    cfg = load_config(ROOT / "config" / "diffdrive.yaml")
    build = Counting()
    good = rolecache.cached_roles(cfg, build)
    (path,) = cache_home.glob("candrive/roles-*.json")
    key, digest, body = path.read_text().split("\n", 2)
    assert digest == hashlib.sha256(body.encode()).hexdigest()
    damaged = body.replace('"length":8', '"length":7', 1)
    assert damaged != body
    bad = [
        "",
        "{",
        f"{key}\n",
        f"{key}\n{digest}\n[]",
        f"{key}\n{digest}\n{damaged}",  # damaged: the digest no longer matches
        _signed(key, json.dumps({"$": "Popen", "args": "rm -rf ~"})),
        _signed(key, "[]"),
        _signed("0" * 64, body),  # another key's
        "\0" * 100,
    ]
    for content in bad:
        path.write_text(content)
        assert rolecache.cached_roles(cfg, build) == good
    assert build.calls == 1 + len(bad)
    assert path.read_text() == _signed(key, body)  # rewritten
    assert rolecache.cached_roles(cfg, build) == good and build.calls == 1 + len(bad)


@pytest.mark.parametrize(
    ("field", "value"),
    [("length", '"x"'), ("length", "100000"), ("feedback_cycle_s", '"abc"'), ("roles", None)],
)
def test_a_cache_file_the_codec_refuses_is_read_anew(
    cache_home: Path, field: str, value: str | None
) -> None:
    """Even a well-formed file whose values no DBC gave (its digest made to match) never
    ends a replay: the codec refuses it, and the DBC is read again and cached."""
    cfg = load_config(ROOT / "config" / "diffdrive.yaml")
    want = load_robot(cfg, cached=True).codec
    (path,) = cache_home.glob("candrive/roles-*.json")
    key, _, body = path.read_text().split("\n", 2)
    if value is None:
        doc = json.loads(body)
        doc[field] = {"$map": []}
        forged = json.dumps(doc)
    else:
        forged = re.sub(rf'"{field}":[^,}}]+', f'"{field}":{value}', body, count=1)
    assert forged != body
    path.write_text(_signed(key, forged))
    got = load_robot(cfg, cached=True).codec
    assert got.roles == want.roles
    assert path.read_text() == _signed(key, body)


def test_without_a_writable_cache_replay_still_works(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("")
    monkeypatch.setenv("XDG_CACHE_HOME", str(blocker))
    build = Counting()
    cfg = load_config(ROOT / "config" / "diffdrive.yaml")
    assert rolecache.cached_roles(cfg, build) == _load_roles(cfg)
    assert rolecache.cached_roles(cfg, build) is not None and build.calls == 2


def test_the_cache_keeps_the_newest_entries(cache_home: Path) -> None:
    d = cache_home / "candrive"
    d.mkdir(parents=True)
    for i in range(rolecache.MAX_ENTRIES + 5):
        p = d / f"roles-{i:04d}.json"
        p.write_text("{}")
        os.utime(p, (1000 + i, 1000 + i))
    rolecache.cached_roles(load_config(ROOT / "config" / "diffdrive.yaml"), Counting())
    left = sorted(p.name for p in d.glob("roles-*.json"))
    assert len(left) == rolecache.MAX_ENTRIES
    assert "roles-0000.json" not in left and "roles-0068.json" in left


@pytest.mark.slow
def test_a_cached_replay_imports_neither_cantools_nor_python_can_nor_yaml(
    tmp_path: Path,
) -> None:
    """The point of the cache: start-up without them (the second run is the hit)."""
    log = tmp_path / "one.log"
    log.write_text("(1765500000.010000) can0 100#0000000000000000\n")
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "cache")}
    code = (
        "import contextlib, io, json, sys\n"
        "from candrive.cli import main\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        f"    rc = main(['replay', '--config', {str(ROOT / 'config' / 'diffdrive.yaml')!r},"
        f" {str(log)!r}, '--json'])\n"
        "mods = [m for m in ('cantools', 'can', 'yaml') if m in sys.modules]\n"
        "print(json.dumps([rc, mods]))\n"
    )
    runs = [
        json.loads(
            subprocess.run(
                [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
            ).stdout
        )
        for _ in range(2)
    ]
    assert runs[0] == [0, ["cantools", "can", "yaml"]]  # the miss reads DBC and config
    assert runs[1] == [0, []]


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_a_cached_config_is_the_parsed_one(path: Path, cache_home: Path) -> None:
    """Miss and hit both give load_config's answer, to its repr (the role map's key)."""
    ref = load_config(path)
    miss = rolecache.cached_config(path, KINDS_FACTS)
    assert list(cache_home.glob("candrive/config-*.json"))
    hit = rolecache.cached_config(path, KINDS_FACTS)
    assert miss == ref and hit == ref and repr(hit) == repr(ref)


def test_every_input_of_a_config_misses(
    cache_home: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Its bytes, the path it was named by, and the state directory it defaults to."""
    src = tmp_path / "cfg"
    shutil.copytree(ROOT / "config", src / "config")
    cfg_path = src / "config" / "diffdrive.yaml"
    assert rolecache.cached_config(cfg_path, KINDS_FACTS).control.command_rate_hz == 50
    text = cfg_path.read_text()
    cfg_path.write_text(text.replace("command_rate_hz: 50", "command_rate_hz: 40"))
    assert rolecache.cached_config(cfg_path, KINDS_FACTS).control.command_rate_hz == 40
    other = src / "config" / "copy.yaml"
    other.write_text(cfg_path.read_text())
    assert rolecache.cached_config(other, KINDS_FACTS).path == other
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state-a"))
    monkeypatch.delenv("STATE_DIRECTORY", raising=False)
    a = rolecache.cached_config(cfg_path, KINDS_FACTS)
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state-b"))
    b = rolecache.cached_config(cfg_path, KINDS_FACTS)
    assert a.state.file == tmp_path / "state-a" / "candrive" / "pose.json"  # no state.file set
    assert b.state.file == tmp_path / "state-b" / "candrive" / "pose.json"
    assert len(list(cache_home.glob("candrive/config-*.json"))) >= 3


def test_a_bad_config_raises_as_uncached_and_caches_nothing(
    cache_home: Path, tmp_path: Path
) -> None:
    bad = tmp_path / "bad.yaml"
    good = (ROOT / "config" / "diffdrive.yaml").read_text()
    bad.write_text(good.replace("wheel_separation_m: 0.4", "wheel_separation_m: -0.4"))
    assert "wheel_separation_m: -0.4" in bad.read_text()
    with pytest.raises(ConfigError) as want:
        load_config(bad)
    for _ in range(2):
        with pytest.raises(ConfigError) as e:
            rolecache.cached_config(bad, KINDS_FACTS)
        assert str(e.value) == str(want.value)
    assert not list(cache_home.glob("candrive/config-*.json"))
    with pytest.raises(ConfigError):
        rolecache.cached_config(tmp_path / "missing.yaml", KINDS_FACTS)


def test_a_forged_config_file_is_a_miss(cache_home: Path) -> None:
    """Values of the wrong type (or of another type altogether) are not a config."""
    path = ROOT / "config" / "diffdrive.yaml"
    ref = rolecache.cached_config(path, KINDS_FACTS)
    (f,) = cache_home.glob("candrive/config-*.json")
    key, _, body = f.read_text().split("\n", 2)
    forged = [('"command_rate_hz":50.0', '"command_rate_hz":"50"'), ('"$":"Config"', '"$":"Role"')]
    for old, new in forged:
        assert old in body, old
        f.write_text(_signed(key, body.replace(old, new)))
        assert rolecache.cached_config(path, KINDS_FACTS) == ref
        assert f.read_text().split("\n", 2)[2] == body  # rewritten
