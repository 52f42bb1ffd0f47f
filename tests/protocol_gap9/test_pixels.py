"""Pixel decoding: the BGGR constant on synthetic mosaics of known colours, 10-bit words,
RGB888, JPEG, and size validation."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.aideck import AideckFormat, AideckImage, AideckImageHeader
from protocol.errors import DecodeError, LengthError, MagicError, RangeError
from protocol.pixels import (
    BAYER_BGGR_TO_BGR,
    aideck_to_bgr,
    bayer8_to_bgr,
    bayer10_to_bgr,
    image_to_bgr,
    jpeg_to_bgr,
    rgb888_to_bgr,
)
from protocol.streamer import ImageBuffer, ImageFormat

# Two flat colours, left and right halves, in BGR.
LEFT = (200, 100, 50)
RIGHT = (30, 220, 140)


def bggr_mosaic(width: int, height: int, scale: int = 1) -> np.ndarray:
    """Sample a two-colour scene through a BGGR filter: row 0 B G, row 1 G R."""
    scene = np.zeros((height, width, 3), np.uint16)
    scene[:, : width // 2] = LEFT
    scene[:, width // 2 :] = RIGHT
    scene *= scale
    m = np.zeros((height, width), np.uint16)
    m[0::2, 0::2] = scene[0::2, 0::2, 0]  # B
    m[0::2, 1::2] = scene[0::2, 1::2, 1]  # G
    m[1::2, 0::2] = scene[1::2, 0::2, 1]  # G
    m[1::2, 1::2] = scene[1::2, 1::2, 2]  # R
    return m


def assert_two_colours(bgr: np.ndarray, scale: int = 1) -> None:
    h, w, _ = bgr.shape
    assert tuple(int(v) for v in bgr[h // 2, w // 4]) == tuple(c * scale for c in LEFT)
    assert tuple(int(v) for v in bgr[h // 2, 3 * w // 4]) == tuple(c * scale for c in RIGHT)


def test_bggr_is_opencv_bayer_rg():
    assert BAYER_BGGR_TO_BGR == cv2.COLOR_BayerRG2BGR
    m = bggr_mosaic(16, 8).astype(np.uint8)
    assert_two_colours(bayer8_to_bgr(m.tobytes(), 16, 8))
    # The other three patterns give other colours: the test can tell them apart.
    for wrong in (cv2.COLOR_BayerBG2BGR, cv2.COLOR_BayerGB2BGR, cv2.COLOR_BayerGR2BGR):
        out = bayer8_to_bgr(m.tobytes(), 16, 8, code=wrong)
        assert tuple(int(v) for v in out[4, 4]) != LEFT


def test_bayer10_in_16_bit_words():
    m = bggr_mosaic(16, 8, scale=4)  # 10-bit values: 8-bit colours times 4
    raw = m.astype("<u2").tobytes()
    assert_two_colours(bayer10_to_bgr(raw, 16, 8))
    out16 = bayer10_to_bgr(raw, 16, 8, bits=16)
    assert out16.dtype == np.uint16
    assert_two_colours(out16, scale=4 * 64)


def test_bayer10_upper_bits_must_be_clear():
    raw = bytearray(bggr_mosaic(4, 2).astype("<u2").tobytes())
    raw[5] |= 0x80
    with pytest.raises(RangeError) as exc:
        bayer10_to_bgr(bytes(raw), 4, 2)
    assert exc.value.offset == 4


def test_rgb888_and_jpeg():
    rgb = np.zeros((8, 16, 3), np.uint8)
    rgb[:, :8] = LEFT[::-1]
    rgb[:, 8:] = RIGHT[::-1]
    assert_two_colours(rgb888_to_bgr(rgb.tobytes(), 16, 8))
    bgr = np.ascontiguousarray(rgb[:, :, ::-1])
    ok, jpeg = cv2.imencode(
        ".jpg", np.repeat(np.repeat(bgr, 4, 0), 4, 1), [cv2.IMWRITE_JPEG_QUALITY, 95]
    )
    assert ok
    out = jpeg_to_bgr(jpeg.tobytes())
    assert out.shape == (32, 64, 3)
    assert np.abs(out[16, 8].astype(int) - LEFT).max() <= 8
    assert np.abs(out[16, 56].astype(int) - RIGHT).max() <= 8


def test_dispatch_from_messages():
    m8 = bggr_mosaic(16, 8).astype(np.uint8).tobytes()
    img = ImageBuffer(16, 8, 1, ImageFormat.RAW_BAYER_BGGR, 0, 0, 0, 0, m8)
    assert_two_colours(image_to_bgr(img))
    m10 = (bggr_mosaic(16, 8) * 4).astype("<u2").tobytes()
    assert_two_colours(
        image_to_bgr(ImageBuffer(16, 8, 2, ImageFormat.RAW_BAYER_BGGR, 0, 0, 0, 0, m10))
    )
    aideck = AideckImage(AideckImageHeader(16, 8, 1, AideckFormat.RAW, len(m8)), m8)
    assert aideck_to_bgr(aideck).shape == (8, 16, 3)


@pytest.mark.parametrize(
    ("call", "error"),
    [
        (lambda: bayer8_to_bgr(bytes(15), 4, 4), LengthError),
        (lambda: bayer8_to_bgr(b"", 0, 4), RangeError),
        (lambda: bayer10_to_bgr(bytes(16), 4, 4), LengthError),
        (lambda: rgb888_to_bgr(bytes(47), 4, 4), LengthError),
        (lambda: jpeg_to_bgr(b"PNG"), MagicError),
        (lambda: jpeg_to_bgr(b"\xff\xd8" + bytes(100)), RangeError),
    ],
)
def test_size_and_format_errors(call, error):
    with pytest.raises(error):
        call()


@settings(max_examples=100, deadline=None)
@given(st.binary(max_size=600), st.integers(0, 20), st.integers(0, 20))
def test_arbitrary_pixels_raise_only_decode_errors(raw, w, h):
    for fn in (bayer8_to_bgr, bayer10_to_bgr, rgb888_to_bgr):
        try:
            fn(raw, w, h)
        except DecodeError:
            pass
    try:
        jpeg_to_bgr(b"\xff\xd8" + raw)
    except DecodeError:
        pass
