"""Fragmentation of the GAP9 frames over the CRTP app channel (DESIGN 2.2).

The app channel (CRTP port 13, channel 2) carries at most 30 bytes per packet. A message
(normally a 210-byte SPI frame) is cut into fragments of a 2-byte header and at most
:data:`MAX_FRAGMENT_DATA` data bytes::

    byte 0  message sequence number, u8, wraps 255 -> 0
    byte 1  fragment_index << 4 | (fragment_count - 1)
    2..     data (every fragment but the last carries 28 bytes)

So a message has 1..16 fragments and at most 448 bytes; 210 bytes are 8 fragments.

:class:`Reassembler` is pure: the caller passes the time in seconds with every call.
It reassembles by (sequence, index) and copes with

- loss: a message missing fragments expires :data:`EXPIRY_S` (200 ms) after its first
  fragment arrived and is counted in :attr:`ReassemblyStats.expired`;
- duplicates: a fragment equal to one already held, for a message still being built or
  completed within the expiry window, is dropped and counted;
- reordering: fragments and messages may arrive in any order;
- sequence wrap: a fragment for a sequence number whose held fragments it contradicts
  (other count, or other data at the same index) belongs to a newer message with the same
  number; the stale partial message is dropped and counted as ``superseded``.

A malformed fragment (shorter than the header, more than 28 data bytes, index not below
count) is counted in ``bad_fragments`` **and** raised as a :class:`DecodeError` from
:meth:`Reassembler.push`, so the caller can report it; the reassembler's state is
untouched by it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from protocol.errors import LengthError, RangeError, SequenceError, TruncatedError

HEADER_SIZE = 2
MAX_PAYLOAD = 30  # CRTP app channel MTU
MAX_FRAGMENT_DATA = MAX_PAYLOAD - HEADER_SIZE
MAX_FRAGMENTS = 16
MAX_MESSAGE_SIZE = MAX_FRAGMENTS * MAX_FRAGMENT_DATA
EXPIRY_S = 0.2


@dataclass(frozen=True, slots=True)
class Fragment:
    seq: int
    index: int
    count: int
    data: bytes

    def encode(self) -> bytes:
        if not 0 <= self.seq <= 0xFF:
            raise ValueError(f"seq must be a u8, got {self.seq}")
        if not 1 <= self.count <= MAX_FRAGMENTS:
            raise ValueError(f"count must be 1..{MAX_FRAGMENTS}, got {self.count}")
        if not 0 <= self.index < self.count:
            raise ValueError(f"index {self.index} not below count {self.count}")
        if len(self.data) > MAX_FRAGMENT_DATA:
            raise ValueError(f"a fragment carries at most {MAX_FRAGMENT_DATA} data bytes")
        return bytes((self.seq, self.index << 4 | (self.count - 1))) + bytes(self.data)


def decode_fragment(payload: bytes | bytearray | memoryview) -> Fragment:
    """Decode one app-channel payload (the bytes after the CRTP header)."""
    payload = bytes(payload)
    n = len(payload)
    if n < HEADER_SIZE:
        raise TruncatedError(
            f"fragment is {n} bytes, the header alone is {HEADER_SIZE}", field="header", offset=n
        )
    if n > MAX_PAYLOAD:
        raise LengthError(
            f"fragment is {n} bytes, the app channel carries at most {MAX_PAYLOAD}",
            field="data",
            offset=MAX_PAYLOAD,
        )
    b1 = payload[1]
    index, count = b1 >> 4, (b1 & 0x0F) + 1
    if index >= count:
        raise RangeError(
            f"fragment index {index} is not below the count {count}", field="index", offset=1
        )
    return Fragment(seq=payload[0], index=index, count=count, data=payload[HEADER_SIZE:])


def fragment_message(message: bytes, seq: int) -> list[bytes]:
    """Cut ``message`` into encoded fragments with sequence number ``seq``."""
    if not 0 <= seq <= 0xFF:
        raise ValueError(f"seq must be a u8, got {seq}")
    n = len(message)
    if n > MAX_MESSAGE_SIZE:
        raise ValueError(f"message of {n} bytes exceeds the {MAX_MESSAGE_SIZE}-byte maximum")
    count = max(1, -(-n // MAX_FRAGMENT_DATA))
    last = count - 1
    step = MAX_FRAGMENT_DATA
    return [bytes((seq, i << 4 | last)) + message[i * step : (i + 1) * step] for i in range(count)]


class Fragmenter:
    """Numbers successive messages 0, 1, ..., 255, 0, ... and fragments them."""

    def __init__(self, start_seq: int = 0) -> None:
        if not 0 <= start_seq <= 0xFF:
            raise ValueError(f"start_seq must be a u8, got {start_seq}")
        self._seq = start_seq

    @property
    def next_seq(self) -> int:
        return self._seq

    def fragment(self, message: bytes) -> list[bytes]:
        out = fragment_message(message, self._seq)
        self._seq = (self._seq + 1) & 0xFF
        return out


@dataclass(slots=True)
class ReassemblyStats:
    completed: int = 0
    duplicates: int = 0
    expired: int = 0
    superseded: int = 0
    bad_fragments: int = 0


@dataclass(slots=True)
class _Partial:
    count: int
    first_s: float
    parts: dict[int, bytes] = field(default_factory=dict)


class Reassembler:
    """Rebuilds messages from fragments; see the module docstring for the rules."""

    def __init__(self, expiry_s: float = EXPIRY_S) -> None:
        self.expiry_s = expiry_s
        self.stats = ReassemblyStats()
        self._partial: dict[int, _Partial] = {}
        # Completed messages stay known for the expiry window so late duplicates of
        # their fragments are recognised instead of starting a message that never ends.
        self._done: dict[int, _Partial] = {}
        self._next_deadline = float("inf")

    @property
    def pending(self) -> int:
        """Messages started but not complete."""
        return len(self._partial)

    def push(self, payload: bytes, now_s: float) -> list[bytes]:
        """Take one app-channel payload received at ``now_s``; return the messages it
        completes (zero or one). Raises :class:`DecodeError` for a malformed fragment."""
        if now_s >= self._next_deadline:
            self.expire(now_s)
        n = len(payload)
        if n < HEADER_SIZE or n > MAX_PAYLOAD or (payload[1] >> 4) > (payload[1] & 0x0F):
            self.stats.bad_fragments += 1
            decode_fragment(payload)  # raises the precise error
            raise AssertionError("unreachable")  # pragma: no cover
        seq = payload[0]
        b1 = payload[1]
        index = b1 >> 4
        count = (b1 & 0x0F) + 1
        data = payload[HEADER_SIZE:]
        if type(data) is not bytes:
            data = bytes(data)

        done = self._done.get(seq)
        if done is not None:
            if done.count == count and done.parts.get(index) == data:
                self.stats.duplicates += 1
                return []
            del self._done[seq]  # the number came round again: a new message

        part = self._partial.get(seq)
        if part is not None:
            held = part.parts.get(index)
            if part.count != count or (held is not None and held != data):
                del self._partial[seq]
                self.stats.superseded += 1
                part = None
            elif held is not None:
                self.stats.duplicates += 1
                return []
        if part is None:
            if count == 1:
                self._finish(seq, _Partial(1, now_s, {0: data}), now_s)
                return [data]
            part = _Partial(count, now_s)
            self._partial[seq] = part
            deadline = now_s + self.expiry_s
            if deadline < self._next_deadline:
                self._next_deadline = deadline
        parts = part.parts
        parts[index] = data
        if len(parts) < count:
            return []
        del self._partial[seq]
        self._finish(seq, part, now_s)
        return [b"".join([parts[i] for i in range(count)])]

    def _finish(self, seq: int, part: _Partial, now_s: float) -> None:
        self.stats.completed += 1
        part.first_s = now_s  # the duplicate window runs from completion
        self._done[seq] = part
        deadline = now_s + self.expiry_s
        if deadline < self._next_deadline:
            self._next_deadline = deadline

    def expire(self, now_s: float) -> list[SequenceError]:
        """Drop messages whose first fragment is :attr:`expiry_s` old or older; one
        :class:`SequenceError` describing each dropped incomplete message is returned
        (and counted in ``stats.expired``).

        Both tables are in arrival order, so only their heads are looked at: with a clock
        that steps backwards an entry may expire a little late, never early.
        """
        limit = now_s - self.expiry_s
        out: list[SequenceError] = []
        partial = self._partial
        while partial:
            seq = next(iter(partial))
            part = partial[seq]
            if part.first_s > limit:
                break
            del partial[seq]
            self.stats.expired += 1
            out.append(_incomplete_error(seq, part, "expired"))
        done = self._done
        while done:
            seq = next(iter(done))
            if done[seq].first_s > limit:
                break
            del done[seq]
        heads = [d[next(iter(d))].first_s for d in (partial, done) if d]
        self._next_deadline = min(heads) + self.expiry_s if heads else float("inf")
        return out

    def flush(self) -> list[SequenceError]:
        """End of input: drop every incomplete message (counted as expired)."""
        out = [_incomplete_error(seq, p, "incomplete at end") for seq, p in self._partial.items()]
        self.stats.expired += len(out)
        self._partial.clear()
        self._done.clear()
        self._next_deadline = float("inf")
        return out


def _incomplete_error(seq: int, part: _Partial, why: str) -> SequenceError:
    missing = [i for i in range(part.count) if i not in part.parts]
    return SequenceError(
        f"message seq {seq} {why}: {len(part.parts)} of {part.count} fragments, missing {missing}",
        field="fragments",
        offset=0,
    )
