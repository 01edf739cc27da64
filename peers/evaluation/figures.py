"""Shared pieces of the commands' PNG figures: a headless pyplot and the "synthetic data" note.

A figure drawn from the synthetic generator's data says so in its bottom-right corner, so a figure copied out
of its report is never mistaken for one of real recordings (``sim_sources.is_synthetic`` tells them apart).
"""

from __future__ import annotations

from typing import Any

#: the note on every figure drawn from synthetic data
SYNTHETIC_NOTE = "synthetic data"


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend (no display needed; PNG output only)."""
    # imported here, not at the top: keeps start-up fast
    import matplotlib

    matplotlib.use("Agg")
    # imported here, not at the top: keeps start-up fast
    import matplotlib.pyplot as plt

    return plt


def mark_synthetic(fig: Any, synthetic: bool) -> None:
    """Write :data:`SYNTHETIC_NOTE` in the figure's bottom-right corner when ``synthetic`` (call after
    ``tight_layout``: the note sits in the figure margin, outside every axes)."""
    if synthetic:
        fig.text(0.998, 0.004, SYNTHETIC_NOTE, ha="right", va="bottom", fontsize=8, color="#b03030",
                 style="italic")
