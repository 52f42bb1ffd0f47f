"""What the core loop hands to sinks: a decoded payload with its link and host stamp.

``payload`` is one of the protocol library's frozen dataclasses (``LogData``,
``TofMeasurementFrame``, ``ResultsFrame``, ``ImageBuffer``, ...) or one of the small records
below for things that only exist on the ground (console lines, stream restarts). Sinks
dispatch on the payload's type.
"""

from __future__ import annotations

from dataclasses import dataclass

from groundstation.packets import Link
from protocol.errors import DecodeError


@dataclass(frozen=True, slots=True)
class Decoded:
    t_host_ns: int  # host receive time of the raw packet that completed this message
    link: Link
    payload: object
    # The message's own device stamp mapped to host time by the clock model (None when the
    # message carries no device time or the model has no fit yet).
    t_device_host_ns: int | None = None
    # Unwrapped STM32 tick (ms) of the message, where it carries one.
    tick_ms: int | None = None
    # How it came: "appchannel" / "cpx" / "log" / "console" / "serial" ...
    via: str = ""


@dataclass(frozen=True, slots=True)
class DecodeFailure:
    t_host_ns: int
    link: Link
    error: DecodeError
    via: str = ""

    @property
    def kind(self) -> str:
        return f"{self.link}/{self.via}/{type(self.error).__name__}/{self.error.field}"


@dataclass(frozen=True, slots=True)
class ConsoleLine:
    source: str  # "crtp" (CRTP console, port 0) or "serial"
    text: str


@dataclass(frozen=True, slots=True)
class StreamRestart:
    """A link's byte stream started anew (a TCP reconnect): partial frames were dropped."""

    dropped_bytes: int


# Derived messages: produced on the ground by processors (the model, the HIL comparator) and
# fanned out to the sinks like decoded ones.


@dataclass(frozen=True, slots=True)
class ModelPose:
    """The ground model's pose estimate (map frame, metres, radians)."""

    x: float
    y: float
    yaw: float
    event: str  # the MCL event that produced it: init / predict / resample
    tick_ms: int | None = None  # tick of the ToF frame that led to it


@dataclass(frozen=True, slots=True)
class ModelParticles:
    particles: object  # (N, 4) float32 array: x, y, theta, w (a copy, safe to keep)


@dataclass(frozen=True, slots=True)
class OnboardPose:
    """The drone's own pose estimate (RESULTS frame or console line), map frame."""

    x: float
    y: float
    yaw: float
    source: str  # "results" | "console"


@dataclass(frozen=True, slots=True)
class HilDivergence:
    """Onboard vs model pose for the same inputs (metres / radians; 0 means bit-equal)."""

    frame_index: int
    dx: float
    dy: float
    dyaw: float
    bit_exact: bool
    first_divergent_frame: int | None


@dataclass(frozen=True, slots=True)
class Status:
    """Periodic counters of the core loop and links (JSON-ready dict)."""

    counters: dict
