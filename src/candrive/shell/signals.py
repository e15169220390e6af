"""SIGINT and SIGTERM as a stop request for the synchronous loops (``candrive monitor``,
the CiA 402 simulator): a flag the Python signal handler sets without taking a lock.

A Python signal handler runs in the main thread between two bytecodes, wherever that
thread is.  ``threading.Event.set`` takes the event's own (non-reentrant) lock; a signal
that arrives while the main thread is inside ``Event.wait`` holding that lock (between
entering it and sleeping, or after waking) makes the handler wait for ever on a lock its
own thread holds.  Python's ``signal`` documentation warns of exactly that; a monitor
in a starved VM stopped printing at Ctrl-C and never exited, which this explains, and
tests/test_signals.py makes it happen at will.  Raising ``KeyboardInterrupt`` instead can
leave a lock of the bus's reader held.  A plain attribute does neither: the loop sees it
at its next turn.  (The daemon and the asyncio commands use the event loop's
``add_signal_handler``, which runs the handler as an ordinary callback.)
"""

from __future__ import annotations

import contextlib
import signal
import time
from collections.abc import Iterator

__all__ = ["SLICE_S", "StopFlag", "stop_on_signals"]

SLICE_S = 0.01
"""How long :meth:`StopFlag.wait` sleeps between two looks at the flag."""


class StopFlag:
    """A stop request: set from a signal handler or another thread, read by a loop.

    The subset of ``threading.Event`` those loops use, with no lock: setting is one
    attribute store (atomic under the GIL), so it is safe at any point of the main
    thread, and a waiting loop sees it within :data:`SLICE_S`."""

    __slots__ = ("_requested",)

    def __init__(self) -> None:
        self._requested = False

    def set(self) -> None:
        self._requested = True

    def is_set(self) -> bool:
        return self._requested

    def wait(self, timeout_s: float) -> bool:
        """Sleep up to ``timeout_s`` seconds, less once the flag is set; whether it is."""
        deadline = time.monotonic() + timeout_s
        while not self._requested:
            left = deadline - time.monotonic()
            if left <= 0.0:
                break
            time.sleep(min(SLICE_S, left))
        return self._requested


@contextlib.contextmanager
def stop_on_signals(
    signals: tuple[signal.Signals, ...] = (signal.SIGINT, signal.SIGTERM),
) -> Iterator[StopFlag]:
    """A :class:`StopFlag` that ``signals`` set for the ``with`` block; the previous
    handlers are restored after it."""
    stop = StopFlag()
    old = {sig: signal.signal(sig, lambda _s, _f: stop.set()) for sig in signals}
    try:
        yield stop
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
