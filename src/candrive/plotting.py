"""matplotlib, optional: imported on demand, with one clear message when it is missing."""

from __future__ import annotations

from typing import Any

from candrive.errors import CandriveError

MISSING = "--plot needs matplotlib: pip install 'candrive[plot]'"


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend, or a CandriveError saying how to install."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise CandriveError(MISSING) from None
    return plt
