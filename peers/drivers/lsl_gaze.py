"""Gaze from a Lab Streaming Layer outlet (Pupil Capture's LSL relay plugin, Neon Companion / Invisible relay).

Layouts (``layout``):

- ``pupil-capture``: the Pupil Capture LSL relay's outlet (name ``pupil_capture``, type ``Gaze``, the XDF gaze
  meta-data channels): ``confidence``, ``norm_pos_x``, ``norm_pos_y`` (normalized, origin bottom-left: y is
  flipped), ...; ``confidence < min_confidence`` -> invalid.
- ``neon``: Pupil Labs' Neon / Invisible relays (type ``Gaze``): ``x``, ``y`` in scene-camera pixels, divided
  by ``scene_size`` (Neon 1600x1200; Invisible 1088x1080); NaN -> invalid.
- ``gazegrasp``: the ``gazegrasp lsl-bridge`` gaze outlet (x, y normalized top-left, valid).
- ``auto`` (default): chosen from the stream's channel labels (:mod:`edge.gaze_layouts`).

Channels are found by their ``label`` in the stream's ``desc/channels``; without labels the layout's
documented positions are used. Timestamps: the inlet's clock sync (``proc_clocksync``) maps the outlet's
LSL clock to this machine's ``local_clock()``, which is the driver's ``clock()``. No dejitter: gaze
timestamps are per-sample measurements, not a regular grid. LSL carries no video: run the peer with
``--frames off``.

The outlet is found by ``name`` and/or ``type``; when it closes (``LostError``) the driver reports the device
lost and resolves it again until it is back. Bad samples (NaN times, times not after the last one) are
counted rejections.
"""

from __future__ import annotations

import threading

import numpy as np

from edge import gaze_layouts
from peers.drivers import Option, require
from peers.drivers._gaze import MAX_BATCH, Counts, GazeGate, ItemQueue, Link, ReaderDriver, parse_size, report_error

KIND = "glasses"
NAME = "lsl"
SUMMARY = "gaze from an LSL outlet (Pupil Capture relay, Neon/Invisible relay); no frames: --frames off"
EXTRA = "lsl"
LAYOUTS = ("auto", *gaze_layouts.LAYOUTS)


def _layout(text: str) -> str:
    if text not in LAYOUTS:
        raise ValueError(f"layout must be one of {', '.join(LAYOUTS)}")
    return text


OPTIONS = {
    "name": Option("", "LSL stream name (empty: any)"),
    "type": Option("Gaze", "LSL stream type (empty: any)"),
    "layout": Option("auto", "channel layout: auto, pupil-capture, neon, gazegrasp (the LSL bridge's)", _layout),
    "scene_size": Option((1600, 1200), "scene camera size for pixel layouts, WxH", parse_size),
    "min_confidence": Option(0.6, "pupil-capture layout: samples below are invalid", float),
    "timeout": Option(2.0, "no data for this long = device lost, s", float),
}


def create(**options) -> LslGaze:
    return LslGaze(**options)


def channel_labels(info) -> list[str]:
    """The ``label`` of each channel in an LSL StreamInfo's ``desc/channels`` ("" where missing)."""
    labels = []
    ch = info.desc().child("channels").child("channel")
    while not ch.empty():
        labels.append(ch.child_value("label"))
        ch = ch.next_sibling()
    return labels


class LslGaze(ReaderDriver):
    """GlassesDriver reading gaze from an LSL outlet (see the module docstring)."""

    frame_size = None

    def __init__(self, name: str = "", type: str = "Gaze", layout: str = "auto", scene_size=(1600, 1200),
                 min_confidence: float = 0.6, timeout: float = 2.0) -> None:
        self.lsl = require("pylsl", EXTRA, NAME)
        self.name, self.type, self.layout = name, type, layout
        self.scene_size, self.min_confidence = scene_size, min_confidence
        parts = [f"name='{name}'"] if name else []
        parts += [f"type='{type}'"] if type else []
        self.predicate = " and ".join(parts) or "channel_count>0"
        self.counts = Counts()
        self.link = Link(timeout, f"LSL gaze stream ({self.predicate})")
        self.gate = GazeGate(self.counts)
        self.items = ItemQueue(self.counts)
        self.active_layout: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="lsl-gaze", daemon=True)
        self._thread.start()

    def clock(self) -> float:
        return self.lsl.local_clock()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)

    # ------------------------------------------------------------------
    def _columns(self, info) -> tuple[str, dict[str, int]]:
        labels = channel_labels(info)
        layout = gaze_layouts.detect_layout(labels) if self.layout == "auto" else self.layout
        return layout, gaze_layouts.columns(layout, labels, info.channel_count())

    def _open(self):
        lsl = self.lsl
        found = lsl.resolve_bypred(self.predicate, 1, 0.5)
        if not found:
            self.link.failed("no such outlet on the network")
            return None
        inlet = lsl.StreamInlet(found[0], max_buflen=30, recover=False,
                                processing_flags=lsl.proc_clocksync | lsl.proc_threadsafe)
        inlet.open_stream(timeout=2.0)  # first: samples are buffered from here on
        try:
            layout, cols = self._columns(inlet.info(timeout=2.0))  # resolve results carry no desc(): ask
        except ValueError as exc:
            self.counts.add("rejected.stream")
            self.link.failed(str(exc))
            inlet.close_stream()
            return None
        self.active_layout = layout
        return inlet, layout, cols

    def _run(self) -> None:
        lsl_lost = self.lsl.util.LostError if hasattr(self.lsl, "util") else RuntimeError
        opened = None
        while not self._stop.is_set():
            if opened is None:
                try:
                    opened = self._open()
                except Exception as exc:  # liblsl errors while the outlet comes and goes
                    self.link.failed(f"opening the inlet failed: {exc}")
                    opened = None
                if opened is None:
                    self._stop.wait(0.2)
                    continue
                self.gate.reset_time()
            inlet, layout, cols = opened
            try:
                data, stamps = inlet.pull_chunk(timeout=0.05, max_samples=MAX_BATCH, min_samples=1)
                if stamps:
                    if self.link.data():
                        self.gate.reset_time()
                    self._samples(data, stamps, layout, cols)
            except lsl_lost:
                self.link.failed("outlet lost")
                inlet.close_stream()
                opened = None
            except Exception as exc:
                report_error(self.counts, self.link, exc)
                inlet.close_stream()
                opened = None
                self._stop.wait(0.2)

    def _samples(self, data, stamps, layout: str, cols: dict[str, int]) -> None:
        xy, valid = gaze_layouts.to_gaze(layout, np.asarray(data, np.float64), cols, self.scene_size,
                                         self.min_confidence)
        for ts, (x, y), ok in zip(stamps, xy.tolist(), valid.tolist(), strict=True):
            self.gate.add(ts, x, y, ok)
        msg = self.gate.flush()
        if msg is not None:
            self.items.put(msg)
