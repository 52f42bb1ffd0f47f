"""What the published Nano-SMCL Crazyflie app (and older ETH-PBL ToF apps) put on the wire
besides log variables: console text and the legacy CRTP port-1 stream.

Sources read (ETH-PBL/Nano-SMCL ``code/smcl_yolo_fused/crazyflie/src/spi_comm.c`` and
``test_tof.c``; ETH-PBL/Matrix_ToF_Drones ``Firmware/src/test_tof.c``; bitcraze
crazyflie-firmware ``src/utils/src/eprintf.c`` and ``debug.h``). Nothing here is copied; the
formats are described in our own words.

Console lines (STM32 ``DEBUG_PRINT`` each time the GAP9 answers a TOF exchange with RESULTS)::

    prediction x: <f> y: <f> yaw: <f>      the GAP9's pose estimate (map metres, radians)
    confidence: <f>                         one line per box with confidence > 0.5 ...
    class: <name>                           ... followed by its class name (13 known names;
                                            a class id outside 0..12 prints no class line)

``spi_comm.c`` defines no ``DEBUG_MODULE``, so the lines carry no ``MODULE: `` prefix; one is
accepted anyway (a rebuild that defines it). ``<f>`` is the Crazyflie's own ``%f``
(``eprintf``): the argument is narrowed to float, the sign printed, then ``(int)`` of the
magnitude, a dot, and ``(frac * 1000000)`` (float) truncated and zero-filled to six digits,
except that a zero fraction prints a single ``0`` (``1.0``, ``0.0``: so 1e-7 prints ``0.0``
and -0.0 prints ``0.0``). NaN prints ``nan``; the product never reaches 1000000 for a float
fraction (it would need a fraction above 0.99999997). :func:`parse_firmware_float` reads
that, and ordinary decimals (``inf``, 1..9 fraction digits) as a GAP9 ``printf`` writes them.

Legacy port 1 channel 0 (apps that stream raw sensor buffers over the radio)::

    'C' cmd u8  arg u8 [u32 tick]           a command; cmd 1 = "a buffer of `arg` 'D'
                                            packets follows". Nano-SMCL's variant sends 5
                                            bytes (the last two never written: garbage),
                                            Matrix_ToF_Drones sends 7 with a u32 tick.
    'D' index u8  1..28 data bytes          bytes [28*index, 28*index + n) of the buffer

The apps compute ``arg`` as ``len / 28 + 1`` while sending ``ceil(len / 28)`` packets, so a
buffer whose length is a multiple of 28 is announced one packet too many;
:class:`LegacyReassembler` completes such a buffer (``overcount=True``) only when told the
app's buffer size: the length itself is never sent (only the last packet may be short), and
without it a lost last packet cannot be told from one that was never going to come.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Iterable
from dataclasses import dataclass

from protocol.errors import (
    DecodeError,
    LengthError,
    MagicError,
    RangeError,
    SequenceError,
    TruncatedError,
)

# The class names in the order of the switch in spi_comm.c (= the map's class bits).
CLASS_NAMES: tuple[str, ...] = (
    "sink", "door", "fridge", "board", "table", "box", "plant", "drawers", "sofa", "cabinet",
    "chair", "extinguisher", "person",
)  # fmt: skip
CLASS_IDS: dict[str, int] = {n: i for i, n in enumerate(CLASS_NAMES)}
# spi_comm.c prints a box only above this confidence (0.00787402f * int8 score).
PRINT_CONFIDENCE_MIN = 0.5
CONFIDENCE_SCALE = 0.00787402

MAX_CONSOLE_LINE = 256  # longer text is not one of these lines


@dataclass(frozen=True, slots=True)
class OnboardPrediction:
    """``prediction x: .. y: .. yaw: ..``: the GAP9's pose estimate as printed (map frame,
    metres and radians; decimal values of the printed text, not float32 bit patterns)."""

    x: float
    y: float
    yaw: float


@dataclass(frozen=True, slots=True)
class OnboardConfidence:
    """``confidence: ..``: a detected box's confidence (> 0.5 or it is not printed)."""

    value: float


@dataclass(frozen=True, slots=True)
class OnboardClass:
    """``class: <name>``: the class of the box whose confidence line came just before."""

    name: str
    class_id: int


ConsoleMessage = OnboardPrediction | OnboardConfidence | OnboardClass

_PREFIX = re.compile(r"[A-Za-z0-9_]{1,32}: ")
_NUMBER = re.compile(r"(-?)(?:(\d{1,10})\.(\d{1,9})|(nan|inf|infinity))", re.IGNORECASE)
_KEYWORDS = ("prediction x:", "confidence:", "class:")


def parse_firmware_float(text: str, *, field: str = "value", offset: int = 0) -> float:
    """One ``%f`` number as the Crazyflie's eprintf (or a C printf) wrote it.

    The text is read as the decimal it spells (what eprintf's digits mean, too: six
    zero-filled fraction digits, or ``0``). RangeError for anything else.
    """
    m = _NUMBER.fullmatch(text)
    if m is None:
        raise RangeError(f"{text[:20]!r} is not a %f number", field=field, offset=offset)
    sign = -1.0 if m.group(1) else 1.0
    if m.group(4) is not None:
        word = m.group(4).lower()
        return float("nan") if word == "nan" else sign * float("inf")
    return sign * float(f"{m.group(2)}.{m.group(3)}")


def _strip(text: str) -> tuple[str, int]:
    """The line without its end-of-line and an optional ``MODULE: `` prefix, and where the
    remaining text starts."""
    line = text.rstrip("\r\n")
    start = 0
    m = _PREFIX.match(line)
    if m is not None and line[m.end() :].startswith(_KEYWORDS):
        start = m.end()
    return line[start:], start


def looks_like_nanosmcl(text: str) -> bool:
    """True if the line starts like one of the firmware's result lines (it may still be
    malformed: :func:`parse_console_line` then raises)."""
    body, _ = _strip(text)
    return body.startswith(_KEYWORDS)


def parse_console_line(text: str) -> ConsoleMessage | None:
    """One console line -> a typed message, None if the line is not one of these.

    A line that starts like one (``prediction x:``, ``confidence:``, ``class:``) but does not
    follow the format raises a DecodeError (offsets are character offsets in the line).
    """
    if not isinstance(text, str):
        raise RangeError("console line is not text", field="line", offset=0)
    body, base = _strip(text)
    if not body.startswith(_KEYWORDS):
        return None
    if len(text) > MAX_CONSOLE_LINE:
        raise LengthError(
            f"{len(text)} characters is too long for a result line",
            field="line",
            offset=MAX_CONSOLE_LINE,
        )
    # The firmware leaves one space after 'confidence: %f'; tabs or other junk are not it.
    body = body.rstrip(" ")
    if body.startswith("prediction x:"):
        return _prediction(body, base)
    if body.startswith("confidence:"):
        value = _one_number(body, len("confidence:"), base, "confidence")
        return OnboardConfidence(value)
    return _class(body, base)


def _one_number(body: str, at: int, base: int, field: str) -> float:
    if len(body) == at:
        raise TruncatedError(f"no number after '{field}:'", field=field, offset=base + at)
    if body[at : at + 1] != " ":
        raise MagicError(f"expected a space after '{field}:'", field=field, offset=base + at)
    token = body[at + 1 :]
    if not token:
        raise TruncatedError(f"no number after '{field}:'", field=field, offset=base + at + 1)
    return parse_firmware_float(token, field=field, offset=base + at + 1)


_PREDICTION = re.compile(r"prediction x: (\S+) y: (\S+) yaw: (\S+)")


def _prediction(body: str, base: int) -> OnboardPrediction:
    m = _PREDICTION.fullmatch(body)
    if m is None:
        # Name the first part that is missing, for a useful error.
        for label in (" y: ", " yaw: "):
            if label not in body:
                raise TruncatedError(
                    f"prediction line has no '{label.strip()}' part",
                    field=label.strip(" :"),
                    offset=base + len(body),
                )
        raise MagicError("prediction line is not 'x: .. y: .. yaw: ..'", field="line",
                         offset=base)  # fmt: skip
    values = [
        parse_firmware_float(m.group(i), field=name, offset=base + m.start(i))
        for i, name in ((1, "x"), (2, "y"), (3, "yaw"))
    ]
    return OnboardPrediction(*values)


def _class(body: str, base: int) -> OnboardClass:
    at = len("class:")
    if len(body) == at:
        raise TruncatedError("no name after 'class:'", field="class", offset=base + at)
    if body[at : at + 1] != " ":
        raise MagicError("expected a space after 'class:'", field="class", offset=base + at)
    name = body[at + 1 :]
    if not name:
        raise TruncatedError("no name after 'class:'", field="class", offset=base + at + 1)
    class_id = CLASS_IDS.get(name)
    if class_id is None:
        raise RangeError(f"unknown class name {name[:20]!r}", field="class",
                         offset=base + at + 1)  # fmt: skip
    return OnboardClass(name, class_id)


# ---- the other direction: what the firmware prints (for the mock persona) ----


def _f32(value: float) -> float:
    return struct.unpack("<f", struct.pack("<f", value))[0]


def _c_trunc_int32(value: float) -> int:
    # ARM's float -> int conversion saturates (and maps NaN to 0).
    if value != value:
        return 0
    if value >= 2147483647.0:
        return 2147483647
    if value <= -2147483648.0:
        return -2147483648
    return int(value)


def format_firmware_float(value: float) -> str:
    """``%f`` as the Crazyflie's eprintf prints ``value`` (a float argument), in float32
    arithmetic the way the C does it."""
    try:
        num = _f32(float(value))
    except OverflowError:
        num = float("inf") if value > 0 else float("-inf")
    if num != num:
        return "nan"
    out = ""
    if num < 0:
        out = "-"
        num = -num
    whole = _c_trunc_int32(num)
    # (num - (int)num) is float arithmetic, the int converted to float first; then
    # times power(10, 6) (an int, converted to float) and truncated to an integer.
    frac = _f32(_f32(num - _f32(float(whole))) * 1000000.0)
    frac_int = _c_trunc_int32(frac)
    out += str(whole) + "."
    if frac_int == 0:
        return out + "0"
    if frac_int < 0:  # only for saturated magnitudes; the C prints the sign, then digits
        return out + "-" + str(-frac_int).rjust(6, "0")
    return out + str(frac_int).rjust(6, "0")


def format_prediction_line(x: float, y: float, yaw: float) -> str:
    """The prediction line (with its newline) as spi_comm.c prints it."""
    fx, fy, fyaw = (format_firmware_float(v) for v in (x, y, yaw))
    return f"prediction x: {fx} y: {fy} yaw: {fyaw}\n"


def format_results_lines(
    boxes: Iterable[tuple[int, ...]], pose: tuple[float, float, float]
) -> list[str]:
    """Every console line spi_comm.c prints for one RESULTS frame: the prediction, then for
    each box (int8 x, y, w, h, confidence, class) whose confidence 0.00787402f * value is
    above 0.5, a confidence line and (for class ids 0..12) a class line."""
    lines = [format_prediction_line(*pose)]
    for box in boxes:
        score, cls = int(box[4]), int(box[5])
        conf = _f32(_f32(CONFIDENCE_SCALE) * _f32(float(score)))
        if conf > PRINT_CONFIDENCE_MIN:
            lines.append(f"confidence: {format_firmware_float(conf)} \n")
            if 0 <= cls < len(CLASS_NAMES):
                lines.append(f"class: {CLASS_NAMES[cls]}\n")
    return lines


# ---- legacy port 1 channel 0 stream ----

LEGACY_PORT = 1
LEGACY_CHANNEL = 0
LEGACY_DATA_MAX = 28
CMD_BUFFER_START = 1  # arg = number of 'D' packets that follow


@dataclass(frozen=True, slots=True)
class LegacyCommand:
    """A ``'C'`` packet. ``tick_ms`` is the u32 after the argument in the 7-byte variant;
    ``extra`` keeps whatever bytes followed the argument (garbage in the 5-byte variant)."""

    command: int
    arg: int
    extra: bytes = b""

    @property
    def tick_ms(self) -> int | None:
        return struct.unpack("<I", self.extra)[0] if len(self.extra) == 4 else None

    def encode(self) -> bytes:
        for name, v in (("command", self.command), ("arg", self.arg)):
            if not 0 <= v <= 0xFF:
                raise ValueError(f"{name} must be a u8, got {v}")
        if len(self.extra) > 4:
            raise ValueError("at most 4 bytes follow the argument")
        return b"C" + bytes((self.command, self.arg)) + bytes(self.extra)


@dataclass(frozen=True, slots=True)
class LegacyData:
    """A ``'D'`` packet: bytes ``[28 * index, 28 * index + len(data))`` of a buffer."""

    index: int
    data: bytes

    def encode(self) -> bytes:
        if not 0 <= self.index <= 0xFF:
            raise ValueError(f"index must be a u8, got {self.index}")
        if not 1 <= len(self.data) <= LEGACY_DATA_MAX:
            raise ValueError(f"a data packet carries 1..28 bytes, got {len(self.data)}")
        return b"D" + bytes((self.index,)) + bytes(self.data)


@dataclass(frozen=True, slots=True)
class LegacyBuffer:
    """One reassembled buffer. ``command`` is the 'C' packet that announced it."""

    command: LegacyCommand
    data: bytes
    overcount: bool = False  # announced one packet more than the app ever sends

    @property
    def tick_ms(self) -> int | None:
        return self.command.tick_ms


def decode_legacy_packet(payload: bytes) -> LegacyCommand | LegacyData:
    """A port-1 channel-0 payload (after the CRTP header byte)."""
    data = bytes(payload)
    if not data:
        raise TruncatedError("empty legacy packet", field="magic", offset=0)
    if len(data) > 30:
        raise LengthError(f"{len(data)} bytes > 30", field="payload", offset=30)
    magic = data[0]
    if magic == ord("C"):
        if len(data) < 3:
            raise TruncatedError("command packet needs command and argument", field="arg",
                                 offset=len(data))  # fmt: skip
        if len(data) > 7:
            raise LengthError(f"command packet of {len(data)} bytes > 7", field="extra",
                              offset=7)  # fmt: skip
        return LegacyCommand(data[1], data[2], data[3:])
    if magic == ord("D"):
        if len(data) < 3:
            raise TruncatedError("data packet carries no data", field="data", offset=len(data))
        return LegacyData(data[1], data[2:])
    raise MagicError(f"first byte 0x{magic:02x} is neither 'C' nor 'D'", field="magic", offset=0)


class LegacyReassembler:
    """Rebuilds the buffers of the 'C'/'D' stream; tolerant to reordering within a buffer.

    :meth:`push` returns, in order, what the packet completed or revealed: the buffer-start
    command's buffer when its last packet arrives, other commands as they come, and a
    DecodeError for each problem: data with no open buffer, an index outside the announced
    count, a non-final packet shorter than 28 bytes, a duplicate index, a buffer cut short by
    the next command or by :meth:`finish` (its missing indices in the message), a buffer of
    the wrong total size. Errors are returned, not raised, so one bad packet never hides the
    next good buffer.

    ``buffer_size``: the app's buffer length if known (192 for Matrix_ToF_Drones: 128 bytes
    of distances + 64 of target status). Only then can the over-announced buffers (length a
    multiple of 28, see the module notes) be completed: without it a buffer whose last
    packet is lost looks exactly the same, and is reported as cut short.
    """

    def __init__(self, buffer_size: int | None = None) -> None:
        if buffer_size is not None and not 1 <= buffer_size <= 255 * LEGACY_DATA_MAX:
            raise ValueError(f"buffer_size must be 1..{255 * LEGACY_DATA_MAX}")
        self.buffer_size = buffer_size
        self._cmd: LegacyCommand | None = None
        self._parts: dict[int, bytes] = {}
        self.buffers = 0
        self.errors = 0
        self.overcounts = 0

    def _needed(self, count: int) -> tuple[int, bool]:
        """How many packets complete a buffer announced as ``count``, and whether that is
        the over-announced case."""
        size = self.buffer_size
        if size is not None and size % LEGACY_DATA_MAX == 0 and count == size // 28 + 1:
            return count - 1, True
        return count, False

    def push(
        self, msg: LegacyCommand | LegacyData
    ) -> list[LegacyCommand | LegacyBuffer | DecodeError]:
        out: list[LegacyCommand | LegacyBuffer | DecodeError] = []
        if isinstance(msg, LegacyCommand):
            if msg.command != CMD_BUFFER_START:
                out.append(msg)
                return out
            out += self._close()
            if msg.arg == 0:
                out.append(self._error(RangeError("buffer of 0 packets announced",
                                                  field="arg", offset=2)))  # fmt: skip
                return out
            self._cmd = msg
            self._parts = {}
            return out
        if self._cmd is None:
            out.append(self._error(SequenceError(f"data packet {msg.index} with no buffer open",
                                                 field="index", offset=1)))  # fmt: skip
            return out
        needed, overcount = self._needed(self._cmd.arg)
        if msg.index >= needed:
            out.append(self._error(RangeError(f"index {msg.index} outside the {needed} expected",
                                              field="index", offset=1)))  # fmt: skip
            return out
        if msg.index in self._parts:
            out.append(self._error(SequenceError(f"index {msg.index} arrived twice",
                                                 field="index", offset=1)))  # fmt: skip
            return out
        if msg.index < needed - 1 and len(msg.data) != LEGACY_DATA_MAX:
            out.append(self._error(LengthError(
                f"packet {msg.index} of {needed} carries {len(msg.data)} bytes, not 28",
                field="data", offset=2 + len(msg.data))))  # fmt: skip
            return out
        self._parts[msg.index] = msg.data
        if len(self._parts) == needed:
            out.append(self._complete(overcount))
        return out

    def finish(self) -> list[LegacyBuffer | DecodeError]:
        """End of stream: report an open buffer as cut short."""
        return self._close()

    def _complete(self, overcount: bool) -> LegacyBuffer | DecodeError:
        assert self._cmd is not None
        data = b"".join(self._parts[i] for i in sorted(self._parts))
        cmd = self._cmd
        self._cmd, self._parts = None, {}
        if self.buffer_size is not None and len(data) != self.buffer_size:
            return self._error(LengthError(
                f"buffer of {len(data)} bytes, the app sends {self.buffer_size}",
                field="data", offset=len(data)))  # fmt: skip
        self.buffers += 1
        self.overcounts += overcount
        return LegacyBuffer(cmd, data, overcount)

    def _close(self) -> list[LegacyBuffer | DecodeError]:
        if self._cmd is None:
            return []
        needed, _ = self._needed(self._cmd.arg)
        missing = [i for i in range(needed) if i not in self._parts]
        self._cmd, self._parts = None, {}
        return [self._error(SequenceError(
            f"buffer of {needed} packets cut short: missing {missing[:8]}",
            field="index", offset=1))]  # fmt: skip

    def _error(self, err: DecodeError) -> DecodeError:
        self.errors += 1
        return err
