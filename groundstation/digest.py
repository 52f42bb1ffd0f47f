"""A sink that fingerprints the decoded message stream.

Live session, replay and replay through the mock must yield the same decoded messages; the
digest makes that one comparison. Every field takes part: host stamps, device stamps,
payload fields (floats by their exact repr, bytes and arrays by content).
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections import Counter
from enum import Enum

import numpy as np

from groundstation.messages import Decoded
from groundstation.packets import RawPacket

# exactly these types (not subclasses: an IntEnum's repr is not its value's)
_PLAIN = frozenset({int, float, bool, str, type(None)})


def _feed(h: hashlib._Hash, obj: object) -> None:
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        h.update(type(obj).__name__.encode())
        for f in dataclasses.fields(obj):
            h.update(f.name.encode())
            _feed(h, getattr(obj, f.name))
    elif isinstance(obj, bytes | bytearray | memoryview):
        h.update(b"b%d:" % len(obj))
        h.update(obj)
    elif isinstance(obj, np.ndarray):
        h.update(f"a{obj.dtype}{obj.shape}".encode())
        h.update(np.ascontiguousarray(obj).tobytes())
    elif isinstance(obj, tuple | list):
        h.update(b"(%d" % len(obj))
        if all(type(x) in _PLAIN for x in obj):  # 88 ranges, 6 floats: one update, not 88
            h.update(repr(tuple(obj)).encode())
            return
        for x in obj:
            _feed(h, x)
    elif isinstance(obj, dict):
        h.update(b"{%d" % len(obj))
        for k in sorted(obj, key=str):
            _feed(h, k)
            _feed(h, obj[k])
    elif isinstance(obj, Enum):
        h.update(repr(obj.value).encode())
    else:
        h.update(repr(obj).encode())


class DigestSink:
    """``selected`` limits the digest to payload type names (e.g. to leave out status)."""

    def __init__(
        self, selected: set[str] | None = None, excluded: frozenset[str] = frozenset({"Status"})
    ) -> None:
        self.selected = selected
        self.excluded = excluded
        self._h = hashlib.sha256()
        self.counts: Counter[str] = Counter()

    def on_raw(self, pkt: RawPacket) -> None:
        pass

    def on_message(self, msg: Decoded) -> None:
        name = type(msg.payload).__name__
        if name in self.excluded or (self.selected is not None and name not in self.selected):
            return
        self.counts[name] += 1
        _feed(self._h, msg)

    def close(self) -> None:
        pass

    @property
    def hexdigest(self) -> str:
        return self._h.copy().hexdigest()
