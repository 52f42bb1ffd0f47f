"""Pixel payloads to OpenCV BGR images.

- Raw Bayer BGGR: row 0 is ``B G B G ...``, row 1 ``G R G R ...``. OpenCV names its Bayer
  conversions after the second row's second and third pixels, so BGGR is
  ``cv2.COLOR_BayerRG2BGR`` (OpenCV 4.x also calls it ``COLOR_BayerBGGR2BGR``, the same
  code 48). ``COLOR_BayerBG2BGR``, which the stock AI-deck viewer uses, is RGGB.
  The tests check this on a synthetic mosaic of known colours.
- 8-bit raw: one byte per pixel. 10-bit raw: little-endian u16 words, the value in the
  low 10 bits; the upper 6 bits must be zero (checked: it catches byte slips).
- JPEG: ``cv2.imdecode``. RGB888: bytes R, G, B per pixel, row-major.

All functions return ``uint8`` arrays of shape (height, width, 3) in BGR order, except
:func:`bayer10_to_bgr` with ``bits=16`` (``uint16``, the 10-bit value scaled by 64).
Sizes are validated and reported as :class:`protocol.DecodeError` subclasses.
"""

from __future__ import annotations

import cv2
import numpy as np

from protocol.aideck import AideckFormat, AideckImage
from protocol.errors import LengthError, MagicError, RangeError
from protocol.streamer import ImageBuffer, ImageFormat

BAYER_BGGR_TO_BGR = cv2.COLOR_BayerRG2BGR
# What Bitcraze's opencv-viewer.py uses for the AI-deck's Himax camera (RGGB in these terms).
AIDECK_VIEWER_BAYER = cv2.COLOR_BayerBG2BGR
JPEG_SOI = b"\xff\xd8"


def _check_dims(width: int, height: int) -> None:
    if width <= 0 or height <= 0:
        raise RangeError(f"image of {width}x{height} pixels", field="width", offset=0)


def _check_size(data: bytes | bytearray | memoryview, expected: int, what: str) -> None:
    n = len(data)
    if n != expected:
        raise LengthError(
            f"{what} needs {expected} bytes, got {n}", field="pixels", offset=min(n, expected)
        )


def _demosaic(mosaic: np.ndarray, code: int = BAYER_BGGR_TO_BGR) -> np.ndarray:
    try:
        return cv2.cvtColor(mosaic, code)
    except cv2.error as exc:  # OpenCV refuses some tiny shapes
        raise RangeError(
            f"cannot demosaic a {mosaic.shape[1]}x{mosaic.shape[0]} image: {exc.msg}",
            field="width",
            offset=0,
        ) from None


def bayer8_to_bgr(
    raw: bytes | bytearray | memoryview, width: int, height: int, *, code: int = BAYER_BGGR_TO_BGR
) -> np.ndarray:
    """8-bit BGGR mosaic to BGR (``code``: another OpenCV Bayer conversion if wanted)."""
    _check_dims(width, height)
    _check_size(raw, width * height, f"{width}x{height} 8-bit Bayer")
    mosaic = np.frombuffer(raw, dtype=np.uint8).reshape(height, width)
    return _demosaic(mosaic, code)


def bayer10_to_bgr(
    raw: bytes | bytearray | memoryview, width: int, height: int, *, bits: int = 8
) -> np.ndarray:
    """10-bit-in-16 BGGR mosaic to BGR: ``bits=8`` gives uint8 (value >> 2 after
    demosaicing), ``bits=16`` uint16 (value << 6)."""
    if bits not in (8, 16):
        raise ValueError(f"bits must be 8 or 16, got {bits}")
    _check_dims(width, height)
    _check_size(raw, width * height * 2, f"{width}x{height} 10-bit Bayer")
    words = np.frombuffer(raw, dtype="<u2").reshape(height, width)
    over = words > 0x3FF
    if over.any():
        i = int(np.flatnonzero(over)[0])
        raise RangeError(
            f"pixel word 0x{int(words.flat[i]):04x} has bits above the low 10 set",
            field="pixels",
            offset=2 * i,
        )
    words = words.astype(np.uint16)  # native order, writable for OpenCV
    if bits == 16:
        return _demosaic(words << 6)
    return (_demosaic(words) >> 2).astype(np.uint8)


def rgb888_to_bgr(data: bytes | bytearray | memoryview, width: int, height: int) -> np.ndarray:
    _check_dims(width, height)
    _check_size(data, width * height * 3, f"{width}x{height} RGB888")
    rgb = np.frombuffer(data, dtype=np.uint8).reshape(height, width, 3)
    return np.ascontiguousarray(rgb[:, :, ::-1])


def jpeg_to_bgr(data: bytes | bytearray | memoryview) -> np.ndarray:
    data = bytes(data)
    if data[:2] != JPEG_SOI:
        raise MagicError("JPEG does not start with FF D8", field="pixels", offset=0)
    image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        raise RangeError("OpenCV could not decode the JPEG", field="pixels", offset=0)
    return image


def image_to_bgr(image: ImageBuffer) -> np.ndarray:
    """Decode the pixels of a streamer IMAGE buffer."""
    if image.format == ImageFormat.JPEG:
        return jpeg_to_bgr(image.pixels)
    if image.format == ImageFormat.RGB888:
        return rgb888_to_bgr(image.pixels, image.width, image.height)
    if image.bpp == 2:
        return bayer10_to_bgr(image.pixels, image.width, image.height)
    if image.bpp == 1:
        return bayer8_to_bgr(image.pixels, image.width, image.height)
    raise RangeError(f"raw Bayer with {image.bpp} bytes per pixel", field="bpp", offset=5)


def aideck_to_bgr(image: AideckImage) -> np.ndarray:
    """Decode a stock AI-deck image: JPEG, or raw 8-bit (depth 1) demosaiced with
    :data:`AIDECK_VIEWER_BAYER`, the conversion Bitcraze's viewer applies to the Himax
    mosaic, so pictures look as they do there."""
    h = image.header
    if h.format == AideckFormat.JPEG:
        return jpeg_to_bgr(image.data)
    if h.depth != 1:
        raise RangeError(
            f"raw image with depth {h.depth}, only 1 is known", field="depth", offset=5
        )
    return bayer8_to_bgr(image.data, h.width, h.height, code=AIDECK_VIEWER_BAYER)
