"""The fusion peer's segmentation reports (``P/U/fusion/segment``, :class:`edge.wire.SegmentResult`).

Published from the vision worker thread when a fixation has been segmented, for observers (the dashboard):
congestion control DROP and low priority, so a slow observer never holds the worker, and nothing on the
control path waits for it. A report that cannot be built or sent is counted (``segment.failed``), never raised.
"""

from __future__ import annotations

import logging

import zenoh

from edge import wire
from edge.keys import Keys
from edge.segment_report import segment_result
from peers.runtime.stats import StreamStats

LOG = logging.getLogger(__name__)


class SegmentPublisher:
    def __init__(self, session: zenoh.Session, keys: Keys, stats: StreamStats, max_points: int = 120) -> None:
        self.stats, self.max_points = stats, max_points
        self.pub = session.declare_publisher(keys.segment, congestion_control=zenoh.CongestionControl.DROP,
                                             priority=zenoh.Priority.DATA_LOW)

    def publish(self, fixation_id: int, t: float, frame_t: float, seg, frame_hw: tuple[int, int]) -> None:
        try:
            payload = wire.encode_segment(segment_result(fixation_id, t, frame_t, seg, frame_hw, self.max_points))
            self.pub.put(payload)
            self.stats.sent("segment", len(payload))
        except Exception as exc:  # a degenerate contour or a closing session: the report is lost, counted
            self.stats.count("segment.failed")
            LOG.warning(f"fusion: segment report not sent: {exc!r}")
