"""MCAP recording (DESIGN 4, docs/recording.md): the recorder, reading back, and salvage."""

from groundstation.recording.reader import (
    ChannelSummary,
    RecordingError,
    RecordingSummary,
    anchor_from_metadata,
    iter_raw_packets,
    read_metadata,
    summarize,
)
from groundstation.recording.recorder import (
    DECODED_TOPICS,
    DIVERGENCE_TOPIC,
    RAW_ENCODINGS,
    RAW_TOPICS,
    STATUS_TOPIC,
    ClockAnchor,
    McapRecorder,
)
from groundstation.recording.recover import ScanResult, recover, scan
from groundstation.recording.schemas import Box

__all__ = [
    "DECODED_TOPICS",
    "DIVERGENCE_TOPIC",
    "RAW_ENCODINGS",
    "RAW_TOPICS",
    "STATUS_TOPIC",
    "Box",
    "ChannelSummary",
    "ClockAnchor",
    "McapRecorder",
    "RecordingError",
    "RecordingSummary",
    "ScanResult",
    "anchor_from_metadata",
    "iter_raw_packets",
    "read_metadata",
    "recover",
    "scan",
    "summarize",
]
