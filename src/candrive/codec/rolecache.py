"""A cache of role maps, so that a short ``candrive replay`` does not pay for cantools.

Reading the DBC files takes cantools, and cantools imports python-can: together about
0.1 CPU-s of start-up, more than the replay of a 100 000-frame log.  A role map is plain
data (:mod:`candrive.codec.rolemap`), so it is written once as JSON and read back
whenever the same config, the same DBC files and the same candrive ask for it again.

The key is a SHA-256 of the config as parsed, the name and bytes of every DBC file and
candrive's own source files (their names, sizes and modification times), so any change
to any of them misses.  A cache file that
cannot be read or decoded, for whatever reason, is a miss too: the DBC files are read
again and the file rewritten.  Only the types of a role map are ever built from a
cache file (no pickle).  Where the cache directory cannot be written, nothing is
cached.  The directory is ``$XDG_CACHE_HOME/candrive`` (``~/.cache/candrive``); it
holds at most :data:`MAX_ENTRIES` files.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import os
import tempfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from candrive import __version__
from candrive.codec.layout import MessageDef, SignalDef
from candrive.codec.rolemap import Role, RoleMap
from candrive.codec.roles import DBC_MAX_BYTES, CantoolsToRaw
from candrive.config import Config, RoleSpec
from candrive.configfile import read_regular
from candrive.errors import CandriveError

FORMAT = 1
MAX_ENTRIES = 64
MAX_FILE_BYTES = 16 << 20


def cache_dir(env: Mapping[str, str] | None = None) -> Path:
    env = os.environ if env is None else env
    xdg = env.get("XDG_CACHE_HOME")
    base = Path(xdg) if xdg else Path(env.get("HOME", "~")).expanduser() / ".cache"
    return base / "candrive"


def cached_roles(cfg: Config, build: Callable[[Config], RoleMap]) -> RoleMap:
    """The role map of ``cfg``: from the cache, else ``build(cfg)`` (then cached)."""
    try:
        key = _key(cfg)
    except (OSError, CandriveError):
        return build(cfg)  # a DBC that cannot be read: build() says why
    path = cache_dir() / f"roles-{key}.json"
    hit = _read(path, key)
    if hit is not None:
        return hit
    roles = build(cfg)
    _write(path, key, roles)
    return roles


# ------------------------------------------------------------------------- key


@functools.cache
def _source_digest() -> str:
    """A digest of candrive's own source files (name, size and modification time of
    each, reading them would cost more than the cache saves): a role map depends on the
    code that built it."""
    h = hashlib.sha256(__version__.encode())
    root = Path(__file__).resolve().parent.parent
    for p in sorted(root.rglob("*.py")):
        st = p.stat()
        h.update(f"{p.relative_to(root)}\0{st.st_size}\0{st.st_mtime_ns}\0".encode())
    return h.hexdigest()


def _key(cfg: Config) -> str:
    h = hashlib.sha256(f"candrive-roles {FORMAT}\0".encode())
    h.update(_source_digest().encode())
    h.update(repr(cfg).encode() + b"\0")
    for p in cfg.can.dbc:
        data = read_regular(p, DBC_MAX_BYTES, "DBC")
        h.update(f"{p}\0{len(data)}\0".encode())
        h.update(data)
    return h.hexdigest()


# ---------------------------------------------------------------- encode, decode

_TYPES: dict[str, type] = {
    c.__name__: c for c in (RoleMap, Role, RoleSpec, MessageDef, SignalDef, CantoolsToRaw)
}


def encode(obj: Any) -> Any:
    """A role map as JSON-able data; each dataclass tagged with its type's name."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        name = type(obj).__name__
        if _TYPES.get(name) is not type(obj):
            raise TypeError(f"no cache form for {name}")
        out = {"$": name}
        out.update({f.name: encode(getattr(obj, f.name)) for f in dataclasses.fields(obj)})
        return out
    if isinstance(obj, Path):
        return {"$path": str(obj)}
    if isinstance(obj, tuple):
        return {"$tuple": [encode(v) for v in obj]}
    if isinstance(obj, Mapping):
        return {"$map": [[encode(k), encode(v)] for k, v in obj.items()]}
    if obj is None or isinstance(obj, bool | int | float | str):
        return obj
    raise TypeError(f"no cache form for {type(obj).__name__}")


def decode(data: Any) -> Any:
    """The inverse of :func:`encode`; ValueError/TypeError/KeyError on anything else."""
    if isinstance(data, dict):
        if "$" in data:  # a KeyError for an unknown type
            name = data["$"]
            cls = _TYPES[name]
            names = {f.name for f in dataclasses.fields(cls)}
            if set(data) != names | {"$"}:
                raise ValueError(f"fields of {name} differ")
            return cls(**{k: decode(data[k]) for k in names})
        (tag, value), *rest = data.items()
        if rest:
            raise ValueError("one tag per object")
        if tag == "$path" and isinstance(value, str):
            return Path(value)
        if tag == "$tuple" and isinstance(value, list):
            return tuple(decode(v) for v in value)
        if tag == "$map" and isinstance(value, list):
            return {decode(k): decode(v) for k, v in value}
        raise ValueError(f"unknown tag {tag!r}")
    if isinstance(data, list):
        raise ValueError("a bare list")
    return data


def _read(path: Path, key: str) -> RoleMap | None:
    try:
        doc = json.loads(read_regular(path, MAX_FILE_BYTES, "cache file"))
        if not isinstance(doc, dict) or doc.get("key") != key:
            return None
        roles = decode(doc["roles"])
    except (OSError, CandriveError, ValueError, TypeError, KeyError, RecursionError):
        return None
    return roles if isinstance(roles, RoleMap) else None


def _write(path: Path, key: str, roles: RoleMap) -> None:
    try:
        text = json.dumps({"key": key, "roles": encode(roles)}, separators=(",", ":"))
    except TypeError:
        return  # nothing that cannot be read back exactly is cached
    try:
        path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".roles-", dir=path.parent)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(text)
            os.replace(tmp, path)
        except BaseException:
            os.unlink(tmp)
            raise
        _prune(path.parent)
    except OSError:
        return  # a read-only or full home: replay works uncached


def _prune(directory: Path) -> None:
    """Keep the newest :data:`MAX_ENTRIES` cache files."""
    files = list(directory.glob("roles-*.json"))
    if len(files) <= MAX_ENTRIES:
        return

    def mtime(p: Path) -> float:
        try:
            return p.stat().st_mtime
        except OSError:
            return 0.0

    for p in sorted(files, key=mtime)[: len(files) - MAX_ENTRIES]:
        p.unlink(missing_ok=True)
