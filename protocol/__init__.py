"""Pure wire-format codecs for the Crazyflie, its GAP9 deck and the NINA WiFi stream.

Bytes in, frozen dataclasses out, and back. No sockets, threads, clocks or logging side
effects live here (DESIGN section 1). Every decoder raises a :class:`DecodeError`
subclass naming the field and byte offset; nothing else escapes a decoder.
"""

from protocol.errors import (
    ChecksumError,
    DecodeError,
    LengthError,
    MagicError,
    RangeError,
    SequenceError,
    TruncatedError,
)

__all__ = [
    "ChecksumError",
    "DecodeError",
    "LengthError",
    "MagicError",
    "RangeError",
    "SequenceError",
    "TruncatedError",
]
