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


def data_origin(ds: Any) -> dict[str, Any]:
    """The ``real`` / ``synthetic`` / ``note`` fields of a segment dataset's report (``ds.origin``)."""
    if getattr(ds, "origin", "real") == "synthetic":
        return {"real": False, "synthetic": True,
                "note": "SYNTHETIC data: gazegrasp synth --sessions (simulated drift), EMG only"}
    return {"real": True, "synthetic": False, "note": "REAL data: recordings of people from a public dataset, EMG only"}


def origin_label(report: dict, long: bool = False) -> str:
    """"REAL data" / "SYNTHETIC data" (``long``: with what it is) for a report written with :func:`data_origin`."""
    if report.get("synthetic"):
        return "SYNTHETIC data (gazegrasp synth)" if long else "SYNTHETIC data"
    return "REAL data (public recordings of people)" if long else "REAL data"
