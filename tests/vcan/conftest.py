"""The SocketCAN tier: every test here needs a real vcan0 and can-utils.

Without them the tests skip with the reason; under ``CANDRIVE_REQUIRE_VCAN=1`` (set by
``tests/vcan/run-in-vm.sh``, where vcan0 always exists) they fail instead.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.vcan.tools import Proc, require_vcan


@pytest.fixture(autouse=True)
def _need_vcan(request: pytest.FixtureRequest) -> None:
    if request.node.get_closest_marker("vcan") is not None:
        require_vcan()


@pytest.fixture(autouse=True)
def _no_leftovers() -> Iterator[None]:
    """A test that fails before its clean-up leaves its daemon, sim or candump running on
    vcan0, and they would send into every later test: end them after each test."""
    yield
    left = Proc.kill_leftovers()
    if left:
        print(f"killed what the test left running: {', '.join(left)}")
