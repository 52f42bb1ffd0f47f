"""Images → the detector's 256×256 uint8 RGB input, the way the GAP9 makes it.

**Raw Bayer (the GAP9 path).** The camera (OV5647, VGA) delivers 640×480 pixels, 10 bits
in little-endian 16-bit words, BGGR: B at (even row, even column), G at (even, odd) and
(odd, even), R at (odd, odd). The firmware (``run_yolo`` in Nano-SMCL's ``smcl.c``) makes
each output pixel (j, i) of the 256×256 input from the 2×2 block at rows 2j, 2j+1 and
columns 2i, 2i+1, with a hard-coded row stride of 640 words:

* every sensor word is reduced to its 8 most significant bits by ``hi << 6 | lo >> 2``
  (for a 10-bit value this is ``value >> 2``; the result is stored in a byte);
* R and B are the block's R and B; G is ``(G_top_right + G_bottom_left) >> 1`` on the
  already-truncated 8-bit values (the floor of their mean: it can be one below the
  truncated mean of the 10-bit values).

So it is a binning of the **top-left 512×512 window**: columns 512..639 are never read, and
rows 480..511, which the firmware also reads, lie past the end of its 640×480×2-byte camera
buffer: output rows 240..255 come from whatever L2 memory follows that buffer. We cannot
know those bytes; :func:`bin_bayer_bggr` fills the missing rows with ``pad_word`` (0 by
default, so black rows) and uses real rows when given a taller frame.

The firmware writes its output over its input, in place. For output row 0 the writes
catch up with the reads twice: B of pixel (0, 0) is built from the R and G bytes just
written there, and B of pixel (0, 1) from the G byte just written over the low byte of
sensor word (0, 2). :func:`bin_bayer_bggr` reproduces both by default
(``firmware_aliasing=True``); all other pixels are unaffected.

**Other images.** JPEG, PNG or RGB images of any size are stretched to 256×256 with
OpenCV's bilinear resize and no letterbox, as the reference evaluation did.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

NET_SIZE = 256
VGA_WIDTH = 640
VGA_HEIGHT = 480
FIRMWARE_WINDOW = 2 * NET_SIZE  # the firmware bins rows and columns 0..511
GAP9_RGB_BYTES = NET_SIZE * NET_SIZE * 3

FORMATS = ("gap9-rgb", "bayer10", "jpeg", "png")
# DESIGN 2.3 IMAGE buffer pixel formats.
STREAM_FORMAT_RAW_BAYER = 0
STREAM_FORMAT_JPEG = 1
STREAM_FORMAT_RGB888 = 2


class ImageError(ValueError):
    """An image that cannot be read or turned into a network input."""


# --- raw Bayer ----------------------------------------------------------------------------------


def bayer10_from_bytes(data: bytes | bytearray | memoryview, width: int, height: int) -> np.ndarray:
    """Raw sensor bytes (little-endian 16-bit words, row-major) → ``(height, width)`` uint16."""
    expected = width * height * 2
    if len(data) != expected:
        raise ImageError(
            f"raw Bayer {width}x{height} needs {expected} bytes (16-bit words), got {len(data)}"
        )
    words = np.frombuffer(data, dtype="<u2").reshape(height, width)
    return words.astype(np.uint16, copy=False)  # a read-only view on little-endian hosts


def bin_bayer_bggr(
    raw: np.ndarray, *, pad_word: int = 0, firmware_aliasing: bool = True
) -> np.ndarray:
    """BGGR sensor words ``(H, W)`` (W ≥ 512) → the firmware's 256×256×3 uint8 RGB input.

    Reads the top-left 512×512 window; rows missing below ``H`` read as ``pad_word``. Any
    16-bit word is accepted and treated exactly as the firmware treats it (bits above the
    10th spill into the byte and are cut off by the uint8 store).
    """
    raw = np.asarray(raw)
    if raw.ndim != 2:
        raise ImageError(f"raw Bayer must be 2-D (rows, columns), got shape {raw.shape}")
    if raw.dtype.kind not in "ui":
        raise ImageError(f"raw Bayer must be integer words, got {raw.dtype}")
    height, width = raw.shape
    if width < FIRMWARE_WINDOW or height < 2:
        raise ImageError(
            f"raw Bayer {width}x{height}: the firmware bins a {FIRMWARE_WINDOW}-column window"
        )
    if not 0 <= pad_word <= 0xFFFF:
        raise ImageError(f"pad_word must be a 16-bit word, got {pad_word}")
    if raw.dtype != np.uint16:
        if raw.min(initial=0) < 0 or raw.max(initial=0) > 0xFFFF:
            raise ImageError("raw Bayer words must be in 0..65535")
        raw = raw.astype(np.uint16)

    # Real rows available to the window, rounded down to whole 2-row blocks; blocks below
    # them (a VGA frame's output rows 240..255) read pad_word only, a constant pixel.
    real_blocks = min(height, FIRMWARE_WINDOW) // 2
    window = raw[: 2 * real_blocks, :FIRMWARE_WINDOW]
    rgb = np.empty((NET_SIZE, NET_SIZE, 3), dtype=np.uint8)
    _bin_blocks(window, rgb[:real_blocks])
    if real_blocks < NET_SIZE:
        tail = np.full((2 * (NET_SIZE - real_blocks), FIRMWARE_WINDOW), pad_word, np.uint16)
        if height % 2 and height < FIRMWARE_WINDOW:
            tail[0] = raw[height - 1, :FIRMWARE_WINDOW]  # an odd last row pairs with padding
        _bin_blocks(tail, rgb[real_blocks:])
    if firmware_aliasing:
        _apply_inplace_aliasing(rgb, int(raw[0, 2]))
    return rgb


def _bin_blocks(words: np.ndarray, out: np.ndarray) -> None:
    # hi << 6 | lo >> 2 of a little-endian word is the word >> 2 (up to 14 bits, which the C
    # keeps as int until the byte store: the G sum of two such values fits in uint16).
    msb = words >> 2
    out[..., 0] = msb[1::2, 1::2]  # the uint8 store keeps the low byte, like the C's
    out[..., 1] = (msb[0::2, 1::2] + msb[1::2, 0::2]) >> 1
    out[..., 2] = msb[0::2, 0::2]


def _apply_inplace_aliasing(rgb: np.ndarray, word_0_2: int) -> None:
    # Output byte k overwrites input byte k. B(0,0) reads bytes 0 and 1, by then R(0,0) and
    # G(0,0); B(0,1) reads byte 4, by then G(0,1), and byte 5, still word (0,2)'s high byte.
    r00, g00, g01 = int(rgb[0, 0, 0]), int(rgb[0, 0, 1]), int(rgb[0, 1, 1])
    rgb[0, 0, 2] = ((g00 << 6) | (r00 >> 2)) & 0xFF
    rgb[0, 1, 2] = (((word_0_2 >> 8) << 6) | (g01 >> 2)) & 0xFF


# --- everything else ----------------------------------------------------------------------------


def stretch_to_net(rgb: np.ndarray) -> np.ndarray:
    """An RGB (or grey) uint8 image of any size → 256×256×3, bilinear, no letterbox."""
    img = np.asarray(rgb)
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] not in (3, 4) or img.shape[0] < 1 or img.shape[1] < 1:
        raise ImageError(f"expected an (H, W, 3) RGB image, got shape {img.shape}")
    if img.dtype != np.uint8:
        raise ImageError(f"expected uint8 pixels, got {img.dtype}")
    img = img[:, :, :3]
    if img.shape[:2] == (NET_SIZE, NET_SIZE):
        return np.ascontiguousarray(img)
    return cv2.resize(img, (NET_SIZE, NET_SIZE), interpolation=cv2.INTER_LINEAR)


def decode_compressed(data: bytes | bytearray | memoryview) -> np.ndarray:
    """JPEG/PNG bytes → RGB uint8 ``(H, W, 3)``."""
    buf = np.frombuffer(bytes(data), dtype=np.uint8)
    bgr = cv2.imdecode(buf, cv2.IMREAD_COLOR) if buf.size else None
    if bgr is None:
        raise ImageError("not a decodable JPEG/PNG image")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def gap9_rgb_from_bytes(data: bytes | bytearray | memoryview) -> np.ndarray:
    """The GAP9's network input as raw bytes (256×256×3, HWC, RGB) → array."""
    if len(data) != GAP9_RGB_BYTES:
        raise ImageError(f"a GAP9 RGB input is {GAP9_RGB_BYTES} bytes, got {len(data)}")
    return np.frombuffer(bytes(data), dtype=np.uint8).reshape(NET_SIZE, NET_SIZE, 3).copy()


def guess_format(path: str | os.PathLike[str], data: bytes) -> str:
    """One of :data:`FORMATS` from the file's magic bytes, size and extension."""
    if data[:3] == b"\xff\xd8\xff":
        return "jpeg"
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return "png"
    if len(data) == GAP9_RGB_BYTES:
        return "gap9-rgb"
    if len(data) in (VGA_WIDTH * VGA_HEIGHT * 2, VGA_WIDTH * FIRMWARE_WINDOW * 2):
        return "bayer10"
    ext = Path(path).suffix.lower()
    by_ext = {".jpg": "jpeg", ".jpeg": "jpeg", ".png": "png"}
    if ext in by_ext:
        return by_ext[ext]
    raise ImageError(
        f"{path}: cannot tell the format ({len(data)} bytes); pass --format ({', '.join(FORMATS)})"
    )


def network_input_from_bytes(
    data: bytes,
    fmt: str,
    *,
    bayer_width: int = VGA_WIDTH,
    bayer_height: int | None = None,
) -> np.ndarray:
    """File contents in format ``fmt`` → 256×256×3 uint8 RGB network input.

    For ``bayer10`` the height defaults to what the byte count implies at ``bayer_width``.
    """
    if fmt == "gap9-rgb":
        return gap9_rgb_from_bytes(data)
    if fmt == "bayer10":
        if bayer_height is None:
            if len(data) % (2 * bayer_width):
                raise ImageError(
                    f"{len(data)} bytes is not a whole number of {bayer_width}-word rows"
                )
            bayer_height = len(data) // (2 * bayer_width)
        return bin_bayer_bggr(bayer10_from_bytes(data, bayer_width, bayer_height))
    if fmt in ("jpeg", "png"):
        return stretch_to_net(decode_compressed(data))
    raise ImageError(f"unknown image format {fmt!r} (one of {', '.join(FORMATS)})")


def load_network_input(
    path: str | os.PathLike[str],
    fmt: str | None = None,
    *,
    bayer_width: int = VGA_WIDTH,
    bayer_height: int | None = None,
) -> np.ndarray:
    """Read an image file and make the network input; ``fmt`` None = guess it.

    Raises :class:`ImageError` (a ValueError) for unreadable or malformed files.
    """
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise ImageError(f"{path}: {exc.strerror or exc}") from None
    if not data:
        raise ImageError(f"{path}: empty file")
    if fmt is None:
        fmt = guess_format(path, data)
    try:
        return network_input_from_bytes(
            data, fmt, bayer_width=bayer_width, bayer_height=bayer_height
        )
    except ImageError as exc:
        raise ImageError(f"{path}: {exc}") from None


def bin_bayer_whole(raw: np.ndarray) -> np.ndarray:
    """BGGR words of any size → the firmware's 2×2 binning of the whole frame (H/2, W/2, 3)
    uint8, for cameras other than the GAP9's (e.g. the stock AI-deck's 324×244), which the
    firmware's fixed 512×512 window does not fit. Stretch the result with
    :func:`stretch_to_net`."""
    raw = np.asarray(raw)
    if raw.ndim != 2 or raw.shape[0] < 2 or raw.shape[1] < 2 or raw.dtype != np.uint16:
        raise ImageError(f"expected 2-D uint16 Bayer words, got {raw.dtype} {raw.shape}")
    h, w = raw.shape[0] // 2, raw.shape[1] // 2
    rgb = np.empty((h, w, 3), dtype=np.uint8)
    _bin_blocks(raw[: 2 * h, : 2 * w], rgb)
    return rgb


def _raw_bayer_to_net(words: np.ndarray) -> np.ndarray:
    if words.shape[1] >= FIRMWARE_WINDOW:
        return bin_bayer_bggr(words)
    return stretch_to_net(bin_bayer_whole(words))


def network_input_from_stream(
    pixel_format: int, width: int, height: int, bpp: int, pixels: bytes
) -> np.ndarray:
    """A DESIGN 2.3 IMAGE buffer (format code, size, bytes per pixel, pixels) → network input.

    Raw Bayer with 2 bytes per pixel goes through the firmware's binning; 8-bit raw Bayer
    is widened to the same 10-bit scale first (value << 2), so the binning keeps it as is.
    Raw frames narrower than the firmware's 512-column window (not the GAP9's camera) are
    binned whole and stretched.
    """
    if width < 1 or height < 1:
        raise ImageError(f"image size {width}x{height} is empty")
    if pixel_format == STREAM_FORMAT_RAW_BAYER:
        if bpp == 2:
            return _raw_bayer_to_net(bayer10_from_bytes(pixels, width, height))
        if bpp == 1:
            if len(pixels) != width * height:
                raise ImageError(f"raw Bayer {width}x{height} (8-bit) needs {width * height} bytes")
            words = np.frombuffer(bytes(pixels), dtype=np.uint8).reshape(height, width)
            return _raw_bayer_to_net(words.astype(np.uint16) << 2)
        raise ImageError(f"raw Bayer with {bpp} bytes per pixel is not supported")
    if pixel_format == STREAM_FORMAT_JPEG:
        return stretch_to_net(decode_compressed(pixels))
    if pixel_format == STREAM_FORMAT_RGB888:
        if len(pixels) != width * height * 3:
            raise ImageError(f"RGB888 {width}x{height} needs {width * height * 3} bytes")
        rgb = np.frombuffer(bytes(pixels), dtype=np.uint8).reshape(height, width, 3)
        return stretch_to_net(rgb)
    raise ImageError(f"unknown stream pixel format {pixel_format}")


def network_input_from_image(image: object) -> np.ndarray:
    """A decoded camera image → network input, by duck typing (no protocol import):

    * a NINA streamer ``ImageBuffer`` (``format``, ``width``, ``height``, ``bpp``, ``pixels``);
    * a stock AI-deck ``AideckImage`` (``header`` with ``format`` 0 raw / 1 JPEG, ``width``,
      ``height``, ``depth``; and ``data``).
    """
    if hasattr(image, "pixels"):
        return network_input_from_stream(
            int(image.format),
            image.width,
            image.height,
            image.bpp,
            image.pixels,  # type: ignore[attr-defined]
        )
    header = getattr(image, "header", None)
    if header is not None and hasattr(image, "data"):
        fmt = STREAM_FORMAT_JPEG if int(header.format) == 1 else STREAM_FORMAT_RAW_BAYER
        return network_input_from_stream(fmt, header.width, header.height, header.depth, image.data)  # type: ignore[attr-defined]
    raise ImageError(f"cannot make a network input from {type(image).__name__}")
