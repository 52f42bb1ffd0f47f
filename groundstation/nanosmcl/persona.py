"""The mock drone's "published Nano-SMCL firmware" persona (``mock --firmware nano-smcl``).

The mock's owner plugs this in; it holds no sockets and no threads. What the unmodified
firmware shows the ground, and so what the persona gives the mock:

* **log TOC**: the four groups ``ToF_f_Data``, ``ToF_b_Data``, ``ToF_l_Data``,
  ``ToF_r_Data``, each ``ToF_0`` .. ``ToF_63`` of type uint16 (:meth:`log_variables`, to add
  after the stock variables; ``stateEstimate.*`` stays the mock's own);
* **log values**: :meth:`log_values` at a given STM32 tick. The app's cycle
  (``test_tof.c``): wait 70 ms, then read front, back, left and right one after the other,
  writing each array as soon as it is read (0 where the target status is neither 5 nor 9),
  then send the TOF_MEASUREMENT frame. The persona replays that order: for each simulated
  frame given to :meth:`on_tof_frame`, the front array changes at the frame's tick, back
  ``read_ms`` later, left ``2 * read_ms``, right ``3 * read_ms`` (shifted after the frame
  rather than before it, since the mock learns the frame only at its tick; the ground has no
  frame to compare with, so only the spacing matters). The frame gives only the middle rows
  (32..39) of right, back and left; their other rows are not simulated and read 0;
* **console**: when the mock's "GAP9" answers a TOF exchange with RESULTS, the lines of
  :meth:`console_lines` (``prediction x: .. y: .. yaw: ..``, then ``confidence: ..`` /
  ``class: ..`` per box above 0.5), as CRTP console payloads by :meth:`console_payloads`
  (``CrtpServer.send(0, 0, payload)`` each: one packet per line end or 30 characters, as the
  firmware's console fills them);
* **no app channel**: the firmware forwards nothing on port 13 channel 2, so the mock must
  not call ``forward_gap9_frame`` (nor accept HIL injection) in this persona
  (:attr:`APP_CHANNEL` is False).

:attr:`truth` keeps the last frames given (tick, 88 ranges) so tests can compare the rows the
ground assembles with what the "sensors" measured.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Sequence

from groundstation.mock.crtp_server import LogVariable
from protocol import nanosmcl
from protocol.platform import ConsoleText

TOF_GROUPS = ("ToF_f_Data", "ToF_b_Data", "ToF_l_Data", "ToF_r_Data")  # test_tof.c order
LOG_UINT16 = 2
# Where each sensor's values sit in the 88 frame ranges: front 0..63 -> array 0..63,
# right/back/left middle rows -> array 32..39.
_FRAME_SLICE = {
    "ToF_f_Data": (0, range(64)),
    "ToF_r_Data": (64, range(32, 40)),
    "ToF_b_Data": (72, range(32, 40)),
    "ToF_l_Data": (80, range(32, 40)),
}
# The app reads the sensors in this order each cycle (tof_dev[0..3]).
READ_ORDER = ("ToF_f_Data", "ToF_b_Data", "ToF_l_Data", "ToF_r_Data")


class NanoSmclPersona:
    APP_CHANNEL = False

    def __init__(self, read_ms: int = 3, truth_len: int = 4096) -> None:
        if read_ms < 0:
            raise ValueError("read_ms must be >= 0")
        self.read_ms = int(read_ms)
        self._arrays: dict[str, list[int]] = {g: [0] * 64 for g in TOF_GROUPS}
        self._pending: deque[tuple[int, str, tuple[int, ...]]] = deque()
        self.truth: deque[tuple[int, tuple[int, ...]]] = deque(maxlen=truth_len)
        self.frames = 0

    @staticmethod
    def log_variables() -> tuple[LogVariable, ...]:
        """The app's log TOC entries (256 uint16), to append to the mock's TOC."""
        return tuple(
            LogVariable(group, f"ToF_{i}", LOG_UINT16) for group in TOF_GROUPS for i in range(64)
        )

    def on_tof_frame(self, tick_ms: int, ranges_mm: Sequence[int]) -> None:
        """A simulated TOF_MEASUREMENT (88 ranges, mm) at STM32 tick ``tick_ms``: schedule
        the four array updates in the app's read order."""
        ranges = tuple(int(v) for v in ranges_mm)
        if len(ranges) != 88 or any(not 0 <= v <= 0xFFFF for v in ranges):
            raise ValueError("a frame has 88 uint16 ranges")
        for k, group in enumerate(READ_ORDER):
            start, _ = _FRAME_SLICE[group]
            width = 64 if group == "ToF_f_Data" else 8
            self._pending.append((tick_ms + k * self.read_ms, group, ranges[start : start + width]))
        self.truth.append((int(tick_ms), ranges))
        self.frames += 1

    def log_values(self, tick_ms: int) -> dict[str, float]:
        """The ToF log variables at ``tick_ms`` (full names), after applying due updates."""
        while self._pending and self._pending[0][0] <= tick_ms:
            _, group, values = self._pending.popleft()
            _, where = _FRAME_SLICE[group]
            arr = self._arrays[group]
            for i, v in zip(where, values, strict=True):
                arr[i] = v
        return {
            f"{group}.ToF_{i}": float(v) for group, arr in self._arrays.items()
            for i, v in enumerate(arr)
        }  # fmt: skip

    @staticmethod
    def console_lines(boxes: Iterable[Sequence[int]], pose: Sequence[float]) -> list[str]:
        """What spi_comm.c prints for one RESULTS frame (int8 boxes x, y, w, h, conf, class;
        pose x, y, yaw), each line with its newline."""
        return nanosmcl.format_results_lines(
            [tuple(int(v) for v in b) for b in boxes], (float(pose[0]), float(pose[1]),
                                                        float(pose[2]))
        )  # fmt: skip

    @classmethod
    def console_payloads(cls, boxes: Iterable[Sequence[int]], pose: Sequence[float]) -> list[bytes]:  # fmt: skip
        """The same lines as CRTP console payloads (port 0, channel 0), <= 30 bytes each."""
        out: list[bytes] = []
        for line in cls.console_lines(boxes, pose):
            out += [chunk.encode() for chunk in ConsoleText.chunks(line)]
        return out
