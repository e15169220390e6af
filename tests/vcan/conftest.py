"""The SocketCAN tier: every test here needs a real vcan0 and can-utils.

Without them the tests skip with the reason; under ``CANDRIVE_REQUIRE_VCAN=1`` (set by
``tests/vcan/run-in-vm.sh``, where vcan0 always exists) they fail instead.
"""

from __future__ import annotations

import pytest

from tests.vcan.tools import require_vcan


@pytest.fixture(autouse=True)
def _need_vcan(request: pytest.FixtureRequest) -> None:
    if request.node.get_closest_marker("vcan") is not None:
        require_vcan()
