"""Typed decode errors shared by every codec in :mod:`protocol`.

Every decoder raises a subclass of :class:`DecodeError` and nothing else, whatever the
input. The error names the field that failed and the byte offset where it starts, so a
user looking at a hex dump can find the bad byte.
"""

from __future__ import annotations


class DecodeError(ValueError):
    """Bytes that do not form a valid message.

    ``field`` names the offending field, ``offset`` is its byte offset in the buffer
    handed to the decoder (or in the stream, for incremental decoders).
    """

    def __init__(self, message: str, *, field: str, offset: int) -> None:
        super().__init__(f"{message} (field {field!r} at offset {offset})")
        self.message = message
        self.field = field
        self.offset = offset

    def to_dict(self) -> dict[str, object]:
        return {
            "error": type(self).__name__,
            "field": self.field,
            "offset": self.offset,
            "message": self.message,
        }


class TruncatedError(DecodeError):
    """The buffer ends before the field does."""


class LengthError(DecodeError):
    """A length is wrong: a packet too long, or a length field that cannot be true."""


class MagicError(DecodeError):
    """A magic or marker byte has the wrong value."""


class ChecksumError(DecodeError):
    """A checksum or CRC does not match the data."""


class RangeError(DecodeError):
    """A field holds a value outside its legal range (unknown type id, bad enum...)."""


class SequenceError(DecodeError):
    """Fragments or chunks that do not fit together."""
