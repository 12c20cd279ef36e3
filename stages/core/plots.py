"""matplotlib for the stages' pictures, imported on first use.

Importing pyplot costs 0.2-1 s of CPU; a rerun that is all cache hits draws nothing, so no stage module
imports matplotlib at its top: each drawing function asks :func:`pyplot` for it.
"""

from __future__ import annotations

import io
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def pyplot() -> Any:
    """The ``matplotlib.pyplot`` module on the non-interactive Agg backend (PNG output, no display)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def png_bytes(figure: Figure, dpi: int) -> bytes:
    """The figure as PNG bytes at ``dpi`` (tight bounding box); the figure is closed."""
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=dpi, bbox_inches="tight")
    pyplot().close(figure)
    return buffer.getvalue()
