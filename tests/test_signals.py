"""``candrive.shell.signals``: a signal at any point of a waiting loop ends it.

The probe fires SIGINT at the k-th traced line of a loop that waits on the stop flag,
for every k over a few turns (``sys.settrace``: a deterministic interleaving, not a
race), in a subprocess a hang cannot take the suite with it.  Against the stop flag
every k ends the loop; against ``threading.Event`` the same probe hangs (the handler's
``set`` waits for the lock the interrupted ``wait`` holds): the probe can see the
defect the flag removes."""

from __future__ import annotations

import ast
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from candrive.shell.signals import SLICE_S, StopFlag, stop_on_signals
from tests.conftest import ROOT

PROBE = r"""
import os, signal, sys, threading
from candrive.shell.signals import stop_on_signals

kind, last = sys.argv[1], int(sys.argv[2])


def fire_at(k):
    # SIGINT at the k-th line the loop runs (its own, the wait's, the lock's)
    count = 0

    def tracer(frame, event, arg):
        nonlocal count
        if event == "line":
            count += 1
            if count == k:
                os.kill(os.getpid(), signal.SIGINT)
        return tracer

    if kind == "flag":
        with stop_on_signals() as stop:
            sys.settrace(tracer)
            while not stop.is_set():
                stop.wait(0.0001)
            sys.settrace(None)
    else:  # the threading.Event the monitor used
        stop = threading.Event()
        old = signal.signal(signal.SIGINT, lambda _s, _f: stop.set())
        sys.settrace(tracer)
        while not stop.is_set():
            stop.wait(0.0001)
        sys.settrace(None)
        signal.signal(signal.SIGINT, old)


for k in range(1, last + 1):
    fire_at(k)
    print(k, flush=True)
"""


def probe(kind: str, turns: int, timeout_s: float) -> tuple[str | None, str]:
    """Run the probe; its last line, or None when it hung past ``timeout_s``."""
    p = subprocess.Popen(
        [sys.executable, "-c", PROBE, kind, str(turns)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT,
    )  # fmt: skip
    try:
        out, _ = p.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        p.kill()
        out, _ = p.communicate()
        return None, out
    lines = out.split()
    assert p.returncode == 0, out
    return (lines[-1] if lines else ""), out


LAST_LINE = 300  # lines the probe fires at: many turns of the loop and of the wait


@pytest.mark.slow
def test_a_signal_at_any_line_of_a_waiting_loop_ends_it() -> None:
    last, out = probe("flag", LAST_LINE, timeout_s=120.0)
    assert last == str(LAST_LINE), out[-2000:]


@pytest.mark.slow
def test_the_probe_sees_a_threading_event_deadlock() -> None:
    """The same probe against the ``threading.Event`` the monitor used: it hangs within
    the first turns (a slow machine can only make it look hung sooner, never pass it)."""
    last, out = probe("event", LAST_LINE, timeout_s=10.0)
    assert last is None, out[-2000:]
    assert out.split() != [] and int(out.split()[-1]) < 50  # it ended some, then hung


def test_wait_returns_once_set_and_after_its_timeout_otherwise() -> None:
    stop = StopFlag()
    t0 = time.monotonic()
    assert stop.wait(3 * SLICE_S) is False
    assert time.monotonic() - t0 >= 3 * SLICE_S
    assert stop.wait(0.0) is False and stop.wait(-1.0) is False
    stop.set()
    t0 = time.monotonic()
    assert stop.wait(3600.0) is True and stop.is_set()
    assert time.monotonic() - t0 < 60.0  # at once: no sleep once set


def test_stop_on_signals_sets_the_flag_and_restores_the_handlers() -> None:
    before = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    for sig in (signal.SIGINT, signal.SIGTERM):
        with stop_on_signals() as stop:
            assert not stop.is_set()
            signal.raise_signal(sig)  # the handler has run when this returns
            assert stop.is_set()
        assert {s: signal.getsignal(s) for s in before} == before


def test_every_signal_handler_in_src_is_installed_here_or_by_an_event_loop() -> None:
    """One place installs process signal handlers for a synchronous loop (this module);
    the asyncio commands use ``loop.add_signal_handler``, an ordinary callback."""
    src = ROOT / "src" / "candrive"
    installs = []
    for path in src.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if (
                isinstance(node, ast.Call)
                and isinstance(node.func, ast.Attribute)
                and node.func.attr == "signal"
                and isinstance(node.func.value, ast.Name)
                and node.func.value.id == "signal"
            ):
                installs.append(str(path.relative_to(src)))
    assert sorted(set(installs)) == [str(Path("shell") / "signals.py")]
